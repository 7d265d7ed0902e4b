"""Rotor BEMT: hover power and figure of merit, the fixed-pitch torque invariant, stall, Mach and Re effects."""
import dataclasses

import numpy as np
import pytest

from pipeline.physics import PlantParams, atmosphere, plant, rotor, vehicle

P = PlantParams()
HOVER_N = float(vehicle.thrust_required_per_rotor_n(50.0, 0.0, 0.0, P.vehicle))   # 81.7 N


def _isa(alt):
    s = atmosphere.isa(alt)
    return float(s.density_kgm3), float(s.temp_k) - 273.15


def test_hover_thrust_per_rotor_is_81_7_n():
    assert HOVER_N == pytest.approx(81.72, abs=0.01)


def test_50kg_sea_level_hover_power_and_figure_of_merit():
    rho, tc = _isa(0.0)
    for pitch in (P.vehicle.fixed_pitch_deg, 8.0, 14.0):
        omega = plant.solve_omega_for_thrust(HOVER_N, pitch, rho, tc, P.rotor)
        op = plant.steady_state(omega, pitch, rho, tc, 60.0, 44.4, P)
        assert float(op.thrust_n) == pytest.approx(HOVER_N, rel=1e-6)
        assert 900.0 <= float(op.p_elec_w) <= 1600.0, pitch
        assert 0.5 <= float(op.figure_of_merit) <= 0.8, pitch
    omega_fixed = plant.solve_omega_for_thrust(HOVER_N, P.vehicle.fixed_pitch_deg, rho, tc, P.rotor)
    assert 2000.0 <= float(omega_fixed) <= 2600.0
    fm = float(plant.steady_state(omega_fixed, P.vehicle.fixed_pitch_deg, rho, tc, 60.0, 44.4, P).figure_of_merit)
    assert 0.6 <= fm <= 0.75


def test_fixed_pitch_torque_nearly_altitude_independent_at_constant_thrust():
    pitch = P.vehicle.fixed_pitch_deg
    torques, powers, rhos = [], [], []
    for alt in (0.0, 2000.0, 4000.0, 5500.0):
        rho, tc = _isa(alt)
        omega = plant.solve_omega_for_thrust(HOVER_N, pitch, rho, tc, P.rotor)
        loads = rotor.rotor_loads(omega, pitch, rho, tc, P.rotor)
        torques.append(float(loads.torque_nm)); powers.append(float(loads.power_w)); rhos.append(rho)
    torques = np.array(torques)
    assert np.ptp(torques) / torques[0] < 0.03          # "nearly": Re and Mach effects only
    # ... while the speed, hence the power, rises roughly as rho^-1/2
    expected = powers[0] * np.sqrt(rhos[0] / np.array(rhos))
    np.testing.assert_allclose(powers, expected, rtol=0.03)


def test_fixed_pitch_is_near_the_sea_level_best_pitch_and_best_pitch_gains_more_at_altitude():
    gains = []
    for alt in (0.0, 5500.0):
        rho, tc = _isa(alt)
        best = plant.best_pitch_for_thrust(HOVER_N, rho, tc, 40.0, 44.4, P)
        fp = P.vehicle.fixed_pitch_deg
        fixed = plant.steady_state(plant.solve_omega_for_thrust(HOVER_N, fp, rho, tc, P.rotor), fp, rho, tc,
                                   40.0, 44.4, P)
        if alt == 0.0:
            assert abs(float(best.pitch_deg) - fp) <= 0.75
        assert float(best.p_elec_w) <= float(fixed.p_elec_w) + 1e-9
        gains.append(float(fixed.p_elec_w) / float(best.p_elec_w) - 1.0)
    assert gains[1] > gains[0]
    # the best pitch moves up with altitude (Reynolds-number drag rise and iron losses favour lower speed)
    rho0, t0 = _isa(0.0); rho5, t5 = _isa(5500.0)
    assert float(plant.best_pitch_for_thrust(HOVER_N, rho5, t5, 40.0, 44.4, P).pitch_deg) > \
        float(plant.best_pitch_for_thrust(HOVER_N, rho0, t0, 40.0, 44.4, P).pitch_deg)


def test_vectorised_broadcast_matches_scalar_calls():
    om = np.array([1500.0, 2500.0, 3500.0])[:, None]
    pitch = np.array([5.0, 12.0, 20.0, 25.0])[None, :]
    loads = rotor.rotor_loads(om, pitch, 0.9, -5.0, P.rotor)
    assert loads.thrust_n.shape == (3, 4)
    for i in range(3):
        for j in range(4):
            one = rotor.rotor_loads(om[i, 0], pitch[0, j], 0.9, -5.0, P.rotor)
            assert float(one.thrust_n) == pytest.approx(loads.thrust_n[i, j], rel=1e-12)
            assert float(one.torque_nm) == pytest.approx(loads.torque_nm[i, j], rel=1e-12)


def test_thrust_monotone_in_speed_and_pitch_below_stall_and_zero_at_rest():
    rho, tc = _isa(0.0)
    loads = rotor.rotor_loads(np.linspace(500, 4000, 30)[:, None], np.linspace(2, 18, 9)[None, :], rho, tc, P.rotor)
    assert np.all(np.diff(loads.thrust_n, axis=0) > 0)
    assert np.all(np.diff(loads.thrust_n, axis=1) > 0)
    rest = rotor.rotor_loads(0.0, 12.0, rho, tc, P.rotor)
    assert float(rest.thrust_n) == 0.0 and float(rest.torque_nm) == 0.0
    assert np.allclose(loads.power_w, loads.torque_nm * np.linspace(500, 4000, 30)[:, None] * np.pi / 30)


def test_stall_saturates_thrust_and_raises_torque():
    rho, tc = _isa(4000.0)
    pitch = np.linspace(5, 30, 101)
    loads = rotor.rotor_loads(2500.0, pitch, rho, tc, P.rotor)
    dt_dp = np.gradient(loads.thrust_n, pitch)
    assert loads.stalled[-1] and not loads.stalled[0]
    # past stall the thrust gained per degree collapses, while torque keeps rising
    assert dt_dp[-1] < 0.3 * dt_dp[0]
    assert np.all(np.diff(loads.torque_nm) > 0)
    assert np.all(np.isfinite(loads.thrust_n))


def test_tip_mach_drag_rise_and_reynolds_effect_raise_power():
    rho, tc = _isa(0.0)
    no_mach = dataclasses.replace(P.rotor, mach_drag_coeff=0.0)
    slow = rotor.rotor_loads(2500.0, 10.0, rho, tc, P.rotor).power_w / rotor.rotor_loads(2500.0, 10.0, rho, tc, no_mach).power_w
    fast = rotor.rotor_loads(6000.0, 10.0, rho, tc, P.rotor).power_w / rotor.rotor_loads(6000.0, 10.0, rho, tc, no_mach).power_w
    assert float(slow) == pytest.approx(1.0, abs=1e-3)     # hover tip Mach ~0.3: no drag rise
    assert float(fast) > 1.003                             # tip Mach ~0.75: Lock drag rise on the outer stations
    no_re = dataclasses.replace(P.rotor, reynolds_exponent=0.0)
    low_rho = 0.6
    ratio = rotor.rotor_loads(2500.0, 10.0, low_rho, tc, P.rotor).power_w / rotor.rotor_loads(2500.0, 10.0, low_rho, tc, no_re).power_w
    assert float(ratio) > 1.0


def test_climb_reduces_thrust_at_fixed_speed_and_pitch():
    rho, tc = _isa(0.0)
    hover = rotor.rotor_loads(2500.0, 12.0, rho, tc, P.rotor)
    climb = rotor.rotor_loads(2500.0, 12.0, rho, tc, P.rotor, climb_mps=3.0)
    assert float(climb.thrust_n) < float(hover.thrust_n)
