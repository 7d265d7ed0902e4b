"""Review 14e (rev14b's two silent classes): every case aligned to p99 <= 1 ms against the simulator's true
instants or flagged degraded/failed by the pipeline's own verdict (``align_stream``'s report), never `ok` with a
true p99 above 1 ms. Geometry: the default flights' slow streams (5 and 10 Hz x 160 s) and 50 Hz, the clock and
alignment parameters of params.yaml (as the prepare stage runs them).

A. the sender clock steps back and forward again 16-35 messages later (a short run of early stamps): the run
   took over the grid check's 31-stamp running median and the change points' 25-message block minima; all its
   messages were vouched as latency spikes (verdict ok, true p99 = the step).
B. a clock step or reset inside congestion that touches a channel's end: the congested stretch was taken as a
   clock stretch (its grid phase moved) and its offset followed the congestion, not the floor (verdict ok).
Both were `ok` with the true p99 given in the comments on main 20c0c17 (checked: each case of this file fails
there)."""
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.prep.align import AlignParams, align_stream
from pipeline.sim.clocks import ClockFaults, ClockSpec, sample_instants

NS = 1_000_000_000
PARAMS = yaml.safe_load((Path(__file__).resolve().parents[1] / "params.yaml").read_text())
AP = AlignParams.from_dict(PARAMS["align"])
SPEC = ClockSpec.from_dict(PARAMS["simulation"]["clocks"])
T0 = 10**18


def _congestion_at(a_s: float, b_s: float, lo_ms: float, hi_ms: float, step: tuple | None = None):
    """Edit the simulated stamps: extra latency U(lo, hi) ms on messages sampled in [a_s, b_s) s, optionally a
    sender clock step (t_s, size_ms) (the simulator cannot place congestion at a channel's end)."""
    def post(ts, tl, tt):
        rel = (tt - T0) / NS
        m = (rel >= a_s) & (rel < b_s)
        tl = tl.copy()
        tl[m] += np.rint(np.random.default_rng(5).uniform(lo_ms, hi_ms, m.sum()) * 1e6).astype(np.int64)
        tl = np.maximum.accumulate(tl)
        if step is not None:
            ts = ts.copy()
            ts[rel >= step[0]] += int(step[1] * 1e6)
        return ts, tl, tt
    return post


def _early_runs(k: int, length: int, off_ms: float, seed: int):
    """Edit the simulated stamps: ``k`` runs of ``length`` consecutive stamps ``off_ms`` off (a sender clock
    that steps and steps back; the simulator's outliers are single stamps)."""
    def post(ts, tl, tt):
        r = np.random.default_rng(900 + seed)
        ts = ts.copy()
        for a in np.sort(r.choice(np.arange(200, len(ts) - 200 - length), k, replace=False)):
            ts[a:a + length] += int(off_ms * 1e6)
        return ts, tl, tt
    return post


def _run(faults: dict, seed: int, rate: float, dur_s: float, post=None) -> tuple[float, dict]:
    """(true p99 error in ms, stream report) of one simulated baro stream through ``align_stream``."""
    rng = np.random.default_rng(31000 + seed)
    clock = SPEC.draw(rng)
    s = sample_instants(T0, T0 + int(dur_s * NS), rate, clock, rng, ClockFaults.from_dict(faults),
                        np.random.default_rng(77000 + seed))
    ts, tl, tt = s.publish_time_ns.copy(), s.log_time_ns.copy(), s.t_true_ns.copy()
    if post is not None:
        ts, tl, tt = post(ts, tl, tt)
    df = pd.DataFrame({"session": "s", "t_ns": tl, "t_sensor_ns": ts, "row": np.arange(len(tl))})
    out, rep = align_stream(df, "baro", AP)
    t_hat = np.empty(len(out), np.int64)
    t_hat[out["row"].to_numpy()] = out["t_ns"].to_numpy()
    return float(np.percentile(np.abs(t_hat - tt) / 1e6, 99)), rep


SHORT_RUNS = {   # class A: (faults, seed, rate, duration); true p99 on main = the step, verdict ok
    "5Hz_back30ms_20msg": ({"steps_ms": [[72.0, -30.0], [76.0, 30.0]]}, 420, 5.0, 160.0),
    "5Hz_back3ms_20msg": ({"steps_ms": [[72.0, -3.0], [76.0, 3.0]]}, 420, 5.0, 160.0),
    "5Hz_back8ms_25msg": ({"steps_ms": [[72.0, -8.0], [77.0, 8.0]]}, 423, 5.0, 160.0),
    "10Hz_back8ms_20msg": ({"steps_ms": [[72.0, -8.0], [74.0, 8.0]]}, 420, 10.0, 160.0),
}
SHORT_RUNS_EDITED = {   # class A with edited stamps: 1.5 % of the messages in runs of 16 (50 Hz: 8 runs)
    "50Hz_runs16_early3ms": (_early_runs(8, 16, -3.0, 410), 410, 50.0, 160.0),
    "50Hz_runs16_early8ms": (_early_runs(8, 16, -8.0, 411), 411, 50.0, 160.0),
}
END_CONGESTION = {   # class B: (faults, post, seed, rate, duration)
    "50Hz_step+3_in_last10s": ({}, _congestion_at(150, 161, 2, 10, (155, 3.0)), 200, 50.0, 160.0),
    "5Hz_step+3_in_first10s": ({}, _congestion_at(0, 10, 2, 10, (5, 3.0)), 200, 5.0, 160.0),
    "10Hz_step+3_in_last10s": ({}, _congestion_at(150, 161, 1, 3, (155, 3.0)), 301, 10.0, 160.0),
    "10Hz_reset_in_last10s": ({"resets_s": [155.0]}, _congestion_at(150, 161, 2, 10), 302, 10.0, 160.0),
}


@pytest.mark.parametrize("case", sorted(SHORT_RUNS))
def test_a_short_run_of_early_stamps_is_aligned_or_flagged(case):
    faults, seed, rate, dur = SHORT_RUNS[case]
    true_p99, rep = _run(faults, seed, rate, dur)
    assert rep["verdict"] != "ok" or true_p99 <= 1.0, (case, rep["verdict"], rep["alignment_bound_p99_ms"], true_p99)


@pytest.mark.parametrize("case", sorted(SHORT_RUNS_EDITED))
def test_a_runs_of_early_stamps_at_50hz_are_aligned_or_flagged(case):
    post, seed, rate, dur = SHORT_RUNS_EDITED[case]
    true_p99, rep = _run({}, seed, rate, dur, post)
    assert rep["verdict"] != "ok" or true_p99 <= 1.0, (case, rep["verdict"], rep["alignment_bound_p99_ms"], true_p99)


@pytest.mark.parametrize("case", sorted(END_CONGESTION))
def test_b_clock_step_inside_congestion_at_a_channel_end_is_not_silent(case):
    faults, post, seed, rate, dur = END_CONGESTION[case]
    true_p99, rep = _run(faults, seed, rate, dur, post)
    assert rep["verdict"] != "ok" or true_p99 <= 1.0, (case, rep["verdict"], rep["alignment_bound_p99_ms"], true_p99)


@pytest.mark.parametrize("rate", [5.0, 10.0, 50.0])
def test_clean_streams_of_these_geometries_stay_ok(rate):
    # the new tests must not flag a clean stream (the runs' check and the floor test of the clock segments)
    for seed in (420, 421):
        true_p99, rep = _run({}, seed, rate, 160.0)
        assert rep["verdict"] == "ok" and true_p99 <= 1.0, (rate, seed, rep.get("verdict_reasons"), true_p99)
