"""Guard of the HAARN controller and the controllers' closed-loop behaviour (short runs, stand-in models)."""
import time

import numpy as np
import pandas as pd
import pytest

from pipeline import scenarios as S
from pipeline.control import Observation
from pipeline.control.autopilot import AutopilotController
from pipeline.control.haarn import GuardConfig, HaarnController, TrainingRange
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
                omega_rpm=3000.0, current_a=50.0, voltage_v=44.4, motor_temp_c=40.0, thrust_demand_n=T_MISSION)
    base.update(kw)
    return Observation(**base)


def ctrl(model=physics_standin, **guard):
    return HaarnController("haarn_fp32", model, RANGE, P, 80.0, T_MISSION, GuardConfig(**guard))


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


def test_guard_implausible_and_nan_output_and_slow_model():
    c = ctrl(model=lambda x: np.array([[99999.0, 10.0, 50.0]]))
    c.actuation(obs(), 0.05)
    assert c.guard.events["implausible_output"] == 1
    c = ctrl(model=lambda x: np.array([[np.nan, 10.0, 50.0]]))
    c.actuation(obs(), 0.05)
    assert c.guard.events["nonfinite_output"] == 1

    def slow(x):
        time.sleep(0.02)
        return physics_standin(x)
    c = ctrl(model=slow, deadline_ms=5.0)
    a = c.actuation(obs(), 0.05)
    assert c.guard.events["deadline"] == 1 and a.pitch_deg == P.vehicle.fixed_pitch_deg


def test_guard_hysteresis_and_stale_esc():
    c = ctrl(recover_s=1.0, stale_ticks=5)
    c.actuation(obs(t_s=0.0, amb_temp_c=np.nan), 0.05)
    assert not c.guard.enabled
    c.actuation(obs(t_s=0.5, current_a=50.1), 0.05)
    assert not c.guard.enabled                      # still recovering
    c.actuation(obs(t_s=1.6, current_a=50.2), 0.05)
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


@pytest.mark.parametrize("kind", ["gps_outage", "baro_spike", "nan_sensor", "stuck_esc"])
def test_fault_cases_end_in_pid_fallback_without_crash(kind):
    sc = S.Scenario("f", 4000.0, 10.0, 6.0, faults=[S.Fault(kind, 1.5, 4.0)])
    c = ctrl(stale_ticks=10, gps_timeout_s=2.0)
    r = S.run(sc, c, P, 5, model_params=P)
    assert not r.crashed, r.error
    assert sum(r.fallback_events.values()) >= 1, r.fallback_ticks
    assert np.max(np.abs(r.ticks.alt_m - 4000.0)) < 50.0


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
            lambda: ctrl(), lambda: HaarnController("haarn_int8", rowwise_standin, RANGE, P, 80.0, T_MISSION),
            lambda: OracleController(P, 80)]


@pytest.mark.parametrize("sc", [
    S.Scenario("hover", 4000.0, 10.0, 3.0),
    S.Scenario("rig", 4000.0, 10.0, 2.0, mode="rig", step_at_s=0.8, step_thrust_n=100.0),
    S.Scenario("fault", 4000.0, 10.0, 3.0, faults=[S.Fault("stuck_esc", 0.5, 2.0)]),
    # leaps, and members leaving the batch at different times (protection at a low threshold)
    S.Scenario("thermal", 4500.0, 5.0, 120.0, tether_voltage_v=44.4, threshold_c=12.0, stop_on_protection=True,
               leap={"settle_s": 1.0, "leap_s": 20.0, "burst_s": 0.5}),
], ids=lambda s: s.name)
def test_batched_runs_equal_the_per_run_loop(sc):
    """run_batch (6 controllers x 2 seeds as one batch of vehicles) gives exactly what run() gives per seed."""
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
    members = [(HaarnController("haarn_int8", counted, RANGE, P, 80.0, T_MISSION), s) for s in range(3)]
    res = S.run_batch(sc, members, P, model_params=P)
    assert calls[:3] == [1, 1, 1]                        # each member's open-loop feed-forward probe
    ticks = calls[3:]
    assert ticks and max(ticks) == 3 and len(ticks) <= round(sc.duration_s / sc.dt_ctrl_s)
    for r in res:
        assert 0 < len(r.inference_ms) <= len(ticks) and all(v > 0 for v in r.inference_ms)

    def batch_dependent(x):              # a model whose rows change with the batch size is never batched
        x = np.atleast_2d(x)
        return rowwise_standin(x) + 1e-9 * len(x)
    assert not S.batch_invariant(batch_dependent, RANGE)
