"""Review 14d: clock steps and resets in the first or last seconds of a channel (the default flights' slow streams:
5 and 10 Hz x 160 s) were aligned wrong with verdict ok (439 silent runs of 5,750, 430 of them this class). Each
case here is either aligned to p99 <= 1 ms against the simulator's truth or flagged by the truth-free verdict; the
mechanisms are tested one by one below (docs/alignment.md, "Channel ends (review 14d)")."""
import numpy as np
import pytest

from pipeline.prep import align
from pipeline.prep.align import AlignParams, stream_verdict
from pipeline.sim.clocks import ClockFaults, ClockSpec, sample_instants
from tests.test_align_faults import _default_clock_run

MS = 1_000_000
NS = 1_000_000_000
DUR = 160.0
#: (fault kind, seconds from the channel's start or end): the step or reset lies in the first or last `at` s
ENDS = [(kind, where, at) for kind in ("step+5", "step-5", "step+50", "reset") for where in ("start", "end")
        for at in (2.0, 3.0, 8.0)]


def _review_run(faults: dict, seed: int, rate: float, dur_s: float):
    """The review's runs (rev14 harness): clock from default_rng(31000 + seed), faults from default_rng(77000 +
    seed), params.yaml's clocks and align section; (true p99 ms, stream report)."""
    import pandas as pd
    import yaml

    params = yaml.safe_load(open("params.yaml", encoding="utf-8"))
    ap = AlignParams.from_dict(params["align"])
    rng = np.random.default_rng(31000 + seed)
    clock = ClockSpec.from_dict(params["simulation"]["clocks"]).draw(rng)
    t0 = 10**18
    s = sample_instants(t0, t0 + int(dur_s * NS), rate, clock, rng, ClockFaults.from_dict(faults),
                        np.random.default_rng(77000 + seed))
    df = pd.DataFrame({"session": "s", "t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns,
                       "row": np.arange(len(s.log_time_ns))})
    out, rep = align.align_stream(df, "baro", ap)
    t_hat = np.empty(len(out), np.int64)
    t_hat[out["row"].to_numpy()] = out["t_ns"].to_numpy()
    return float(np.percentile(np.abs(t_hat - s.t_true_ns) / 1e6, 99)), rep


def _faults(kind: str, where: str, at: float) -> dict:
    t = at if where == "start" else DUR - at
    if kind == "reset":
        return {"resets_s": [t]}
    return {"steps_ms": [[t, float(kind[4:])]]}


@pytest.mark.parametrize("rate", [5.0, 10.0])
@pytest.mark.parametrize("kind,where,at", ENDS)
def test_steps_and_resets_at_the_channel_ends_are_aligned_or_flagged(kind, where, at, rate):
    silent = []
    for seed in range(3):
        true_p99, rep = _default_clock_run(_faults(kind, where, at), seed, rate, DUR)
        if rep["verdict"] == "ok" and true_p99 > 1.0:
            silent.append((seed, round(true_p99, 3), round(rep["alignment_bound_p99_ms"], 3)))
    assert not silent, f"ok but wrong (seed, true p99, bound): {silent}"


@pytest.mark.parametrize("rate,where,at,seed", [(5.0, "start", 12.0, 2), (5.0, "start", 8.0, 17),
                                                (10.0, "start", 8.0, 11), (5.0, "end", 8.0, 4), (5.0, "end", 12.0, 7)])
def test_a_step_seconds_from_an_end_is_found_and_aligned(rate, where, at, seed):
    """Not only flagged: a +5 ms step 40-60 messages from an end (review runs once silent, true p99 5 ms) is
    found (its size to 10 %) and fitted."""
    true_p99, rep = _review_run(_faults("step+5", where, at), seed, rate, DUR)
    (ch,) = rep["channels"].values()
    sizes = [s["size_ms"] for s in ch["steps"]]
    assert len(sizes) == 1 and sizes[0] == pytest.approx(5.0, rel=0.1), sizes
    assert true_p99 < 1.0


def test_a_level_below_its_neighbours_is_no_congestion():
    """A +3 ms step 15 s before the end of a 10 Hz x 300 s channel lowers the latencies of the last 150 messages;
    their block spread (a block mixing the two clocks) was taken as congestion 'of -3.03 ms' and left out of the
    fit (review: ok, true p99 3.0 ms, bound 0.40). Congestion only adds latency: it is a step now."""
    true_p99, rep = _review_run({"steps_ms": [[285.0, 3.0]]}, 2, 10.0, 300.0)
    (ch,) = rep["channels"].values()
    assert all(c["extra_latency_ms"] > 0 for c in ch["congestion"]), ch["congestion"]
    assert [round(s["size_ms"]) for s in ch["steps"]] == [3]
    assert true_p99 < 1.0 and rep["verdict"] == "ok"


@pytest.mark.parametrize("size,length,seed", [(2.5, 40.0, 5), (-2.5, 40.0, 5), (1.5, 40.0, 5), (1.5, 10.0, 1),
                                              (2.5, 10.0, 1), (-1.5, 10.0, 5)])
def test_a_plateau_between_opposite_steps_is_aligned_or_flagged(size, length, seed):
    """Two opposite steps `length` s apart at 5 Hz x 300 s: the plateau between them was taken as congestion
    (above or below its neighbours) or as a burst of late stamps (below them), its messages on the wrong clock by
    `size`, verdict ok (the review's silent runs). A 10 s plateau (50 messages, two blocks) is too short for the
    change points' medians of five blocks on each side: found by the short-plateau regions of ``edge_steps``."""
    true_p99, rep = _review_run({"steps_ms": [[120.0, size], [120.0 + length, -size]]}, seed, 5.0, 300.0)
    assert not (rep["verdict"] == "ok" and true_p99 > 1.0), (true_p99, rep["alignment_bound_p99_ms"])
    (ch,) = rep["channels"].values()
    assert len(ch["steps"]) == 2 and true_p99 < 1.0


def test_the_grid_reference_at_the_ends_is_not_the_edge_stamps_own():
    """The first and last stamp_window // 2 stamps are compared with the first (last) full window's median, not a
    window padded with their own phase: 10 stamps 5 ms off at the start of a clean 5 Hz grid are all caught."""
    p = AlignParams()
    rng = np.random.default_rng(0)
    n, period = 800, 200 * MS
    ts = (np.arange(n) * period + rng.normal(0, 0.2 * MS, n)).astype(np.int64)
    ts[:10] += 5 * MS
    ts[-12:] -= 5 * MS
    tl = ts + (3 * MS + rng.exponential(1.5 * MS, n)).astype(np.int64)
    bad, sigma = align.stamp_outliers(ts, p, tl)
    assert sigma is not None and bad[:10].all() and bad[-12:].all() and not bad[10:-12].any()


def test_nothing_is_vouched_within_half_a_window_of_either_end():
    p = AlignParams()
    h = np.full(6, 40.0 * MS)                         # 40 ms residuals on a 200 ms grid: latency, if inside
    pos = np.array([0, 14, 15, 784, 785, 799])
    got = align._grid_vouched(h, 0.2 * MS, 200.0 * MS, p, pos, 800)
    assert got.tolist() == [False, False, True, True, False, False]


def test_a_step_threshold_above_the_goal_is_at_best_degraded():
    """Review 14d: 70 % drops at 2 Hz raised the step threshold to 1.68 ms; a 1.5 ms step passed unseen, ok with
    true p99 1.11 ms. A threshold above the goal now says steps below it are not detectable."""
    p = AlignParams()
    v = stream_verdict({"bound_p99_ms": 0.79, "n": 1000, "step_threshold_ms": 1.68}, p)
    assert v["verdict"] == "degraded" and "not detectable" in v["verdict_reasons"][0]
    assert stream_verdict({"bound_p99_ms": 0.79, "n": 1000, "step_threshold_ms": 0.5}, p)["verdict"] == "ok"
    true_p99, rep = _review_run({"drop_frac": 0.7, "steps_ms": [[360.0, 1.5]]}, 0, 2.0, 900.0)
    assert true_p99 > 1.0 and rep["verdict"] != "ok"


def test_steps_of_whole_and_half_periods_at_the_start_are_not_silent():
    """+1000 ms 4 s after the start at 5 Hz: five whole periods, the grid phase does not move; the edge run's
    level change exceeds max_latency_ms, which no link explains. -50 ms: a quarter period (review: ok, true p99
    50 ms)."""
    for kind, seed in (("step+1000", 4), ("step-50", 0), ("step-50", 2)):
        true_p99, rep = _review_run(_faults(kind, "start", 4.0), seed, 5.0, DUR)
        assert not (rep["verdict"] == "ok" and true_p99 > 1.0), (kind, seed, true_p99, rep["alignment_bound_p99_ms"])
