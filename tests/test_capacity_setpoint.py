"""CapacityRule.setpoint's two-call speed search (the binned point's own speed first, the other 30 only when it is
not feasible) gives the same bits as the one 31-speed call it replaced (issue 15): several air states (binned points
at 0, 2500 and 4500 m, warm and cold, motor hot and cold, voltage high and low), exact conditions spread inside each
bin so that both branches (the first speed feasible, and not) are taken, and demands below and above capacity."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.control.capacity import CapacityRule
from pipeline.physics import atmosphere, plant
from pipeline.physics.params import NOMINAL_BUS_V

from .test_control_haarn import P

LIMIT_A = 80.0


def _setpoint_31(rule: CapacityRule, rho, temp_c, motor_temp_c, voltage_v):
    """The set-point as computed before the change: all 31 speeds in one steady_state call."""
    t, w, d = rule.point(rho, temp_c, motor_temp_c, voltage_v)
    if not np.isfinite(t):
        return float("nan"), float("nan")
    tm = motor_temp_c if np.isfinite(motor_temp_c) else temp_c
    v = voltage_v if np.isfinite(voltage_v) and voltage_v > 1.0 else NOMINAL_BUS_V
    ws = w - np.arange(0.0, 31.0)
    ok = np.asarray(plant.steady_state(ws, d, float(rho), float(temp_c), float(tm), float(v), rule.params,
                                       current_limit_a=rule.current_limit_a).feasible, bool)
    return (float(ws[int(np.argmax(ok))]) if ok.any() else w), d


# (altitude m, air °C, motor °C, bus V): the centres of the bins the exact conditions are spread around
STATES = [(0.0, 15.0, 40.0, 44.0), (2500.0, 0.0, 60.0, 42.0), (4500.0, -14.0, 25.0, 44.0),
          (4500.0, 5.0, 90.0, 40.0)]


def _conditions(alt_m, temp_c, motor_c, volt, n, rng):
    rho0 = round(float(atmosphere.air_density(atmosphere.isa(alt_m).pressure_pa, temp_c, 0.0)), 3)
    return zip(rho0 + rng.uniform(-4.9e-4, 4.9e-4, n), temp_c + rng.uniform(-0.49, 0.49, n),
               5.0 * round(motor_c / 5.0) + rng.uniform(-2.4, 2.4, n), volt + rng.uniform(-0.49, 0.49, n))


@pytest.mark.parametrize("state", STATES)
def test_setpoint_equals_the_31_speed_call(state):
    rule = CapacityRule(P, LIMIT_A)
    rng = np.random.default_rng(15)
    first = later = 0
    for rho, t, tm, v in _conditions(*state, 60, rng):
        new = rule.setpoint(rho, t, tm, v)
        old = _setpoint_31(rule, rho, t, tm, v)
        assert np.array_equal(np.array(new), np.array(old), equal_nan=True), (rho, t, tm, v, new, old)
        assert all(type(a) is type(b) for a, b in zip(new, old))
        w_bin = rule.point(rho, t, tm, v)[1]
        first += new[0] == w_bin
        later += new[0] != w_bin
    assert first and later, (first, later)           # both branches of the two-call search were taken


def test_at_capacity_equals_the_31_speed_call_saturated_and_not():
    rule = CapacityRule(P, LIMIT_A)
    rng = np.random.default_rng(7)
    saturated = unsaturated = 0
    for rho, t, tm, v in _conditions(*STATES[2], 40, rng):
        cap = rule.point(rho, t, tm, v)[0]
        for demand in (0.8 * cap, cap, 1.2 * cap):
            got = rule.at_capacity(demand, rho, t, tm, v)
            if demand > cap:
                saturated += 1
                assert got == _setpoint_31(rule, rho, t, tm, v)
            else:
                unsaturated += 1
                assert got is None
    assert saturated and unsaturated


def test_unknown_air_and_missing_readings():
    rule = CapacityRule(P, LIMIT_A)
    rho = round(float(atmosphere.air_density(atmosphere.isa(1000.0).pressure_pa, 10.0, 0.0)), 3)
    for args in [(float("nan"), 10.0, 30.0, 44.0), (rho, float("nan"), 30.0, 44.0), (rho, 10.2, float("nan"), 44.0),
                 (rho + 3e-4, 10.3, 31.0, float("nan")), (rho - 2e-4, 9.8, 29.0, 0.5)]:
        assert np.array_equal(np.array(rule.setpoint(*args)), np.array(_setpoint_31(rule, *args)), equal_nan=True)


def test_steady_state_feasibility_is_elementwise():
    """What the two-call search relies on: an element's feasibility (and power) is the same bits alone, in the
    30-speed call and in the 31-speed call."""
    rule = CapacityRule(P, LIMIT_A)
    rho, t, tm, v = 0.777, -14.2, 26.0, 44.1
    _, w, d = rule.point(rho, t, tm, v)
    ws = w - np.arange(0.0, 31.0)
    full = plant.steady_state(ws, d, rho, t, tm, v, P, current_limit_a=LIMIT_A)
    tail = plant.steady_state(ws[1:], d, rho, t, tm, v, P, current_limit_a=LIMIT_A)
    assert np.array_equal(np.asarray(full.p_elec_w)[1:], np.asarray(tail.p_elec_w))
    assert np.array_equal(np.asarray(full.feasible)[1:], np.asarray(tail.feasible))
    for i in range(31):
        one = plant.steady_state(ws[i:i + 1], d, rho, t, tm, v, P, current_limit_a=LIMIT_A)
        assert np.asarray(one.p_elec_w)[0] == np.asarray(full.p_elec_w)[i]
        assert bool(np.asarray(one.feasible)[0]) == bool(np.asarray(full.feasible)[i])
