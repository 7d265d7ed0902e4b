"""`haarn`'s thermal protection by the operating point (pipeline.control.thermal, issue 11): within the margin of the
protection threshold the set-point moves, at the same thrust on the calibrated plant, to its least-motor-loss
collective (a lower current and a lower loss than the network's point); below it the controller is unchanged."""
import numpy as np
import pytest

from pipeline.control import Observation
from pipeline.control.haarn import GuardConfig, HaarnController, TrainingRange, steady_current_a
from pipeline.control.thermal import LeastLossRule, ThermalSteer, ThermalSteerConfig
from pipeline.physics import atmosphere, plant, rotor
from pipeline.physics.params import PlantParams

P = PlantParams()                       # the controller's plant model (the "calibrated" plant of these tests)
T_DEM = 50 * 9.80665 / 6                # Table 3: 50 kg hover, per rotor
ALT, T_AIR = 4500.0, 5.0
P_AIR = float(atmosphere.isa(ALT).pressure_pa)
RANGE = TrainingRange(np.array([20.0, 40000.0, -30.0, 0.0, -30.0]), np.array([200.0, 102000.0, 40.0, 100.0, 150.0]),
                      (1000, 5000), (0, 30), (20, 80))
Q = ("thrust_demand_n", "pressure_pa", "amb_temp_c", "rh_pct", "motor_temp_c")
NET_PITCH = 10.5                        # the network's collective: near the ETE optimum of this condition


def net(x):
    """A stand-in network: the ETE-optimal collective, a learned I_limit of 60 A (above the need)."""
    return np.tile([3000.0, NET_PITCH, 60.0], (len(np.atleast_2d(x)), 1))


def obs(motor_temp_c, **kw):
    base = dict(t_s=1.0, alt_m=ALT, vz_mps=0.0, pressure_pa=P_AIR, baro_temp_c=T_AIR + 6.0, amb_temp_c=T_AIR,
                rh_pct=40.0, omega_rpm=3000.0, esc_input_current_a=40.0, voltage_v=44.4, motor_temp_c=motor_temp_c,
                thrust_demand_n=T_DEM)
    base.update(kw)
    return Observation(**base)


def ctrl(trigger="temperature", omega_source="rotor_map", model=net):
    clock = iter(range(10**6))
    return HaarnController("haarn_fp32", model, RANGE, P, 80.0, T_DEM, GuardConfig(deadline_ms=np.inf),
                           mode="direct", input_quantities=Q, clock=lambda: float(next(clock)),
                           omega_source=omega_source, current_limit_mode="sustained", demand_cap="max_thrust",
                           thermal=ThermalSteerConfig(trigger=trigger, margin_c=10.0, release_k=5.0),
                           thermal_threshold_c=90.0)


def _thrust(c, o, a):
    rho, t_air = c.sensed_air(o)
    return float(rotor.rotor_loads(a.omega_sp_rpm, a.pitch_deg, rho, t_air, P.rotor).thrust_n)


def _loss(c, o, a):
    rho, t_air = c.sensed_air(o)
    return float(plant.steady_state(a.omega_sp_rpm, a.pitch_deg, rho, t_air, o.motor_temp_c, 44.4, P).p_loss_w)


def test_least_loss_point_is_a_lower_current_and_loss_point_at_the_same_thrust():
    rho = float(atmosphere.air_density(P_AIR, T_AIR, 40.0))
    rule = LeastLossRule(P, 80.0)
    d = rule.pitch_deg(T_DEM, rho, T_AIR, 85.0, 44.4)
    w_d, loss_d, op_d = rule.losses(T_DEM, np.array([d, NET_PITCH]), rho, T_AIR, 85.0, 44.4)
    assert np.allclose(op_d.thrust_n, T_DEM, rtol=1e-6)                 # the same thrust, both points
    assert loss_d[0] < loss_d[1] and op_d.current_a[0] < op_d.current_a[1]
    # it is the least loss of the feasible iso-thrust curve (a 0.1° check grid), and not the least current
    grid = np.arange(0.0, 30.0 + 1e-9, 0.1)
    _, loss, op = rule.losses(T_DEM, grid, rho, T_AIR, 85.0, 44.4)
    assert loss_d[0] <= np.nanmin(loss) + 0.05
    assert abs(d - grid[np.nanargmin(np.where(np.isfinite(loss), op.current_a, np.nan))]) > 1.0


@pytest.mark.parametrize("omega_source", ["rotor_map", "network"])
def test_hot_motor_moves_the_setpoint_to_the_least_loss_point_at_the_same_thrust(omega_source):
    c, cold = ctrl(omega_source=omega_source), ctrl(trigger="off", omega_source=omega_source)
    o = obs(85.0)                                                        # within 10 °C of the 90 °C threshold
    a, a0 = c.actuation(o, 0.05), cold.actuation(o, 0.05)
    assert a0.pitch_deg == NET_PITCH and a.pitch_deg < NET_PITCH - 1.0
    assert _thrust(c, o, a) == pytest.approx(T_DEM, rel=2e-3)            # the demand, on the calibrated rotor
    rho, t_air = c.sensed_air(o)
    need, need0 = (steady_current_a(x.omega_sp_rpm, x.pitch_deg, rho, t_air, 85.0, P) for x in (a, a0))
    assert need < need0 - 1.0
    if omega_source == "rotor_map":                                       # the network's ω is not flown either way
        assert _loss(c, o, a) < _loss(cold, o, a0) - 5.0
    assert c.conflicts["thermal_steer_ticks"] == 1 and "thermal_steer_ticks" not in cold.conflicts


def test_rule_does_nothing_below_the_margin_and_releases_with_hysteresis():
    c, cold = ctrl(), ctrl(trigger="off")
    for t in (40.0, 79.0):                                               # below 90 - 10 °C: the network's point
        a, a0 = c.actuation(obs(t), 0.05), cold.actuation(obs(t), 0.05)
        assert (a.omega_sp_rpm, a.pitch_deg, a.current_limit_a) == (a0.omega_sp_rpm, a0.pitch_deg, a0.current_limit_a)
    assert c.conflicts.get("thermal_steer_ticks", 0) == 0
    assert c.actuation(obs(80.0), 0.05).pitch_deg < NET_PITCH            # engaged at 80 °C
    assert c.actuation(obs(76.0), 0.05).pitch_deg < NET_PITCH            # 76 > 80 - 5: still engaged
    assert c.actuation(obs(74.0), 0.05).pitch_deg == NET_PITCH           # released below 75 °C
    assert c.conflicts["thermal_steer_ticks"] == 2


def test_steer_state_machine_and_config():
    s = ThermalSteer(ThermalSteerConfig(), 90.0)
    assert [s.update(t) for t in (50.0, 80.0, 75.0, 74.9, 79.9)] == [False, True, True, False, False]
    s.update(85.0)
    assert s.update(float("nan")) and not ThermalSteer(ThermalSteerConfig(), 90.0).update(float("nan"))  # NaN: kept
    assert not ThermalSteer(ThermalSteerConfig(trigger="off"), 90.0).update(95.0)
    assert not ThermalSteer(ThermalSteerConfig(), float("inf")).update(95.0)     # no threshold: nothing to guard
    with pytest.raises(ValueError, match="trigger"):
        ThermalSteerConfig.from_dict({"trigger": "current"})
    with pytest.raises(ValueError, match="margin"):
        ThermalSteerConfig.from_dict({"margn_c": 3.0})


def test_the_evaluate_stage_flies_the_rule_for_haarn_fp32_and_int8_not_haarn_paper():
    """params.yaml through ``stage_config`` and ``build_controller``: both `haarn` slots carry the rule against the
    evaluation's protection threshold (evaluate.table3.threshold_c) and steer a hot tick; `haarn_paper` does not."""
    from pipeline.config import load_params
    from pipeline.evaluation.controllers import Models, build_controller
    from pipeline.evaluation.schedule import stage_config

    cfg = stage_config(load_params())
    models = Models(net, net, RANGE, net, RANGE, input_quantities=Q)
    for name in ("haarn_fp32", "haarn_int8"):
        c = build_controller(name, cfg, P, P, models, 50.0)
        assert c.thermal.on and c.thermal.threshold_c == cfg["table3"]["threshold_c"]
        assert c.thermal.config == ThermalSteerConfig.from_dict(cfg["haarn_thermal"])
        assert c.actuation(obs(cfg["table3"]["threshold_c"] - c.thermal.config.margin_c + 1.0), 0.05).pitch_deg \
            < NET_PITCH - 1.0
    paper_q = ("alt_m", "amb_temp_c", "pressure_pa", "rh_pct", "esc_input_current_a", "omega_rpm", "motor_temp_c")
    paper = Models(net, net, RANGE, net, TrainingRange(np.zeros(7), np.ones(7), (1000, 5000), (0, 30), (20, 80)),
                   input_quantities=Q, paper_input_quantities=paper_q)
    assert not build_controller("haarn_paper", cfg, P, P, paper, 50.0).thermal.on


# ---- the search's own lines (review 11c, 2026-12-24: each of these could be removed with every test above passing)
RHO_T3 = float(atmosphere.air_density(P_AIR, T_AIR, 40.0))


def test_the_search_flies_only_feasible_points_where_an_infeasible_one_loses_less():
    """140 N per rotor at Table 3's air, 85 °C: the least loss over every solved point is infeasible (current or
    tip-Mach limit); the rule's collective is feasible, and is the least loss of the feasible ones."""
    rule = LeastLossRule(P, 80.0)
    grid = np.arange(0.0, 30.0 + 1e-9, 0.5)
    w = plant.solve_omega_for_thrust(140.0, grid, RHO_T3, T_AIR, P.rotor, n_iter=rule.N_ITER)
    op = plant.steady_state(np.nan_to_num(w), grid, RHO_T3, T_AIR, 85.0, 44.4, P, current_limit_a=80.0)
    unmasked = int(np.nanargmin(np.where(np.isfinite(w), op.p_loss_w, np.nan)))
    assert not bool(op.feasible[unmasked])                               # the mask decides here
    d = rule.search(140.0, RHO_T3, T_AIR, 85.0, 44.4)
    _, loss, op_d = rule.losses(140.0, np.array([d]), RHO_T3, T_AIR, 85.0, 44.4)
    assert bool(op_d.feasible[0]) and np.isfinite(loss[0])
    assert abs(d - grid[unmasked]) >= 0.5


def test_points_that_miss_the_demand_are_not_candidates():
    """With one fixed-point step (unconverged on purpose) most points miss the demand: each of them is NaN, also
    where the point itself is feasible, and only points within THRUST_TOL of the demand keep their loss."""
    rule = LeastLossRule(P, 80.0)
    rule.N_ITER = 1
    grid = np.arange(0.0, 30.0 + 1e-9, 0.5)
    w, loss, op = rule.losses(T_DEM, grid, RHO_T3, T_AIR, 60.0, 44.4)
    miss = np.abs(np.asarray(op.thrust_n) / T_DEM - 1.0) >= rule.THRUST_TOL
    feasible_miss = miss & np.asarray(op.feasible, bool) & np.isfinite(w)
    assert feasible_miss.sum() >= 5                                      # the check has work to do here
    assert np.isnan(loss[miss]).all() and np.isfinite(loss[~miss & np.asarray(op.feasible, bool)]).all()


def test_the_search_refines_to_the_fine_grid():
    """The answer is the least loss on the 0.05° steps within ±0.5° of the coarse best (not the coarse best)."""
    rule = LeastLossRule(P, 80.0)
    d = rule.search(T_DEM, RHO_T3, T_AIR, 85.0, 44.4)
    coarse = np.arange(0.0, 30.0 + 1e-9, 0.5)
    c_best = float(coarse[np.nanargmin(rule.losses(T_DEM, coarse, RHO_T3, T_AIR, 85.0, 44.4)[1])])
    fine = c_best + np.arange(-0.5, 0.5 + 1e-9, 0.05)
    f_loss = rule.losses(T_DEM, fine, RHO_T3, T_AIR, 85.0, 44.4)[1]
    assert d == pytest.approx(float(fine[np.nanargmin(f_loss)]), abs=1e-9)
    assert abs(d - c_best) > 1e-6                                        # this condition's optimum is off the coarse grid


def test_reset_releases_the_rule():
    """A reset (a new run) starts released: at 78 °C (between release and engage) an engaged controller keeps the
    rule, a reset one flies the network's collective."""
    c = ctrl()
    assert c.actuation(obs(85.0), 0.05).pitch_deg < NET_PITCH
    assert c.actuation(obs(78.0), 0.05).pitch_deg < NET_PITCH            # still engaged (hysteresis)
    c.reset()
    assert c.actuation(obs(78.0), 0.05).pitch_deg == NET_PITCH


def test_capacity_rule_keeps_precedence_over_the_thermal_rule():
    """Above the calibrated plant's capacity in the sensed air, a hot controller flies the capacity rule's
    max-thrust point exactly as one without the rule does (not the least-loss point, which cannot deliver it)."""
    hot, cold = ctrl(), ctrl(trigger="off")
    o = obs(85.0, thrust_demand_n=400.0)
    t_cap, _, d_cap = hot.capacity_point(o)
    assert 400.0 > t_cap
    a, a0 = hot.actuation(o, 0.05), cold.actuation(o, 0.05)
    assert (a.omega_sp_rpm, a.pitch_deg, a.current_limit_a) == (a0.omega_sp_rpm, a0.pitch_deg, a0.current_limit_a)
    assert a.pitch_deg == pytest.approx(d_cap)
    assert hot.conflicts.get("thermal_steer_ticks", 0) == 0
    # and below capacity the same hot tick is the rule's (so the comparison above is not vacuous)
    assert hot.actuation(obs(85.0), 0.05).pitch_deg < NET_PITCH and hot.conflicts["thermal_steer_ticks"] == 1


def test_the_rule_state_follows_the_reading_through_a_pid_fallback():
    """Engaged at 85 °C; a guard trip (a NaN pressure) hands over to the PID while the motor cools to 70 °C, below the
    75 °C release point; when HAARN takes over again at 78 °C (inside the hysteresis band) the rule is released: the
    network's collective, as for a vehicle that was never hot. (Before: the state froze during the fallback and the
    tick at 78 °C was still steered.)"""
    c = ctrl()
    assert c.actuation(obs(85.0, t_s=1.0), 0.05).pitch_deg < NET_PITCH - 1.0
    a = c.actuation(obs(70.0, t_s=2.0, pressure_pa=float("nan")), 0.05)
    assert a.pitch_deg == c.pitch_fixed                                   # the PID's tick
    assert c.actuation(obs(70.0, t_s=3.0), 0.05).pitch_deg == c.pitch_fixed   # recovering (2 s of clean checks)
    assert c.actuation(obs(78.0, t_s=5.5), 0.05).pitch_deg == NET_PITCH
    assert c.conflicts["thermal_steer_ticks"] == 1
