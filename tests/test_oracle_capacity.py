"""The oracle at the envelope's edge: a thrust demand beyond the true plant gets the most thrust the plant can
give, not the search's least-power infeasible answer (which left the oracle short of the payload it can lift,
while haarn's demand was capped at capacity: an uneven comparison a reviewer measured at 4500 m, 88 kg). It is the
capacity rule of every variable-pitch controller (pipeline.control.capacity), on the oracle's true plant."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.control.capacity import CapacityRule
from pipeline.control.oracle import OracleController
from pipeline.physics import atmosphere, plant, quasistatic

from .test_control_haarn import P


def _delivered(ctrl, t_dem, rho, temp_c, v_bus):
    w, d = ctrl.best(t_dem, rho, temp_c, temp_c, v_bus, 0.0)
    op = plant.steady_state(w, d, rho, temp_c, temp_c, v_bus, P, current_limit_a=ctrl.current_limit_a)
    return float(op.thrust_n), bool(np.all(op.feasible))


def test_an_infeasible_demand_flies_at_capacity():
    temp_c, v_bus = 5.0, 44.0
    rho = float(atmosphere.air_density(atmosphere.isa(4500.0).pressure_pa, temp_c, 0.0))
    oracle = OracleController(P, 80)
    cap = quasistatic.max_thrust_per_rotor_n(plant.Environment(rho, temp_c, float("nan")), P, 80, v_bus,
                                             motor_temp_c=temp_c, refine=False)
    t_over = 1.3 * cap
    old = plant.best_pitch_for_thrust(round(t_over / 0.25) * 0.25, rho, temp_c, temp_c, v_bus, P,
                                      pitch_grid_deg=oracle.grid)
    assert not bool(np.all(old.feasible))            # the case exists: the plain search has no feasible point
    thrust, feasible = _delivered(oracle, t_over, rho, temp_c, v_bus)
    assert feasible
    assert thrust >= 0.98 * cap, (thrust, cap)
    # the old answer is a command the plant cannot hold (voltage/current/Mach limits): in closed loop the ESC
    # clamps it at whatever its least-power collective gives, short of the capacity
    assert (float(old.omega_rpm), float(old.pitch_deg)) != oracle.best(t_over, rho, temp_c, temp_c, v_bus, 0.0)
    # the one rule: the oracle's answer is CapacityRule's set-point on its (true) plant, in its (true) air
    assert oracle.best(t_over, rho, temp_c, temp_c, v_bus, 0.0) == CapacityRule(P, 80).setpoint(rho, temp_c, temp_c,
                                                                                                  v_bus)


def test_a_feasible_demand_is_unchanged():
    temp_c, v_bus = 5.0, 44.0
    rho = float(atmosphere.air_density(atmosphere.isa(4500.0).pressure_pa, temp_c, 0.0))
    oracle = OracleController(P, 80)
    t = 80.0
    op = plant.best_pitch_for_thrust(t, rho, temp_c, temp_c, v_bus, P, pitch_grid_deg=oracle.grid)
    assert bool(np.all(op.feasible))
    assert oracle.best(t, rho, temp_c, temp_c, v_bus, 0.0) == (float(op.omega_rpm), float(op.pitch_deg))


def test_max_thrust_point_is_the_capacity_search_and_the_rule_flies_it():
    """quasistatic.max_thrust_point is max_thrust_per_rotor_n's search (the same thrust, bit for bit), and the
    capacity rule's set-point is feasible in the exact air and delivers that capacity to within the binning."""
    for alt, temp_c in ((0.0, 15.0), (4500.0, -14.25), (4500.0, 5.0), (8000.0, -37.0)):
        rho = float(atmosphere.air_density(atmosphere.isa(alt).pressure_pa, temp_c, 0.0))
        env = plant.Environment(rho, temp_c, float("nan"))
        for refine in (False, True):
            t, w, d = quasistatic.max_thrust_point(env, P, 80.0, 44.0, motor_temp_c=40.0, refine=refine)
            assert t == quasistatic.max_thrust_per_rotor_n(env, P, 80.0, 44.0, motor_temp_c=40.0, refine=refine)
            op = plant.steady_state(w, d, rho, temp_c, 40.0, 44.0, P, current_limit_a=80.0)
            assert bool(op.feasible) and float(op.thrust_n) == t
        w, d = CapacityRule(P, 80.0).setpoint(rho, temp_c, 40.0, 44.0)
        op = plant.steady_state(w, d, rho, temp_c, 40.0, 44.0, P, current_limit_a=80.0)
        assert bool(op.feasible) and float(op.thrust_n) == pytest.approx(t, rel=3e-3), (alt, float(op.thrust_n), t)
        assert CapacityRule(P, 80.0).at_capacity(0.9 * t, rho, temp_c, 40.0, 44.0) is None
        assert CapacityRule(P, 80.0).at_capacity(1.1 * t, rho, temp_c, 40.0, 44.0) == (w, d)
