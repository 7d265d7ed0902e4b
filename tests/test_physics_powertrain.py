"""Motor, ESC, battery and thermal models."""
import numpy as np
import pytest

from pipeline.physics import PlantParams, atmosphere, battery, esc, motor, plant, thermal, vehicle

P = PlantParams()


def test_motor_energy_balance_exact():
    rng = np.random.default_rng(0)
    om = rng.uniform(0, 6000, 1000)
    q = rng.uniform(0, 8, 1000)
    tw = rng.uniform(-20, 150, 1000)
    mp = motor.motor_point(om, q, tw, P.motor)
    np.testing.assert_allclose(mp.p_elec_w, mp.p_shaft_w + mp.p_loss_w, rtol=0, atol=1e-9)
    np.testing.assert_allclose(mp.p_loss_w, mp.p_copper_w + mp.p_iron_w, rtol=0, atol=1e-9)
    np.testing.assert_allclose(mp.voltage_v, mp.back_emf_v + mp.current_a * motor.winding_resistance_ohm(tw, P.motor))


def test_motor_constants_and_copper_coefficient():
    assert P.motor.kt_nm_per_a == pytest.approx(0.0796, abs=1e-4)
    r20 = P.motor.r20_ohm
    assert float(motor.winding_resistance_ohm(120.0, P.motor)) / r20 == pytest.approx(1.393, abs=1e-3)
    assert float(motor.winding_resistance_ohm(155.0, P.motor)) / r20 == pytest.approx(1.53, abs=1e-2)
    # no-load current rises with speed (iron losses), and is ~1-3 A near the 12S no-load speed
    i0 = motor.no_load_current_a(np.array([1000.0, 3000.0, 5000.0]), P.motor)
    assert np.all(np.diff(i0) > 0) and 1.0 < i0[-1] < 3.0


def test_esc_efficiency_at_hover_and_power_balance():
    mp = motor.motor_point(2450.0, 4.0, 60.0, P.motor)
    ep = esc.esc_point(mp.current_a, mp.voltage_v, P.esc, bus_voltage_v=44.4)
    eff = float(mp.p_elec_w / ep.p_in_w)
    assert 0.93 <= eff <= 0.97
    assert float(ep.bus_current_a * 44.4) == pytest.approx(float(ep.p_in_w), rel=1e-12)


def test_battery_voltage_range_and_sag():
    assert float(battery.open_circuit_voltage(1.0, P.battery)) == pytest.approx(50.4)
    assert float(battery.open_circuit_voltage(0.0, P.battery)) == pytest.approx(36.0)
    soc = np.linspace(0, 1, 50)
    assert np.all(np.diff(battery.open_circuit_voltage(soc, P.battery)) > 0)
    sag = battery.open_circuit_voltage(0.7, P.battery) - battery.terminal_voltage(0.7, 150.0, P.battery)
    assert float(sag) == pytest.approx(150.0 * P.battery.r_internal_ohm)
    assert float(battery.soc_after(1.0, 22.0, 1800.0, P.battery)) == pytest.approx(0.5)


def test_temperature_after_is_the_exact_solution():
    r_th, c_th, p, t_env = 0.7, 800.0, 120.0, 5.0
    fine = 20.0
    dt = 0.01
    for _ in range(int(60 / dt)):   # explicit Euler with a tiny step
        fine += dt * (p - (fine - t_env) / r_th) / c_th
    exact = float(thermal.temperature_after(20.0, p, t_env, r_th, c_th, 60.0))
    assert exact == pytest.approx(fine, abs=2e-3)
    assert float(thermal.temperature_after(20.0, p, t_env, r_th, c_th, 1e6)) == pytest.approx(
        float(thermal.steady_temperature_c(p, t_env, r_th)))


def test_thermal_resistance_rises_with_altitude_at_constant_thrust():
    rhos = atmosphere.isa(np.array([0.0, 2000.0, 4000.0, 5500.0])).density_kgm3
    v = vehicle.downwash_mps(81.7, rhos, P.rotor)
    r = thermal.thermal_resistance(rhos, v, P.thermal)
    assert np.all(np.diff(r) > 0)
    # net cooling h/h0 at 4000 m and 5500 m within physics.md's 0.71-0.86 / 0.61-0.81 band (roughly)
    h_ratio = r[0] / r
    assert 0.7 <= h_ratio[2] <= 0.9 and 0.6 <= h_ratio[3] <= 0.85
    # still air cools less than downwash
    assert float(thermal.thermal_resistance(1.225, 0.0, P.thermal)) > float(r[0])


def _hover_temperature_after(minutes, alt_m, temp_c, pitch_deg, params, dt_s=2.0):
    """Steady rotor/motor operating point at each thermal step (the rotor settles in << dt)."""
    isa = atmosphere.isa(alt_m)
    rho = float(atmosphere.air_density(isa.pressure_pa, temp_c, 0.0))
    thrust = float(vehicle.thrust_required_per_rotor_n(params.vehicle.mtow_kg, 0.0, 0.0, params.vehicle))
    omega = plant.solve_omega_for_thrust(thrust, pitch_deg, rho, temp_c, params.rotor)
    r_th = thermal.thermal_resistance(rho, vehicle.downwash_mps(thrust, rho, params.rotor), params.thermal)
    t_motor = temp_c
    for _ in range(int(minutes * 60 / dt_s)):
        op = plant.steady_state(omega, pitch_deg, rho, temp_c, t_motor, 44.4, params)
        t_motor = float(thermal.temperature_after(t_motor, op.p_loss_w, temp_c, r_th, params.thermal.c_th_j_per_k, dt_s))
    return t_motor


def test_table3_condition_puts_the_motor_in_80_to_100_c():
    """Paper Table 3: 30 min maximum-load hover at 4500 m, 5 C, fixed pitch -> measured peaks 81-98 C."""
    t30 = _hover_temperature_after(30.0, 4500.0, 5.0, P.vehicle.fixed_pitch_deg, P)
    assert 80.0 <= t30 <= 100.0
    # the same hover at sea level, 15 C, ends cooler despite the warmer air
    assert _hover_temperature_after(30.0, 0.0, 15.0, P.vehicle.fixed_pitch_deg, P) < t30
