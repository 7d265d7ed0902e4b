"""The oracle at the envelope's edge: a thrust demand beyond the true plant gets the most thrust the plant can
give, not the search's least-power infeasible answer (which left the oracle short of the payload it can lift,
while haarn's demand was capped at capacity: an uneven comparison a reviewer measured at 4500 m, 88 kg)."""
from __future__ import annotations

import numpy as np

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


def test_a_feasible_demand_is_unchanged():
    temp_c, v_bus = 5.0, 44.0
    rho = float(atmosphere.air_density(atmosphere.isa(4500.0).pressure_pa, temp_c, 0.0))
    oracle = OracleController(P, 80)
    t = 80.0
    op = plant.best_pitch_for_thrust(t, rho, temp_c, temp_c, v_bus, P, pitch_grid_deg=oracle.grid)
    assert bool(np.all(op.feasible))
    assert oracle.best(t, rho, temp_c, temp_c, v_bus, 0.0) == (float(op.omega_rpm), float(op.pitch_deg))
