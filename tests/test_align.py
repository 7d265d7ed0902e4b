"""Clock fit against the simulator's clock model: offsets, drifts, latency, spikes, jumps, outliers."""
import numpy as np
import pandas as pd
import pytest

from pipeline.prep.align import AlignParams, align_stream, envelope_line, fit_clock
from pipeline.sim.clocks import ClockModel, ClockSpec, sample_instants

NS = 1_000_000_000


@pytest.mark.parametrize("rate,seed", [(50, 0), (10, 1), (5, 2), (1, 3)])
def test_recovers_true_sample_instants_within_1ms(rate, seed):
    rng = np.random.default_rng(seed)
    c = ClockSpec(offset_ms=40, drift_ppm=40, latency_ms=3, latency_jitter_ms=1.5, spike_prob=0.003,
                  spike_ms=30).draw(rng)
    s = sample_instants(5 * NS, 5 * NS + 300 * NS, rate, c, rng)
    fit = fit_clock(s.publish_time_ns, s.log_time_ns, AlignParams(), floor_ns=c.latency_ns)
    err_ms = np.abs(fit.t_hat_ns - s.t_true_ns) / 1e6
    assert np.percentile(err_ms, 99) <= 1.0
    assert fit.segments[0]["drift_ppm"] == pytest.approx(c.drift_ppm, abs=2.0)
    assert fit.n_jumps == 0
    naive = np.abs(s.log_time_ns - s.t_true_ns) / 1e6           # the FC stamp alone is not good enough
    assert np.percentile(naive, 99) > 3.0


def test_envelope_is_the_lp_optimum():
    from scipy.optimize import linprog
    rng = np.random.default_rng(5)
    x = np.sort(rng.uniform(0, 100, 200))
    y = 3.0 + 0.02 * x + rng.exponential(1.0, 200)
    a, b = envelope_line(x, y)
    res = linprog(c=[-len(x), -x.sum()], A_ub=np.c_[np.ones_like(x), x], b_ub=y, bounds=[(None, None)] * 2)
    assert res.success
    assert a + b * x.mean() == pytest.approx(res.x[0] + res.x[1] * x.mean(), abs=1e-9)
    assert np.all(y - (a + b * x) >= -1e-9)


@pytest.mark.parametrize("jump_ms", [40.0, -7.0, 300.0])
def test_clock_jump_is_found_and_both_segments_fit(jump_ms):
    rng = np.random.default_rng(9)
    c = ClockSpec().draw(rng)
    s = sample_instants(0, 200 * NS, 50, c, rng)
    pub = s.publish_time_ns.copy()
    k = len(pub) // 3
    pub[k:] += int(jump_ms * 1e6)
    fit = fit_clock(pub, s.log_time_ns, AlignParams(), floor_ns=c.latency_ns)
    assert fit.n_jumps == 1
    assert abs(fit.segments[1]["start"] - k) <= 2
    assert np.percentile(np.abs(fit.t_hat_ns - s.t_true_ns) / 1e6, 99) <= 1.0


def test_corrupt_stamps_are_outliers_not_jumps():
    rng = np.random.default_rng(11)
    c = ClockSpec().draw(rng)
    s = sample_instants(0, 200 * NS, 50, c, rng)
    pub = s.publish_time_ns.copy()
    bad = rng.choice(len(pub), 25, replace=False)
    pub[bad] += rng.integers(10, 2000, 25) * 1_000_000
    fit = fit_clock(pub, s.log_time_ns, AlignParams(), floor_ns=c.latency_ns)
    assert fit.n_jumps == 0
    # every corrupt stamp is caught: given its grid slot (unique: no packet lost next to it) or salvaged
    assert set(np.flatnonzero(fit.outlier | fit.restamped)) == set(bad)
    assert not (fit.outlier & fit.restamped).any()
    assert fit.restamped.sum() >= 15                 # the ones off the grid (not a whole number of periods off)
    good = ~fit.outlier
    assert np.percentile(np.abs(fit.t_hat_ns[good] - s.t_true_ns[good]) / 1e6, 99) <= 1.0
    err = np.abs(fit.t_hat_ns - s.t_true_ns) / 1e6
    assert err[fit.restamped].max() < 1.0           # re-stamped: an inlier's error
    assert err[bad].max() < 20.0                    # salvaged, roughly


def test_align_stream_per_motor_and_single_clock():
    rng = np.random.default_rng(2)
    parts = []
    clocks = {}
    for m in range(3):
        c = ClockSpec().draw(rng)
        clocks[m] = (c, sample_instants(0, 60 * NS, 50, c, rng))
        s = clocks[m][1]
        parts.append(pd.DataFrame({"t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns, "session": "f",
                                   "motor": m, "omega_rpm": 1.0}))
    df = pd.concat(parts, ignore_index=True).sort_values("t_ns", kind="stable")
    out, rep = align_stream(df, "esc", AlignParams(latency_floor_ms={"default": 2.0}))  # ClockSpec() floor
    assert set(rep["channels"]) == {"f/0", "f/1", "f/2"}
    for m, (c, s) in clocks.items():
        got = out[out["motor"] == m]["t_ns"].to_numpy()
        assert np.percentile(np.abs(np.sort(got) - s.t_true_ns) / 1e6, 99) <= 1.0
    t = np.arange(0, 10 * NS, NS // 10)
    single = pd.DataFrame({"t_ns": t, "t_sensor_ns": t, "session": "r", "thrust_n": 1.0})
    out, rep = align_stream(single, "stand", AlignParams(latency_floor_ms={"default": 3.0}))
    assert (out["t_ns"].to_numpy() == t).all() and rep["method"] == ["none"]
