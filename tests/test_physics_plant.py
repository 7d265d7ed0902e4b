"""Plant: feasibility masks, the closed-loop step (stability, consistency with steady state), parameters."""
import json

import numpy as np
import pytest

from pipeline.physics import PlantParams, atmosphere, battery, plant, vehicle

P = PlantParams()
HOVER_N = float(vehicle.thrust_required_per_rotor_n(50.0, 0.0, 0.0, P.vehicle))


def test_50kg_hover_at_5500m_is_feasible_within_current_and_voltage_limits():
    isa = atmosphere.isa(5500.0)
    rho, tc = float(isa.density_kgm3), float(isa.temp_k) - 273.15
    v_bus = float(battery.terminal_voltage(0.3, 160.0, P.battery))      # a third-charged, sagging pack
    omega = np.linspace(1500, 5000, 141)[:, None]
    pitch = np.linspace(0, 30, 121)[None, :]
    op = plant.steady_state(omega, pitch, rho, tc, 90.0, v_bus, P)
    meets = op.feasible & (np.abs(op.thrust_n / HOVER_N - 1) < 0.02)
    assert meets.any()
    assert np.all(op.current_a[meets] <= P.motor.i_max_a)
    assert np.all(op.voltage_v[meets] <= P.esc.max_duty * v_bus)
    best = plant.best_pitch_for_thrust(HOVER_N, rho, tc, 90.0, v_bus, P)
    assert bool(best.feasible) and float(best.thrust_n) == pytest.approx(HOVER_N, rel=1e-6)


def test_masks_flag_each_limit():
    rho, tc = 1.225, 15.0
    op = plant.steady_state(np.array([2400.0, 5500.0, 3500.0, 2400.0]), np.array([10.0, 10.0, 28.0, 35.0]),
                            rho, tc, 40.0, 44.4, P)
    assert op.feasible[0]
    assert not op.voltage_ok[1] and not op.mach_ok[1]           # 5500 rpm: over voltage and tip Mach
    assert not op.current_ok[2]                                 # 28 deg at 3500 rpm: far over I_max
    assert not op.pitch_ok[3] and op.pitch_ok[:3].all()
    assert float(op.ete_g_per_w[0]) == pytest.approx(float(op.thrust_n[0] / 9.80665 * 1000 / op.p_elec_w[0]))
    # bus power = motor electrical + ESC loss = shaft + motor loss + ESC loss
    np.testing.assert_allclose(op.p_elec_w, op.p_shaft_w + op.p_loss_w + op.esc_loss_w, rtol=1e-12)
    cap = plant.steady_state(2400.0, 10.0, rho, tc, 40.0, 44.4, P, current_limit_a=10.0)
    assert not bool(cap.current_ok)


def _settle(dt_s, seconds=6.0, duty=0.5, pitch=10.0, alt=4000.0):
    env = plant.Environment.isa(alt)
    state = plant.PlantState.initial(P, alt_m=alt, temp_c=env.temp_c, ground_alt_m=alt)
    cmd = plant.Command(duty=duty, pitch_cmd_deg=pitch, current_limit_a=80.0)
    for _ in range(int(round(seconds / dt_s))):
        state, out = plant.step(state, cmd, env, dt_s, P)
    return state, out, env


@pytest.mark.parametrize("dt_s", [0.005, 0.01])
def test_step_is_stable_and_agrees_with_steady_state(dt_s):
    state, out, env = _settle(dt_s)
    assert np.all(np.isfinite(state.omega_rpm)) and 1500 < state.omega_rpm[0] < 5000
    assert state.pitch_deg[0] == pytest.approx(10.0, abs=1e-6)
    # the settled speed is where the steady-state motor voltage equals duty x bus voltage
    op = plant.steady_state(state.omega_rpm[0], state.pitch_deg[0], env.density_kgm3, env.temp_c,
                            state.motor_temp_c[0], out.bus_voltage_v, P)
    assert float(op.voltage_v) == pytest.approx(0.5 * out.bus_voltage_v, rel=2e-3)
    assert float(op.thrust_n) == pytest.approx(float(out.thrust_n[0]), rel=2e-3)
    # bus voltage is consistent with the pack's sag at the drawn current
    assert out.bus_voltage_v == pytest.approx(
        float(battery.terminal_voltage(state.soc_frac, out.bus_current_a, P.battery)), abs=0.05)


def test_step_results_converge_with_dt():
    s1, o1, _ = _settle(0.005)
    s2, o2, _ = _settle(0.01)
    assert s1.omega_rpm[0] == pytest.approx(s2.omega_rpm[0], rel=1e-3)
    assert o1.bus_current_a == pytest.approx(o2.bus_current_a, rel=2e-3)


def test_current_limit_caps_motor_current_and_pitch_is_rate_limited():
    env = plant.Environment.isa(0.0)
    state = plant.PlantState.initial(P, temp_c=env.temp_c, omega_rpm=2000.0, pitch_deg=5.0, ground_alt_m=0.0)
    cmd = plant.Command(duty=0.9, pitch_cmd_deg=25.0, current_limit_a=40.0)
    pitches = []
    for _ in range(50):
        state, out = plant.step(state, cmd, env, 0.01, P)
        assert np.all(out.motor_current_a <= 40.0 + 1e-9)
        pitches.append(state.pitch_deg[0])
    assert out.current_limited.all()
    assert np.max(np.diff(pitches)) <= P.rotor.pitch_rate_deg_s * 0.01 + 1e-9


def test_vehicle_climbs_with_excess_thrust_and_rests_on_ground_without():
    state, out, _ = _settle(0.01, seconds=3.0, duty=0.7, pitch=12.0, alt=0.0)
    assert out.total_thrust_n > P.vehicle.mass_kg * 9.80665 and state.vz_mps > 0 and state.alt_m > 0
    state, out, _ = _settle(0.01, seconds=2.0, duty=0.2, pitch=5.0, alt=0.0)
    assert state.alt_m == 0.0 and state.vz_mps == 0.0


def test_battery_soc_integrates_bus_current():
    dt = 0.01
    env = plant.Environment.isa(0.0)
    state = plant.PlantState.initial(P, temp_c=env.temp_c, ground_alt_m=0.0, soc_frac=0.8)
    cmd = plant.Command(duty=0.5, pitch_cmd_deg=10.0)
    charge = 0.0
    for _ in range(300):
        new, out = plant.step(state, cmd, env, dt, P)
        charge += out.bus_current_a * dt
        state = new
    assert state.soc_frac == pytest.approx(0.8 - charge / (3600 * 22.0), abs=1e-12)


def test_params_json_round_trip_and_clear_errors():
    p = PlantParams().replace(motor={"r20_ohm": 0.033}, battery={"tether_voltage_v": 48.0})
    back = PlantParams.from_dict(json.loads(json.dumps(p.to_dict())))
    assert back == p
    assert PlantParams.from_dict({}) == PlantParams()
    with pytest.raises(ValueError, match="motor.*r_20"):
        PlantParams.from_dict({"motor": {"r_20": 0.03}})
    with pytest.raises(ValueError, match="PlantParams.from_dict: unknown key 'propeller'"):
        PlantParams.from_dict({"propeller": {}})
