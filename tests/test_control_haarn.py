"""Guard of the HAARN controller and the controllers' closed-loop behaviour (short runs, stand-in models)."""
import itertools

import numpy as np
import pandas as pd
import pytest

from pipeline.closedloop import harness as S
from pipeline.control import Observation
from pipeline.control.autopilot import AutopilotController
from pipeline.control.capacity import CapacityRule
from pipeline.control.haarn import GuardConfig, HaarnController, RotorSpeedMap, TrainingRange
from pipeline.control.lookup import LookupTableController
from pipeline.control.oracle import OracleController
from pipeline.control.pid import PidController
from pipeline.physics import atmosphere, plant
from pipeline.physics.params import PlantParams

P = PlantParams()
T_MISSION = 50 * 9.80665 / 6
RANGE = TrainingRange(np.array([-100, -30, 40000, 0, 0, 0, -30.]), np.array([6000, 40, 102000, 100, 100, 6000, 150.]),
                      (1000, 5000), (0, 30), (20, 80))


def physics_standin(x):
    """Test stand-in for HAARN: the best-ETE point of the plant for the mission thrust at the sensed air."""
    x = np.atleast_2d(x)
    rho = atmosphere.air_density(x[:, 2], x[:, 1], x[:, 3])
    op = plant.best_pitch_for_thrust(np.full(len(x), T_MISSION), rho, x[:, 1], x[:, 6], 44.4, P,
                                     pitch_grid_deg=np.arange(0, 30.1, 1.0))
    return np.stack([op.omega_rpm, op.pitch_deg, np.full(len(x), 70.0)], 1)


def obs(**kw):
    base = dict(t_s=1.0, alt_m=4000.0, vz_mps=0.0, pressure_pa=61640.0, baro_temp_c=16.0, amb_temp_c=10.0, rh_pct=40.0,
                omega_rpm=3000.0, esc_input_current_a=50.0, voltage_v=44.4, motor_temp_c=40.0, thrust_demand_n=T_MISSION)
    base.update(kw)
    return Observation(**base)


def ctrl(model=physics_standin, **guard):
    # the clock is injected: the deadline never depends on this machine's load
    return HaarnController("haarn_fp32", model, RANGE, P, 80.0, T_MISSION, GuardConfig(**guard), clock=fake_clock(0.0))


@pytest.mark.parametrize("bad, reason", [
    (dict(amb_temp_c=np.nan), "nonfinite_input"),
    (dict(amb_temp_c=90.0), "input_range"),
    (dict(gps_age_s=10.0), "fusion_degraded"),
    (dict(pressure_pa=55000.0), "fusion_degraded"),
])
def test_guard_falls_back_on_bad_input(bad, reason):
    c = ctrl()
    a = c.actuation(obs(**bad), 0.05)
    assert c.guard.events[reason] == 1 and not c.guard.enabled
    assert a.pitch_deg == P.vehicle.fixed_pitch_deg and a.current_limit_a == 80.0   # pure PID


def fake_clock(step_s):
    """An injected clock: every read advances ``step_s`` (no wall clock in any decision)."""
    ticks = itertools.count()
    return lambda: next(ticks) * step_s


def test_guard_implausible_and_nan_output_and_slow_model():
    c = ctrl(model=lambda x: np.array([[99999.0, 10.0, 50.0]]))
    c.actuation(obs(), 0.05)
    assert dict(c.guard.events) == {"implausible_output": 1}
    c = ctrl(model=lambda x: np.array([[np.nan, 10.0, 50.0]]))
    c.actuation(obs(), 0.05)
    assert dict(c.guard.events) == {"nonfinite_output": 1}
    # a model "taking" 20 ms on the injected clock against a 5 ms deadline: discarded; 4 ms: used
    slow = HaarnController("haarn_fp32", physics_standin, RANGE, P, 80.0, T_MISSION, GuardConfig(deadline_ms=5.0),
                           clock=fake_clock(0.020))
    a = slow.actuation(obs(), 0.05)
    assert dict(slow.guard.events) == {"deadline": 1} and a.pitch_deg == P.vehicle.fixed_pitch_deg
    assert slow.inference_ms == [20.0]
    fast = HaarnController("haarn_fp32", physics_standin, RANGE, P, 80.0, T_MISSION, GuardConfig(deadline_ms=5.0),
                           clock=fake_clock(0.004))
    fast.actuation(obs(), 0.05)
    assert not fast.guard.events and fast.active_ticks == 1


def test_guard_hysteresis_and_stale_esc():
    c = ctrl(recover_s=1.0, stale_ticks=5)
    c.actuation(obs(t_s=0.0, amb_temp_c=np.nan), 0.05)
    assert not c.guard.enabled
    c.actuation(obs(t_s=0.5, esc_input_current_a=50.1), 0.05)
    assert not c.guard.enabled                      # still recovering
    c.actuation(obs(t_s=1.6, esc_input_current_a=50.2), 0.05)
    assert c.guard.enabled and c.active_ticks == 1
    for k in range(7):
        c.actuation(obs(t_s=2 + k * 0.05), 0.05)     # bit-identical ESC telemetry
    assert c.guard.events["stale_input"] == 1


@pytest.mark.parametrize("p_pa, t_c, expected", [
    (61640.0, 16.0, 1.0 / ((61640.0 / (287.058 * 289.15)) / 1.225)),   # 4000 m: ρ/ρ0 = 0.606 → gain 1.649
    (101325.0, 15.0, 1.0 / ((101325.0 / (287.058 * 288.15)) / 1.225)),  # sea level: gain ≈ 1
    (40000.0, 10.0, 2.0),      # ρ/ρ0 = 0.402: clamped at 0.5 → gain 2
    (140000.0, -20.0, 1.0),    # ρ/ρ0 = 1.57 ≥ 1.5: outside ArduPilot's window, compensation not applied
    (20000.0, 15.0, 1.0),      # ρ/ρ0 = 0.197 ≤ 0.3: compensation not applied
])
def test_autopilot_gain_against_hand_computation(p_pa, t_c, expected):
    """g = 1/clamp(ρ/ρ0, 0.5, 1.25) with ρ = p/(R_d T) of dry air from the barometer (hand computation)."""
    ratio = p_pa / (287.058 * (t_c + 273.15)) / 1.225
    g = AutopilotController.compensation_gain(p_pa, t_c)
    assert abs(g - expected) < 2e-3 * expected, (g, expected, ratio)


def test_autopilot_gain_clamps_high_density_and_scales_the_thrust_demand():
    # ρ/ρ0 = 1.35 (dense cold air, inside the 0.3–1.5 window): clamped at 1.25 → gain 0.8
    p = 1.35 * 1.225 * 287.058 * 263.15
    assert abs(AutopilotController.compensation_gain(p, -10.0) - 0.8) < 1e-9
    c = AutopilotController(P, 80.0)
    o = obs()
    a = c.actuation(o, 0.05)
    g = AutopilotController.compensation_gain(o.pressure_pa, o.baro_temp_c)
    assert abs(a.omega_sp_rpm - float(c.map.omega_rpm(T_MISSION * g))) < 1e-9
    assert a.omega_sp_rpm > float(c.map.omega_rpm(T_MISSION)) * 1.2        # thin air → more speed
    assert a.pitch_deg == P.vehicle.fixed_pitch_deg and a.current_limit_a == 80.0
    assert AutopilotController.compensation_gain(np.nan, 10.0) == 1.0       # barometer lost: no compensation


@pytest.mark.parametrize("make", [lambda: PidController(P, 80), lambda: LookupTableController(P, 80),
                                  lambda: AutopilotController(P, 80),
                                  lambda: ctrl(), lambda: OracleController(P, 80)])
def test_controllers_hold_altitude_short_hover(make):
    sc = S.Scenario("t", 4000.0, 10.0, 6.0)
    r = S.run(sc, make(), P, 3, model_params=P)
    assert not r.crashed, r.error
    assert np.all(np.isfinite(r.ticks.thrust_n))
    assert np.max(np.abs(r.ticks.alt_m - 4000.0)) < 25.0


@pytest.mark.parametrize("kind, reason", [("gps_outage", "fusion_degraded"), ("baro_spike", "fusion_degraded"),
                                          ("nan_sensor", "nonfinite_input"), ("stuck_esc", "stale_input")])
def test_fault_cases_end_in_pid_fallback_without_crash(kind, reason):
    """Each fault trips the guard for its own reason only, and while the guard holds the PID the
    commanded speed IS the PID's (ω_SL of the demand), at the fixed pitch and the static current limit."""
    sc = S.Scenario("f", 4000.0, 10.0, 6.0, faults=[S.Fault(kind, 1.5, 4.0)])
    c = ctrl(stale_ticks=10, gps_timeout_s=2.0)
    r = S.run(sc, c, P, 5, model_params=P)
    assert not r.crashed, r.error
    # exactly this reason (a baro spike trips twice: when it starts, and when it ends after the EKF followed it)
    assert set(r.fallback_events) == {reason} and 1 <= r.fallback_events[reason] <= 2, r.fallback_events
    assert set(r.fallback_ticks) <= {reason, "recovering"}, r.fallback_ticks
    assert np.max(np.abs(r.ticks.alt_m - 4000.0)) < 50.0
    d = r.ticks[~r.ticks.haarn_active & ~r.ticks.leap]
    assert len(d) >= 20 and (d.t_s >= 1.5).all()           # no fallback before the fault
    pid = PidController(P, 80.0)
    expected = np.array([pid.actuation(obs(thrust_demand_n=t), 0.05).omega_sp_rpm for t in d.thrust_dem_n / 6])
    np.testing.assert_allclose(d.omega_sp_rpm.to_numpy(), expected, rtol=1e-12, atol=0)
    assert (d.pitch_cmd_deg == P.vehicle.fixed_pitch_deg).all() and (d.current_limit_a == 80.0).all()


def test_a_3d_fix_with_hdop_above_two_feeds_the_fusion_and_does_not_trip_the_guard():
    """Nominal GPS whose HDOP sits above the paper's offline 2.0 filter (a 3-D fix, down-weighted by the EKF) is not
    a GPS outage: the fusion gets the fixes and the guard does not fall back (issue 11: 1 of 5 Table 1 seeds)."""
    sc = S.Scenario("hdop", 4000.0, 10.0, 6.0)
    r = S.run(sc, ctrl(gps_timeout_s=2.0), P, 5, model_params=P, sensor_overrides={"gps": {"hdop_median": 2.6}})
    assert not r.crashed, r.error
    assert "fusion_degraded" not in r.fallback_events, r.fallback_events
    # the same GPS without fixes (the gps_outage fault) still trips it, for this reason
    sc_out = S.Scenario("hdop_out", 4000.0, 10.0, 6.0, faults=[S.Fault("gps_outage", 1.5, 4.0)])
    r_out = S.run(sc_out, ctrl(gps_timeout_s=2.0), P, 5, model_params=P, sensor_overrides={"gps": {"hdop_median": 2.6}})
    assert r_out.fallback_events.get("fusion_degraded", 0) >= 1, r_out.fallback_events


# ------------------------------------------------------------------------------ batched harness = per-run loop
def rowwise_standin(x):
    """A batch-invariant stand-in (elementwise arithmetic only): every row's output depends on that row alone,
    bit for bit, whatever the batch — so run_batch calls it once per tick for all its members."""
    x = np.atleast_2d(np.asarray(x, float))
    return np.stack([2600.0 + 0.02 * x[:, 0] + 0.5 * x[:, 4], 8.0 + 0.001 * x[:, 0], np.full(len(x), 70.0)], 1)


def _assert_same_runs(ref, bat):
    for a, b in zip(ref, bat):
        assert (a.scenario, a.controller, a.seed) == (b.scenario, b.controller, b.seed)
        assert a.crashed == b.crashed and a.error == b.error
        assert a.protection_s == b.protection_s
        assert a.fallback_events == b.fallback_events and a.fallback_ticks == b.fallback_ticks
        assert a.ff_thrust_deficit_pct == b.ff_thrust_deficit_pct
        assert len(a.inference_ms) == len(b.inference_ms)
        pd.testing.assert_frame_equal(a.ticks, b.ticks, check_exact=True)     # bit-identical, every tick


def _makers():
    return [lambda: PidController(P, 80), lambda: LookupTableController(P, 80), lambda: AutopilotController(P, 80),
            lambda: ctrl(), lambda: HaarnController("haarn_int8", rowwise_standin, RANGE, P, 80.0, T_MISSION,
                                                    clock=fake_clock(0.0)),
            lambda: direct_ctrl(), lambda: OracleController(P, 80)]


@pytest.mark.parametrize("sc", [
    S.Scenario("hover", 4000.0, 10.0, 3.0),
    S.Scenario("rig", 4000.0, 10.0, 2.0, mode="rig", step_at_s=0.8, step_thrust_n=100.0),
    S.Scenario("fault", 4000.0, 10.0, 3.0, faults=[S.Fault("stuck_esc", 0.5, 2.0)]),
    # leaps, and members leaving the batch at different times (protection at a low threshold)
    S.Scenario("thermal", 4500.0, 5.0, 120.0, tether_voltage_v=44.4, threshold_c=12.0, stop_on_protection=True,
               leap={"settle_s": 1.0, "leap_s": 20.0, "burst_s": 0.5}),
], ids=lambda s: s.name)
def test_batched_runs_equal_the_per_run_loop(sc):
    """A member's result does not depend on its batch: run_batch of 7 controllers x 2 seeds gives exactly what
    each gives alone (run() = a batch of one)."""
    seeds = (3, 4)
    ref = [S.run(sc, make(), P, s, model_params=P) for make in _makers() for s in seeds]
    bat = S.run_batch(sc, [(make(), s) for make in _makers() for s in seeds], P, model_params=P)
    _assert_same_runs(ref, bat)
    assert not any(r.crashed for r in bat), [r.error for r in bat]
    if sc.name == "thermal":
        stops = {r.protection_s for r in bat}
        assert None not in stops and len(stops) > 1       # members did leave the batch at different times


def test_batched_inference_is_one_call_per_tick_and_timed_per_row():
    """A batch-invariant model is called once per tick for all members; each member's inference time is that
    call's wall time / rows. The torch-free physics stand-in and the FP32 torch model are checked, not assumed."""
    calls = []

    def counted(x):
        calls.append(len(x))
        return rowwise_standin(x)

    assert S.batch_invariant(counted, RANGE)
    calls.clear()
    sc = S.Scenario("hover", 4000.0, 10.0, 1.0)
    members = [(HaarnController("haarn_int8", counted, RANGE, P, 80.0, T_MISSION, clock=fake_clock(1e-4)), s)
               for s in range(3)]
    res = S.run_batch(sc, members, P, model_params=P)
    assert calls[:3] == [1, 1, 1]                        # each member's open-loop feed-forward probe
    ticks = calls[3:]
    assert ticks and max(ticks) == 3 and len(ticks) <= round(sc.duration_s / sc.dt_ctrl_s)
    for r in res:
        assert 0 < len(r.inference_ms) <= len(ticks)
        # one call of 0.1 ms (injected clock) shared by the rows of the batch
        assert all(min(abs(v - 0.1 / k) for k in (1, 2, 3)) < 1e-12 for v in r.inference_ms), set(r.inference_ms)

    def batch_dependent(x):              # a model whose rows change with the batch size is never batched
        x = np.atleast_2d(x)
        return rowwise_standin(x) + 1e-9 * len(x)
    assert not S.batch_invariant(batch_dependent, RANGE)


# ------------------------------------------------------------------------------ the default `haarn` (direct)
DIRECT_RANGE = TrainingRange(np.array([20.0, 40000.0, -30.0, 0.0, -30.0]), np.array([200.0, 102000.0, 40.0, 100.0, 150.0]),
                             (1000, 5000), (0, 30), (20, 80))
DIRECT_Q = ("thrust_demand_n", "pressure_pa", "amb_temp_c", "rh_pct", "motor_temp_c")


def direct_standin(x):
    """Stand-in for `haarn`: the best-ETE point of the plant for the DEMANDED thrust at the sensed air."""
    x = np.atleast_2d(x)
    rho = atmosphere.air_density(x[:, 1], x[:, 2], x[:, 3])
    op = plant.best_pitch_for_thrust(x[:, 0], rho, x[:, 2], x[:, 4], 44.4, P, pitch_grid_deg=np.arange(0, 30.1, 1.0))
    return np.stack([op.omega_rpm, op.pitch_deg, np.full(len(x), 70.0)], 1)


def direct_ctrl(model=direct_standin, rng=DIRECT_RANGE, **guard):
    return HaarnController("haarn_fp32", model, rng, P, 80.0, T_MISSION, GuardConfig(**guard), mode="direct",
                           input_quantities=DIRECT_Q, clock=fake_clock(0.0))


def test_model_is_fed_the_quantity_it_was_trained_on():
    """One vocabulary: the model declares the ESC input current; the harness's observation carries the ESC input
    (bus-side) current of the plant — not the motor phase current — and the controller feeds exactly that."""
    from pipeline.learn.model import PAPER_INPUT_COLUMNS, input_quantities

    q = input_quantities(PAPER_INPUT_COLUMNS)
    assert q[4] == "esc_input_current_a"
    seen = []

    def recording(x):
        seen.append(np.array(x[0]))
        return physics_standin(x)
    c = HaarnController("haarn_paper", recording, RANGE, P, 80.0, T_MISSION, input_quantities=q, clock=fake_clock(0.0))
    o = obs(esc_input_current_a=28.5, motor_phase_current_a=47.5)
    c.actuation(o, 0.05)
    assert seen[0][4] == 28.5
    # the harness: at steady state the fed current is the plant's ESC input current, far from the phase current
    sc = S.Scenario("v", 4000.0, 10.0, 3.0, gust_sigma_mps=0.0)
    seen.clear()
    r = S.run(sc, HaarnController("haarn_paper", recording, RANGE, P, 80.0, T_MISSION, input_quantities=q,
                                  clock=fake_clock(0.0)), P, 2, model_params=P)
    fed = np.array([s[4] for s in seen[-20:]])
    esc_in, phase = r.ticks.esc_input_current_a.iloc[-20:].mean(), r.ticks.motor_phase_current_a.iloc[-20:].mean()
    assert phase > 1.3 * esc_in                                  # two different quantities at this point
    assert abs(fed.mean() - esc_in) < 0.05 * esc_in              # telemetry noise only
    # a model declaring a quantity the observation does not have is refused, never silently fed another
    with pytest.raises(ValueError, match="not Observation fields"):
        HaarnController("x", recording, RANGE, P, 80.0, T_MISSION, input_quantities=q[:4] + ("current_a",) + q[5:])
    with pytest.raises(ValueError, match="no declared physical quantity"):
        input_quantities(("alt_fused_m", "phase_current"))


def test_direct_haarn_holds_altitude_and_uses_its_output_as_the_set_point():
    sc = S.Scenario("d", 4000.0, 10.0, 8.0)
    r = S.run(sc, direct_ctrl(), P, 3, model_params=P)
    assert not r.crashed, r.error
    assert not r.fallback_events, r.fallback_events
    d = r.ticks[r.ticks.t_s > 1.0]
    assert d.haarn_active.all() and np.max(np.abs(r.ticks.alt_m - 4000.0)) < 10.0
    assert (d.pitch_cmd_deg != P.vehicle.fixed_pitch_deg).any()         # the model's pitch, not the PID's


def test_support_guard_trips_off_the_training_set_not_on_the_box():
    """Inside the per-feature box but far from every training point: out_of_support; near a point: used."""
    pts = np.array([[0.2, 0.2, 0.2, 0.2, 0.2], [0.8, 0.8, 0.8, 0.8, 0.8]])
    rng = TrainingRange(DIRECT_RANGE.x_min, DIRECT_RANGE.x_max, (1000, 5000), (0, 30), (20, 80), pts, 0.05)
    def at(u):      # an observation at normalised inputs u, its fused altitude consistent with its pressure
        f = dict(zip(DIRECT_Q, DIRECT_RANGE.x_min + np.asarray(u) * (DIRECT_RANGE.x_max - DIRECT_RANGE.x_min)))
        return obs(alt_m=float(atmosphere.pressure_altitude(f["pressure_pa"])), **f)
    c = direct_ctrl(rng=rng)
    c.actuation(at([0.5] * 5), 0.05)
    assert dict(c.guard.events) == {"out_of_support": 1}
    c = direct_ctrl(rng=rng)
    c.actuation(at([0.21, 0.2, 0.2, 0.2, 0.19]), 0.05)
    assert not c.guard.events and c.active_ticks == 1


def test_current_limit_never_below_the_need_and_the_conflict_is_counted():
    """A learned I_limit below what the commanded point needs is raised to the need, and said (an event)."""
    low = lambda x: direct_standin(x) * np.array([1.0, 1.0, 0.0]) + np.array([0.0, 0.0, 20.0])
    c = direct_ctrl(model=low)
    o = obs(**dict(zip(DIRECT_Q, (T_MISSION, 61640.0, 10.0, 40.0, 40.0))))
    a = c.actuation(o, 0.05)
    need = c.current_need_a(o, a.omega_sp_rpm, a.pitch_deg)
    assert need > 20.0 and a.current_limit_a == pytest.approx(min(1.1 * need, 80.0))
    c.actuation(o, 0.05)
    assert c.conflicts == {"thermal_thrust_conflict": 1, "thermal_thrust_conflict_ticks": 2}
    ok = direct_ctrl()                                           # I_limit 70 A: above the need, no event
    assert ok.actuation(o, 0.05).current_limit_a == 70.0 and not ok.conflicts


def test_short_run_whose_last_tick_overshoots_the_duration_does_not_raise():
    """The last tick starts before the end and runs whole (0.10 -> 0.15 s of a 0.12 s run): the truth buffer
    holds it (it raised IndexError in _BatchTruth before), for one member and for several."""
    sc = S.Scenario("short", 4000.0, 10.0, 0.12)
    r = S.run(sc, PidController(P, 80), P, 1, model_params=P)
    assert not r.crashed, r.error
    assert len(r.ticks) == 3 and r.ticks.t_s.iloc[-1] == pytest.approx(0.15)
    rs = S.run_batch(S.Scenario("short", 4000.0, 10.0, 1.234), [(PidController(P, 80), s) for s in (1, 2)], P,
                     model_params=P)
    assert not any(x.crashed for x in rs), [x.error for x in rs]
    tr = S._BatchTruth(0.12, 0.01, 1)
    assert tr.index(0.15) < tr.n and tr.index(99.0) == tr.n - 1


def test_batch_truth_index_near_the_end_of_a_30_min_run_with_accumulated_rounding_stays_in_the_buffer():
    """The reported case: a full-rate 1800 s run on a 0.01 s plant step, its time accumulated step by step (float
    rounding), the last tick ending at 1800.05 s and a time a few steps past the buffer's end: every index is inside
    the buffer (it raised IndexError in _BatchTruth before the clamp) and the write there lands in the buffer."""
    tr = S._BatchTruth(1800.0, 0.01, 2)
    t = 0.0
    for _ in range(180_005):                       # 1800 s + one 0.05 s tick, summed as the loop sums its steps
        t += 0.01
    assert t != 1800.05 and abs(t - 1800.05) < 1e-6        # the accumulated rounding is there
    for time_s in (t, t + 1e-9, 1800.05 + (tr.n - 180_005 + 2) * 0.01, t + 1.0):
        i = tr.index(time_s)
        assert 0 <= i < tr.n
        tr.all[:, :, i] = 1.0                      # the write the fused tick does at that index
        assert tr.cols["alt_m"][1][i] == 1.0


def test_a_leap_restarts_the_gps_age_keeps_the_ekf_and_does_not_trip_the_guard():
    """After a thermal leap the harness restarts the fusion's GPS age only (a leap is not a GPS outage); the EKF
    keeps its state (harness: the altitude did not change during the leap). No fallback, HAARN active after."""
    sc = S.Scenario("leap", 4500.0, 5.0, 70.0, tether_voltage_v=44.4,
                    leap={"settle_s": 4.0, "leap_s": 30.0, "burst_s": 2.0})
    r = S.run(sc, direct_ctrl(), P, 4, model_params=P)
    assert not r.crashed, r.error
    assert r.fallback_events == {}, r.fallback_events
    live = r.ticks[~r.ticks.leap & (r.ticks.t_s > 1.0)]
    assert live.haarn_active.all()


def test_a_leap_does_not_trip_the_fusion_guard_of_a_model_that_reads_the_fused_altitude():
    """The same leaps flown by a model that reads H_fusion (the paper's inputs, as ``haarn_paper``): only such a
    model checks the GPS age (``fusion_degraded``), so only this run sees whether the harness restarts the age
    after a leap (a 30 s leap is longer than ``gps_timeout_s``). `haarn`'s run above would pass without it."""
    sc = S.Scenario("leap", 4500.0, 5.0, 70.0, tether_voltage_v=44.4,
                    leap={"settle_s": 4.0, "leap_s": 30.0, "burst_s": 2.0})
    c = ctrl()
    assert c.guard.reads_fused_altitude and 30.0 > c.guard.cfg.gps_timeout_s
    r = S.run(sc, c, P, 4, model_params=P)
    assert not r.crashed, r.error
    assert r.fallback_events == {}, r.fallback_events
    live = r.ticks[~r.ticks.leap & (r.ticks.t_s > 1.0)]
    assert live.haarn_active.all()


def test_derived_inputs_are_computed_from_the_sensors_as_in_the_dataset():
    """A model declaring air density / hover induced velocity is fed them computed from the Observation's SENSED
    pressure, temperature, humidity and thrust demand — the same numbers model.add_derived_inputs gives the
    training rows — and a NaN sensor makes them NaN (the guard's nonfinite_input), never a default."""
    from pipeline.learn.model import add_derived_inputs, input_quantities

    cols = ("thrust_req_n", "air_density_kgm3", "amb_temp_c", "motor_temp_c", "induced_velocity_mps")
    q = input_quantities(cols)
    rng = TrainingRange(np.array([0, 0.3, -40, -40, 0.]), np.array([200, 1.4, 40, 150, 20.]), (500, 5000), (0, 30),
                        (10, 80))
    c = HaarnController("haarn_fp32", direct_standin, rng, P, 80.0, T_MISSION, mode="direct", input_quantities=q,
                        clock=fake_clock(0.0))
    o = obs(pressure_pa=61640.0, amb_temp_c=10.0, rh_pct=40.0, thrust_demand_n=81.7)
    row = add_derived_inputs(pd.DataFrame({"thrust_req_n": [81.7], "pressure_pa": [61640.0], "amb_temp_c": [10.0],
                                           "rh_pct": [40.0], "motor_temp_c": [40.0]}))
    np.testing.assert_allclose(c.inputs(o), row[list(cols)].to_numpy()[0], rtol=1e-12)
    rho = float(atmosphere.air_density(61640.0, 10.0, 40.0))
    assert c.inputs(o)[1] == pytest.approx(rho, rel=1e-12)
    assert c.inputs(o)[4] == pytest.approx(np.sqrt(81.7 / (2 * rho * P.rotor.disk_area_m2)), rel=1e-9)
    bad = obs(pressure_pa=np.nan, thrust_demand_n=81.7)
    assert np.isnan(c.inputs(bad)[[1, 4]]).all()
    assert "nonfinite_input" in c.begin(bad)[2]


# ------------------------------------------------------------------ physics-guided speed and the sustained limit
def test_rotor_speed_map_delivers_the_demanded_thrust_on_its_plant():
    """ω from the (calibrated) rotor map gives the demanded thrust at the given collective and air within 1e-3."""
    from pipeline.control.haarn import RotorSpeedMap
    from pipeline.physics import rotor

    m = RotorSpeedMap(P)
    rng = np.random.default_rng(7)
    capped = 0
    for _ in range(40):
        alt, tc = rng.uniform(0, 5500), rng.uniform(-25, 30)
        rho = float(atmosphere.air_density(atmosphere.isa(alt).pressure_pa, tc, 40.0))
        pitch, t = rng.uniform(6, 18), rng.uniform(40, 200)
        w = m.omega_rpm(t, pitch, rho, tc)
        got = float(rotor.rotor_loads(w, pitch, rho, tc, P.rotor).thrust_n)
        if w < m.tip_mach_omega_rpm(tc) - 1e-9:
            assert abs(got - t) < 1e-3 * t, (alt, tc, pitch, t, w, got)
        else:                                            # beyond the tip-Mach limit: capped there, short of T
            assert w == m.tip_mach_omega_rpm(tc) and got < t
            capped += 1
    assert capped < 20
    assert np.isnan(m.omega_rpm(80.0, np.nan, 1.0, 10.0)) and np.isnan(m.omega_rpm(80.0, 10.0, 0.0, 10.0))


def wrong_speed_standin(x):
    """`haarn` stand-in whose pitch is right and whose speed is 400 rpm off."""
    return direct_standin(x) + np.array([400.0, 0.0, 0.0])


def test_rotor_map_head_flies_the_calibrated_speed_at_the_network_pitch():
    o = obs(**dict(zip(DIRECT_Q, (T_MISSION, 61640.0, 10.0, 40.0, 40.0))))
    net = direct_ctrl(model=wrong_speed_standin)
    a_net = net.actuation(o, 0.05)
    c = HaarnController("haarn_fp32", wrong_speed_standin, DIRECT_RANGE, P, 80.0, T_MISSION, mode="direct",
                        input_quantities=DIRECT_Q, clock=fake_clock(0.0), omega_source="rotor_map")
    a = c.actuation(o, 0.05)
    y = wrong_speed_standin(np.array([[T_MISSION, 61640.0, 10.0, 40.0, 40.0]]))[0]
    assert a.pitch_deg == a_net.pitch_deg == y[1] and a_net.omega_sp_rpm == y[0]
    rho, t_air = c.sensed_air(o)
    assert a.omega_sp_rpm == pytest.approx(c.speed_map.omega_rpm(T_MISSION, y[1], rho, t_air), abs=1e-9)
    assert abs(a.omega_sp_rpm - (y[0] - 400.0)) < 30.0            # the plant's own best speed, not the +400 rpm
    with pytest.raises(ValueError, match="needs mode 'direct'"):
        HaarnController("p", wrong_speed_standin, RANGE, P, 80.0, T_MISSION, omega_source="rotor_map")
    # In closed loop it holds altitude where the network's own speed would climb. The true excursion also carries
    # the shared EKF's altitude error (up to ~6 m in the first second on some seeds, the same for both heads), so
    # each seed compares the two heads on common random numbers and counts the excursion beyond that error.
    sc = S.Scenario("d", 4000.0, 10.0, 8.0)
    for seed in range(4):
        beyond = {}
        for source in ("rotor_map", "network"):
            r = S.run(sc, HaarnController("haarn_fp32", wrong_speed_standin, DIRECT_RANGE, P, 80.0, T_MISSION,
                                          mode="direct", input_quantities=DIRECT_Q, clock=fake_clock(0.0),
                                          omega_source=source), P, seed, model_params=P)
            assert not r.crashed
            excursion = np.max(np.abs(r.ticks.alt_m - 4000.0))
            beyond[source] = excursion - np.max(np.abs(r.ticks.alt_m - r.ticks.alt_est_m))
        assert beyond["rotor_map"] < 3.0 and beyond["rotor_map"] < beyond["network"] - 1.0, (seed, beyond)


def test_sustained_limit_keeps_the_static_clamp_and_still_counts_the_conflict():
    low = lambda x: direct_standin(x) * np.array([1.0, 1.0, 0.0]) + np.array([0.0, 0.0, 20.0])
    o = obs(**dict(zip(DIRECT_Q, (T_MISSION, 61640.0, 10.0, 40.0, 40.0))))
    c = HaarnController("haarn_fp32", low, DIRECT_RANGE, P, 80.0, T_MISSION, mode="direct",
                        input_quantities=DIRECT_Q, clock=fake_clock(0.0), current_limit_mode="sustained")
    assert c.actuation(o, 0.05).current_limit_a == 80.0
    assert c.conflicts == {"thermal_thrust_conflict": 1, "thermal_thrust_conflict_ticks": 1}
    with pytest.raises(ValueError, match="current_limit_mode"):
        HaarnController("x", low, DIRECT_RANGE, P, 80.0, T_MISSION, mode="direct", input_quantities=DIRECT_Q,
                        current_limit_mode="soft")


def test_evaluate_config_checks_the_haarn_head_keys():
    from pipeline.config import load_params
    from pipeline.evaluation.schedule import EvaluateConfig, stage_config

    cfg = EvaluateConfig.from_dict({})
    assert (cfg.haarn_omega_source, cfg.haarn_current_limit, cfg.haarn_demand_cap) == ("network", "sustained",
                                                                                      "max_thrust")
    staged = stage_config(load_params())                    # what the evaluate stage flies
    assert (staged["haarn_omega_source"], staged["haarn_current_limit"]) == ("network", "sustained")
    assert EvaluateConfig.from_dict({"haarn_omega_source": "rotor_map"}).haarn_omega_source == "rotor_map"
    with pytest.raises(ValueError, match="haarn_omega_source"):
        EvaluateConfig.from_dict({"haarn_omega_source": "lookup"})
    with pytest.raises(ValueError, match="haarn_current_limit"):
        EvaluateConfig.from_dict({"haarn_current_limit": "soft"})


@pytest.mark.parametrize("source", ["network", "rotor_map"])
def test_evaluate_haarn_flies_the_speed_of_its_omega_source_below_capacity(source):
    """The evaluate stage's `haarn` (params.yaml through ``stage_config`` and ``build_controller``, FP32 and INT8
    slots), with ``haarn_omega_source`` as given: in nominal conditions below capacity (and below the thermal rule's
    margin: PT1000 reading < 80 °C, pipeline.control.thermal) the Actuation's δ is the
    model's output and its ω is the model's ω ("network") or the calibrated rotor map's ω for the demand at that
    δ in the sensed air ("rotor_map"; "network" is the default); the ESC clamp is the static limit (``sustained``). The stand-in's
    speed is 400 rpm off the plant's, so the two sources differ by > 300 rpm: a controller that flew another speed
    than its source's (the other source, a bracket, the PID's) fails here."""
    from pipeline.config import load_params
    from pipeline.evaluation.controllers import Models, build_controller
    from pipeline.evaluation.schedule import stage_config

    cfg = stage_config(load_params(), overrides={"haarn_omega_source": source})
    models = Models(wrong_speed_standin, wrong_speed_standin, DIRECT_RANGE, input_quantities=DIRECT_Q)
    for name in ("haarn_fp32", "haarn_int8"):
        c = build_controller(name, cfg, P, P, models, 50.0)
        assert (c.mode, c.omega_source, c.speed_map is None) == ("direct", source, source == "network")
        for alt, tc, demand, tm in ((0.0, 15.0, T_MISSION, 30.0), (4000.0, 10.0, 0.9 * T_MISSION, 60.0),
                                    (5500.0, -17.5, 1.1 * T_MISSION, 75.0)):
            p = float(atmosphere.isa(alt).pressure_pa)
            o = obs(alt_m=alt, pressure_pa=p, amb_temp_c=tc, motor_temp_c=tm, thrust_demand_n=demand)
            a = c.actuation(o, 0.05)
            np.testing.assert_array_equal(c.inputs(o), [demand, p, tc, 40.0, tm])
            y = wrong_speed_standin(np.array([[demand, p, tc, 40.0, tm]]))[0]
            rho, t_air = c.sensed_air(o)
            w_map = RotorSpeedMap(P).omega_rpm(demand, y[1], rho, t_air)
            assert abs(w_map - y[0]) > 300.0, (alt, w_map, y[0])
            assert (a.pitch_deg, a.current_limit_a) == (y[1], 80.0), (name, alt)
            assert a.omega_sp_rpm == (y[0] if source == "network" else w_map), (name, alt, a.omega_sp_rpm)
        assert c.active_ticks == 3 and c.conflicts["demand_saturated_ticks"] == 0 and not c.guard.events


def test_speed_map_never_commands_past_the_tip_mach_limit():
    from pipeline.control.haarn import RotorSpeedMap
    from pipeline.physics import rotor

    m = RotorSpeedMap(P)
    rho = float(atmosphere.air_density(atmosphere.isa(4500.0).pressure_pa, -14.0, 40.0))
    w = m.omega_rpm(400.0, 8.0, rho, -14.0)                     # far beyond what the rotor gives at the limit
    mach = float(rotor.rotor_loads(w, 8.0, rho, -14.0, P.rotor).tip_mach)
    assert w == pytest.approx(m.tip_mach_omega_rpm(-14.0)) and mach == pytest.approx(P.rotor.tip_mach_max, rel=1e-6)
    assert m.tip_mach_omega_rpm(30.0) > m.tip_mach_omega_rpm(-14.0)       # warmer air, faster sound


def test_demand_above_capacity_is_asked_as_the_capacity_and_counted():
    """At the altitude hold's clamp the network is asked for the calibrated plant's capacity in the sensed air
    (inside its support), not for an impossible thrust; below capacity the demand passes unchanged."""
    from pipeline.physics import quasistatic

    seen = []

    def recording(x):
        seen.append(np.array(x[0]))
        return direct_standin(x)
    c = HaarnController("haarn_fp32", recording, DIRECT_RANGE, P, 80.0, T_MISSION, mode="direct",
                        input_quantities=DIRECT_Q, clock=fake_clock(0.0), omega_source="rotor_map",
                        current_limit_mode="sustained", demand_cap="capacity")
    p = 57800.0
    o = obs(alt_m=float(atmosphere.pressure_altitude(p)), pressure_pa=p, amb_temp_c=-14.0, motor_temp_c=40.0,
            thrust_demand_n=400.0)
    a = c.actuation(o, 0.05)
    exact = quasistatic.max_thrust_per_rotor_n(plant.Environment.from_pressure(p, -14.0, 40.0), P, 80.0, 44.0,
                                               motor_temp_c=40.0)
    rho, t_air = c.sensed_air(o)
    cap = CapacityRule(P, 80.0).point(rho, t_air, 40.0, 44.0)[0]       # the capacity rule, binned
    assert seen[-1][0] == cap and 100.0 < cap < 200.0
    assert cap == pytest.approx(exact, rel=2e-3)                          # the binning moves it by < 0.2 %
    assert c.conflicts["demand_saturated_ticks"] == 1 and a.current_limit_a == 80.0
    c.actuation(obs(alt_m=float(atmosphere.pressure_altitude(p)), pressure_pa=p, amb_temp_c=-14.0,
                    motor_temp_c=40.0, thrust_demand_n=90.0), 0.05)
    assert seen[-1][0] == 90.0 and c.conflicts["demand_saturated_ticks"] == 1
    with pytest.raises(ValueError, match="demand_cap"):
        HaarnController("p", recording, RANGE, P, 80.0, T_MISSION, demand_cap="capacity")


def test_above_capacity_haarn_flies_the_capacity_rules_max_thrust_setpoint():
    """demand_cap="max_thrust" (the default of evaluate): above the calibrated plant's capacity in the sensed air
    the set-point is the capacity rule's max-thrust point (not the network's collective nor the rotor map), which
    is feasible in the sensed air and gives at least the thrust of the network's collective at the capped demand;
    below capacity the network and the rotor map fly as before."""
    kw = dict(mode="direct", input_quantities=DIRECT_Q, omega_source="rotor_map", current_limit_mode="sustained")
    rule = HaarnController("haarn_fp32", direct_standin, DIRECT_RANGE, P, 80.0, T_MISSION, clock=fake_clock(0.0),
                           demand_cap="max_thrust", **kw)
    old = HaarnController("haarn_fp32", direct_standin, DIRECT_RANGE, P, 80.0, T_MISSION, clock=fake_clock(0.0),
                          demand_cap="capacity", **kw)
    p = 57800.0
    mk = lambda t: obs(alt_m=float(atmosphere.pressure_altitude(p)), pressure_pa=p, amb_temp_c=-14.0,
                       motor_temp_c=40.0, thrust_demand_n=t)
    o = mk(400.0)
    a, b = rule.actuation(o, 0.05), old.actuation(mk(400.0), 0.05)
    rho, t_air = rule.sensed_air(o)
    w, d = CapacityRule(P, 80.0).setpoint(rho, t_air, 40.0, 44.0)
    assert (a.omega_sp_rpm, a.pitch_deg) == (w, d) and rule.conflicts["demand_saturated_ticks"] == 1
    op = plant.steady_state(w, d, rho, t_air, 40.0, 44.0, P, current_limit_a=80.0)
    assert bool(op.feasible)
    # the old rule's set-point, held at the current limit (the ESC clamps it): never more thrust than the rule's
    ws = np.arange(2000.0, b.omega_sp_rpm + 1.0)
    ob = plant.steady_state(ws, b.pitch_deg, rho, t_air, 40.0, 44.0, P, current_limit_a=80.0)
    t_old = float(np.max(np.where(np.asarray(ob.feasible, bool), np.asarray(ob.thrust_n, float), 0.0)))
    assert float(op.thrust_n) >= t_old - 1e-9, (float(op.thrust_n), t_old)
    lo_a, lo_b = rule.actuation(mk(90.0), 0.05), old.actuation(mk(90.0), 0.05)
    assert (lo_a.omega_sp_rpm, lo_a.pitch_deg) == (lo_b.omega_sp_rpm, lo_b.pitch_deg)
    assert rule.conflicts["demand_saturated_ticks"] == 1


def test_gps_loss_trips_only_a_model_that_reads_the_fused_altitude_and_a_baro_spike_trips_both():
    """`haarn` reads no fused quantity: a GPS outage (H_fusion dead-reckoned) does not hand it to the PID, while a
    barometer spike (its pressure input suspect) still does; the paper's model (it reads H_fusion) trips on both."""
    sc = S.Scenario("out", 4000.0, 10.0, 6.0, faults=[S.Fault("gps_outage", 1.5, 4.0)])
    r = S.run(sc, direct_ctrl(gps_timeout_s=2.0), P, 5, model_params=P)
    assert not r.crashed and not r.fallback_events, r.fallback_events
    r = S.run(sc, ctrl(gps_timeout_s=2.0), P, 5, model_params=P)
    assert r.fallback_events.get("fusion_degraded", 0) >= 1
    spike = S.Scenario("spike", 4000.0, 10.0, 6.0, faults=[S.Fault("baro_spike", 1.5, 4.0)])
    r = S.run(spike, direct_ctrl(gps_timeout_s=2.0), P, 5, model_params=P)
    assert r.fallback_events.get("fusion_degraded", 0) >= 1, r.fallback_events
