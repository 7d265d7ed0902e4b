"""20 Hz resampling: anti-aliasing (no plain decimation), interpolation, gaps never bridged."""
import numpy as np
import pandas as pd

from pipeline.prep.resample import ResampleParams, grid, resample_channel, resample_stream

NS = 1_000_000_000


def test_fast_stream_is_low_passed_not_decimated():
    p = ResampleParams()
    t = np.arange(0, 20 * NS, NS // 100)                          # 100 Hz
    ts = t / NS
    tone = np.sin(2 * np.pi * 19.0 * ts)                          # 19 Hz: would alias to 1 Hz if decimated
    ticks = grid(NS, 19 * NS, p.period_ns)
    out, gap = resample_channel(t, {"v": tone}, ticks, "baro", p)
    assert not gap.any()
    assert np.std(out["v"]) < 0.05                                # -32 dB or better at 19 Hz
    decimated = np.interp(ticks, t, tone)
    assert np.std(decimated) > 0.5
    slow = np.sin(2 * np.pi * 1.0 * ts)                           # 1 Hz passes
    out, _ = resample_channel(t, {"v": slow}, ticks, "baro", p)
    assert np.max(np.abs(out["v"] - np.sin(2 * np.pi * ticks / NS))) < 0.02


def test_slow_stream_interpolates_and_marks_gaps():
    p = ResampleParams(max_gap_s={"default": 0.5})
    t = np.arange(0, 30 * NS, NS // 5)                            # 5 Hz
    keep = ~((t > 10 * NS) & (t < 12 * NS))                       # 2 s hole
    t = t[keep]
    v = (t / NS) * 2.0
    ticks = grid(0, 29 * NS, p.period_ns)
    out, gap = resample_channel(t, {"v": v, "fix": np.full(len(t), 3.0)}, ticks, "gps", p)
    inside = (ticks > 10 * NS + NS // 40) & (ticks < 12 * NS - NS // 40)
    assert gap[inside].all() and np.isnan(out["v"][inside]).all()
    assert not gap[~inside].any()
    assert np.allclose(out["v"][~inside], ticks[~inside] / NS * 2.0)
    assert (out["fix"][~inside] == 3.0).all()


def test_motor_reduction_mean_and_max_and_strict_gaps():
    p = ResampleParams()
    t = np.arange(0, 5 * NS, NS // 10)
    df = pd.concat([pd.DataFrame({"t_ns": t, "session": "s", "motor": m, "temp_c": 40.0 + m}) for m in range(3)])
    df = df[~((df["motor"] == 1) & (df["t_ns"] > 2 * NS) & (df["t_ns"] < 3 * NS))]
    ticks = grid(0, 4 * NS, p.period_ns)
    out = resample_stream(df, "motor_temp", {"s": ticks}, p)
    ok = ~out["gap_motor_temp"].to_numpy()
    assert (out.loc[ok, "motor_temp_c"] == 42.0).all()
    assert out.loc[~ok, "motor_temp_c"].isna().all() and (~ok).sum() > 10


def test_sparse_step_export_is_not_inflated_and_keeps_its_plateaus():
    """A 0.5 Hz stand export (samples 2.3 s apart): one tick per sample, each the sample's own value."""
    from pipeline.prep.resample import session_grids
    p = ResampleParams()
    t = np.array([0.0, 2.31, 4.62, 6.93, 9.24, 11.55]) * NS
    thrust = np.array([0.15, 0.40, 0.72, 1.11, 1.52, 2.00])
    df = pd.DataFrame({"session": "c3", "t_ns": t.astype(np.int64), "thrust_n": thrust})
    grids = session_grids({"stand": df}, p)
    assert len(grids["c3"]) == 6                                  # not the 232 ticks of a full 20 Hz grid
    out = resample_stream(df, "stand", grids, p)
    assert np.allclose(out["thrust_n"], thrust)                    # no blend of two step plateaus
    assert not out["gap_stand"].any()


def test_an_explicit_max_gap_is_a_hard_limit():
    """max_gap_s.<stream> caps the gap bridged even when gap_factor x median interval is larger."""
    p = ResampleParams(max_gap_s={"default": 0.5, "battery": 0.5}, gap_factor=2.5)
    t = np.arange(0, 20 * NS, 2 * NS // 5)                        # 2.5 Hz: gap_factor x 0.4 s would bridge 1.0 s
    t = t[t != 8 * NS]                                            # one sample lost: 7.6 s .. 8.4 s, a 0.8 s gap
    ticks = grid(0, 19 * NS, p.period_ns)
    out, gap = resample_channel(t, {"v": np.ones(len(t))}, ticks, "battery", p)
    hole = (ticks > 7_600_000_000 + p.period_ns // 2) & (ticks < 8_400_000_000 - p.period_ns // 2)
    assert hole.sum() == 15 and gap[hole].all() and np.isnan(out["v"][hole]).all()
    assert int(gap.sum()) == int(hole.sum())                      # counted: the hole's ticks, nothing else
    loose = ResampleParams(max_gap_s={"default": 0.5}, gap_factor=2.5)   # no entry: the median rule bridges it
    _, gap2 = resample_channel(t, {"v": np.ones(len(t))}, ticks, "battery", loose)
    assert not gap2.any()


# ---- exact behaviour (claims a mutant of pipeline/prep/resample.py broke while the suite passed)
import pytest

from pipeline.prep.resample import (HOLD_COLUMNS, MOTOR_REDUCE, STREAM_COLUMNS, _antialiased, _hold,
                               _moving_mean, _valid_ticks, session_grids)


def test_params_defaults_lookup_and_from_dict():
    p = ResampleParams()
    assert (p.rate_hz, p.gap_factor, p.aa_cutoff_hz, p.aa_order, p.required_streams) == (20.0, 2.5, 8.0, 4,
                                                                                          ("baro", "stand"))
    assert p.max_gap_s == {"default": 0.5} and p.period_ns == 50_000_000
    assert ResampleParams(rate_hz=3.0).period_ns == 333_333_333            # rounded
    assert ResampleParams(rate_hz=7.0).period_ns == 142_857_143
    q = ResampleParams.from_dict({"rate_hz": 10, "required_streams": ["gps"], "latency_floor_ms": {"x": 1}})
    assert q.rate_hz == 10 and q.required_streams == ("gps",)
    assert ResampleParams.from_dict(None) == ResampleParams()
    g = ResampleParams(max_gap_s={"default": 0.4, "gps": 1.5})
    assert g.gap_ns("gps", 1e6) == 1_500_000_000 and g.gap_ns("baro", 1e6) == 400_000_000
    assert g.gap_ns("baro", 200_000_000) == 500_000_000                    # gap_factor x median interval
    assert ResampleParams(max_gap_s={}).gap_ns("x", 0) == 500_000_000
    assert ResampleParams(max_gap_s=None).gap_ns("x", 0) == 500_000_000
    assert isinstance(g.gap_ns("baro", 1.0), int)
    assert HOLD_COLUMNS == {"fix", "sats"} and MOTOR_REDUCE == {"motor_temp_c": "max"}


def test_grid_is_inclusive_and_on_multiples():
    assert grid(0, 100, 50).tolist() == [0, 50, 100]
    assert grid(1, 100, 50).tolist() == [50, 100]
    assert grid(1, 99, 50).tolist() == [50]
    assert grid(-60, 10, 50).tolist() == [-50, 0]
    assert grid(51, 99, 50).tolist() == []
    assert grid(0, 100, 50).dtype == np.int64


def _s(session, t):
    return pd.DataFrame({"session": session, "t_ns": np.asarray(t, dtype=np.int64)})


def _d(session, a, b):
    """A dense (20 Hz) stream from a to b inclusive."""
    return _s(session, np.arange(a, b + 1, 50_000_000))


def test_session_grids_overlap_of_required_streams():
    """Dense (20 Hz) streams: the grid is the overlap of the required streams (sparse ones are tested above)."""
    p = ResampleParams(rate_hz=10.0)                                      # 100 ms
    streams = {"baro": pd.concat([_d("a", 0, 1_000_000_000), _d("b", 0, 300_000_000)]),
               "stand": pd.concat([_d("a", 250_000_000, 2_000_000_000), _d("b", 100_000_000, 200_000_000)]),
               "gps": _d("a", -5_000_000_000, 9_000_000_000)}
    g = session_grids(streams, p)
    assert sorted(g) == ["a", "b"]
    assert g["a"].tolist() == [300_000_000 + k * 100_000_000 for k in range(8)]     # 0.3 .. 1.0 s
    assert g["b"].tolist() == [100_000_000, 200_000_000]
    # a session missing from one required stream has no ticks
    g2 = session_grids({"baro": pd.concat([_d("a", 0, 10**9), _d("c", 0, 10**9)]),
                        "stand": _d("a", 0, 10**9)}, p)
    assert g2["c"].tolist() == [] and g2["c"].dtype == np.int64 and len(g2["a"]) == 11
    # no required stream present: the overlap of all streams with rows
    g3 = session_grids({"gps": _d("a", 0, 500_000_000), "esc": _d("a", 200_000_000, 900_000_000),
                        "baro": _s("a", [])}, p)
    assert g3["a"].tolist() == [200_000_000, 300_000_000, 400_000_000, 500_000_000]
    # one required stream is enough (stand alone, a chamber): its own span
    assert len(session_grids({"stand": _d("r", 0, 10**9), "gps": _d("r", 0, 10)}, p)["r"]) == 11
    # disjoint streams: no ticks
    assert session_grids({"baro": _d("a", 0, 10), "stand": _d("a", 10**9, 2 * 10**9)}, p)["a"].tolist() == []
    # nothing to resample (a campaign whose ingest read no stream): no sessions, not an error
    assert session_grids({"baro": _s("a", [])}, p) == {} and session_grids({}, p) == {}


def test_valid_ticks_exact():
    t = np.array([0, 100, 200, 600, 700], dtype=np.int64)
    ticks = np.array([-30, -20, 0, 50, 250, 400, 560, 580, 700, 720, 730], dtype=np.int64)
    assert _valid_ticks(t, ticks, 150, 20).tolist() == [False, True, True, True, False, False, False, True,
                                                        True, True, False]
    assert _valid_ticks(t, ticks, 400, 20).tolist() == [False, True, True, True, True, True, True, True,
                                                        True, True, False]
    assert _valid_ticks(t, ticks, 100, 0).tolist() == [False, False, True, True, False, False, False, False,
                                                       True, False, False]
    assert _valid_ticks(np.zeros(0, np.int64), ticks, 10**9, 10**9).tolist() == [False] * len(ticks)


def test_hold_and_moving_mean_exact():
    t = np.array([10, 20, 30])
    v = np.array([1, 2, 3])
    assert _hold(t, v, np.array([0, 10, 15, 20, 29, 30, 99])).tolist() == [1.0, 1.0, 1.0, 2.0, 2.0, 3.0, 3.0]
    assert _hold(t, v, np.array([25])).dtype == np.float64
    x = np.array([0.0, 3.0, 6.0, 9.0, 12.0])
    assert _moving_mean(x, 1) is x and _moving_mean(np.array([5.0]), 3).tolist() == [5.0]
    assert _moving_mean(x, 3).tolist() == pytest.approx([1.0, 3.0, 6.0, 9.0, 11.0])
    assert _moving_mean(x, 2).tolist() == pytest.approx([0.0, 1.5, 4.5, 7.5, 10.5])
    assert _moving_mean(x, 4).tolist() == pytest.approx([0.75, 2.25, 4.5, 7.5, 9.75])
    assert len(_moving_mean(x, 4)) == 5


def test_antialiased_splits_at_gaps_and_keeps_a_constant():
    p = ResampleParams()
    step = 10_000_000                                                  # 100 Hz
    t = np.arange(0, 4 * NS, step, dtype=np.int64)
    t = t[(t < NS) | (t >= 2 * NS)]                                    # a 1 s hole
    v = np.where(t < NS, 5.0, 9.0)
    ticks = grid(0, 4 * NS - step, p.period_ns)
    out = _antialiased(t, v, ticks, float(step), 200_000_000, p)
    before, after = ticks < NS - 100_000_000, ticks > 2 * NS + 100_000_000
    assert np.allclose(out[before], 5.0, atol=1e-9) and np.allclose(out[after], 9.0, atol=1e-9)
    # a stretch too short for the filter's padding: moving mean of width rate ratio (5 samples)
    ts = np.arange(0, 120_000_000, step, dtype=np.int64)               # 12 samples <= padlen 15
    ramp = np.arange(len(ts), dtype=float)
    short = _antialiased(ts, ramp, ts, float(step), 10**9, p)
    assert short.tolist() == pytest.approx(_moving_mean(ramp, 5).tolist())
    # the cut-off is capped at 0.45 fs for a slow "fast" stream (30 Hz here): no error, values finite
    t30 = np.arange(0, 5 * NS, 33_333_333, dtype=np.int64)
    assert np.isfinite(_antialiased(t30, np.sin(t30 / NS), grid(0, 4 * NS, p.period_ns), 33_333_333.0,
                                    10**9, p)).all()


def test_resample_channel_cases():
    p = ResampleParams()
    ticks = grid(0, NS, p.period_ns)
    # one sample: its value where it is near (within half a tick), NaN elsewhere
    out, gap = resample_channel(np.array([500_000_000]), {"v": np.array([7.0])}, ticks, "baro", p)
    assert np.nansum(out["v"]) == 7.0 and out["v"][10] == 7.0 and gap.sum() == len(ticks) - 1
    # a column that is never filled: absent (NaN), not a gap
    out, gap = resample_channel(np.arange(0, NS + 1, NS // 10), {"v": np.full(11, np.nan), "w": np.ones(11)},
                                ticks, "baro", p)
    assert np.isnan(out["v"]).all() and not gap.any() and (out["w"] == 1.0).all()
    # slow stream: linear interpolation exactly; hold columns hold
    t = np.arange(0, NS + 1, NS // 5)
    out, gap = resample_channel(t, {"alt_m": t / NS * 10.0, "fix": np.array([3, 3, 4, 4, 5, 5.0])}, ticks, "gps", p)
    assert np.allclose(out["alt_m"], ticks / NS * 10.0) and not gap.any()
    assert out["fix"][:4].tolist() == [3.0] * 4 and out["fix"][8] == 4.0 and out["fix"][-1] == 5.0
    # NaNs inside a column are dropped before interpolation, not propagated
    v = t / NS * 10.0
    v[2] = np.nan
    out, gap = resample_channel(t, {"alt_m": v}, ticks, "gps", p)
    assert np.allclose(out["alt_m"], ticks / NS * 10.0) and not gap.any()


def test_resample_stream_mapping_sessions_and_motor_mean():
    p = ResampleParams()
    t = np.arange(0, NS + 1, NS // 10)
    df = pd.concat([pd.DataFrame({"t_ns": t, "session": "s", "motor": m, "omega_rpm": 1000.0 * (m + 1),
                                  "esc_input_current_a": 2.0, "extra": 5.0}) for m in range(2)])
    ticks = grid(0, NS, p.period_ns)
    out = resample_stream(df, "esc", {"s": ticks, "empty": ticks[:3]}, p)
    assert list(out.columns) == ["session", "t_ns", "omega_rpm", "esc_input_current_a", "gap_esc"]
    s = out[out["session"] == "s"]
    assert (s["omega_rpm"] == 1500.0).all() and (s["esc_input_current_a"] == 2.0).all() and not s["gap_esc"].any()
    e = out[out["session"] == "empty"]
    assert len(e) == 3 and e["gap_esc"].all() and e["omega_rpm"].isna().all()
    assert out["t_ns"].tolist() == ticks.tolist() + ticks[:3].tolist()
    baro = pd.DataFrame({"t_ns": t, "session": "s", "pressure_pa": 60000.0, "temp_c": 5.0})
    b = resample_stream(baro, "baro", {"s": ticks}, p)
    assert list(b.columns) == ["session", "t_ns", "pressure_pa", "baro_temp_c", "gap_baro"]
    assert (b["baro_temp_c"] == 5.0).all() and b["gap_baro"].dtype == bool
    none = resample_stream(baro, "baro", {}, p)
    assert list(none.columns) == ["session", "t_ns", "pressure_pa", "baro_temp_c", "gap_baro"] and len(none) == 0
    assert STREAM_COLUMNS["ambient"]["pressure_pa"] == "amb_pressure_pa"
