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
