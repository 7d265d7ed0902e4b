"""The aligner is told the link's latency floor; it cannot infer it. A wrongly declared floor must show up
as exactly that error in the aligned times (so the ±1 ms claim rests on the declared floor), and the floor
is looked up per stream as documented. Also the exact bookkeeping of ``fit_clock`` / ``align_stream``.
(tests/test_align.py holds the fault matrix; this file is the floor and the reports.)"""
import numpy as np
import pandas as pd
import pytest

from pipeline.prep.align import (NS_PER_MS, AlignError, AlignParams, align_stream, fit_clock)
from pipeline.sim.clocks import ClockSpec, sample_instants

NS = 1_000_000_000


def _stream(seed=4, latency_ms=3.0, rate=20, dur_s=120, spike_prob=0.0):
    rng = np.random.default_rng(seed)
    c = ClockSpec(offset_ms=25, drift_ppm=30, latency_ms=latency_ms, latency_jitter_ms=1.0,
                  spike_prob=spike_prob, spike_ms=30).draw(rng)
    return c, sample_instants(5 * NS, 5 * NS + dur_s * NS, rate, c, rng)


@pytest.mark.parametrize("declared_ms", [0.0, 1.5, 6.0])
def test_wrong_latency_floor_shifts_every_instant_by_the_mismatch(declared_ms):
    c, s = _stream(latency_ms=3.0)
    true_floor_ms = c.latency_ns / NS_PER_MS
    right = fit_clock(s.publish_time_ns, s.log_time_ns, AlignParams(), floor_ns=c.latency_ns)
    wrong = fit_clock(s.publish_time_ns, s.log_time_ns, AlignParams(),
                      floor_ns=int(round(declared_ms * NS_PER_MS)))
    err_right = (right.t_hat_ns - s.t_true_ns) / 1e6
    err_wrong = (wrong.t_hat_ns - s.t_true_ns) / 1e6
    assert np.percentile(np.abs(err_right), 99) <= 1.0
    # every instant moves by exactly the mismatch (the floor is subtracted, nothing else changes)
    shift = (wrong.t_hat_ns - right.t_hat_ns) / 1e6
    assert np.allclose(shift, true_floor_ms - declared_ms, atol=1e-6)
    assert np.median(err_wrong) == pytest.approx(np.median(err_right) + true_floor_ms - declared_ms, abs=1e-6)
    if abs(true_floor_ms - declared_ms) > 1.5:
        assert np.percentile(np.abs(err_wrong), 99) > 1.0    # the ±1 ms check catches a wrong floor
    # the reported clock offset carries the floor too
    assert wrong.segments[0]["offset_ns"] - right.segments[0]["offset_ns"] == \
        int(round(declared_ms * NS_PER_MS)) - c.latency_ns


def test_align_stream_uses_the_declared_floor_per_stream():
    c, s = _stream(latency_ms=4.0)
    df = pd.DataFrame({"t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns, "session": "f", "v": 1.0})
    floors = {"default": 0.0, "baro": c.latency_ns / NS_PER_MS}
    good, rep_good = align_stream(df, "baro", AlignParams(latency_floor_ms=floors))
    bad, rep_bad = align_stream(df, "gps", AlignParams(latency_floor_ms=floors))   # falls to the default 0
    assert rep_good["latency_floor_ms"] == pytest.approx(c.latency_ns / NS_PER_MS)
    assert rep_bad["latency_floor_ms"] == 0.0
    assert np.percentile(np.abs(good["t_ns"].to_numpy() - s.t_true_ns) / 1e6, 99) <= 1.0
    assert np.allclose((bad["t_ns"].to_numpy() - good["t_ns"].to_numpy()) / 1e6, c.latency_ns / NS_PER_MS,
                       atol=1e-6)
    assert (good["t_log_ns"].to_numpy() == s.log_time_ns).all()


def test_floor_lookup_stream_prefix_default_and_rounding():
    p = AlignParams(latency_floor_ms={"default": 1.25, "esc": 2.0, "gps/rtk": 7.5})
    assert p.floor_ns("esc") == 2_000_000
    assert p.floor_ns("esc/3") == 2_000_000          # a channel of the stream: the stream's floor
    assert p.floor_ns("gps/rtk") == 7_500_000
    assert p.floor_ns("baro") == 1_250_000
    assert AlignParams(latency_floor_ms={}).floor_ns("baro") == 0
    assert AlignParams(latency_floor_ms=None).floor_ns("baro") == 0
    assert AlignParams(latency_floor_ms={"default": 0.0000006}).floor_ns("x") == 1   # rounded, not truncated
    assert AlignParams().floor_ns("anything") == 0
    p2 = AlignParams.from_dict({"latency_floor_ms": {"default": 3}, "block_size": 10, "rate_hz": 20})
    assert p2.block_size == 10 and p2.floor_ns("x") == 3_000_000    # resample keys in the section are ignored
    assert AlignParams.from_dict(None) == AlignParams()


def test_fit_reports_drift_offset_and_latency_residuals():
    c, s = _stream(latency_ms=2.0, dur_s=200)
    fit = fit_clock(s.publish_time_ns, s.log_time_ns, AlignParams(), floor_ns=c.latency_ns)
    seg = fit.segments[0]
    assert fit.method == "envelope" and fit.n_jumps == 0 and len(fit.segments) == 1
    assert seg["start"] == 0 and seg["stop"] == seg["n"] == len(s.t_true_ns) and seg["outliers"] == 0
    assert seg["drift_ppm"] == pytest.approx(c.drift_ppm, abs=1.0)
    assert seg["t_sensor0_ns"] == int(s.publish_time_ns.min())
    assert fit.latency_ns.min() >= -1.0 and np.nanmedian(fit.latency_ns) == pytest.approx(1e6, rel=0.35)
    assert not fit.outlier.any() and fit.t_hat_ns.dtype == np.int64


def test_empty_and_single_clock_channels():
    e = fit_clock(np.zeros(0, np.int64), np.zeros(0, np.int64))
    assert e.method == "none" and len(e.t_hat_ns) == 0 and e.segments == [] and e.n_jumps == 0
    t = np.arange(0, 5 * NS, NS // 10, dtype=np.int64)
    same = fit_clock(t, t, AlignParams(), floor_ns=3_000_000)
    assert same.method == "none" and (same.t_hat_ns == t).all() and not same.outlier.any()
    assert same.segments == [{"start": 0, "stop": len(t), "offset_ns": 0, "drift_ppm": 0.0}]


def test_negative_outlier_is_salvaged_with_the_median_latency():
    c, s = _stream(latency_ms=3.0, dur_s=60)
    tl = s.log_time_ns.copy()
    k = len(tl) // 2
    tl[k] = s.publish_time_ns[k] - 200 * NS_PER_MS        # "arrived before it was sent"
    fit = fit_clock(s.publish_time_ns, tl, AlignParams(), floor_ns=c.latency_ns)
    assert fit.outlier.sum() == 1 and fit.outlier[k] and np.isnan(fit.latency_ns[k])
    assert fit.segments[0]["outliers"] == 1
    typical = np.nanmedian(fit.latency_ns)
    assert fit.t_hat_ns[k] == tl[k] - c.latency_ns - int(round(typical))


def test_align_stream_errors_and_missing_sender_stamps():
    with pytest.raises(AlignError, match="stream 'x': column 't_ns' missing"):
        align_stream(pd.DataFrame({"session": ["a"]}), "x")
    with pytest.raises(AlignError, match="stream 'x': column 'session' missing"):
        align_stream(pd.DataFrame({"t_ns": [1]}), "x")
    t = np.arange(0, 3 * NS, NS // 10, dtype=np.int64)
    df = pd.DataFrame({"t_ns": t[::-1].copy(), "session": "s", "v": np.arange(len(t), dtype=float)})
    out, rep = align_stream(df, "stand", AlignParams(latency_floor_ms={"default": 2.0}))
    assert (out["t_ns"].to_numpy() == t).all() and (out["t_sensor_ns"].to_numpy() == t).all()
    assert out["v"].tolist() == list(np.arange(len(t), dtype=float)[::-1])     # rows travel with their stamps
    assert rep["method"] == ["none"] and rep["n"] == len(t) and rep["jumps"] == 0 and rep["outliers"] == 0
    assert out["clock_outlier"].dtype == bool and not out["clock_outlier"].any()
    assert list(rep["channels"]) == ["s"] and rep["channels"]["s"]["n"] == len(t)
    assert rep["residual_p50_ms"] == 0.0 and rep["residual_max_ms"] == 0.0
    # some rows without a sender stamp keep their FC stamp
    c, s = _stream(latency_ms=3.0, dur_s=60)
    df = pd.DataFrame({"t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns.astype(float), "session": "f"})
    df.loc[5, "t_sensor_ns"] = np.nan
    out, rep = align_stream(df, "baro", AlignParams())
    assert out["t_sensor_ns"].dtype == np.int64 and out.loc[out["t_log_ns"] == s.log_time_ns[5], "t_sensor_ns"].iloc[0] == s.log_time_ns[5]


def test_report_percentiles_and_sorting_by_motor():
    parts, truth = [], {}
    rng = np.random.default_rng(9)
    for m in (1, 0):
        c = ClockSpec(latency_ms=2.0).draw(rng)
        s = sample_instants(0, 30 * NS, 20, c, rng)
        truth[m] = s
        parts.append(pd.DataFrame({"t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns, "session": "f",
                                   "motor": m}))
    df = pd.concat(parts, ignore_index=True)
    out, rep = align_stream(df, "esc", AlignParams(latency_floor_ms={"default": 2.0}))
    assert list(rep["channels"]) == ["f/0", "f/1"]
    assert out["motor"].tolist() == [0] * len(truth[0].t_true_ns) + [1] * len(truth[1].t_true_ns)
    for m in (0, 1):
        assert np.all(np.diff(out.loc[out["motor"] == m, "t_ns"].to_numpy()) >= 0)
    ch = rep["channels"]["f/0"]
    assert 0.0 <= ch["residual_p50_ms"] <= ch["residual_p99_ms"] <= ch["residual_max_ms"]
    assert rep["residual_max_ms"] == max(c["residual_max_ms"] for c in rep["channels"].values())
    assert rep["n"] == len(df) and rep["method"] == ["envelope"]


