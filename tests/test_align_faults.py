"""Fault matrix of the clock alignment (issue 14): every injected clock fault, alone and combined, is either
aligned to p99 <= 1 ms against the simulator's true instants or flagged degraded/failed by the truth-free
verdict; a clean stream is never flagged. The aligner is always given the *declared* floor (3 ms), which in
the floor cases differs from the simulated one."""
import json

import numpy as np
import pytest

from pipeline.prep.align import AlignParams, fit_clock, relative_latency, stream_report, stream_verdict
from pipeline.sim.clocks import FC_CLOCK, ClockFaults, ClockSpec, sample_instants

NS = 1_000_000_000
DECLARED_FLOOR_NS = 3_000_000
SPEC = ClockSpec(offset_ms=40, drift_ppm=40, jitter_us=200, latency_ms=3, latency_jitter_ms=1.5, spike_prob=0.003,
                 spike_ms=30)
CASES = {
    "clean": {},
    "step_1ms": {"steps_ms": [[100, 1.0]]},
    "step_2ms": {"steps_ms": [[100, 2.0]]},
    "step_-4ms": {"steps_ms": [[120, -4.0]]},
    "step_5ms": {"steps_ms": [[60, 5.0]]},
    "reset": {"resets_s": [150]},
    "noise_0.1ms": {"stamp_noise_ms": 0.1},
    "noise_0.5ms": {"stamp_noise_ms": 0.5},
    "noise_2ms": {"stamp_noise_ms": 2.0},
    "drift_ramp_20ppm": {"drift_ramp_ppm": 20.0, "drift_ramp_tau_s": 120.0},
    "drift_ramp_-40ppm": {"drift_ramp_ppm": -40.0, "drift_ramp_tau_s": 200.0},
    "congestion": {"congestion_bursts": 3, "congestion_s": 10.0},
    "congestion_always": {"congestion_bursts": 1, "congestion_s": 1000.0},   # the whole session: 2-10 ms above the floor
    "early_30ms": {"early_outliers": 100},
    "late_30ms": {"late_outliers": 100},
    "drop_50pct": {"drop_frac": 0.5},
    "drop_90pct": {"drop_frac": 0.9},
    "combined": {"steps_ms": [[100, 2.0]], "stamp_noise_ms": 0.1, "drift_ramp_ppm": 20.0, "congestion_bursts": 2,
                 "early_outliers": 50, "late_outliers": 50, "drop_frac": 0.2},
    "combined_noisy": {"steps_ms": [[80, 3.0]], "stamp_noise_ms": 0.5, "congestion_bursts": 2, "early_outliers": 50},
}


def _run(faults: dict, seed: int, rate: float = 50.0, dur_s: float = 300.0, fault_seed_base: int = 1000):
    """One stream of ``dur_s`` at ``rate`` with ``faults`` (drawn with their own RNG, fault_seed_base + seed):
    (the fit, the true p99 error in ms, the truth-free verdict)."""
    rng = np.random.default_rng(seed)
    clock = SPEC.draw(rng)
    s = sample_instants(0, int(dur_s * NS), rate, clock, rng, ClockFaults.from_dict(faults),
                        np.random.default_rng(fault_seed_base + seed))
    p = AlignParams()
    fit = fit_clock(s.publish_time_ns, s.log_time_ns, p, floor_ns=DECLARED_FLOOR_NS)
    true_p99 = float(np.percentile(np.abs(fit.t_hat_ns - s.t_true_ns) / 1e6, 99))
    # the pipeline's own verdict path (align_stream's stream report: bound, ambiguous findings, step threshold,
    # ...); review 14e: a verdict built from the bound, n and ambiguous count alone left out step_threshold_ms
    v = stream_report("sim", [fit], p)
    return fit, true_p99, v


#: Undetectable from one stream's stamps (the floor shifts every instant alike): shown, not hidden. Only a second
#: stream can test a floor: the tick check (tests/test_align_tick.py) flags 7 ms on the ESC or the battery against
#: the FC's command log; streams without a partner (baro, GPS, ambient, ...) stay as this single-stream case.
#: (Combined with other faults it is flagged or not by those, so only the clean stream shows it purely.)
SILENT = {"floor_+7ms": {"latency_floor_ms": 10.0}}
MATRIX = [*sorted(CASES), *[pytest.param(c, marks=pytest.mark.xfail(strict=True, reason="known silent: a floor error "
                                                                    "is invisible in one stream alone (docs/alignment.md)"))
                            for c in sorted(SILENT)]]


@pytest.mark.parametrize("case", MATRIX)
@pytest.mark.parametrize("rate,seed", [(50.0, 0), (50.0, 1), (10.0, 2)])
def test_no_fault_is_silently_wrong(case, rate, seed):
    fit, true_p99, v = _run({**CASES, **SILENT}[case], seed, rate, 300.0 if rate == 50.0 else 600.0)
    silent = v["verdict"] == "ok" and true_p99 > 1.0
    assert not silent, f"{case}: verdict ok but true p99 {true_p99:.3f} ms (bound {v['alignment_bound_p99_ms']:.3f})"
    if v["verdict"] == "ok":                           # an ok bound is an upper bound of the true error
        assert v["alignment_bound_p99_ms"] >= true_p99
    if case == "clean":
        assert v["verdict"] == "ok" and v["alignment_bound_p99_ms"] <= 1.0


#: Seeds on which a case was found silent (verdict ok, true p99 > 1 ms) or under-bounded (ok, bound < true p99)
#: in a 30-seed scan (docs/alignment.md): `combined` at 50 Hz, 7 and 27 silent (a clock step inside a congestion
#: burst, split at the burst's end: 5-10 s on the wrong clock), 19 and 26 under-bounded; at 10 Hz seed 14 was
#: silent in an intermediate version (the step placed 11 s early by a burst just before it).
FOUND_SILENT = [(50.0, 7), (50.0, 27), (50.0, 19), (50.0, 26), (10.0, 14),
                # the independent review (seeds 30-129): a 2 ms step in a burst the change points found late
                (50.0, 39), (50.0, 51), (50.0, 109)]


@pytest.mark.parametrize("rate,seed", FOUND_SILENT)
def test_seeds_once_found_silent(rate, seed):
    fit, true_p99, v = _run(CASES["combined"], seed, rate, 300.0 if rate == 50.0 else 600.0)
    assert not (v["verdict"] == "ok" and true_p99 > 1.0), (true_p99, v)
    if v["verdict"] == "ok":
        assert v["alignment_bound_p99_ms"] >= true_p99


def test_combined_on_30_seeds_none_silent():
    """The 30-seed scan of the `combined` case at 50 Hz (5 s): no seed silent, every ok bound covers the truth."""
    bad = []
    for seed in range(30):
        _, true_p99, v = _run(CASES["combined"], seed)
        if v["verdict"] == "ok" and (true_p99 > 1.0 or v["alignment_bound_p99_ms"] < true_p99):
            bad.append((seed, round(true_p99, 3), round(v["alignment_bound_p99_ms"], 3)))
    assert not bad


def test_step_inside_a_congestion_burst_is_placed_by_the_stamp_grid():
    """Seed 7: the 2 ms step at 100 s lies inside a burst (98.5-108.5 s); the latencies cannot place it, the
    sender's stamp grid does (its phase moves by the step whatever the link does)."""
    fit, true_p99, v = _run(CASES["combined"], 7)
    hidden = fit.quality["steps_in_congestion"]
    assert len(hidden) == 1 and hidden[0]["located"] == "stamp grid"
    assert hidden[0]["start_ns"] < 100 * NS < hidden[0]["stop_ns"]
    (step,) = fit.quality["steps"]
    assert abs(step["at_ns"] - 100 * NS) < 0.1 * NS and step["size_ms"] == pytest.approx(2.0, abs=0.2)
    assert true_p99 < 1.0 and v["verdict"] == "ok"


def test_a_step_in_congestion_without_a_grid_widens_the_bound():
    """No grid to place it (stamps not on a grid: the check is off for them): every message of the burst may be
    on the wrong clock by the step, and the bound says so."""
    from pipeline.prep import align

    p = AlignParams()
    rng = np.random.default_rng(3)
    n = 15000
    x = np.arange(n) * 20_000_000 + rng.integers(0, 9_000_000, n)          # irregular stamps: no grid
    lat = 3_000_000 + rng.exponential(1_500_000, n)
    burst = (x > 95 * NS) & (x < 105 * NS)
    lat[burst] += rng.uniform(2e6, 10e6, burst.sum())
    ts = x + np.where(x >= 100 * NS, 2_000_000, 0)                           # +2 ms step at 100 s
    tl = np.maximum.accumulate((x + lat).astype(np.int64))
    fit = align.fit_clock(ts.astype(np.int64), tl, p, floor_ns=3_000_000)
    assert fit.quality["stamp_grid_sigma_ms"] is None
    hidden = fit.quality["steps_in_congestion"]
    assert hidden and hidden[0]["located"] == "no grid"
    assert fit.quality["bound_p99_ms"] >= 2.0


def test_early_stamps_are_all_caught():
    """100 stamps 30 ms early (1.5 periods at 50 Hz): all caught, none invented. The grid phase needs no count of
    periods, so an early stamp cannot make the count slip and hide itself (before: 17-45 of 100 escaped)."""
    from pipeline.sim.clocks import sensor_clock_ns

    for seed in range(5):
        rng = np.random.default_rng(seed)
        clock = SPEC.draw(rng)
        s = sample_instants(0, 300 * NS, 50.0, clock, rng, ClockFaults.from_dict({"early_outliers": 100}),
                            np.random.default_rng(1000 + seed))
        early = sensor_clock_ns(s.t_true_ns, clock, 0) - s.publish_time_ns == 30_000_000
        fit = fit_clock(s.publish_time_ns, s.log_time_ns, AlignParams(), floor_ns=DECLARED_FLOOR_NS)
        caught = fit.outlier | fit.restamped
        assert early.sum() == 100 and (caught & early).sum() == 100 and not (caught & ~early).any(), seed
        assert fit.quality["outliers_early"] == 100 and fit.quality["outliers_late"] == 0


def test_a_few_percent_of_outliers_do_not_fail_a_good_stream():
    """3 % corrupt stamps (150 early, 150 late of 10,000): each has a unique grid slot (no packet lost next to
    it), is re-stamped there and is an inlier again; the stream is ok and its bound covers the truth. Before,
    the salvaged outliers' bound (latency p99) made any share above ~1 % fail a good stream."""
    for seed in range(3):
        fit, true_p99, v = _run({"early_outliers": 150, "late_outliers": 150}, seed, 50.0, 200.0)
        assert fit.quality["outliers_restamped"] >= 290 and true_p99 < 1.0
        assert v["verdict"] == "ok" and v["alignment_bound_p99_ms"] >= true_p99
    # with packets lost next to them the slot is not known: salvaged from the FC stamp, and counted in the bound
    fit, true_p99, v = _run({"early_outliers": 300, "late_outliers": 300, "drop_frac": 0.5}, 0, 50.0, 200.0)
    assert fit.outlier.sum() > 100 and v["verdict"] != "ok" and true_p99 > 1.0


def test_detections_are_reported():
    fit, _, _ = _run(CASES["step_1ms"], 0)
    assert fit.n_jumps == 1 and fit.quality["steps"][0]["size_ms"] == pytest.approx(1.0, abs=0.15)
    assert fit.quality["step_threshold_ms"] == pytest.approx(0.5)          # the stated detection limit
    fit, _, _ = _run(CASES["early_30ms"], 0)
    assert fit.quality["outliers_early"] == 100                          # early stamps caught (two-sided)
    fit, _, _ = _run(CASES["late_30ms"], 0)
    assert fit.quality["outliers_late"] >= 95
    fit, _, _ = _run(CASES["congestion"], 1)
    assert fit.quality["congestion"] and fit.n_jumps == 0
    fit, _, v = _run(CASES["noise_0.5ms"], 0)
    assert fit.quality["stamp_noise_ms"] == pytest.approx(0.5, rel=0.3) and v["verdict"] == "degraded"
    _, _, v = _run(CASES["noise_2ms"], 0)
    assert v["verdict"] == "failed"
    fit, _, _ = _run(CASES["drift_ramp_20ppm"], 0)
    assert max(sg["pieces"] for sg in fit.segments) > 1                  # the drift was allowed to vary


def _stair_pair(floor_b_ms: float, seed: int, dur_s: float = 160.0, sessions: int = 3, shared: bool = True):
    """The default flights' geometry: a 50 Hz stream A (ESC) and a 10 Hz stream B (battery) sample one current
    that changes in steps on the flight computer's 20 Hz control tick (the simulator's duty update, on its
    100 Hz grid), each on its own drawn clock; B's true link floor is ``floor_b_ms`` while 3 ms is declared for
    both. The drifts come from the clock fits, as in ``cross_check``. ``shared=False``: B samples a current of
    its own (same statistics, drawn independently): the pair carries no common event."""
    rng = np.random.default_rng(seed)
    p = AlignParams()
    a, b, drift = {}, {}, {}
    for si in range(sessions):
        grid = np.arange(0, dur_s + 1, 0.01)
        ticks = np.cumsum(rng.normal(0, 2.0, len(grid) // 5 + 1)) + rng.normal(0, 7.0, len(grid) // 5 + 1)
        current = np.repeat(ticks, 5)[: len(grid)] + 160.0
        series, d = [], []
        for rate, faults, noise in ((50.0, {}, 1.0), (10.0, {"latency_floor_ms": floor_b_ms}, 0.3)):
            if rate == 10.0 and not shared:             # drawn only here: the shared pairs' draws are unchanged
                other = np.cumsum(rng.normal(0, 2.0, len(ticks))) + rng.normal(0, 7.0, len(ticks))
                current = np.repeat(other, 5)[: len(grid)] + 160.0
            s = sample_instants(0, int(dur_s * NS), rate, SPEC.draw(rng), rng, ClockFaults.from_dict(faults),
                                np.random.default_rng(seed + 7 + si))
            fit = fit_clock(s.publish_time_ns, s.log_time_ns, p, floor_ns=DECLARED_FLOOR_NS)
            series.append((fit.t_hat_ns, np.interp(s.t_true_ns / NS, grid, current) + rng.normal(0, noise, len(s.t_true_ns))))
            d.append(abs(fit.segments[0]["drift_ppm"]))
        a[str(si)], b[str(si)] = series
        drift[str(si)] = tuple(d)
    return relative_latency(a, b, p, drift_ppm=drift, event_period_ms=50.0)


@pytest.mark.parametrize("seed", range(6))
def test_cross_check_never_flags_a_right_floor(seed):
    r = _stair_pair(3.0, seed)
    assert not r["disagreement"] and abs(r["relative_latency_ms"]) < r["resolution_ms"]
    # the bias of a session whose sampling phases stay put is counted (not only the chunks' scatter)
    assert r["se_phase_ms"] > 5.0 and r["resolution_ms"] > 15.0


@pytest.mark.parametrize("seed", range(3))
def test_cross_check_finds_a_large_floor_error(seed):
    r = _stair_pair(103.0, seed)                     # 100 ms above the declared floor, default geometry
    assert r["disagreement"]
    assert r["relative_latency_ms"] == pytest.approx(100.0, abs=r["resolution_ms"])


@pytest.mark.parametrize("seed", range(2))
def test_floor_error_of_7ms_on_default_flights_is_flagged(seed):
    """160 s flights: the increment cross-correlation of ESC~battery cannot resolve 7 ms (the bias of fixed
    sampling phases against the 20 Hz tick, ~23 ms), the tick check can: the FC's command log is stamped at the
    tick, the ESC's samples must stay on their side of it and the battery on the ESC's line inside it."""
    from tests.test_align_tick import _check

    assert not _stair_pair(10.0, seed)["disagreement"]            # the cross-correlation alone: still silent
    checks, reports = _check(seed, {"battery": 10.0})
    assert checks["battery~command"]["disagreement"]
    assert reports["battery"]["verdict"] in ("degraded", "failed")


@pytest.mark.parametrize("seed", range(3))
def test_long_flight_resolves_a_7ms_floor_error(seed):
    """One hour: the clocks' drift slides the sampling phases over whole cycles of the tick pattern, the chunk
    lags are regressed on the phase harmonics, and a 7 ms floor error is found (within 1.5 ms) and flagged;
    the clean pair is not."""
    clean, wrong = _stair_pair(3.0, seed, 3600.0, 1), _stair_pair(10.0, seed, 3600.0, 1)
    assert clean["phase_model"] == wrong["phase_model"] == "harmonic"
    assert not clean["disagreement"] and abs(clean["relative_latency_ms"]) < clean["resolution_ms"]
    assert wrong["disagreement"] and wrong["relative_latency_ms"] == pytest.approx(7.0, abs=1.5)
    assert wrong["resolution_ms"] < 5.0


def test_cross_check_on_frames_states_how_far_each_floor_was_checked():
    """``cross_check`` on aligned frames (ESC with six motors, battery, a stream without partner): the tick
    period comes from the command stream, the sweeps from the clock fits, and the campaign verdict says to
    how many ms each stream's declared floor was verified (None: nothing to check it against)."""
    import pandas as pd

    from pipeline.prep.align import align_stream, campaign_verdict, cross_check

    rng = np.random.default_rng(5)
    p = AlignParams(latency_floor_ms={"default": 3.0, "command": 0.05})
    grid = np.arange(0, 161, 0.01)
    ticks = np.cumsum(rng.normal(0, 2.0, len(grid) // 5 + 1)) + rng.normal(0, 7.0, len(grid) // 5 + 1)
    frames = {}
    for name, rate, motors in (("esc", 50.0, 6), ("battery", 10.0, 0), ("ambient", 5.0, 0), ("command", 20.0, 6)):
        # the FC logs its commands at the tick that applies them (its clock, phase 0), as the simulator does
        s = sample_instants(0, 160 * NS, rate, FC_CLOCK if name == "command" else SPEC.draw(rng), rng,
                            phase_frac=0.0 if name == "command" else None)
        parts = []
        for m in range(max(motors, 1)):
            step = ticks[np.minimum(s.t_true_ns // (NS // 20), len(ticks) - 1)] + 160.0     # steps at the tick
            v = step / max(motors, 1) + rng.normal(0, 0.3, len(s.t_true_ns))
            df = pd.DataFrame({"t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns, "session": "f",
                               "esc_input_current_a" if name == "esc" else "battery_current_a": v})
            if motors:
                df["motor"] = m
            parts.append(df)
        frames[name] = pd.concat(parts, ignore_index=True)
    aligned, reports = {}, {}
    for name, df in frames.items():
        aligned[name], reports[name] = align_stream(df, name, p)
    checks = cross_check(aligned, reports, p)
    res = checks["esc~battery"]
    assert res["event_period_ms"] == pytest.approx(50.0, abs=0.01)        # the FC's tick, from its commands
    assert 0.0 <= res["phase_cover"]["f"] < 0.2                           # 160 s: the phases barely slide
    assert not res["disagreement"]
    v = campaign_verdict(reports)
    for s in ("esc", "battery"):               # the finest check that verified it: the tick check's or this one's
        tick = checks[f"{s}~command"]
        assert not tick["disagreement"]
        assert v["floor_checked_to_ms"][s] == min(res["resolution_ms"], tick["resolution_ms"])
    assert v["floor_checked_to_ms"]["battery"] < res["resolution_ms"]     # pure steps: the cliff pins the battery
    assert v["floor_checked_to_ms"]["ambient"] is None and v["verdict"] == "ok"


def test_verdict_file_gates_labels_and_shows_in_campaign_list(tmp_path):
    from pipeline.cli import campaign_status
    from pipeline.prep.prepare import alignment_verdict

    reports = {"baro": {"verdict": "ok", "alignment_bound_p99_ms": 0.3},
               "esc": {"verdict": "failed", "alignment_bound_p99_ms": 5.0, "verdict_reasons": ["bound"]}}
    v = alignment_verdict(reports, AlignParams(), "x")
    assert v["verdict"] == "failed" and v["labels_allowed"] is False
    assert alignment_verdict(reports, AlignParams(label_if_failed=True), "x")["labels_allowed"] is True
    folder = tmp_path / "data" / "interim" / "x" / "prepare"
    folder.mkdir(parents=True)
    (folder / "alignment_verdict.json").write_text(json.dumps(v))
    row = campaign_status(tmp_path, "x", {"kind": "flight", "raw": "data/raw/x"})
    assert row["alignment"] == "failed"


def test_a_campaign_with_nothing_to_check_is_unchecked_labeled_and_listed_as_such(tmp_path):
    """Streams without a sender clock (a stand or DataFlash log: one logger clock) are `unchecked`, not `ok`: the
    campaign says so in alignment_verdict.json and `haarn campaign list`, the label gate lets it through (only
    `failed` stops labels), and the fusion summary does not count it as flagged."""
    from pipeline.cli import campaign_status
    from pipeline.prep.prepare import alignment_verdict
    from pipeline.reports.fusion_summary import summarise

    p = AlignParams()
    rep = {"stand": {"method": ["none"], "bound_p99_ms": None, "n": 12}}
    rep["stand"].update(stream_verdict(rep["stand"], p))
    v = alignment_verdict(rep, p, "x")
    assert v["verdict"] == "unchecked" and v["labels_allowed"] is True and v["messages"] == {}
    assert alignment_verdict({}, p, "x")["verdict"] == "unchecked"         # a campaign without streams
    folder = tmp_path / "data" / "interim" / "x" / "prepare"
    folder.mkdir(parents=True)
    (folder / "alignment_verdict.json").write_text(json.dumps(v))
    row = campaign_status(tmp_path, "x", {"kind": "chamber", "raw": "data/raw/x"})
    assert row["alignment"] == "unchecked" and row["alignment_streams"] == 1      # "no stream with a sender clock"
    (folder / "alignment_verdict.json").write_text(json.dumps(alignment_verdict({}, p, "x")))
    row = campaign_status(tmp_path, "x", {"kind": "flight", "raw": "data/raw/x"})
    assert row["alignment"] == "unchecked" and row["alignment_streams"] == 0      # "no streams"
    s = summarise({"x": {"alignment_verdict": "unchecked"}, "y": {"alignment_verdict": "degraded"}})
    assert s["overall"]["campaigns_alignment_flagged"] == ["y"]


def test_misspelt_align_key_is_rejected():
    from pipeline.prep.prepare import PrepareError, merged_params

    with pytest.raises(PrepareError, match="jmp_min_ms"):
        merged_params({"align": {"jmp_min_ms": 1.0}, "campaigns": {"x": {"kind": "flight"}}}, "x")
    assert merged_params({"align": {"jump_min_ms": 1.0, "rate_hz": 20.0}}, "x")[0].jump_min_ms == 1.0


def test_sim_clock_faults_do_what_they_say():
    c = SPEC.draw(np.random.default_rng(4))

    def draw(faults=None):
        return sample_instants(0, 100 * NS, 50.0, c, np.random.default_rng(8),
                               ClockFaults.from_dict(faults) if faults is not None else None,
                               np.random.default_rng(9))

    base = draw()
    none = draw({})                                                   # no faults: the default path, unchanged
    assert np.array_equal(base.publish_time_ns, none.publish_time_ns)
    assert np.array_equal(base.log_time_ns, none.log_time_ns)
    step = draw({"steps_ms": [[40, 3.0]]})
    d = (step.publish_time_ns - base.publish_time_ns) / 1e6
    t_s = base.t_true_ns / NS
    assert np.allclose(d[t_s >= 40], 3.0) and np.allclose(d[t_s < 40], 0.0)
    floor = draw({"latency_floor_ms": 10.0})
    assert (floor.log_time_ns - floor.t_true_ns).min() >= 10_000_000 > (base.log_time_ns - base.t_true_ns).min()
    drop = draw({"drop_frac": 0.5})
    assert 0.4 < len(drop.t_true_ns) / len(base.t_true_ns) < 0.6
    out = draw({"early_outliers": 20})
    assert int(np.sum(np.abs(out.publish_time_ns - base.publish_time_ns) == 30_000_000)) == 20
    noisy = draw({"stamp_noise_ms": 0.5})
    assert np.std((noisy.publish_time_ns - base.publish_time_ns) / 1e6) == pytest.approx(0.5, rel=0.1)
    with pytest.raises(ValueError, match="stamp_nois"):
        ClockFaults.from_dict({"stamp_nois_ms": 0.5})


def test_clean_flight_hour_has_no_false_cross_check_flag():
    """The benchmark's clean flight hour (``bench/bench_align.py``, seed 0: one 3600 s session, every stream at
    its declared floor). Its baro~GPS pair carries no usable peak (correlation 0.02: the altitude's increments
    barely rise above the GPS noise), the chunks' lags spread over the whole ±120 ms search; the harmonic model
    once flagged it at 19.0 ms (resolution 18.3 ms) and failed both clean streams. Now a harmonic lag counts
    only when the chunks carry a peak (lag scatter about the model ≤ P/√12): every stream is ``ok``, and the
    ESC~battery pair, which does carry one, passes that test."""
    from bench.bench_align import flight_hour
    from pipeline.prep.align import align_stream, cross_check

    p = AlignParams(latency_floor_ms={"default": 3.0, "command": 0.05})
    aligned, reports = {}, {}
    for name, df in flight_hour(0).items():
        aligned[name], reports[name] = align_stream(df, name, p)
    checks = cross_check(aligned, reports, p)
    bg, eb = checks["baro~gps"], checks["esc~battery"]
    assert bg["phase_model"] == eb["phase_model"] == "harmonic"
    assert {name: r["verdict"] for name, r in reports.items()} == {name: "ok" for name in reports}
    assert not bg["disagreement"] and not eb["disagreement"]
    assert bg["lag_scatter_ms"] > 3 * bg["lag_scatter_max_ms"]          # spread by noise (uniform: 69 ms)
    assert eb["lag_scatter_ms"] < bg["lag_scatter_max_ms"]              # a real peak, moved by the phase bias


@pytest.mark.parametrize("seed", range(2))
def test_hour_without_a_common_event_carries_no_peak(seed):
    """One hour, B sampling a current of its own: the chunks' lags are placed by noise over the whole search
    (their scatter about the harmonic model ~4-7× P/√12), so the lag never counts, whatever its size."""
    r = _stair_pair(3.0, seed, 3600.0, 1, shared=False)
    assert r["phase_model"] == "harmonic" and abs(r["correlation"]) < 0.05
    assert r["lag_scatter_ms"] > 3 * r["lag_scatter_max_ms"] and not r["disagreement"]


@pytest.mark.parametrize("seed", [65, 122])
def test_congestion_at_the_end_of_a_10hz_stream_does_not_crash(seed):
    """A reviewer's seeds: a congestion run found past the last grid-clean message raised IndexError in
    ``_fault_spans`` (an uncaught crash of the prepare stage); now the run is empty and the fit completes."""
    fit, true_p99, v = _run(CASES["congestion"], seed, 10.0, 600.0)
    assert v["verdict"] in ("ok", "degraded", "failed")
    assert not (v["verdict"] == "ok" and true_p99 > 1.0), (true_p99, v)


# ------------------------------------------------------------------------------------------------------------
# The independent review's silent classes (docs/alignment.md, "Independent review"): its matrix drew the faults
# with their own RNG (7000 + seed) on the same clocks; each case below was silent there (verdict ok, true p99
# > 1 ms) on the seed given, alone and combined. Now each is aligned (true p99 <= 1 ms) or flagged.
def _run_review(faults: dict, seed: int, rate: float, dur_s: float):
    return _run(faults, seed, rate, dur_s, fault_seed_base=7000)


REVIEW_SILENT = {
    # a stamp early by a whole number of periods lands on the grid: it collides with its neighbour's slot
    "early_20ms_x400@50Hz": ({"early_outliers": 400, "outlier_ms": 20.0}, 0, 50.0, 300.0),
    "early_20ms_x400@100Hz": ({"early_outliers": 400, "outlier_ms": 20.0}, 0, 100.0, 180.0),
    "early_100ms_x100@10Hz": ({"early_outliers": 100, "outlier_ms": 100.0}, 0, 10.0, 600.0),
    "early_30ms_x300_drop30@100Hz": ({"early_outliers": 300, "outlier_ms": 30.0, "drop_frac": 0.3}, 0, 100.0, 180.0),
    # late by whole periods: steps of +-10 ms were invented around them
    "late_20ms_x100@50Hz": ({"late_outliers": 100, "outlier_ms": 20.0}, 7, 50.0, 300.0),
    "late_30ms_x100@100Hz": ({"late_outliers": 100, "outlier_ms": 30.0}, 0, 100.0, 180.0),
    # below the old outlier_min_ms = 2 ms
    "early_1.5ms_x400@50Hz": ({"early_outliers": 400, "outlier_ms": 1.5}, 0, 50.0, 300.0),
    "early_1.5ms_x100@10Hz": ({"early_outliers": 100, "outlier_ms": 1.5}, 0, 10.0, 600.0),
    # steps invented inside congestion bursts; long 1-4 ms congestion that the spread test misses
    "congestion_5x30s@50Hz": ({"congestion_bursts": 5, "congestion_s": 30.0}, 7, 50.0, 300.0),
    "congestion_2x60s_1-4@20Hz": ({"congestion_bursts": 2, "congestion_s": 60.0, "congestion_ms": [1.0, 4.0]}, 0,
                                  20.0, 1800.0),
    "congestion_2x60s_1-4@5Hz": ({"congestion_bursts": 2, "congestion_s": 60.0, "congestion_ms": [1.0, 4.0]}, 0,
                                 5.0, 900.0),
    # a step inside a congestion burst the latencies found late
    "step2_in_congestion@50Hz": ({"steps_ms": [[207.20459928630584, 2.0]], "congestion_bursts": 5,
                                  "congestion_s": 20.0}, 10, 50.0, 300.0),
    "step2_in_congestion@100Hz": ({"steps_ms": [[107.85088786067902, 2.0]], "congestion_bursts": 5,
                                   "congestion_s": 20.0}, 11, 100.0, 180.0),
    "all_combined@100Hz": ({"steps_ms": [[41.404826466428275, 2.0], [108.65025047559512, -1.0]],
                            "stamp_noise_ms": 0.15, "drift_ramp_ppm": 25, "congestion_bursts": 3,
                            "early_outliers": 60, "late_outliers": 60, "drop_frac": 0.25}, 7, 100.0, 180.0),
    # the classes combined with each other (not in the review's matrix)
    "whole_period_and_1.5ms_early@50Hz": ({"early_outliers": 400, "outlier_ms": 20.0, "steps_ms": [[150, 1.5]],
                                           "congestion_bursts": 3, "congestion_s": 20.0, "drop_frac": 0.1}, 0,
                                          50.0, 300.0),
    "long_congestion_and_early@20Hz": ({"congestion_bursts": 2, "congestion_s": 60.0, "congestion_ms": [1.0, 4.0],
                                        "early_outliers": 400, "outlier_ms": 50.0, "steps_ms": [[700, 2.0]]}, 1,
                                       20.0, 1800.0),
}


@pytest.mark.parametrize("case", sorted(REVIEW_SILENT))
def test_review_silent_classes_are_aligned_or_flagged(case):
    faults, seed, rate, dur = REVIEW_SILENT[case]
    fit, true_p99, v = _run_review(faults, seed, rate, dur)
    assert not (v["verdict"] == "ok" and true_p99 > 1.0), \
        f"{case}: ok with true p99 {true_p99:.3f} ms (bound {v['alignment_bound_p99_ms']:.3f})"
    if v["verdict"] == "ok":
        assert v["alignment_bound_p99_ms"] >= true_p99


def test_whole_period_early_stamps_are_caught_by_the_sampling_order():
    """400 stamps 20 ms early at 50 Hz (one period): each lands on the grid, on its predecessor's slot; the
    order check (a FIFO link keeps the sampling order) catches every one of them, re-stamps it on its slot, and
    invents none; the stream is aligned (before: 0 caught, true p99 20 ms, verdict ok)."""
    from pipeline.sim.clocks import sensor_clock_ns

    rng = np.random.default_rng(0)
    clock = SPEC.draw(rng)
    s = sample_instants(0, 300 * NS, 50.0, clock, rng, ClockFaults.from_dict({"early_outliers": 400,
                                                                             "outlier_ms": 20.0}),
                        np.random.default_rng(7000))
    early = sensor_clock_ns(s.t_true_ns, clock, 0) - s.publish_time_ns == 20_000_000
    fit = fit_clock(s.publish_time_ns, s.log_time_ns, AlignParams(), floor_ns=DECLARED_FLOOR_NS)
    caught = fit.outlier | fit.restamped
    # 389 / 400: an early stamp right after another one takes the slot that one left free and passes (stated)
    assert early.sum() == 400 and (caught & early).sum() >= 380 and not (caught & ~early).any()
    assert np.percentile(np.abs(fit.t_hat_ns - s.t_true_ns) / 1e6, 99) < 1.0


def test_latency_tail_beyond_the_jitter_bounds_its_messages():
    """A stream without a grid (irregular sender) with 3 % of its stamps 30 ms early: nothing marks them one by
    one (a latency spike looks the same), but more than 1 % of the messages lie above λ·(ln n + 2) + 3σ, where the
    link's jitter puts fewer than one; they are bounded by their height, and the stream is not ok. The same
    stream without them: ok, its spikes (0.3 %) leave the bound alone."""
    p = AlignParams()
    out = {}
    for frac in (0.0, 0.03):
        rng = np.random.default_rng(11)
        n = 20000
        x = np.cumsum(rng.uniform(5e6, 35e6, n)).astype(np.int64)            # irregular: no grid
        lat = 3e6 + rng.exponential(1.5e6, n) + (rng.random(n) < 0.003) * 30e6
        tl = np.maximum.accumulate((x + lat).astype(np.int64))
        ts = x.copy()
        bad = rng.random(n) < frac
        ts[bad] -= 30_000_000
        fit = fit_clock(ts, tl, p, floor_ns=3_000_000)
        true_p99 = float(np.percentile(np.abs(fit.t_hat_ns - x) / 1e6, 99))
        out[frac] = (fit.quality, true_p99)
    clean, early = out[0.0], out[0.03]
    assert clean[0]["stamp_grid_sigma_ms"] is None and clean[0]["bound_p99_ms"] < 1.0 and clean[1] < 1.0
    assert clean[0]["tail_unexplained"] < 0.01 * 20000
    assert early[1] > 1.0 and early[0]["bound_p99_ms"] > 3.0                 # failed, truthfully


def _spiky_grid_stream(rate: float, dur_s: float, spikes: int, spike_ms: tuple, seed: int, early: int = 0,
                       drop: float = 0.0):
    """A sender on a clean grid (default clocks of params.yaml: 0.2 ms sample jitter, λ 1.5 ms) whose link has
    exactly ``spikes`` latency spikes of ``U(*spike_ms)`` ms; ``early`` stamps a whole period early next to a lost
    packet (``drop``: that fraction of the other messages lost). Returns (publish, log, true instants)."""
    rng = np.random.default_rng(seed)
    c = ClockSpec(offset_ms=40, drift_ppm=40, jitter_us=200, latency_ms=3, latency_jitter_ms=1.5, spike_prob=0.0,
                  spike_ms=30).draw(rng)
    s = sample_instants(0, int(dur_s * NS), rate, c, rng)
    n = len(s.t_true_ns)
    lat = 3e6 + rng.exponential(1.5e6, n)
    lat[rng.choice(n, spikes, replace=False)] += rng.uniform(*spike_ms, spikes) * 1e6
    ts = s.publish_time_ns.copy()
    keep = rng.random(n) >= drop
    if early:
        idx = rng.choice(np.arange(5, n - 5), early, replace=False)
        ts[idx] -= int(round(1e9 / rate))              # a whole period early ...
        keep[idx - 1] = False                          # ... where the packet before it was lost: on the grid
        keep[idx] = True
    tl = np.maximum.accumulate((s.t_true_ns + lat).astype(np.int64))
    return ts[keep], tl[keep], s.t_true_ns[keep]


# The 16x flight_4000m campaign (48 flights) was `failed`: flight_025's ambient (5 Hz, 774 messages, clean) had 8
# latency spikes (0.3 % spikes, binomial: 1.03 % of its messages) above the tail threshold, each bounded by its
# height, and the p99 bound landed on them: 4.87 ms (true p99 0.008 ms). A short channel on a checked grid whose
# tail residuals are shorter than one period: the grid vouches for their stamps, the bound stays the inliers'.
@pytest.mark.parametrize("rate,dur,spikes,seed", [(5.0, 150.0, 8, 0), (10.0, 150.0, 17, 1), (5.0, 150.0, 12, 2)])
def test_spikes_over_one_percent_of_a_short_grid_stream_do_not_fail_it(rate, dur, spikes, seed):
    ts, tl, tt = _spiky_grid_stream(rate, dur, spikes, (15.0, 45.0), seed)
    p = AlignParams()
    fit = fit_clock(ts, tl, p, floor_ns=DECLARED_FLOOR_NS)
    true_p99 = float(np.percentile(np.abs(fit.t_hat_ns - tt) / 1e6, 99))
    v = stream_verdict({"bound_p99_ms": fit.quality["bound_p99_ms"], "n": len(ts),
                        "ambiguous": len(fit.quality["ambiguous"])}, p)
    assert spikes > 0.01 * len(ts)                                   # more than 1 % of the messages: the old p99
    assert v["verdict"] == "ok", (v, fit.quality["tail_unexplained"])
    assert true_p99 <= fit.quality["bound_p99_ms"] <= 1.0
    assert fit.quality["tail_on_grid"] >= spikes - 1


def test_a_tail_of_whole_period_early_stamps_on_a_grid_still_bounds_its_messages():
    """The grid vouches only below one period: stamps a whole period early next to a lost packet pass the grid and
    the sampling order, read as latency of ≥ one period, and keep their height as their bound (2 % of a 50 Hz
    stream: not ok, truthfully)."""
    ts, tl, tt = _spiky_grid_stream(50.0, 120.0, 15, (15.0, 45.0), 3, early=120, drop=0.02)
    p = AlignParams()
    fit = fit_clock(ts, tl, p, floor_ns=DECLARED_FLOOR_NS)
    true_p99 = float(np.percentile(np.abs(fit.t_hat_ns - tt) / 1e6, 99))
    v = stream_verdict({"bound_p99_ms": fit.quality["bound_p99_ms"], "n": len(ts),
                        "ambiguous": len(fit.quality["ambiguous"])}, p)
    assert not (v["verdict"] == "ok" and true_p99 > 1.0), (true_p99, v)
    assert fit.quality["tail_unexplained"] >= 100                 # the 120 whole-period stamps keep the tail bound
    assert true_p99 > 1.0 and fit.quality["bound_p99_ms"] >= true_p99 and v["verdict"] == "failed"


def test_stamps_that_cannot_be_checked_to_the_goal_are_not_ok():
    """A short channel (fewer messages than the grid check needs) or a jittery grid: a corrupt stamp of a few ms
    would pass every check, so the channel says so (an ambiguous entry: verdict at best degraded) and states
    its check floor (``stamp_check_ms``); a clean 50 Hz grid is checked to 1 ms."""
    p = AlignParams()
    rng = np.random.default_rng(2)
    clock = SPEC.draw(rng)
    s = sample_instants(0, int(12 * NS), 10.0, clock, rng)                       # 120 messages
    fit = fit_clock(s.publish_time_ns, s.log_time_ns, p, floor_ns=DECLARED_FLOOR_NS)
    assert fit.quality["stamp_grid_sigma_ms"] is None
    assert any("not checked" in a.get("why", "") for a in fit.quality["ambiguous"])
    v = stream_verdict({"bound_p99_ms": fit.quality["bound_p99_ms"], "n": 120,
                        "ambiguous": len(fit.quality["ambiguous"])}, p)
    assert v["verdict"] != "ok"
    fit, true_p99, v = _run({}, 0)
    assert fit.quality["stamp_check_ms"] == pytest.approx(1.0, abs=0.1) and v["verdict"] == "ok"


# Review 14b: narrow congestion bursts taller than a quarter sample period (on the simulator's default clocks
# and the align params of params.yaml) were taken as two opposite clock steps with no flag: ok with true p99
# 1.35-10.6 ms (32/32 runs). Each burst edge is a latency level change the stamp grid does not confirm.
def _default_clock_run(faults: dict, seed: int, rate: float, dur_s: float):
    import pandas as pd
    import yaml

    from pipeline.prep.align import align_stream

    params = yaml.safe_load(open("params.yaml", encoding="utf-8"))
    ap = AlignParams.from_dict(params["align"])
    spec = ClockSpec.from_dict(params["simulation"]["clocks"])
    rng = np.random.default_rng(9100 + seed)
    clock = spec.draw(rng)
    t0 = 10**18
    s = sample_instants(t0, t0 + int(dur_s * NS), rate, clock, rng, ClockFaults.from_dict(faults),
                        np.random.default_rng(seed + 5))
    df = pd.DataFrame({"session": "s", "t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns,
                       "row": np.arange(len(s.log_time_ns))})
    out, rep = align_stream(df, "baro", ap)
    t_hat = np.empty(len(out), np.int64)
    t_hat[out["row"].to_numpy()] = out["t_ns"].to_numpy()
    return float(np.percentile(np.abs(t_hat - s.t_true_ns) / 1e6, 99)), rep


@pytest.mark.parametrize("rate,dur,bursts,burst_s,lo,hi,seed", [
    (200.0, 120.0, 1, 30.0, 1.3, 2.0, 0), (200.0, 300.0, 2, 40.0, 1.5, 2.2, 1),
    (100.0, 300.0, 2, 40.0, 2.6, 3.2, 2), (50.0, 400.0, 2, 60.0, 5.2, 6.0, 0)])
def test_narrow_congestion_taller_than_a_quarter_period_is_not_silent(rate, dur, bursts, burst_s, lo, hi, seed):
    true_p99, rep = _default_clock_run({"congestion_bursts": bursts, "congestion_s": burst_s,
                                        "congestion_ms": [lo, hi]}, seed, rate, dur)
    assert true_p99 > 1.0            # the case is a real fault (not aligned away)
    assert rep["verdict"] != "ok", f"ok with true p99 {true_p99:.2f} ms, bound {rep['alignment_bound_p99_ms']}"
    ch = next(iter(rep["channels"].values()))
    assert any("rises and falls back" in (a.get("why") or "") for a in ch["ambiguous"])
    assert rep["alignment_bound_p99_ms"] >= true_p99


# Review 14b: 3 % of the stamps early by 1.0-1.19 ms (between the 1 ms goal and the grid test's threshold
# max(grid_outlier_min_ms, k·σ_grid) ≈ 1.19 ms) passed every check: ok with true p99 1.12-1.18 ms (39/40 runs).
@pytest.mark.parametrize("rate,dur,seed", [(50.0, 400.0, 0), (10.0, 900.0, 1), (5.0, 1200.0, 2)])
def test_a_population_of_stamps_just_over_the_goal_is_restamped_and_flagged(rate, dur, seed):
    n = int(rate * dur)
    true_p99, rep = _default_clock_run({"early_outliers": 3 * n // 100, "outlier_ms": 1.1}, seed, rate, dur)
    assert not (rep["verdict"] == "ok" and true_p99 > 1.0), f"silent: true p99 {true_p99:.3f} ms"
    ch = next(iter(rep["channels"].values()))
    assert any("pass the grid test" in (a.get("why") or "") for a in ch["ambiguous"]), ch["ambiguous"]
    assert rep["outliers_restamped"] >= 0.5 * (3 * n // 100)     # most of them are caught and re-stamped


# Review 14c: three 1.2 ms clock steps 8 s apart on 5 Hz and 10 Hz streams (40-80 messages between them) merged
# into one change point (the change-point window is 2 × 5 blocks of 25 messages): ok with true p99 up to 1.15 ms
# and the bound blind to it (on the parent commit, sign patterns +++, +-+, ++-, +-- and seeds 0-9: 15 of 40 runs
# silent at 5 Hz, all 40 flagged at 10 Hz, 25 of them with true p99 1.02-1.48 ms). Now the region is cut at message
# level into stretches of constant floor, each cut confirmed by the floors, the lower quartiles and the stamp grid.
@pytest.mark.parametrize("rate,dur", [(5.0, 900.0), (10.0, 600.0)])
@pytest.mark.parametrize("signs", ["+++", "+-+", "+--"])
@pytest.mark.parametrize("seed", [0, 1, 2, 5])
def test_three_steps_8s_apart_at_5_and_10hz_are_found(rate, dur, signs, seed):
    t0 = float(np.random.default_rng(500 + seed).uniform(100, dur - 150))
    steps = [[t0 + 8.0 * i, 1.2 * (1 if c == "+" else -1)] for i, c in enumerate(signs)]
    true_p99, rep = _default_clock_run({"steps_ms": steps}, seed, rate, dur)
    assert not (rep["verdict"] == "ok" and true_p99 > 1.0), \
        f"silent: true p99 {true_p99:.3f} ms, bound {rep['alignment_bound_p99_ms']:.3f}"
    if rep["verdict"] == "ok":
        assert rep["alignment_bound_p99_ms"] >= true_p99
    ch = next(iter(rep["channels"].values()))
    found = [s["size_ms"] for s in ch["steps"]]
    assert len(found) == 3 and all(s is not None for s in found), found          # each step found and fitted
    assert [np.sign(s) for s in found] == [np.sign(s) for _, s in steps]
    assert all(abs(abs(s) - 1.2) < 0.35 for s in found), found
    assert true_p99 < 1.0 and rep["verdict"] == "ok"


def test_merged_step_refinement_invents_nothing_on_a_single_step():
    """A single 1.2 ms step at 5 Hz stays one step (the message-level cut is used only when it finds more)."""
    true_p99, rep = _default_clock_run({"steps_ms": [[400.0, 1.2]]}, 3, 5.0, 900.0)
    ch = next(iter(rep["channels"].values()))
    assert len(ch["steps"]) == 1 and rep["verdict"] == "ok" and true_p99 < 1.0


# Review 14b: congestion for the whole session, every latency U(1, 1.5) ms above the floor: ok with true p99
# 1.24-1.33 ms (39/40 runs silent). Its 1 ms offset is a floor error no single stream can show; its 0.5 ms width
# is seen: the latencies do not pile up at a floor (the Exp + N fit resolves σ ≈ 0.15 ms), and the stamp grid,
# which stamp noise would move with the latencies' low end (z 2.9-16 on 0.1 ms stamp noise), does not move
# (z -2.5 … 1.9). The channel says so (ambiguous: verdict at best degraded). Stamp noise keeps its shift and ok.
CONG_ALWAYS_SMALL = {"congestion_bursts": 1, "congestion_s": 100000.0, "congestion_ms": [1.0, 1.5]}


@pytest.mark.parametrize("rate,dur,seed", [(50.0, 300.0, 0), (10.0, 600.0, 1), (100.0, 180.0, 2), (5.0, 900.0, 3),
                                           (20.0, 1800.0, 4), (50.0, 300.0, 5)])
def test_permanent_small_congestion_is_flagged(rate, dur, seed):
    true_p99, rep = _default_clock_run(CONG_ALWAYS_SMALL, seed, rate, dur)
    assert true_p99 > 1.0                                   # a real fault: no shift can remove its offset
    assert rep["verdict"] != "ok", f"silent: true p99 {true_p99:.3f} ms, bound {rep['alignment_bound_p99_ms']}"
    ch = next(iter(rep["channels"].values()))
    assert ch["floor_sharpness"]["link"] is True
    assert any("do not pile up at a floor" in (a.get("why") or "") for a in ch["ambiguous"])


@pytest.mark.parametrize("rate,dur,seed", [(50.0, 300.0, 0), (10.0, 600.0, 1), (5.0, 900.0, 3)])
def test_stamp_noise_is_not_taken_for_a_link_that_never_reaches_its_floor(rate, dur, seed):
    """0.1 ms stamp noise smooths the low end too, but moves the stamps off their grid with it: kept as stamp noise
    (envelope moved to the noise-free floor), ok, bound ≥ truth; a clean stream has no resolved σ at all."""
    true_p99, rep = _default_clock_run({"stamp_noise_ms": 0.1}, seed, rate, dur)
    ch = next(iter(rep["channels"].values()))
    assert rep["verdict"] == "ok" and rep["alignment_bound_p99_ms"] >= true_p99
    assert ch["floor_sharpness"] is None or ch["floor_sharpness"]["link"] is False
    true_p99, rep = _default_clock_run({}, seed, rate, dur)
    ch = next(iter(rep["channels"].values()))
    assert rep["verdict"] == "ok" and ch["floor_sharpness"] is None


#: Once known silent (strict xfail until 2026-12-24): on short or slow streams the σ ≈ 0.15 ms of the congestion's
#: width is below what the Exp + N fit resolves (5·λ/√n: 0.19 ms at 1,600 messages): measured 9/10 silent at
#: 10 Hz × 160 s (the battery of a default flight), 10/10 at 5 Hz × 300 s. The low-end spacing test
#: (align.low_end_spacing: the lowest residuals do not pile up at a floor; z ~N(0, 1) on clean streams, flagged
#: above 4) sees it; the stamp grid then says the link's (or, where it cannot tell at this length, the channel is
#: "too short to bound the latency floor"): degraded either way (docs/alignment.md, "Short streams").
@pytest.mark.parametrize("rate,dur,seed", [(10.0, 160.0, 0), (10.0, 160.0, 2), (5.0, 300.0, 0), (5.0, 155.0, 1)])
def test_permanent_small_congestion_on_a_short_stream_is_flagged(rate, dur, seed):
    true_p99, rep = _default_clock_run(CONG_ALWAYS_SMALL, seed, rate, dur)
    assert true_p99 > 1.0
    assert rep["verdict"] != "ok", f"silent: true p99 {true_p99:.3f} ms, bound {rep['alignment_bound_p99_ms']}"
    ch = next(iter(rep["channels"].values()))
    assert any("do not pile up at a floor" in (a.get("why") or "") or "too short to bound the latency floor"
               in (a.get("why") or "") for a in ch["ambiguous"]), ch["ambiguous"]


@pytest.mark.parametrize("rate,dur", [(10.0, 160.0), (5.0, 300.0), (5.0, 155.0), (50.0, 160.0)])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_clean_short_streams_bound_their_floor(rate, dur, seed):
    """The default flights' short channels (battery and GPS 10 Hz × 160 s, ambient 5 Hz × 155 s): long enough to
    see the reference congestion (floor_resolution ~400-600 messages at λ 1.5 ms), and their low end piles up at
    the floor: ok, no floor entry."""
    true_p99, rep = _default_clock_run({}, seed, rate, dur)
    ch = next(iter(rep["channels"].values()))
    fc = ch["floor_check"]
    assert rep["verdict"] == "ok" and rep["alignment_bound_p99_ms"] >= true_p99, ch["ambiguous"]
    assert fc is not None and not fc["short"] and not fc["smoothed"] and fc["n_min"] < ch["n"]


@pytest.mark.parametrize("rate,dur,seed", [(2.0, 100.0, 0), (1.0, 180.0, 1), (10.0, 160.0, 2)])
def test_a_stream_too_short_to_bound_its_floor_says_so(rate, dur, seed):
    """Below floor_resolution (here 160-200 messages, or 10 Hz with 90 % of the packets lost) the reference
    congestion (U(a, a + 0.5) ms all session) cannot be told from a clean link: the clean stream is degraded
    and says why, with the length it would need; the same stream with that congestion is not silent either."""
    faults = {"drop_frac": 0.9} if rate == 10.0 else {}
    true_p99, rep = _default_clock_run(faults, seed, rate, dur)
    ch = next(iter(rep["channels"].values()))
    assert ch["floor_check"]["short"] and ch["n"] < ch["floor_check"]["n_min"]
    assert rep["verdict"] != "ok"
    assert any("too short to bound the latency floor" in (a.get("why") or "") for a in ch["ambiguous"])
    true_p99, rep = _default_clock_run({**faults, **CONG_ALWAYS_SMALL}, seed, rate, dur)
    assert not (rep["verdict"] == "ok" and true_p99 > 1.0)


def test_low_end_spacing_is_standard_normal_on_a_clean_link_and_sees_a_link_above_its_floor():
    """The spacing test's null: on floor + Exp(λ) its z is ~N(0, 1) whatever the floor and λ (200 draws of 1,500
    residuals: mean and sd within 0.2 of 0 and 1, no z > 3.5); a latency U(0, 0.5) ms above the floor at λ 1.5 ms
    gives the ratio congestion_ratio predicts (within 3 SE) and z > 3 at 1,500 residuals in ≥ 95 % of the draws;
    a floor that wanders by 0.05 ms over the session (slow, chunked out) leaves z near the null's range."""
    from pipeline.prep.align import congestion_ratio, low_end_spacing

    g = np.random.default_rng(3)
    z0 = np.array([low_end_spacing(5e6 * k + g.exponential(1.5e6 * (1 + k), 1500))["z"] for k in np.r_[0:200] % 3])
    assert abs(z0.mean()) < 0.2 and abs(z0.std() - 1.0) < 0.2 and z0.max() < 3.5
    cong = [low_end_spacing(g.exponential(1.5e6, 1500) + g.uniform(0, 0.5e6, 1500)) for _ in range(100)]
    zc = np.array([c["z"] for c in cong])
    assert (zc > 3.0).mean() >= 0.95
    expected = congestion_ratio(0.5 / 1.5)
    assert abs(np.mean([c["ratio"] for c in cong]) - expected) < 3 * np.std([c["ratio"] for c in cong]) / 10
    wander = [low_end_spacing(0.05e6 * np.sin(np.linspace(0, np.pi, 6000)) + g.exponential(1.5e6, 6000))["z"]
              for _ in range(40)]
    assert np.mean(wander) < 1.0 and max(wander) < 3.5
    assert low_end_spacing(np.arange(100.0)) is None


def test_a_congested_run_spans_its_blocks():
    """Found by the 14c regression scan (silent on the parent too): a 2 ms step at 450 s and 5 bursts of 20 s at
    5 Hz/900 s (default clocks, seed 9). One burst's two ends got split indices one message apart, so its 100
    messages entered the fit; the 8-piece envelope followed them up by ~3 ms: ok, bound 0.31 ms, true p99 2.58 ms.
    A congested run now spans at least its blocks."""
    true_p99, rep = _default_clock_run({"steps_ms": [[450.0, 2.0]], "congestion_bursts": 5, "congestion_s": 20.0},
                                       9, 5.0, 900.0)
    assert not (rep["verdict"] == "ok" and true_p99 > 1.0), f"silent: true p99 {true_p99:.3f} ms"
    ch = next(iter(rep["channels"].values()))
    assert all(c["messages"] >= 50 for c in ch["congestion"]), ch["congestion"]
    assert true_p99 < 1.0
