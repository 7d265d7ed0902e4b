"""The tick check (issue 14): the ESC's and the battery's declared latency floors tested against the flight
computer's own clock, its command log stamped at the tick where each duty takes effect.

Synthetic flights with the default geometry: a 20 Hz control tick (FC clock), a bus current that steps at each
tick and then follows the motors' first-order response (τ 70 ms) inside the interval, an ESC stream (50 Hz, six
motors, 0.4 A noise each) and a battery stream (10 Hz, 0.3 A) on their own drawn clocks, each aligned by
``align_stream`` with the declared floor 3 ms while the simulated floor may differ."""
import numpy as np
import pandas as pd
import pytest

from pipeline.prep.align import AlignParams, align_stream, campaign_verdict, cross_check, tick_check
from pipeline.sim.clocks import FC_CLOCK, ClockFaults, ClockSpec, sample_instants

NS = 1_000_000_000
P = AlignParams(latency_floor_ms={"default": 3.0, "command": 0.05})
SPEC = ClockSpec(offset_ms=40, drift_ppm=40, jitter_us=200, latency_ms=3, latency_jitter_ms=1.5, spike_prob=0.003,
                 spike_ms=30)
TICK_S, TAU_S = 0.05, 0.07


def _current(rng, n_ticks):
    """Per tick: the duty's target current u_j and the response state w_j at the tick (w follows u, τ 70 ms),
    and a continuous part (a smooth wander of the load, slope rms 0.08 A/ms, correlation 0.2 s, on a 1 ms grid).
    Calibrated on the simulator (flight_4000m, bus current at 100 Hz): a 10 ms step across a tick changes it by
    7.4 A rms, one inside an interval by 0.8 A, alike at every position of the interval."""
    u = 160.0 + np.cumsum(rng.normal(0, 0.7, n_ticks)) + rng.normal(0, 2.5, n_ticks)
    w = np.empty(n_ticks)
    w[0] = u[0]
    a = np.exp(-TICK_S / TAU_S)
    for j in range(1, n_ticks):
        w[j] = u[j - 1] + (w[j - 1] - u[j - 1]) * a
    n = int(n_ticks * TICK_S * 1000) + 1
    phi = np.exp(-1e-3 / 0.2)
    kick = rng.normal(0, 0.08 * np.sqrt(1 - phi ** 2), n)
    slope = np.empty(n)
    acc = 0.0
    for i in range(n):
        acc = phi * acc + kick[i]
        slope[i] = acc
    return u, w, np.cumsum(slope)          # A, at 1 ms steps


def _at(t_s, cur):
    u, w, g = cur
    j = np.clip(np.floor(t_s / TICK_S + 1e-12).astype(int), 0, len(u) - 1)
    s = t_s - j * TICK_S
    return u[j] + (u[j] - w[j]) * np.exp(-s / TAU_S) + np.interp(t_s * 1000.0, np.arange(len(g)), g)


def _frames(seed, floor_ms=None, dur_s=160.0, sessions=1, cmd_phase=0.0):
    """Raw frames of ``sessions`` flights; ``floor_ms`` = {stream: true floor} (declared: 3 ms); ``cmd_phase``:
    the fraction of the loop period after the tick at which the commands are stamped (0: at the tick)."""
    rng = np.random.default_rng(seed)
    floor_ms = floor_ms or {}
    parts = {"esc": [], "battery": [], "command": []}
    for si in range(sessions):
        sess = f"flight_{si:03d}"
        cur_model = _current(rng, int(dur_s / TICK_S) + 2)
        for name, rate, motors, noise in (("esc", 50.0, 6, 0.4), ("battery", 10.0, 0, 0.3), ("command", 20.0, 6, 0)):
            faults = ClockFaults.from_dict({"latency_floor_ms": floor_ms[name]} if name in floor_ms else {})
            clock = FC_CLOCK if name == "command" else SPEC.draw(rng)
            s = sample_instants(0, int(dur_s * NS), rate, clock, rng, faults, np.random.default_rng(seed + si),
                                cmd_phase if name == "command" else None)
            cur = _at(s.t_true_ns / NS, cur_model)
            for m in range(max(motors, 1)):
                df = pd.DataFrame({"t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns, "session": sess})
                if name == "command":
                    df["duty"] = 0.5
                else:
                    df["esc_input_current_a" if name == "esc" else "battery_current_a"] = cur / max(motors, 1) + rng.normal(0, noise, len(cur))
                if motors:
                    df["motor"] = m
                parts[name].append(df)
    return {k: pd.concat(v, ignore_index=True) for k, v in parts.items()}


def _check(seed, floor_ms=None, params=P, **kw):
    aligned, reports = {}, {}
    for name, df in _frames(seed, floor_ms, **kw).items():
        aligned[name], reports[name] = align_stream(df, name, params)
    return cross_check(aligned, reports, params), reports


@pytest.mark.parametrize("seed", range(6))
def test_right_floors_are_not_flagged(seed):
    checks, reports = _check(seed)
    esc, bat = checks["esc~command"], checks["battery~command"]
    assert not esc["disagreement"] and esc["consistent_ms"][0] <= 0.0 <= esc["consistent_ms"][1]
    lo, hi = bat["consistent_ms"]
    assert not bat["disagreement"] and abs(bat["relative_latency_ms"]) < bat["resolution_ms"] < 7.0
    step = 2 * P.tick_step_ms                                            # the set is sampled on this grid
    assert lo - step <= bat["relative_latency_ms"] <= hi + step and hi - lo < 8.0
    assert reports["battery"]["verdict"] == reports["esc"]["verdict"] == "ok"
    assert reports["battery"]["floor_checked_to_ms"] < 7.0           # a 7 ms floor error is within reach


@pytest.mark.parametrize("seed", range(6))
def test_battery_floor_7ms_above_declared_is_flagged(seed):
    checks, reports = _check(seed, {"battery": 10.0})
    bat = checks["battery~command"]
    assert bat["disagreement"] and bat["relative_latency_ms"] == pytest.approx(7.0, abs=bat["resolution_ms"] / 2)
    assert not checks["esc~command"]["disagreement"]            # the tick says which floor is wrong
    assert reports["battery"]["verdict"] in ("degraded", "failed")
    assert any("command" in why for why in reports["battery"]["verdict_reasons"])
    assert reports["esc"]["verdict"] == "ok"


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("error", [7.0, -7.0])   # true floor 7 ms above the declared, or declared 7 ms too high
def test_esc_floor_7ms_off_is_flagged(seed, error):
    if error > 0:
        checks, reports = _check(seed, {"esc": 3.0 + error})
    else:
        checks, reports = _check(seed, params=AlignParams(latency_floor_ms={"default": 3.0, "esc": 3.0 - error,
                                                                            "command": 0.05}))
    esc = checks["esc~command"]
    assert esc["disagreement"] and esc["consistent_ms"][0] <= error <= esc["consistent_ms"][1]
    assert reports["esc"]["verdict"] in ("degraded", "failed")
    assert campaign_verdict(reports)["verdict"] != "ok"


def test_campaign_of_three_flights_resolves_better():
    """Three sessions pool: the model error shrinks by √3, the battery's resolution with it."""
    one, _ = _check(11)
    three, _ = _check(11, sessions=3)
    assert three["battery~command"]["resolution_ms"] < one["battery~command"]["resolution_ms"]
    assert not three["battery~command"]["disagreement"]
    wrong, _ = _check(11, {"battery": 10.0}, sessions=3)
    assert wrong["battery~command"]["disagreement"]


def test_no_ticks_no_check():
    """Without a command stream stamped on the ticks there is nothing to check against (no result, no flag)."""
    frames = _frames(3)
    aligned = {k: align_stream(v, k, P)[0] for k, v in frames.items() if k != "command"}
    assert tick_check(aligned, {}, P) == {}


def test_command_stamps_sit_on_the_loop_ticks():
    """The simulator's command log is stamped at the tick that applies the command (phase 0 of the loop)."""
    s = sample_instants(0, 10 * NS, 20.0, FC_CLOCK, np.random.default_rng(0), phase_frac=0.0)
    assert np.array_equal(s.t_true_ns, np.arange(len(s.t_true_ns)) * (NS // 20))
    assert np.array_equal(s.publish_time_ns, s.t_true_ns)


def test_commands_at_a_fixed_loop_phase_name_the_setting_that_turns_the_check_off():
    """A logger that stamps its commands at the end of the loop (+17 ms after the tick that applies them) makes
    the tick check misread the offset as floor errors: the disagreement must say which setting turns it off and
    which stream it used; with the setting off there is no tick check and nothing is flagged by it."""
    from pipeline.prep.align import TICK_CHECK_SETTING
    from pipeline.prep.filters import FilterParams
    from pipeline.prep.prepare import clean_and_align

    checks, reports = _check(4, cmd_phase=0.34)
    flagged = [s for s in ("esc", "battery") if checks.get(f"{s}~command", {}).get("disagreement")]
    assert flagged                                              # misread as a floor error ...
    for s in flagged:                                           # ... and the message says what to do about it
        why = " ".join(reports[s]["verdict_reasons"])
        assert TICK_CHECK_SETTING in why and "'command'" in why and s in why
    off = AlignParams(latency_floor_ms={"default": 3.0, "command": 0.05}, tick_check=False)
    checks, reports = _check(4, params=off, cmd_phase=0.34)
    assert not any(k.endswith("~command") for k in checks)
    assert reports["esc"]["verdict"] == reports["battery"]["verdict"] == "ok"
    # through the prepare stage, the reason names the campaign's params section and the command log's file
    _, _, rep = clean_and_align(_frames(4, cmd_phase=0.34), "flight_x", P, FilterParams())
    why = " ".join(r for s in flagged for r in rep[s]["verdict_reasons"])
    assert "campaigns.flight_x.align" in why and "data/interim/flight_x/streams/command.parquet" in why
