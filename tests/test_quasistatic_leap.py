"""The quasi-static leap holds the steady losses, not the last plant step's transient (issue 11, Table 3)."""
import numpy as np
import pytest

from pipeline.closedloop import harness as S
from pipeline.control.pid import PidController
from pipeline.physics import plant, quasistatic, thermal, vehicle
from pipeline.physics.params import G0_MPS2, PlantParams

ALT, T_AIR = 4500.0, 5.0


def _hover_setup(pitch=12.0, motor_temp=60.0):
    P = PlantParams().replace(battery={"tether_voltage_v": 44.4}, vehicle={"mass_kg": 50.0})
    n = P.vehicle.n_rotors
    env = quasistatic.isa_environment(ALT, T_AIR)
    t_hover = P.vehicle.mass_kg * G0_MPS2 / n
    w = float(plant.solve_omega_for_thrust(t_hover, pitch, env.density_kgm3, env.temp_c, P.rotor))
    op = plant.steady_state(w, pitch, env.density_kgm3, env.temp_c, motor_temp, 44.4, P)
    duty = float(op.voltage_v) / 44.4
    state = plant.PlantState(np.full(n, w), np.full(n, pitch), np.full(n, motor_temp), np.full(n, 30.0), 1.0, ALT,
                             0.0, 0.0, 0.0, -np.inf)
    cmd = plant.Command(np.full(n, duty), np.full(n, pitch), np.full(n, 80.0))
    return P, env, state, cmd, op, t_hover


def _hold(P, env, state, cmd, steps):
    """Plant steps at a fixed command with the vehicle pinned (v_z = 0: the hover the leap represents)."""
    outs = []
    for _ in range(steps):
        state, out = plant.step(state, cmd, env, 0.01, P)
        state = plant.replace_state(state, vz_mps=0.0, alt_m=ALT)
        outs.append(out)
    return state, outs


def test_hover_losses_are_the_plant_s_own_equilibrium_at_the_weight():
    """The held point is where the plant itself settles at the hover duty: thrust = m g / n, and the losses of
    plant.step there equal steady_state's (the two are one model)."""
    P, env, state, cmd, op, t_hover = _hover_setup()
    h, ok = quasistatic.hover_losses(state, env, P, 44.4, 80.0)
    assert ok and h.source == "hover_steady"
    assert h.thrust_n == pytest.approx(np.full(6, t_hover), rel=1e-6)
    st, outs = _hold(P, env, state, cmd, 50)
    assert np.asarray(st.omega_rpm) == pytest.approx(np.asarray(state.omega_rpm), abs=0.5)     # it stays there
    # the first step starts exactly at the hover point (its outputs are at its start state)
    assert np.asarray(outs[0].motor_loss_w) == pytest.approx(h.motor_loss_w, rel=1e-5)
    assert np.asarray(outs[0].esc_loss_w) == pytest.approx(h.esc_loss_w, rel=1e-5)
    assert float(outs[0].bus_current_a) == pytest.approx(h.bus_current_a, rel=1e-5)


def test_a_leap_after_a_transient_holds_the_steady_loss_not_the_last_step():
    """The last step before the leap is accelerating the rotor (ω 150 rpm below the hover point at the hover
    duty: the current is well above steady). The old rule held that step's loss for the whole span; the leap
    now holds the hover's (at the mid-span winding temperature) and lands on the temperature an exact
    integration of the steady loss gives."""
    P, env, state, cmd, op, t_hover = _hover_setup()
    slow = plant.replace_state(state, omega_rpm=np.asarray(state.omega_rpm) - 150.0)
    _, outs = _hold(P, env, slow, cmd, 1)
    last = outs[-1]
    assert float(np.mean(last.motor_current_a)) > 1.10 * float(op.current_a)          # a real transient
    span = 60.0
    held = quasistatic.held_losses(slow, last, env, P, span, 80.0)
    assert held.source == "hover_steady"
    # the same point as from an undisturbed state at the mid-span temperature: the transient is not in it
    tp = P.thermal
    r_m = thermal.thermal_resistance(env.density_kgm3, vehicle.downwash_mps(held.thrust_n, env.density_kgm3, P.rotor),
                                     tp)
    h0, _ = quasistatic.hover_losses(state, env, P, 44.4, 80.0)
    t_end0 = thermal.temperature_after(state.motor_temp_c, h0.motor_loss_w, T_AIR, r_m, tp.c_th_j_per_k, span)
    h_mid, _ = quasistatic.hover_losses(state, env, P, 44.4, 80.0, motor_temp_c=0.5 * (60.0 + t_end0))
    assert held.motor_loss_w == pytest.approx(h_mid.motor_loss_w, rel=1e-9)
    assert np.all(held.motor_loss_w > h0.motor_loss_w)                 # the warmer winding loses more (R_w(T))
    assert np.all(np.asarray(last.motor_loss_w) > 1.2 * held.motor_loss_w)
    new, _ = quasistatic.leap(slow, last, env, P, span, np.full(6, 40.0), 0.8, 30.0, T_AIR, held)
    old, _ = quasistatic.leap(slow, last, env, P, span, np.full(6, 40.0), 0.8, 30.0, T_AIR)
    # reference: the winding integrated in 0.1 s steps with the hover loss re-evaluated at each temperature
    tm = np.full(6, 60.0)
    for _ in range(int(span / 0.1)):
        h, _ = quasistatic.hover_losses(state, env, P, 44.4, 80.0, motor_temp_c=tm)
        tm = thermal.temperature_after(tm, h.motor_loss_w, T_AIR, r_m, tp.c_th_j_per_k, 0.1)
    rise = float(np.mean(tm)) - 60.0
    assert np.asarray(new.motor_temp_c) == pytest.approx(tm, abs=0.005 * rise)      # within 0.5 % of the rise
    assert float(np.mean(old.motor_temp_c)) - float(np.mean(tm)) > 0.2 * rise          # the old rule's bias


def test_an_infeasible_hover_holds_the_burst_mean():
    """Where the hover at the held collective needs more current than the command's limit, the vehicle is not
    in that hover: the leap holds the time average of its burst."""
    P, env, state, cmd, op, t_hover = _hover_setup()
    _, outs = _hold(P, env, state, cmd, 10)
    s = {"motor_loss_w": sum(np.asarray(o.motor_loss_w) for o in outs),
         "esc_loss_w": sum(np.asarray(o.esc_loss_w) for o in outs),
         "thrust_n": sum(np.asarray(o.thrust_n) for o in outs), "bus_current_a": sum(float(o.bus_current_a) for o in outs)}
    burst = quasistatic.burst_mean(s, len(outs))
    held = quasistatic.held_losses(state, outs[-1], env, P, 60.0, 0.5 * float(op.current_a), burst)
    assert held.source == "burst_mean" and held is burst
    assert burst.motor_loss_w == pytest.approx(np.mean([o.motor_loss_w for o in outs], axis=0))


def test_harness_leap_matches_full_rate_winding_temperature():
    """A thermal hover (4500 m, 5 °C, 50 kg, PID, no gusts) with 30 s leaps and 1 s bursts against the same
    run at full rate: the winding temperature after 125 s agrees within 2 % of its rise (measured -0.7 %, with
    gusts -0.7 %; the old last-step rule -0.6 %: the PID has no systematic transient at a burst's end)."""
    P = PlantParams()
    kw = dict(tether_voltage_v=44.4, mass_kg=50.0, gust_sigma_mps=0.0)
    full = S.run(S.Scenario("full", ALT, T_AIR, 125.0, **kw), PidController(P, 80.0), P, 3, model_params=P)
    lp = S.run(S.Scenario("leap", ALT, T_AIR, 125.0, leap={"settle_s": 30.0, "leap_s": 30.0, "burst_s": 1.0}, **kw),
               PidController(P, 80.0), P, 3, model_params=P)
    assert not full.crashed and not lp.crashed, (full.error, lp.error)
    t_end = float(lp.ticks.t_s.iloc[-1])
    ref = float(np.interp(t_end, full.ticks.t_s, full.ticks.motor_temp_c))
    rise = ref - T_AIR
    err = float(lp.ticks.motor_temp_c.iloc[-1]) - ref
    assert abs(err) < 0.02 * rise, (err, rise)


def test_the_housing_surface_follows_the_winding_exactly_through_a_leap():
    """The surface after a 60 s leap equals the harness's own 10 ms lag update driven by the winding's exact
    one-node trajectory (to 0.005 °C); lagging toward the span's end target (the old rule) overstates it."""
    P, env, state, cmd, op, t_hover = _hover_setup(motor_temp=60.0)
    tp = P.thermal
    h, _ = quasistatic.hover_losses(state, env, P, 44.4, 80.0)
    r_m = thermal.thermal_resistance(env.density_kgm3, vehicle.downwash_mps(h.thrust_n, env.density_kgm3, P.rotor), tp)
    f, tau, span, s0 = 0.92, 25.0, 60.0, np.full(6, 50.0)
    got = quasistatic.housing_after(s0, state.motor_temp_c, h.motor_loss_w, T_AIR, r_m, tp.c_th_j_per_k, f, tau, span)
    tm, s, dt = np.full(6, 60.0), s0.copy(), 0.01
    for _ in range(int(round(span / dt))):
        tm = thermal.temperature_after(tm, h.motor_loss_w, T_AIR, r_m, tp.c_th_j_per_k, dt)
        target = T_AIR + f * (tm - T_AIR)
        s = target - (target - s) * np.exp(-dt / tau)
    assert got == pytest.approx(s, abs=0.005)
    end_target = T_AIR + f * (tm - T_AIR)
    old = end_target - (end_target - s0) * np.exp(-span / tau)
    assert np.all(old - s > 0.2), old - s
    # the equal-time-constant branch is the limit of the general one
    e1 = quasistatic.housing_after(s0, 60.0, 100.0, T_AIR, 0.25, 100.0, f, 25.0, span)
    e2 = quasistatic.housing_after(s0, 60.0, 100.0, T_AIR, 0.25, 100.0, f, 25.0 * (1 + 1e-4), span)
    assert e1 == pytest.approx(e2, abs=1e-3)
