"""Exact values of the alignment helpers a mutation run found untested or weakly tested (issue 19 item 5):
the EMG quantile table against scipy's exponnorm, the empty quality record, the stream verdict on both sides
of its thresholds, the relative latency of a constructed pair with a known lag (and its SE, closed form in the
bounded model, calibrated against the scatter over seeds), the cross-check series of tiny frames, and
``cross_check`` folding its result into the stream reports. Synthetic and fast (each well under a second)."""
import dataclasses

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from pipeline.prep import align
from pipeline.prep.align import AlignParams

MS = 1_000_000
SQRT12 = 2.0 * np.sqrt(3.0)

_rng = np.random.default_rng(0)
_FR, _PH, _AM = _rng.uniform(0.1, 3.0, 20), _rng.uniform(0, 2 * np.pi, 20), _rng.uniform(0.5, 1.5, 20)


def smooth(t_ns) -> np.ndarray:
    """A smooth, aperiodic test signal (20 sinusoids, 0.1-3 Hz) of time in ns."""
    t = np.asarray(t_ns, dtype=float) / 1e9
    return (_AM * np.sin(2 * np.pi * _FR * t[:, None] + _PH)).sum(axis=1)


def pair(lag_ms: float, dur_s: float = 100.0, sessions: int = 1, ia_ms: int = 20, ib_ms: int = 100,
         noise=None):
    """Stream A every ``ia_ms``, stream B every ``ib_ms`` (3 ms later), B sees the signal ``lag_ms`` late."""
    a, b = {}, {}
    for s in range(sessions):
        ta = np.arange(0, int(dur_s * 1e9), ia_ms * MS, dtype=np.int64) + s * 7 * MS
        tb = np.arange(0, int(dur_s * 1e9), ib_ms * MS, dtype=np.int64) + 3 * MS
        va, vb = smooth(ta), smooth(tb - int(round(lag_ms * MS)))
        if noise is not None:
            va, vb = va + noise.normal(0, 0.3, len(ta)), vb + noise.normal(0, 0.3, len(tb))
        a[str(s)], b[str(s)] = (ta, va), (tb, vb)
    return a, b


def b_span_s(a_t, b_t, p: AlignParams) -> float:
    """The span (s) of B's samples inside A's range less the lag search window (as ``relative_latency`` cuts)."""
    base = min(a_t[0], b_t[0])
    xa, xb = a_t - base, b_t - base
    edge = p.xcorr_max_lag_ms * MS + MS
    xb = xb[(xb > xa[0] + edge) & (xb < xa[-1] - edge)]
    return (xb[-1] - xb[0]) / 1e9


# ------------------------------------------------------------------------------------------- EMG table
def test_emg_table_matches_the_exponnorm_quantiles():
    s, q, ratio = align._emg_table()
    assert s.shape == (161,) and q.shape == (161, 3) and ratio.shape == (161,)
    assert s[0] == 0.0 and s[1] == pytest.approx(0.005, rel=1e-12) and s[-1] == pytest.approx(30.0, rel=1e-12)
    assert np.allclose(np.diff(np.log(s[1:])), np.log(30.0 / 0.005) / 159)         # geometric grid
    levels = np.array(align._EMG_Q)
    assert np.array_equal(q[0], -np.log1p(-levels))                                # s = 0: Exp(1) exactly
    # Exp(1) + N(0, s²) is scipy's exponnorm with K = 1/s, scale s
    ref = np.array([stats.exponnorm.ppf(levels, 1.0 / x, scale=x) for x in s[1:]])
    assert np.max(np.abs(q[1:] - ref)) < 2e-4
    assert np.all(np.diff(q, axis=1) > 0)
    raw = (q[:, 2] - q[:, 1]) / (q[:, 1] - q[:, 0])
    assert np.allclose(ratio, np.minimum.accumulate(raw)) and np.all(np.diff(ratio) <= 0)
    e = -np.log1p(-levels)
    assert ratio[0] == pytest.approx((e[2] - e[1]) / (e[1] - e[0]), rel=1e-12)
    assert ratio[-1] == pytest.approx((ref[-1, 2] - ref[-1, 1]) / (ref[-1, 1] - ref[-1, 0]), rel=1e-4)
    assert ratio[-1] < 1.4 < 4.7 < ratio[0]            # wide noise: near-Gaussian ratio; none: exponential


def test_stamp_noise_recovers_sigma_and_lambda_of_an_emg_sample():
    """``stamp_noise`` reads the table: σ and λ of a large EMG sample within 5 %, μ near 0."""
    rng = np.random.default_rng(3)
    lam, sig = 1.5 * MS, 0.4 * MS
    r = rng.exponential(lam, 200_000) + rng.normal(0, sig, 200_000)
    n = align.stamp_noise(r)
    assert n["lambda_ns"] == pytest.approx(lam, rel=0.05) and n["sigma_ns"] == pytest.approx(sig, rel=0.05)
    assert abs(n["mu_ns"]) < 0.05 * MS


# ------------------------------------------------------------------------------------------- quality
def test_empty_quality_is_the_full_record_of_nothing_fitted():
    q = align._empty_quality()
    assert q == {"bound_p99_ms": None, "stamp_noise_ms": None, "latency_jitter_ms": None,
                 "stamp_grid_sigma_ms": None, "step_threshold_ms": None, "misfit_p99_ms": None, "steps": [],
                 "congestion": [], "ambiguous": [], "outliers_early": 0, "outliers_late": 0,
                 "steps_in_congestion": [], "outliers_restamped": 0, "tail_unexplained": 0, "tail_on_grid": 0,
                 "tail_threshold_ms": None, "stamp_check_ms": None, "over_goal_ns": None, "over_goal_messages": 0,
                 "t_log_first_ns": None}
    q["steps"].append(1)
    assert align._empty_quality()["steps"] == []                                    # a fresh record each call


# ------------------------------------------------------------------------------------------- verdict
def V(p=None, **report):
    return align.stream_verdict(report, p or AlignParams())


def test_stream_verdict_without_a_bound():
    # nothing to check (no messages, or no sender clock) is `unchecked`, never `ok`: no claim of the goal
    nothing = {"alignment_bound_p99_ms": None, "verdict": "unchecked", "verdict_reasons": ["no messages: nothing to align"]}
    assert V(n=0) == nothing and V() == nothing
    assert V(n=9, method=["none"]) == {"alignment_bound_p99_ms": None, "verdict": "unchecked", "verdict_reasons": [
        "no separate sender clock: not fitted, the stream's one time is taken as it is (the logger's reception "
        "time; for a PX4 `timestamp_sample` stream the driver's sample stamp on the flight computer's clock), no bound"]}
    assert V(n=5, bound_p99_ms=None) == {"alignment_bound_p99_ms": None, "verdict": "failed",
                                          "verdict_reasons": ["no clock fit"]}


def test_stream_verdict_at_both_sides_of_goal_and_failed():
    assert V(n=9, bound_p99_ms=0.0) == {"alignment_bound_p99_ms": 0.0, "verdict": "ok", "verdict_reasons": []}
    assert V(n=9, bound_p99_ms=1.0) == {"alignment_bound_p99_ms": 1.0, "verdict": "ok", "verdict_reasons": []}
    assert V(n=9, bound_p99_ms=1.004) == {"alignment_bound_p99_ms": 1.004, "verdict": "degraded",
                                           "verdict_reasons": ["p99 error bound 1.00 ms > 1 ms"]}
    assert V(n=9, bound_p99_ms=3.0) == {"alignment_bound_p99_ms": 3.0, "verdict": "degraded",
                                         "verdict_reasons": ["p99 error bound 3.00 ms > 1 ms"]}
    assert V(n=9, bound_p99_ms=3.016) == {"alignment_bound_p99_ms": 3.016, "verdict": "failed",
                                           "verdict_reasons": ["p99 error bound 3.02 ms > 3 ms"]}
    p = AlignParams(goal_ms=2.5, failed_ms=4.0)
    assert V(p, n=9, bound_p99_ms=2.5)["verdict"] == "ok"
    assert V(p, n=9, bound_p99_ms=2.6)["verdict_reasons"] == ["p99 error bound 2.60 ms > 2.5 ms"]
    assert V(p, n=9, bound_p99_ms=4.0)["verdict"] == "degraded"
    assert V(p, n=9, bound_p99_ms=4.5) == {"alignment_bound_p99_ms": 4.5, "verdict": "failed",
                                            "verdict_reasons": ["p99 error bound 4.50 ms > 4 ms"]}


def test_stream_verdict_ambiguous_plateaus_degrade_only_an_ok_stream():
    plateau = "2 ambiguous finding(s): latency plateau: congestion or two clock steps"
    assert V(n=9, bound_p99_ms=0.5, ambiguous=2) == {"alignment_bound_p99_ms": 0.5, "verdict": "degraded",
                                                      "verdict_reasons": [plateau]}
    # each kind of finding is named (the stamp-check floor, a level change the grid does not confirm)
    why = ["stamps not checked to the goal: no sampling grid (a corrupt stamp below 17.00 ms would pass)"]
    assert V(n=9, bound_p99_ms=0.5, ambiguous=1, ambiguous_why=why)["verdict_reasons"] == [
        "1 ambiguous finding(s): " + why[0]]
    assert V(n=9, bound_p99_ms=0.5, ambiguous=0)["verdict"] == "ok"
    assert V(n=9, bound_p99_ms=2.0, ambiguous=2)["verdict_reasons"] == ["p99 error bound 2.00 ms > 1 ms"]
    assert V(n=9, bound_p99_ms=5.0, ambiguous=2)["verdict"] == "failed"


def test_stream_verdict_adds_a_cross_check_disagreement_to_the_bound():
    why = "relative latency against battery disagrees with the declared floors by 0.25 ms"
    assert V(n=9, bound_p99_ms=0.25, xcorr_disagreement_ms=0.25, xcorr_partner="battery") == {
        "alignment_bound_p99_ms": 0.5, "verdict": "degraded", "verdict_reasons": [why]}
    assert V(n=9, bound_p99_ms=0.25, xcorr_disagreement_ms=None)["verdict"] == "ok"
    assert V(n=9, bound_p99_ms=0.25, xcorr_disagreement_ms=0.0)["verdict_reasons"] == []
    r = V(n=9, bound_p99_ms=2.0, xcorr_disagreement_ms=0.5, xcorr_partner="esc")
    assert r == {"alignment_bound_p99_ms": 2.5, "verdict": "degraded",
                 "verdict_reasons": ["p99 error bound 2.50 ms > 1 ms",
                                     "relative latency against esc disagrees with the declared floors by 0.50 ms"]}
    assert V(n=9, bound_p99_ms=2.5, xcorr_disagreement_ms=0.75)["verdict"] == "failed"      # 3.25 > 3
    # no fit, nothing logged: the disagreement alone makes it degraded (the bound stays unknown)
    r = V(n=0, xcorr_disagreement_ms=1.0, xcorr_partner="gps")
    assert r["verdict"] == "degraded" and r["alignment_bound_p99_ms"] is None and len(r["verdict_reasons"]) == 1


# ------------------------------------------------------------------------------------------- relative latency
@pytest.mark.parametrize("lag", [0.0, 7.3, 60.0, -45.0])
def test_relative_latency_of_a_known_lag_bounded_model(lag):
    """One session, no drift: the bounded model; se_phase = P/(2√3) closed form (no sweep), the lag is found to
    0.1 ms, a disagreement only beyond max(goal, 3·se)."""
    p = AlignParams()
    a, b = pair(lag)
    r = align.relative_latency(a, b, p, event_period_ms=50.0)
    assert r["relative_latency_ms"] == pytest.approx(lag, abs=0.1)
    assert r["phase_model"] == "bounded" and r["event_period_ms"] == 50.0
    assert r["phase_cover"] == {"0": 0.0}
    assert r["se_phase_ms"] == pytest.approx(50.0 / SQRT12, abs=1e-3)
    assert r["se_stat_ms"] < 0.01 and r["se_ms"] == pytest.approx(r["se_phase_ms"], abs=2e-3)
    assert r["resolution_ms"] == pytest.approx(3.0 * r["se_ms"], abs=2e-3)
    assert r["chunks"] == 5                         # 99.6 s of B in 20 s chunks
    assert r["correlation"] == pytest.approx(1.0, abs=1e-3)
    assert r["peak_at_search_edge"] is False
    assert r["disagreement"] is bool(abs(lag) > 3.0 * 50.0 / SQRT12)
    if abs(lag) < 1.0:
        assert r["preference_t"] == 0.0             # the peak is lag 0 itself: no gain
    else:
        assert r["preference_t"] > 10.0


def test_relative_latency_sessions_period_and_sweep():
    """Two sessions: se_phase shrinks by √2; without a command period, P is the slower stream's interval; the
    sweep c = min|d|·duration/P is reported and shrinks the phase bias to max(1-c, 1/(1+2c))·P/(2√3)."""
    p = AlignParams()
    a, b = pair(60.0, sessions=2)
    r = align.relative_latency(a, b, p)
    assert r["event_period_ms"] == 100.0 and r["chunks"] == 10
    assert r["se_phase_ms"] == pytest.approx(100.0 / SQRT12 / np.sqrt(2.0), abs=1e-3)
    assert r["relative_latency_ms"] == pytest.approx(60.0, abs=0.1)
    assert r["disagreement"] is False and r["resolution_ms"] == pytest.approx(3 * 100.0 / SQRT12 / np.sqrt(2), abs=3e-3)
    a, b = pair(60.0)
    drift = {"0": (300.0, 40.0)}
    r = align.relative_latency(a, b, p, drift_ppm=drift, event_period_ms=50.0)
    c = 40.0 * 1e-6 * b_span_s(a["0"][0], b["0"][0], p) * 1e3 / 50.0
    assert r["phase_cover"]["0"] == pytest.approx(c, abs=1e-3) and r["phase_model"] == "bounded"
    assert r["se_phase_ms"] == pytest.approx(max(1 - c, 1 / (1 + 2 * c)) * 50.0 / SQRT12, abs=1e-3)
    r = align.relative_latency(a, b, p, drift_ppm={"0": (-40.0, -300.0)}, event_period_ms=50.0)
    assert r["phase_cover"]["0"] == pytest.approx(c, abs=1e-3)                     # |d|, the smaller one
    # a sweep past half the pattern: the bias left is 1/(1+2c), not 1-c
    r = align.relative_latency(a, b, p, drift_ppm={"0": (400.0, 500.0)}, event_period_ms=50.0)
    c = 400.0 * 1e-6 * b_span_s(a["0"][0], b["0"][0], p) * 1e3 / 50.0
    assert 0.5 < c < 1.0 and r["phase_model"] == "bounded"
    assert r["se_phase_ms"] == pytest.approx(50.0 / (1 + 2 * c) / SQRT12, abs=1e-3)


def test_relative_latency_harmonic_model_resolves_a_small_lag():
    """Phases that sweep whole cycles (drift · duration ≥ every pattern period) and enough chunks: the harmonic
    regression, se_phase 0, a 5 ms lag is a disagreement (resolution = goal); the same data without the sweep
    are not."""
    p = dataclasses.replace(AlignParams(), xcorr_chunk_s=2.0)
    a, b = pair(5.0, dur_s=200.0)
    r = align.relative_latency(a, b, p, drift_ppm={"0": (300.0, 400.0)}, event_period_ms=50.0)
    assert r["phase_model"] == "harmonic" and r["se_phase_ms"] == 0.0 and r["chunks"] == 100
    assert r["relative_latency_ms"] == pytest.approx(5.0, abs=0.1) and r["se_ms"] < 0.05
    assert r["resolution_ms"] == 1.0 and r["disagreement"] is True
    c = 300.0 * 1e-6 * b_span_s(a["0"][0], b["0"][0], p) * 1e3 / 50.0
    assert r["phase_cover"]["0"] == pytest.approx(c, abs=1e-3) and c > 1.0
    # B sweeps only 0.8 of the 50 ms pattern: bounded
    r = align.relative_latency(a, b, p, drift_ppm={"0": (300.0, 200.0)}, event_period_ms=50.0)
    assert r["phase_model"] == "bounded" and r["disagreement"] is False and r["resolution_ms"] > 10.0
    # too few chunks for the 13 columns (k < 4·13): bounded
    r = align.relative_latency(a, b, dataclasses.replace(p, xcorr_chunk_s=4.0), drift_ppm={"0": (300.0, 400.0)},
                               event_period_ms=50.0)
    assert r["chunks"] == 50 and r["phase_model"] == "bounded"
    a, b = pair(0.0, dur_s=200.0)
    r = align.relative_latency(a, b, p, drift_ppm={"0": (300.0, 400.0)}, event_period_ms=50.0)
    assert r["phase_model"] == "harmonic" and abs(r["relative_latency_ms"]) < 0.1 and r["disagreement"] is False


@pytest.mark.parametrize("harmonic", [False, True])
def test_relative_latency_se_stat_matches_the_scatter_over_seeds(harmonic):
    """With noise on both streams, se_stat (the per-run estimate) is the scatter of the lag over 40 draws
    (within a factor 1.6 either way)."""
    p = dataclasses.replace(AlignParams(), xcorr_chunk_s=2.0) if harmonic else AlignParams()
    drift = {"0": (300.0, 400.0)} if harmonic else None
    rels, ses = [], []
    for seed in range(40):
        a, b = pair(10.0, dur_s=200.0 if harmonic else 100.0, noise=np.random.default_rng(seed))
        r = align.relative_latency(a, b, p, drift_ppm=drift, event_period_ms=50.0)
        assert r["phase_model"] == ("harmonic" if harmonic else "bounded")
        rels.append(r["relative_latency_ms"])
        ses.append(r["se_stat_ms"])
    emp = float(np.std(rels, ddof=1))
    assert 0.1 < emp < 1.0
    assert emp / 1.6 < float(np.mean(ses)) < emp * 1.6
    assert abs(np.mean(rels) - 10.0) < 1.0


def test_relative_latency_se_stat_counts_serially_correlated_chunks():
    """B's latency wanders (AR(1), 20 s correlation, 2 ms) around 10 ms: neighbouring 2 s chunks share their
    lag error, and the harmonic model's se_stat (AR(1)-inflated) matches the RMS error against each flight's
    mean lag within a factor 1.4 (without the inflation it is 2.6 times too small)."""
    p = dataclasses.replace(AlignParams(), xcorr_chunk_s=2.0)
    ta = np.arange(0, 200_000 * MS, 20 * MS, dtype=np.int64)
    tb = np.arange(0, 200_000 * MS, 100 * MS, dtype=np.int64) + 3 * MS
    grid, phi = np.arange(0.0, 201.0), np.exp(-1.0 / 20.0)
    err, ses = [], []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        e = np.zeros(len(grid))
        for i in range(1, len(grid)):
            e[i] = phi * e[i - 1] + rng.normal(0, 2.0 * np.sqrt(1 - phi ** 2))
        lag = 10.0 + np.interp(tb / 1e9, grid, e)
        r = align.relative_latency({"0": (ta, smooth(ta))}, {"0": (tb, smooth(tb - (lag * MS).astype(np.int64)))},
                                   p, drift_ppm={"0": (300.0, 400.0)}, event_period_ms=50.0)
        assert r["phase_model"] == "harmonic"
        err.append(r["relative_latency_ms"] - lag.mean())
        ses.append(r["se_stat_ms"])
    rms = float(np.sqrt(np.mean(np.square(err))))
    assert 0.1 < rms < 1.0
    assert rms / 1.4 < float(np.mean(ses)) < rms * 1.4


def test_relative_latency_needs_the_data_to_prefer_the_lag_over_zero():
    """Chunks alternate between B lagging 60 ms and B at lag 0 (noisy): the pooled peak lies beyond the
    resolution, but the chunks' correlation gain over lag 0 is not significant (< 3 SE): no disagreement."""
    p = AlignParams()
    g = np.arange(0, 201_000, 10) * MS
    walk = np.cumsum(np.random.default_rng(5).normal(0, 1, len(g)))
    ta = np.arange(0, 200_000 * MS, 20 * MS, dtype=np.int64)
    tb = np.arange(0, 200_000 * MS, 100 * MS, dtype=np.int64) + 3 * MS
    lagged = (tb // (20_000 * MS)) % 2 == 0
    vb = np.where(lagged, np.interp(tb - 60 * MS, g, walk),
                  np.interp(tb, g, walk) + np.random.default_rng(2).normal(0, 6.0, len(tb)))
    r = align.relative_latency({"0": (ta, np.interp(ta, g, walk))}, {"0": (tb, vb)}, p, event_period_ms=1.0)
    assert r["phase_model"] == "bounded" and r["peak_at_search_edge"] is False and r["chunks"] == 10
    assert abs(r["relative_latency_ms"]) > r["resolution_ms"] + 5.0
    assert 0.0 < r["preference_t"] < p.xcorr_min_sigma - 1.0
    assert r["disagreement"] is False
    # the same chunks in two blocks (lagged first half, then lag 0): neighbouring chunks agree, so only the
    # AR(1) SE of the gains sees that they are two groups, not ten draws (0.5; the von Neumann SE alone: 3.9)
    vb = np.where(tb < 100_000 * MS, np.interp(tb - 60 * MS, g, walk),
                  np.interp(tb, g, walk) + np.random.default_rng(2).normal(0, 6.0, len(tb)))
    r = align.relative_latency({"0": (ta, np.interp(ta, g, walk))}, {"0": (tb, vb)}, p, event_period_ms=1.0)
    assert r["phase_model"] == "bounded" and r["peak_at_search_edge"] is False
    assert abs(r["relative_latency_ms"]) > r["resolution_ms"] + 30.0
    assert 0.0 < r["preference_t"] < 1.0 and r["disagreement"] is False


def test_relative_latency_chunk_sizes():
    """Exactly 20 B samples inside the window split 10 + 10: two chunks; 15 + 6 by time: one chunk, None."""
    p = AlignParams()
    ta = np.arange(0, 2_500 * MS, 20 * MS, dtype=np.int64)
    a = {"0": (ta, smooth(ta))}
    tb = 200 * MS + np.arange(20, dtype=np.int64) * 100 * MS
    r = align.relative_latency(a, {"0": (tb, smooth(tb))}, p, event_period_ms=50.0)
    assert r is not None and r["chunks"] == 2
    tb = np.r_[200 * MS + np.arange(15, dtype=np.int64) * 50 * MS, np.arange(1500, 2001, 100, dtype=np.int64) * MS]
    assert align.relative_latency(a, {"0": (tb, smooth(tb))}, p, event_period_ms=50.0) is None


def test_relative_latency_edge_and_too_little_data():
    p = AlignParams()
    a, b = pair(200.0)                                  # beyond the ±120 ms search
    r = align.relative_latency(a, b, p, event_period_ms=50.0)
    assert r["peak_at_search_edge"] is True and r["disagreement"] is False
    assert r["relative_latency_ms"] == pytest.approx(p.xcorr_max_lag_ms, abs=4.0)   # pinned at the +edge
    a, b = pair(10.0)
    assert align.relative_latency(a, {"other": b["0"]}, p) is None  # no common session
    short = {"0": (b["0"][0][:1], b["0"][1][:1])}
    assert align.relative_latency(a, short, p) is None             # one B sample
    a, b = pair(10.0, dur_s=2.0)                        # 17 B samples inside the search window: < 20
    assert align.relative_latency(a, b, p) is None
    a, b = pair(10.0, dur_s=2.8)                        # 25 inside: two chunks of 12 and 13
    assert align.relative_latency(a, b, p)["chunks"] == 2
    assert align.relative_latency(a, b, dataclasses.replace(p, xcorr_chunk_s=0.1)) is None   # pieces < 10


# ------------------------------------------------------------------------------------------- pair series
def test_pair_series_missing_columns_give_nothing():
    df = pd.DataFrame({"t_ns": np.arange(20), "session": "s", "battery_current_a": 1.0})
    assert align._pair_series(df, "ambient") == {}
    assert align._pair_series(df, "gps") == {}                                     # no alt_m
    assert align._pair_series(df.drop(columns="session"), "battery") == {}
    assert align._pair_series(df.iloc[:0], "battery") == {}


def test_pair_series_drops_outliers_and_nan_sorts_and_needs_eleven():
    t = np.array([5, 1, 3, 2, 4, 9, 8, 7, 6, 12, 11, 10, 13], dtype=np.int64) * MS
    v = t / MS * 2.0
    v[3] = np.nan                                                                   # t = 2 ms
    out = np.zeros(13, bool)
    out[0] = True                                                                   # t = 5 ms
    df = pd.DataFrame({"t_ns": t, "session": 7, "battery_current_a": v, "clock_outlier": out})
    res = align._pair_series(df, "battery")
    assert list(res) == ["7"]
    tt, vv = res["7"]
    want = np.array([1, 3, 4, 6, 7, 8, 9, 10, 11, 12, 13], dtype=np.int64)
    assert tt.dtype == np.int64 and np.array_equal(tt, want * MS) and np.array_equal(vv, want * 2.0)
    assert align._pair_series(df.drop(index=1), "battery") == {}                   # 10 good: too few
    res = align._pair_series(df.drop(columns="clock_outlier"), "battery")            # no flags: all good
    assert len(res["7"][0]) == 12


def test_pair_series_baro_is_isa_altitude_and_gps_passes_through():
    alt = np.linspace(0.0, 1200.0, 12)
    pressure = 101325.0 * (1.0 - alt / 44330.8) ** (1.0 / 0.190263)
    t = np.arange(12, dtype=np.int64) * 40 * MS
    res = align._pair_series(pd.DataFrame({"t_ns": t, "session": "a", "pressure_pa": pressure}), "baro")
    assert np.array_equal(res["a"][0], t) and np.allclose(res["a"][1], alt, atol=1e-6)
    res = align._pair_series(pd.DataFrame({"t_ns": t, "session": "a", "alt_m": alt, "pressure_pa": 0.0}), "gps")
    assert np.array_equal(res["a"][1], alt)


def test_pair_series_esc_sums_motors_at_the_first_motors_times():
    t0 = np.arange(15, dtype=np.int64) * 20 * MS + 1_000 * MS
    t1 = t0 + 10 * MS
    rows = [pd.DataFrame({"t_ns": t0, "session": "s", "motor": 0, "esc_input_current_a": 1.0 + (t0 - t0[0]) / MS * 0.01}),
            pd.DataFrame({"t_ns": t1[::-1], "session": "s", "motor": 1,
                          "esc_input_current_a": 5.0 - (t1[::-1] - t0[0]) / MS * 0.02}),
            pd.DataFrame({"t_ns": t0, "session": "u", "motor": 0, "esc_input_current_a": 2.0})]
    df = pd.concat(rows, ignore_index=True)
    res = align._pair_series(df, "esc")
    assert sorted(res) == ["s", "u"]
    tt, vv = res["s"]
    assert np.array_equal(tt, t0)
    x = (t0 - t0[0]) / MS
    want = 1.0 + 0.01 * x + np.where(x < 10, 5.0 - 0.02 * 10, 5.0 - 0.02 * x)    # motor 1 held before its first
    assert np.allclose(vv, want, atol=1e-12)
    assert np.array_equal(res["u"][1], np.full(15, 2.0))
    # battery-like (no motor sum) when the ESC frame has no motor column
    res = align._pair_series(df[df["motor"] == 0].drop(columns="motor"), "esc")
    assert np.array_equal(res["s"][1], 1.0 + 0.01 * x)
    # a motor with every message an outlier: no sum for that session
    df["clock_outlier"] = (df["motor"] == 1).to_numpy()
    assert sorted(align._pair_series(df, "esc")) == ["u"]


# ------------------------------------------------------------------------------------------- cross_check
def _frames(lag_esc_batt_ms: float, dur_s: float = 100.0):
    t_esc = np.arange(0, int(dur_s * 1e9), 20 * MS, dtype=np.int64)
    t_bat = np.arange(0, int(dur_s * 1e9), 100 * MS, dtype=np.int64) + 3 * MS
    esc = pd.concat([pd.DataFrame({"t_ns": t_esc + m * 5 * MS, "session": "f", "motor": m,
                                   "esc_input_current_a": smooth(t_esc + m * 5 * MS) / 2 + 10.0}) for m in (0, 1)],
                    ignore_index=True)
    bat = pd.DataFrame({"t_ns": t_bat, "session": "f",
                        "battery_current_a": smooth(t_bat - int(lag_esc_batt_ms * MS)) + 20.0})
    t_cmd = np.arange(0, int(dur_s * 1e9), 50 * MS, dtype=np.int64)
    cmd = pd.concat([pd.DataFrame({"t_ns": t_cmd + m * 7 * MS, "session": "f", "motor": m}) for m in (0, 1)]
                    + [pd.DataFrame({"t_ns": t_cmd, "session": "f", "motor": 0})] * 3,  # repeated stamps: not a tick
                    ignore_index=True)
    t_gps = np.arange(0, int(dur_s * 1e9), 200 * MS, dtype=np.int64)
    t_baro = np.arange(0, int(dur_s * 1e9), 40 * MS, dtype=np.int64) + MS
    alt = lambda t: 300.0 + 20.0 * smooth(t)                                        # noqa: E731
    baro = pd.DataFrame({"t_ns": t_baro, "session": "f",
                         "pressure_pa": 101325.0 * (1.0 - alt(t_baro) / 44330.8) ** (1.0 / 0.190263)})
    gps = pd.DataFrame({"t_ns": t_gps, "session": "f", "alt_m": alt(t_gps)})
    return {"esc": esc, "battery": bat, "command": cmd, "baro": baro, "gps": gps, "ambient": bat.iloc[:0]}


def _reports():
    seg = lambda a, b, d, **kw: {"start": a, "stop": b, "drift_ppm": d, **kw}      # noqa: E731
    return {"esc": {"n": 10_000, "bound_p99_ms": 0.4, "channels": {
                "e/0": {"segments": [seg(0, 10, 9999.0)]},                          # another session
                "f/0": {"segments": [seg(0, 100, 30.0), seg(100, 400, -60.0)]},     # |d| weighted: 52.5
                "f/1": {"segments": [seg(0, 10, 9999.0)]}}},                        # the first channel counts
            "battery": {"n": 1000, "bound_p99_ms": 0.2, "floor_checked_to_ms": 5.0, "channels": {
                "f": {"segments": [seg(0, 10, -40.0, n=990), seg(10, 20, 400.0)]}}},   # "n" wins: 43.6
            "baro": {"n": 2500, "bound_p99_ms": 0.3, "channels": {}}}


def test_session_drift_is_the_message_weighted_abs_drift_of_the_sessions_first_channel():
    rep = _reports()
    assert align._session_drift_ppm(rep["esc"], ["f", "e", "x"]) == {"f": 52.5, "e": 9999.0, "x": 0.0}
    assert align._session_drift_ppm(rep["battery"], ["f"]) == {"f": pytest.approx(43.6, abs=1e-12)}
    assert align._session_drift_ppm(None, [3]) == {"3": 0.0}


def test_event_period_is_the_command_tick():
    fr = _frames(0.0, dur_s=10.0)
    assert align._event_period_ms(fr) == 50.0
    assert align._event_period_ms({}) is None
    assert align._event_period_ms({"command": fr["command"].iloc[:0]}) is None
    assert align._event_period_ms({"command": fr["command"].iloc[:1]}) is None


def test_cross_check_folds_a_disagreement_into_both_reports():
    p = AlignParams(latency_floor_ms={"default": 3.0, "battery": 12.5})
    aligned, reports = _frames(60.0), _reports()
    out = align.cross_check(aligned, reports, p)
    assert sorted(out) == ["baro~gps", "esc~battery"]
    r = out["esc~battery"]
    assert r["streams"] == ["esc", "battery"] and r["declared_floor_ms"] == {"esc": 3.0, "battery": 12.5}
    assert r["event_period_ms"] == 50.0                                            # command tick, per motor
    c = 43.6 * 1e-6 * b_span_s(aligned["esc"]["t_ns"].to_numpy()[:5000], aligned["battery"]["t_ns"].to_numpy(),
                               p) * 1e3 / 50.0
    assert r["phase_cover"]["f"] == pytest.approx(c, abs=1e-3)
    assert r["relative_latency_ms"] == pytest.approx(60.0, abs=0.3) and r["disagreement"] is True
    esc, bat = reports["esc"], reports["battery"]
    assert esc["cross_checks"] == {"battery": r} and bat["cross_checks"] == {"esc": r}
    assert esc["floor_checked_to_ms"] == r["resolution_ms"] and bat["floor_checked_to_ms"] == 5.0     # min kept
    assert esc["xcorr_disagreement_ms"] == bat["xcorr_disagreement_ms"] == abs(r["relative_latency_ms"])
    assert esc["xcorr_partner"] == "battery" and bat["xcorr_partner"] == "esc"
    assert esc["verdict"] == bat["verdict"] == "failed"                            # 0.4 + 60 ms > 3 ms
    assert esc["alignment_bound_p99_ms"] == pytest.approx(0.4 + abs(r["relative_latency_ms"]))
    assert esc["verdict_reasons"][-1].startswith("relative latency against battery disagrees")
    g = out["baro~gps"]
    assert abs(g["relative_latency_ms"]) < 1.0 and g["disagreement"] is False
    assert g["event_period_ms"] == 50.0 and g["phase_cover"] == {"f": 0.0}         # no channels: no drift
    assert reports["baro"]["cross_checks"] == {"gps": g} and "gps" not in reports     # no gps report: skipped
    assert reports["baro"]["verdict"] == "ok" and "xcorr_disagreement_ms" not in reports["baro"]
    assert reports["baro"]["floor_checked_to_ms"] == g["resolution_ms"]


def test_cross_check_keeps_the_larger_disagreement_and_skips_what_it_cannot_pair():
    p = AlignParams()
    aligned, reports = _frames(60.0), _reports()
    reports["esc"]["xcorr_disagreement_ms"] = 80.0
    reports["esc"]["xcorr_partner"] = "earlier"
    out = align.cross_check(aligned, reports, p)
    assert reports["esc"]["xcorr_disagreement_ms"] == 80.0
    assert reports["battery"]["xcorr_disagreement_ms"] == abs(out["esc~battery"]["relative_latency_ms"])
    # no command stream: P is the slower stream's interval (100 ms battery, 200 ms gps)
    del aligned["command"]
    out = align.cross_check(aligned, _reports(), p)
    assert out["esc~battery"]["event_period_ms"] == 100.0 and out["baro~gps"]["event_period_ms"] == 200.0
    # missing or empty partner, too short a flight: nothing
    assert align.cross_check({"esc": aligned["esc"]}, {}, p) == {}
    assert align.cross_check({"esc": aligned["esc"], "battery": aligned["ambient"]}, {}, p) == {}
    short = _frames(0.0, dur_s=2.0)
    rep = _reports()
    assert align.cross_check(short, rep, p) == {} and "cross_checks" not in rep["esc"]
    # a peak at the search edge does not count as a check of the floor
    far, rep = _frames(200.0), _reports()
    res = align.cross_check(far, rep, p)["esc~battery"]
    assert res["peak_at_search_edge"] is True and "floor_checked_to_ms" not in rep["esc"]
    assert rep["battery"]["floor_checked_to_ms"] == 5.0 and rep["esc"]["verdict"] == "ok"


# ------------------------------------------------------------------------------------------- exact fits
# A stream built so that the right answer is known exactly: stamps on a 20 ms grid, a drift of -10 ppm with
# βx an integer number of ns, a floor of 3 ms and exponential jitter that is exactly 0 on every 5th message.
# The lower envelope then passes through those messages, so every aligned time is the true instant to the ns
# and every residual is the jitter.
BETA = -1e-5
T_GRID = 20 * MS
OFF = 5 * MS
LAT0 = 3 * MS


def grid_stream(n=3000, step_at=None, step_ns=0, seed=1):
    rng = np.random.default_rng(seed)
    ts = 10**12 + np.arange(n, dtype=np.int64) * T_GRID
    x = ts - ts[0]
    jit = (rng.exponential(1.0, n) * MS).astype(np.int64)
    jit[::5] = 0
    clock = OFF + (BETA * x).astype(np.int64)              # t_true - t_sensor
    if step_at is not None:
        clock[step_at:] += step_ns                          # the sender clock steps by -step_ns
    truth = ts + clock
    return ts, truth + LAT0 + jit, truth, jit


DRIFT_PPM = -BETA / (1.0 + BETA) * 1e6


def test_fit_clock_of_an_exact_stream_recovers_every_instant_and_reports_it():
    ts, tl, truth, jit = grid_stream()
    p = AlignParams(jump_min_ms=0.7)
    f = align.fit_clock(ts, tl, p, floor_ns=LAT0)
    assert f.method == "envelope" and f.n_jumps == 0 and not f.outlier.any()
    assert np.array_equal(f.t_hat_ns, truth) and f.t_hat_ns.dtype == np.int64
    assert np.max(np.abs(f.latency_ns - jit)) < 1e-6
    assert f.segments == [{"start": 0, "stop": 3000, "n": 3000, "method": "envelope", "offset_ns": -OFF,
                           "drift_ppm": pytest.approx(DRIFT_PPM, rel=1e-9), "t_sensor0_ns": int(ts[0]),
                           "pieces": 1, "piece_drift_ppm": [10.0], "outliers": 0, "mu_ns": 0.0}]
    q = f.quality
    noise = align.stamp_noise(f.latency_ns)            # the report is the noise fit of these residuals
    assert q["stamp_noise_ms"] == 0.0 and q["stamp_grid_sigma_ms"] == 0.0 and q["step_threshold_ms"] == 0.7
    assert q["latency_jitter_ms"] == pytest.approx(noise["lambda_ns"] / MS, rel=1e-9)
    assert abs(q["bound_p99_ms"]) < 1e-9 and abs(q["misfit_p99_ms"]) < 1e-9
    assert q["steps"] == [] and q["congestion"] == [] and q["ambiguous"] == []
    assert q["outliers_early"] == 0 and q["outliers_late"] == 0


@pytest.mark.parametrize("step_ms", [-4.0, 3.0])
def test_fit_clock_splits_at_an_exact_clock_step(step_ms):
    k = 1700
    ts, tl, truth, jit = grid_stream(step_at=k, step_ns=int(step_ms * MS))
    f = align.fit_clock(ts, tl, AlignParams(), floor_ns=LAT0)
    assert np.array_equal(f.t_hat_ns, truth) and not f.outlier.any()
    assert [(s["start"], s["stop"], s["n"]) for s in f.segments] == [(0, k, k), (k, 3000, 3000 - k)]
    s1 = f.segments[1]
    # the second segment's offset is the clock at its first stamp: OFF + β·x_k + step
    assert s1["offset_ns"] == -(OFF + int(BETA * (ts[k] - ts[0])) + int(step_ms * MS))
    assert s1["t_sensor0_ns"] == int(ts[k]) and s1["step_ms"] == -step_ms and "step_ms" not in f.segments[0]
    assert s1["drift_ppm"] == pytest.approx(DRIFT_PPM, rel=1e-6)
    assert f.quality["steps"] == [{"at_ns": int(tl[k]), "size_ms": -step_ms}]
    assert f.quality["step_threshold_ms"] == 0.5 and f.n_jumps == 1


def test_fit_clock_salvages_early_late_and_stale_outliers_exactly():
    ts, tl, truth, jit = grid_stream()
    tl = tl.copy()
    ts = ts.copy()
    early, late, stale = 1001, 2002, 1503
    ts[early] -= 6 * MS                      # stamp 6 ms early: off the sender's grid
    tl[late] = ts[late] + OFF - 8 * MS       # logged 8 ms before its true instant plus floor: a late stamp
    tl[stale] += 700 * MS                    # a latency above max_latency_ms (500 ms)
    p = AlignParams()
    f = align.fit_clock(ts, tl, p, floor_ns=LAT0)
    # the early stamp is off the grid with both neighbours one period away: given its grid slot, exactly
    assert np.flatnonzero(f.restamped).tolist() == [early] and f.quality["outliers_restamped"] == 1
    assert np.flatnonzero(f.outlier).tolist() == [stale, late]
    assert np.isnan(f.latency_ns[[late, stale]]).all() and np.isfinite(f.latency_ns[early])
    good = ~f.outlier
    assert np.array_equal(f.t_hat_ns[good], truth[good])
    typical = int(round(np.median(jit[good])))
    assert np.array_equal(f.t_hat_ns[f.outlier], tl[f.outlier] - LAT0 - typical)
    # early: the stamp is early (re-stamped later), and the stale one's y = t_log - t_sensor is high (r > 0)
    assert f.quality["outliers_early"] == 2 and f.quality["outliers_late"] == 1
    assert f.segments[0]["outliers"] == 2
    assert f.quality["stamp_grid_sigma_ms"] == 0.0


def test_fit_clock_short_segment_is_a_constant_and_too_short_a_stream_too():
    ts, tl, truth, jit = grid_stream(n=15)
    f = align.fit_clock(ts, tl, AlignParams(), floor_ns=LAT0)
    y = (tl - ts).astype(float)
    c = float(np.median(np.sort(y - y[0])[:3]))           # the lowest quarter's median (15 // 4 = 3)
    assert f.method == "constant" and f.segments[0]["method"] == "constant"
    assert f.segments[0]["offset_ns"] == -(int(y[0]) + round(c) - LAT0) and f.segments[0]["drift_ppm"] == 0.0
    assert np.array_equal(f.t_hat_ns, ts + int(y[0]) + int(round(c)) - LAT0)
    assert f.segments[0]["pieces"] == 1 and f.segments[0]["n"] == 15
    r = y - y[0] - c
    const_b = float(np.percentile(np.abs(r - np.median(r)), 99))
    assert f.quality["bound_p99_ms"] == pytest.approx(const_b / MS, rel=1e-9)


# ------------------------------------------------------------------------------------------- streams
def _bus_frame():
    """Session a: two motors on one bus (shared stamps) with an early, a stale and a late outlier; session b:
    a stand without sender stamps (NaN ``t_sensor_ns``)."""
    ts, tl, truth, jit = grid_stream(n=1000)
    ts, tl = ts.copy(), tl.copy()
    ts[301] -= 6 * MS
    tl[503] += 700 * MS
    tl[702] = ts[702] + OFF - 8 * MS
    rows = []
    for i in range(len(ts)):
        for m in (0, 1):
            rows.append({"t_ns": tl[i], "t_sensor_ns": float(ts[i]), "session": "a", "motor": m, "v": 10.0 * i + m})
    tb = np.arange(50, dtype=np.int64) * 10 * MS + 7
    rows += [{"t_ns": t, "t_sensor_ns": np.nan, "session": "b", "motor": 0, "v": -1.0} for t in tb]
    return pd.DataFrame(rows), ts, tl, truth, tb


def test_align_stream_report_and_frame_exactly():
    df, ts, tl, truth, tb = _bus_frame()
    p = AlignParams(latency_floor_ms={"default": 3.0, "esc": 3.0}, jump_min_ms=0.7)
    out, rep = align.align_stream(df, "esc", p)
    fit = align.fit_clock(ts, tl, p, floor_ns=LAT0)
    assert fit.outlier.sum() == 2 and fit.restamped.sum() == 1 and fit.quality["step_threshold_ms"] == 0.7
    lat_a = fit.latency_ns[np.isfinite(fit.latency_ns)] / MS
    assert list(out.columns) == ["t_ns", "t_sensor_ns", "session", "motor", "v", "t_log_ns", "clock_outlier"]
    assert out["t_ns"].dtype == np.int64 and out["t_log_ns"].dtype == np.int64
    assert out["t_sensor_ns"].dtype == np.int64 and out["clock_outlier"].dtype == bool
    a0 = out[(out["session"] == "a") & (out["motor"] == 0)]
    order = np.argsort(fit.t_hat_ns, kind="stable")
    assert np.array_equal(a0["t_ns"].to_numpy(), fit.t_hat_ns[order])
    assert np.array_equal(a0["t_log_ns"].to_numpy(), tl[order])
    assert np.array_equal(a0["clock_outlier"].to_numpy(), fit.outlier[order])
    assert np.array_equal(a0["v"].to_numpy(), 10.0 * order)                    # rows travel with their stamps
    assert out["session"].tolist() == ["a"] * 2000 + ["b"] * 50
    assert out["motor"].tolist()[:2000] == [0] * 1000 + [1] * 1000
    b = out[out["session"] == "b"]
    assert np.array_equal(b["t_ns"].to_numpy(), tb) and np.array_equal(b["t_sensor_ns"].to_numpy(), tb)
    ch = rep["channels"]
    assert list(ch) == ["a/0", "a/1", "b/0"]
    assert ch["a/0"] == {"method": "envelope", "n": 1000, "jumps": 0, "outliers": 2, "segments": fit.segments,
                         **align._percentiles(lat_a), **fit.quality}
    assert ch["a/1"] == ch["a/0"]
    # no sender clock: nothing fitted, no bound (None, not a verified 0.0)
    assert ch["b/0"]["method"] == "none" and ch["b/0"]["n"] == 50 and ch["b/0"]["bound_p99_ms"] is None
    lat = np.concatenate([lat_a, np.zeros(50)])              # each distinct fit once
    p50, p99 = np.percentile(lat, [50, 99])
    # per stream, each distinct fit once: the two motors share one fit (2 outliers, 1 re-stamped), session b one
    expect = {"stream": "esc", "latency_floor_ms": 3.0, "channels": ch, "n": 2050, "fits": 2, "jumps": 0,
              "outliers": 2, "outliers_early": 2, "outliers_late": 1, "outliers_restamped": 1,
              "congestion_bursts": 0, "ambiguous": 0, "ambiguous_why": [],
              "stamp_noise_ms": 0.0, "step_threshold_ms": 0.7, "pieces_max": 1, "method": ["envelope", "none"],
              "residual_p50_ms": float(p50), "residual_p99_ms": float(p99), "residual_max_ms": float(lat.max()),
              "bound_p99_ms": fit.quality["bound_p99_ms"]}
    expect.update(align.stream_verdict(expect, p))
    assert rep == expect


def test_align_stream_of_nothing_and_of_rows_without_a_session():
    empty = pd.DataFrame({"t_ns": np.zeros(0, np.int64), "session": np.zeros(0, object)})
    out, rep = align.align_stream(empty, "x", AlignParams())
    assert len(out) == 0 and list(out.columns) == ["t_ns", "session", "t_log_ns", "t_sensor_ns", "clock_outlier"]
    assert rep == {"stream": "x", "latency_floor_ms": 0.0, "channels": {}, "n": 0, "fits": 0, "jumps": 0,
                   "outliers": 0, "outliers_early": 0, "outliers_late": 0, "outliers_restamped": 0,
                   "congestion_bursts": 0, "ambiguous": 0, "ambiguous_why": [],
                   "stamp_noise_ms": None, "step_threshold_ms": None, "pieces_max": 0, "method": [],
                   "residual_p50_ms": None, "residual_p99_ms": None, "residual_max_ms": None, "bound_p99_ms": None,
                   "alignment_bound_p99_ms": None, "verdict": "unchecked",
                   "verdict_reasons": ["no messages: nothing to align"]}
    # a row whose session is NaN has no channel: it keeps its stamp and pandas places it (last)
    df = pd.DataFrame({"t_ns": [5, 1, 3, 2, 4], "session": ["s", "s", None, "s", "s"], "motor": [0, 1, 0, 1, 0]})
    out, rep = align.align_stream(df, "stand", AlignParams())
    assert list(out.columns) == ["t_ns", "session", "motor", "t_log_ns", "t_sensor_ns", "clock_outlier"]
    assert out["t_ns"].tolist() == [4, 5, 1, 2, 3] and out["motor"].tolist() == [0, 0, 1, 1, 0]
    assert out["session"].tolist()[:4] == ["s"] * 4 and pd.isna(out["session"].iloc[4])
    assert rep["n"] == 5 and list(rep["channels"]) == ["s/0", "s/1"]


def test_campaign_verdict_is_the_worst_stream_with_bounds_checks_and_reasons():
    reports = {"gps": {"verdict": "degraded", "alignment_bound_p99_ms": 1.5, "n": 10, "floor_checked_to_ms": 4.0,
                       "verdict_reasons": ["p99 error bound 1.50 ms > 1 ms"]},
               "baro": {"verdict": "ok", "alignment_bound_p99_ms": 0.2, "n": 5},
               "stand": {"alignment_bound_p99_ms": 0.0, "n": 7},                  # bound 0: no sender clock
               "empty": {"verdict": "ok", "alignment_bound_p99_ms": 0.5, "n": 0, "verdict_reasons": []}}
    v = align.campaign_verdict(reports)
    assert v == {"verdict": "degraded", "streams": {"baro": "ok", "empty": "ok", "gps": "degraded", "stand": "ok"},
                 "bound_p99_ms": {"baro": 0.2, "empty": 0.5, "gps": 1.5, "stand": 0.0},
                 "floor_checked_to_ms": {"baro": None, "gps": 4.0},
                 "reasons": {"gps": ["p99 error bound 1.50 ms > 1 ms"]}}
    reports["baro"]["verdict"] = "failed"
    assert align.campaign_verdict(reports)["verdict"] == "failed"
    # a campaign none of whose streams could be checked (or with none) says so; one checked stream decides
    assert align.campaign_verdict({}) == {"verdict": "unchecked", "streams": {}, "bound_p99_ms": {},
                                          "floor_checked_to_ms": {}, "reasons": {"campaign": ["no streams"]}}
    logger_only = {"stand": {"verdict": "unchecked", "alignment_bound_p99_ms": None, "n": 7}}
    assert align.campaign_verdict(logger_only)["verdict"] == "unchecked"
    assert align.campaign_verdict({**logger_only, "baro": {"verdict": "ok", "alignment_bound_p99_ms": 0.2,
                                                           "n": 5}})["verdict"] == "ok"


# ------------------------------------------------------------------------------------------- change points
def _found(blocks_levels_ms, nb=40):
    """``found`` records as ``change_points`` makes them, for block levels given as [(first block, ms), ...]."""
    e = np.zeros(nb)
    for b0, lvl in blocks_levels_ms:
        e[b0:] = lvl * MS
    return e


def _cp(block, index, spread, e):
    return {"block": block, "index": index, "step_ns": 0.0, "block_spread": spread, "levels": e}


def test_classify_changes_steps_bursts_and_plateaus():
    p, thr, n = AlignParams(), 0.5 * MS, 1000
    k = p.jump_window_blocks
    ones = np.ones(40)
    # a step of exactly the threshold is a step; two steps are two splits
    e = _found([(20, -0.5)])
    assert align.classify_changes([_cp(19, 500, ones, e)], thr, p, n, e) == ([500], [], [])
    e = _found([(15, -2.0), (30, -4.0)])
    assert align.classify_changes([_cp(14, 375, ones, e), _cp(29, 750, ones, e)], thr, p, n, e) == ([375, 750], [], [])
    # without levels every stretch lies at 0: no step
    assert align.classify_changes([_cp(19, 500, ones, e)], thr, p, n, None) == ([], [], [])
    assert align.classify_changes([], thr, p, n, e) == ([], [], [])
    # one block below its equal neighbours: a burst of late stamps (one sets a block's minimum), no clock change
    e = _found([(20, -3.0), (21, 0.0)])
    f = [_cp(19, 500, ones, e), _cp(20, 525, ones, e)]
    assert align.classify_changes(f, thr, p, n, e) == ([], [], [])
    # ... a longer stretch below them (2k blocks) is two clock steps (review 14d: a -2.5 ms plateau of 40 s at
    # 5 Hz was dropped as late stamps; as steps it is aligned whichever it was)
    e = _found([(20, -3.0), (20 + 2 * k, 0.0)])
    f = [_cp(19, 500, ones, e), _cp(19 + 2 * k, 750, ones, e)]
    assert align.classify_changes(f, thr, p, n, e) == ([500, 750], [], [])
    # ... above them: two steps or a constant extra latency, reported ambiguous
    e = _found([(20, 3.0), (20 + 2 * k, 0.0)])
    f = [_cp(19, 500, ones, e), _cp(19 + 2 * k, 750, ones, e)]
    assert align.classify_changes(f, thr, p, n, e) == ([500, 750], [], [{"start": 500, "stop": 750, "level_ms": 3.0,
                                                                         "spread_ratio": 1.0}])
    # a longer plateau is two plain steps
    e = _found([(20, 3.0), (21 + 2 * k, 0.0)])
    f = [_cp(19, 500, ones, e), _cp(20 + 2 * k, 775, ones, e)]
    assert align.classify_changes(f, thr, p, n, e) == ([500, 775], [], [])
    # splits at the ends of the stream are no splits
    e = _found([(20, -2.0)])
    assert align.classify_changes([_cp(19, 0, ones, e)], thr, p, n, e) == ([], [], [])
    assert align.classify_changes([_cp(19, n, ones, e)], thr, p, n, e) == ([], [], [])


def test_classify_changes_congestion_level_is_relative_to_the_clean_stretch_before():
    p, thr, n = AlignParams(), 0.5 * MS, 1000
    spread = np.ones(40)                 # typical spread 1 ns (above 0: ratios count)
    spread[20:30] = 3.0
    e = _found([(0, 1.0), (20, 3.0), (30, 1.0)])
    f = [_cp(19, 500, spread, e), _cp(29, 750, spread, e)]
    assert align.classify_changes(f, thr, p, n, e) == ([], [(500, 750, 2.0 * MS)], [])
    # at the start: nothing before it; its level is the median of its blocks
    spread = np.ones(40)
    spread[:10] = 3.0
    e = np.zeros(40)
    e[:10] = np.array([3, 3, 3, 3, 3, 5, 5, 5, 5, 5]) * MS
    # ... with one neighbour only its grid phase tells a burst from a step: unchanged -> congestion; no grid ->
    # congestion reported ambiguous (review 14d); moved -> a clock stretch, split
    same = lambda *a: "same"      # noqa: E731
    assert align.classify_changes([_cp(9, 250, spread, e)], thr, p, n, e, None, same) == ([], [(0, 250, 4.0 * MS)], [])
    split, cong, amb = align.classify_changes([_cp(9, 250, spread, e)], thr, p, n, e)
    assert (split, cong) == ([], [(0, 250, 4.0 * MS)]) and len(amb) == 1 and amb[0]["level_ms"] == 4.0
    assert "no stamp grid" in amb[0]["why"]
    moved = lambda *a: "moved"    # noqa: E731
    assert align.classify_changes([_cp(9, 250, spread, e)], thr, p, n, e, None, moved) == ([250], [], [])
    # a spread of exactly the ratio is not congestion; a zero typical spread gives no ratios
    spread = np.ones(40)
    spread[20:30] = 1.5
    e = _found([(0, 1.0), (20, 3.0), (30, 1.0)])
    f = [_cp(19, 500, spread, e), _cp(29, 750, spread, e)]
    assert align.classify_changes(f, thr, p, n, e)[1] == []
    spread = np.zeros(40)
    spread[20:25] = 1.0
    assert align.classify_changes(f[:1], thr, p, n, e)[1] == []


def test_classify_changes_congestion_only_adds_latency():
    """Review 14d: a wide stretch below its neighbours, above max_latency_ms, or at a channel end with a moved
    grid phase is a clock stretch (its level changes are steps), not congestion."""
    p, thr, n = AlignParams(), 0.5 * MS, 1000
    spread = np.ones(40)
    spread[20:30] = 3.0
    same = lambda *a: "same"      # noqa: E731
    # below both neighbours ("negative congestion"): two steps
    e = _found([(0, 1.0), (20, -2.0), (30, 1.0)])
    f = [_cp(19, 500, spread, e), _cp(29, 750, spread, e)]
    assert align.classify_changes(f, thr, p, n, e, None, same) == ([500, 750], [], [])
    # above the lower neighbour by less than thr: not congestion either
    e = _found([(0, 1.0), (20, 1.3), (30, 3.0)])
    assert align.classify_changes(f, thr, p, n, e, None, same)[1] == []
    # a step inside a burst (levels 0 -> 5 -> 2): above the lower neighbour: congestion, the step split after it
    e = _found([(0, 0.0), (20, 5.0), (30, 2.0)])
    assert align.classify_changes(f, thr, p, n, e, None, same) == ([750], [(500, 750, 5.0 * MS)], [])
    # 600 ms above: a reset, not a burst (max_latency_ms 500)
    e = _found([(0, 0.0), (20, 600.0), (30, 0.0)])
    assert align.classify_changes(f, thr, p, n, e, None, same)[1] == []
    # at the end, below its neighbour: a step
    spread = np.ones(40)
    spread[30:] = 3.0
    e = _found([(30, -5.0)])
    assert align.classify_changes([_cp(29, 750, spread, e)], thr, p, n, e, None, same) == ([750], [], [])


def _floor_blocks(n=3000, steps=(), seed=1):
    """y at the floor on every 5th message plus exponential jitter, with level steps [(index, ns)]."""
    rng = np.random.default_rng(seed)
    x = np.arange(n, dtype=float) * T_GRID
    jit = np.floor(rng.exponential(1.0, n) * MS)
    jit[::5] = 0.0
    y = jit.copy()
    for i, s in steps:
        y[i:] += s
    return x, y


@pytest.mark.parametrize("step_ms", [-2.0, 2.0])
def test_change_points_finds_a_step_at_its_message(step_ms):
    p = AlignParams()
    x, y = _floor_blocks(steps=[(1000, step_ms * MS)])
    found, thr = align.change_points(x, y, p)
    assert thr == 0.5 * MS and len(found) == 1
    f = found[0]
    assert f["step_ns"] == pytest.approx(step_ms * MS, abs=1.0) and f["block"] in (37, 38, 39)
    # down: the first message below the old floor; up: after the last one below the new floor
    up_last = int(np.flatnonzero(y[:1000] < y[1000:].min() - 0.15 * 2 * MS)[-1]) + 1 if step_ms > 0 else 1000
    assert f["index"] == up_last
    assert len(f["levels"]) == 120 and len(f["block_spread"]) == 120
    assert np.allclose(f["levels"][:35], 0.0) and np.allclose(f["levels"][45:], step_ms * MS)


def test_change_points_two_steps_and_the_minimum_block_count():
    p = AlignParams()
    x, y = _floor_blocks(steps=[(1000, -2.0 * MS), (2000, 3.0 * MS)])
    found, thr = align.change_points(x, y, p)
    assert [f["index"] for f in found][0] == 1000 and len(found) == 2
    assert [round(f["step_ns"] / MS, 3) for f in found] == [-2.0, 3.0]
    k = p.jump_window_blocks
    x, y = _floor_blocks(n=(2 * k + 1) * p.block_size)
    assert align.change_points(x, y, p) == ([], 0.5 * MS)
    found, thr = align.change_points(x[:-p.block_size], y[:-p.block_size], p)
    assert found == [] and np.isnan(thr)


def test_split_index_margins_and_directions():
    z = np.zeros(8)
    y = np.array([0, 0, 0, -2, -2, -2, -2, -2]) * MS
    assert align._split_index(z, y, 0, 8, 0.0, 0.0, -2.0 * MS) == 3
    assert align._split_index(z, y, 2, 8, 0.0, 0.0, -2.0 * MS) == 3
    y = np.array([0, 0, 0, 2, 2, 2, 2, 2]) * MS
    assert align._split_index(z, y, 0, 8, 0.0, 0.0, 2.0 * MS) == 3
    y = np.array([0, 1.7, 0, 2, 1.7, 2, 2, 2]) * MS           # exactly at level + step - margin: not below
    assert align._split_index(z, y, 0, 8, 0.0, 0.0, 2.0 * MS) == 3
    assert align._split_index(z, np.full(8, 2.0 * MS), 1, 8, 0.0, 0.0, 2.0 * MS) == 1      # none below: lo
    assert align._split_index(z, np.zeros(8), 1, 8, 0.0, 0.0, -2.0 * MS) == 1
    y = np.array([0, 0, -0.08, -0.3, -0.3, -0.3, -0.3, -0.3]) * MS   # margin 0.1 ms for small steps
    assert align._split_index(z, y, 0, 8, 0.0, 0.0, -0.3 * MS) == 3
    y = np.array([0, 0, -1, -1, 0, 0, 0, 0]) * MS              # a zero step goes the downward way
    assert align._split_index(z, y, 0, 8, 0.0, 0.0, 0.0) == 2
    x = np.arange(8, dtype=float) * MS                         # r = y - slope x
    assert align._split_index(x, x * 0.5 + np.array([0, 0, 0, -2, -2, -2, -2, -2]) * MS, 0, 8, 0.5, 0.0, -2 * MS) == 3


# ------------------------------------------------------------------------------------------- small helpers
def test_block_stats_minima_spread_and_starts():
    x = np.arange(10, dtype=float)
    y = np.array([5, 1, 7, 3, 9, 2, 8, 4, 6, 0], dtype=float)
    xb, yb, sp, st = align._block_stats(x, y, 4)
    assert xb.tolist() == [1.0, 5.0] and yb.tolist() == [1.0, 2.0] and st.tolist() == [0, 4]
    assert sp.tolist() == [0.0, 0.0] and st.dtype == np.int64
    _, _, sp, _ = align._block_stats(x, y, 4, spread=True)
    q = np.percentile(y[:8].reshape(2, 4), [25, 75], axis=1)
    assert sp.tolist() == (q[1] - q[0]).tolist() and sp.tolist() == [3.0, 4.75]
    xb, yb, sp, st = align._block_stats(x[:4], y[:4], 4)                       # one block exactly
    assert xb.tolist() == [1.0] and st.tolist() == [0]
    xb, yb, sp, st = align._block_stats(x[:3], y[:3], 4, spread=True)          # none
    assert (len(xb), len(yb), len(sp), len(st)) == (0, 0, 0, 0) and st.dtype == np.int64
    y = np.array([0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20], dtype=float)
    _, _, sp, _ = align._block_stats(y, y, 21, spread=True)
    assert sp.tolist() == [10.0]                                               # q75 - q25 of 0..20


def test_percentiles_and_running_median():
    assert align._percentiles(np.zeros(0)) == {"residual_p50_ms": None, "residual_p99_ms": None,
                                               "residual_max_ms": None}
    assert align._percentiles(np.array([2.5])) == {"residual_p50_ms": 2.5, "residual_p99_ms": 2.5,
                                                   "residual_max_ms": 2.5}
    assert align._percentiles(np.arange(101.0)) == {"residual_p50_ms": 50.0, "residual_p99_ms": 99.0,
                                                    "residual_max_ms": 100.0}
    v = np.array([0.0, 10.0, 0.0, 0.0, 7.0, 0.0])
    assert align._running_median(v, 3).tolist() == [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert align._running_median(v, 1).tolist() == v.tolist()
    assert align._running_median(np.array([1.0, 5.0]), 9).tolist() == [1.0, 5.0]   # size 2|1 = 3, edges nearest
    assert align._running_median(np.array([3.0, 1.0, 2.0, 9.0]), 9).tolist() == [3.0, 3.0, 3.0, 9.0]   # size 5
    assert len(align._running_median(np.zeros(0), 9)) == 0


def test_constant_is_the_median_of_the_lowest_quarter():
    assert align._constant(np.array([9.0, 1.0, 7.0, 3.0, 5.0, 2.0, 8.0, 4.0])) == 1.5
    assert align._constant(np.array([4.0, 2.0, 3.0])) == 2.0
    assert align._constant(np.arange(20.0)[::-1]) == 2.0


def test_piecewise_model_picks_its_piece_at_and_beyond_the_edges():
    m = align.Piecewise(np.array([0.0, 10.0, 20.0, 30.0]), np.array([0.0, 1.0, 2.0]), np.array([0.0, 0.5, 0.0]))
    x = np.array([-1.0, 0.0, 5.0, 10.0, 15.0, 25.0, 30.0, 35.0])
    assert m(x).tolist() == [0.0, 0.0, 0.0, 6.0, 8.5, 2.0, 2.0, 2.0]


def test_local_outliers_small_and_noisy_segments():
    p = AlignParams()
    x = np.arange(5, dtype=float)
    y = np.array([0.0, 1.0, 500.0, 2.0, 600.0]) * MS                  # two blocks: only the latency cap
    assert align._local_outliers(x, y, p).tolist() == [False, False, False, False, True]
    x = np.arange(6, dtype=float)
    y = np.array([0.0, 0.0, 0.0, -5.0, 0.0, 0.0]) * MS                # three blocks: the running median
    assert align._local_outliers(x, y, p).tolist() == [False, False, False, True, False, False]
    rng = np.random.default_rng(5)
    lv = rng.normal(0.0, 0.5, 60) * MS                                # block minima scatter of 0.5 ms
    y = np.repeat(lv, 25)
    y[1010] = lv[40] - 7.1 * MS                                       # ~6 ms below: beyond 8σ ≈ 4.4 ms, not 1.67·8σ
    y[510] = lv[20] - 2.5 * MS                                        # inside 8σ
    x = np.arange(len(y), dtype=float) * T_GRID
    out = align._local_outliers(x, y, p)
    assert np.flatnonzero(out).tolist() == [1010]


# ------------------------------------------------------------------------------------------- piecewise drift
def _curved(n, dt_s, lo_ns=10**12, curv=0.0, seed=2):
    """Floors on every 5th message of a latency that curves as ``curv``·(x/1 s)² ns, plus 1 ms jitter."""
    rng = np.random.default_rng(seed)
    x = lo_ns + np.arange(n, dtype=float) * dt_s * 1e9
    jit = np.floor(rng.exponential(1.0, n) * MS)
    jit[::5] = 0.0
    return x, curv * ((x - lo_ns) / 1e9) ** 2 + jit


def _pieces_are_envelopes(model, x, y, k):
    lo, hi = x.min(), x.max()
    edges = np.linspace(lo, hi, k + 1)
    edges[-1] = np.nextafter(hi, np.inf)
    assert len(model.a) == k and np.array_equal(model.edges, edges)
    which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, k - 1)
    for i in range(k):
        assert (model.a[i], model.b[i]) == align.envelope_line(x[which == i], y[which == i])


def test_fit_piecewise_a_straight_floor_is_one_piece():
    x, y = _curved(3000, 0.1)                          # 300 s: up to 8 pieces allowed, none needed
    model, info = align.fit_piecewise(x, y, AlignParams())
    assert info == {"pieces": 1, "criterion": "BIC on block minima"}
    _pieces_are_envelopes(model, x, y, 1)


@pytest.mark.parametrize("dur_s, k", [(600.0, 8), (100.0, 2), (50.0, 1)])
def test_fit_piecewise_curvature_takes_as_many_pieces_as_the_span_allows(dur_s, k):
    # 50 ms of curvature over the span: far above the noise of the block minima (0)
    x, y = _curved(3000, dur_s / 3000, curv=50.0 * MS / dur_s ** 2)
    model, info = align.fit_piecewise(x, y, AlignParams())
    assert info["pieces"] == k
    _pieces_are_envelopes(model, x, y, k)


def test_fit_piecewise_needs_min_samples_per_piece():
    p = AlignParams()
    x, y = _curved(40, 2.0, curv=50.0 * MS / 78.0 ** 2)   # 78 s: two pieces of exactly 20 messages
    model, info = align.fit_piecewise(x, y, p)
    assert info["pieces"] == 2
    _pieces_are_envelopes(model, x, y, 2)
    model, info = align.fit_piecewise(x[:39], y[:39], p)    # 19 in the second piece: one piece
    assert info["pieces"] == 1
    _pieces_are_envelopes(model, x[:39], y[:39], 1)
    model, info = align.fit_piecewise(x[:10], y[:10], p)    # fewer than min_samples at all: one envelope
    assert info["pieces"] == 1
    _pieces_are_envelopes(model, x[:10], y[:10], 1)


# ------------------------------------------------------------------------------------------- stamp grid
def test_stamp_outliers_on_an_exact_grid():
    p = AlignParams()
    n = 4 * p.stamp_window
    ts = np.arange(n, dtype=np.int64) * T_GRID + 10**12
    ts = np.delete(ts, [40, 41, 90])                          # dropped packets skip grid points
    ts = np.concatenate([ts, ts[-1] + T_GRID * np.arange(1, 4)])
    assert len(ts) == n
    ts[60] -= 3 * MS                                          # early
    ts[70] += int(2.5 * MS)                                   # late
    ts[80] += 1 * MS                                          # exactly the threshold (grid_outlier_min_ms): kept
    bad, sigma = align.stamp_outliers(ts, p)
    assert bad.dtype == bool and np.flatnonzero(bad).tolist() == [60, 70] and sigma == 0.0
    short, s = align.stamp_outliers(ts[:-1], p)             # fewer than 4 windows: not checked
    assert s is None and short.dtype == bool and not short.any() and len(short) == n - 1


def test_stamp_outliers_an_early_stamp_cannot_slip_the_period_count():
    """A stamp 1.5 periods early whose next spacing rounds up (2.502 periods): counting grid steps by rounding
    the spacings put every later stamp one period off, the running median sat on the outlier and it passed.
    The grid phase has no count to slip: exactly that stamp is flagged, early and late alike."""
    p = AlignParams()
    ts = np.arange(400, dtype=np.int64) * T_GRID + 10**12
    ts[100] -= int(1.5 * T_GRID)              # early by 1.5 periods ...
    ts[101] += int(0.002 * T_GRID)            # ... and the next stamp's jitter rounds its spacing up to 3
    ts[300] += int(1.5 * T_GRID)              # late by 1.5 periods
    ts[301] -= int(0.002 * T_GRID)
    bad, sigma = align.stamp_outliers(ts, p)
    assert np.flatnonzero(bad).tolist() == [100, 300]


def test_restamp_on_grid_only_where_the_slot_is_unique():
    p = AlignParams()
    ts = np.arange(400, dtype=np.int64) * T_GRID + 10**12
    truth = ts.copy()
    ts[100] -= int(1.5 * T_GRID)
    ts[200] += 3 * MS
    ts = np.delete(ts, [301])                 # a packet lost next to the next outlier: its slot is not unique
    truth = np.delete(truth, [301])
    ts[300] += 3 * MS                         # (index 300 is now next to the gap)
    bad, sigma = align.stamp_outliers(ts, p)
    assert np.flatnonzero(bad).tolist() == [100, 200, 300]
    fixed, done = align.restamp_on_grid(ts, bad, sigma)
    assert np.flatnonzero(done).tolist() == [100, 200]
    assert np.array_equal(fixed[done], truth[done]) and fixed[300] == ts[300]


def test_stamp_outliers_needs_positive_spacings_and_a_grid():
    p = AlignParams()
    base = np.arange(63, dtype=np.int64) * T_GRID
    pairs = np.repeat(base, 2)[:125]                          # half the spacings are 0: still a grid
    bad, sigma = align.stamp_outliers(pairs, p)
    assert sigma == 0.0 and not bad.any()
    triples = np.repeat(base, 3)[:126]                        # a third positive: not checked
    bad, sigma = align.stamp_outliers(triples, p)
    assert sigma is None and not bad.any() and bad.dtype == bool
    rng = np.random.default_rng(4)
    irregular = np.cumsum(rng.uniform(10, 30, 400) * MS).astype(np.int64)
    bad, sigma = align.stamp_outliers(irregular, p)
    assert sigma is None and not bad.any()


def test_stamp_outliers_sigma_is_the_stamp_jitter():
    p = AlignParams()
    rng = np.random.default_rng(6)
    ts = (np.arange(2000) * T_GRID + rng.normal(0, 0.1 * MS, 2000)).astype(np.int64) + 10**12
    ts[500] -= int(2.5 * MS)
    ts[900] += int(0.8 * MS)                                  # inside max(grid_outlier_min_ms = 1 ms, 5σ)
    bad, sigma = align.stamp_outliers(ts, p)
    assert sigma == pytest.approx(0.1 * MS, rel=0.1)
    assert np.flatnonzero(bad).tolist() == [500]


# ------------------------------------------------------------------------------------------- noise and bound
def _with_quantiles(q, n=51):
    """n sorted values whose 2 %, 10 %, 40 % quantiles (linear, n = 51: ranks 1, 5, 20) are exactly ``q``."""
    r = np.empty(n)
    r[:2] = [q[0] - 1.0, q[0]]
    r[2:6] = np.linspace(q[0], q[1], 5)[1:]
    r[6:21] = np.linspace(q[1], q[2], 16)[1:]
    r[21:] = q[2] + np.arange(1, n - 20)
    assert np.allclose(np.quantile(r, align._EMG_Q), q, rtol=0, atol=1e-6)
    return r


@pytest.mark.parametrize("w", [1.0, 0.5, 0.25])
def test_stamp_noise_inverts_the_table_exactly(w):
    s_grid, q_unit, ratio = align._emg_table()
    i = 80                                                    # mid-grid: the ratio falls strictly there
    assert ratio[i - 1] > ratio[i]
    s = s_grid[i - 1] + w * (s_grid[i] - s_grid[i - 1])
    qu = q_unit[i - 1] + w * (q_unit[i] - q_unit[i - 1])
    rho = ratio[i - 1] + w * (ratio[i] - ratio[i - 1])
    lam, mu = 1.3 * MS, -0.2 * MS
    q = mu + lam * qu
    q[2] = q[1] + rho * (q[1] - q[0])                         # the table is interpolated in rho, not q
    r = _with_quantiles(q)
    out = align.stamp_noise(r)
    lam_x = (q[2] - q[0]) / (qu[2] - qu[0])
    assert out["sigma_ns"] == pytest.approx(s * lam_x, rel=1e-6)
    assert out["lambda_ns"] == pytest.approx(lam_x, rel=1e-6)
    assert out["mu_ns"] == pytest.approx(q[1] - lam_x * qu[1], rel=1e-6, abs=1e-3)


def test_stamp_noise_needs_50_residuals_and_a_spread_at_the_bottom():
    r = np.random.default_rng(1).exponential(MS, 50)
    assert np.isfinite(align.stamp_noise(r)["sigma_ns"])
    nan = align.stamp_noise(r[:49])
    assert np.isnan(nan["sigma_ns"]) and np.isnan(nan["lambda_ns"]) and nan["mu_ns"] == 0.0
    flat = np.r_[np.zeros(20), np.arange(1.0, 81.0) * MS]    # 20 % at one value: q2 == q10
    q = np.quantile(flat, align._EMG_Q)
    assert align.stamp_noise(flat) == {"sigma_ns": 0.0, "lambda_ns": float(q[2] - q[0]), "mu_ns": 0.0}


def test_quality_bound_of_each_kind_of_message():
    p = AlignParams()
    n = 400
    rng = np.random.default_rng(8)
    r = np.floor(rng.exponential(1.0, n) * MS)
    r[::5] = 0.0
    r[100:130] += 0.4 * MS                                    # one block 0.4 ms up: the misfit
    fitted = np.ones(n, bool)
    outlier = np.zeros(n, bool)
    outlier[[7, 301]] = True
    fitted[[7, 301]] = False
    constant = np.zeros(n, bool)
    constant[380:] = True
    fitted[380:] = False
    amb = np.zeros(n)
    amb[200:210] = 2.0
    y = r + 5.0
    model = np.full(n, 5.0)
    noise = {"sigma_ns": 0.1 * MS, "lambda_ns": 0.8 * MS, "mu_ns": 0.0}
    q = align._quality(y, model, fitted, outlier, constant, amb, noise, 0.02 * MS, 0.6 * MS, p)
    rf = r[fitted]
    fi = np.flatnonzero(fitted)
    block = max(2, min(p.block_size, len(rf) // 8))
    _, bm, sp, _ = align._block_stats(fi.astype(float), rf, block, spread=True)
    calm = sp <= p.congestion_spread_ratio * np.median(sp)
    bm = bm[calm] if calm.sum() >= 5 else bm
    misfit = np.percentile(np.abs(bm - np.median(bm)), 99)
    assert misfit > 0.3 * MS
    b = np.full(n, misfit + 2.576 * 0.1 * MS)
    b[outlier] = np.percentile(rf, 99) + misfit
    rc = r[constant]
    b[constant] = np.maximum(b[constant], np.percentile(np.abs(rc - np.median(rc)), 99) + 2.576 * 0.1 * MS)
    b += amb * MS
    assert q == {"bound_p99_ms": pytest.approx(np.percentile(b, 99) / MS, rel=1e-12), "stamp_noise_ms": 0.1,
                 "latency_jitter_ms": 0.8, "stamp_grid_sigma_ms": 0.02, "step_threshold_ms": 0.6,
                 "misfit_p99_ms": pytest.approx(misfit / MS, rel=1e-12),
                 # the latency tail test: above λ·(ln n + 2) + 3σ over the 378 open messages (none here)
                 "tail_unexplained": 0, "tail_on_grid": 0,
                 "tail_threshold_ms": pytest.approx(0.8 * (np.log(378) + 2) + 0.3, rel=1e-12),
                 "over_goal_ns": None, "over_goal_messages": 0, "t_log_first_ns": None}
    # unresolved noise counts 0, unknown jitter, grid and threshold are None
    nan = {"sigma_ns": float("nan"), "lambda_ns": float("nan"), "mu_ns": 0.0}
    q2 = align._quality(y, model, fitted, outlier, constant, amb * 0, nan, None, float("nan"), p)
    assert q2["stamp_noise_ms"] == 0.0 and q2["latency_jitter_ms"] is None
    assert q2["stamp_grid_sigma_ms"] is None and q2["step_threshold_ms"] is None
    # too few blocks: the misfit is the median residual
    few = np.zeros(n, bool)
    few[:8] = True                                            # 4 blocks of 2
    q3 = align._quality(y, model, few, outlier, constant, amb * 0, noise, None, 0.6 * MS, p)
    assert q3["misfit_p99_ms"] == pytest.approx(np.percentile(r[:8], 50) / MS, rel=1e-12)


def test_envelope_line_edge_cases():
    assert align.envelope_line(np.array([3.0]), np.array([7.0])) == (7.0, 0.0)
    assert align.envelope_line(np.full(4, 2.0), np.array([5.0, 1.0, 3.0, 2.0])) == (1.0, 0.0)
    assert align.envelope_line(np.array([2.0, 0.0]), np.array([5.0, 1.0])) == (1.0, 2.0)      # unsorted input
    # the hull edge that spans the mean of x (here mean 2: the edge from x = 1 to x = 3)
    x = np.array([0.0, 1.0, 3.0, 4.0])
    y = np.array([4.0, 1.0, 2.0, 8.0])
    assert align.envelope_line(x, y) == (0.5, 0.5)
    # mean exactly at a hull vertex: the edge starting there
    x = np.array([0.0, 2.0, 4.0])
    y = np.array([1.0, 0.0, 3.0])
    assert align.envelope_line(x, y) == (-3.0, 1.5)
    # points to the right of the mean only on the last edge
    x = np.array([0.0, 0.0, 1.0, 10.0])
    y = np.array([2.0, 0.0, 0.0, 0.0])
    a, b = align.envelope_line(x, y)
    assert (a, b) == (0.0, 0.0)


def test_quality_bound_where_the_p99_falls_on_inliers_and_plateaus():
    """No outliers, no constant segment: the p99 of the per-message bound is the inlier bound (misfit + 2.576 σ)
    plus the plateau level of the 2 % of messages on an ambiguous plateau."""
    p = AlignParams()
    n = 500
    r = np.zeros(n)
    fitted = np.ones(n, bool)
    none = np.zeros(n, bool)
    noise = {"sigma_ns": 0.2 * MS, "lambda_ns": 0.8 * MS, "mu_ns": 0.0}
    q = align._quality(r, np.zeros(n), fitted, none, none, np.zeros(n), noise, None, 0.5 * MS, p)
    assert q["misfit_p99_ms"] == 0.0 and q["bound_p99_ms"] == pytest.approx(2.576 * 0.2, rel=1e-12)
    amb = np.zeros(n)
    amb[100:110] = 1.5                                        # 2 % of the messages: the p99 falls on them
    q = align._quality(r, np.zeros(n), fitted, none, none, amb, noise, None, 0.5 * MS, p)
    assert q["bound_p99_ms"] == pytest.approx(2.576 * 0.2 + 1.5, rel=1e-12)
    # nothing fitted at all: the misfit is 0 and the bound the noise term
    q = align._quality(r, np.zeros(n), none, none, none, np.zeros(n), noise, None, 0.5 * MS, p)
    assert q["misfit_p99_ms"] == 0.0 and q["bound_p99_ms"] == pytest.approx(2.576 * 0.2, rel=1e-12)


def test_align_stream_reports_the_most_pieces_and_sorts_rows_without_a_session_and_motor():
    x, y = _curved(3000, 0.2, lo_ns=0, curv=50.0 * MS / 600.0 ** 2)     # 600 s of curving drift: 8 pieces
    ts = (10**12 + x).astype(np.int64)
    df = pd.DataFrame({"t_ns": ts + LAT0 + y.astype(np.int64), "t_sensor_ns": ts, "session": "c"})
    _, rep = align.align_stream(df, "gps", AlignParams())
    assert rep["pieces_max"] == 8 and rep["channels"]["c"]["segments"][0]["pieces"] == 8
    stand = pd.DataFrame({"t_ns": [5, 1, 3, 2], "session": ["s", "s", None, "s"]})
    out, _ = align.align_stream(stand, "stand", AlignParams())
    assert list(out.columns) == ["t_ns", "session", "t_log_ns", "t_sensor_ns", "clock_outlier"]
    assert out["t_ns"].tolist() == [1, 2, 5, 3]
