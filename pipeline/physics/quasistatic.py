"""Air, quasi-static hold (leap) and maximum-thrust helpers shared by the closed-loop harness
(``pipeline.closedloop.harness``) and the envelope (``pipeline.closedloop.envelope``): physics only, no controller.

* :func:`isa_environment` — the air of an ISA altitude (optionally at another temperature), as the harness
  and the envelope both build it;
* :func:`leap` — hold a command for ``span`` seconds while only the slow states advance exactly (winding and
  ESC temperatures by the one-node thermal model, housing lag, state of charge): the quasi-static leap of the
  30-minute thermal runs; the losses it holds (:func:`held_losses`) are the steady hover's at the held
  collective, or the burst's time average where that hover is infeasible — never one step's transient;
* :func:`max_thrust_per_rotor_n` — the largest feasible steady thrust of one rotor (ω × collective grid, or at
  one fixed collective), refined to a few rpm so that no closed-loop run can beat it by the grid's step.
  :func:`max_thrust_at_isa_n` is it at an ISA altitude on the 25-rpm grid (the evaluation's Table 2 capacity).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import atmosphere, battery, plant, thermal, vehicle
from .params import G0_MPS2, NOMINAL_BUS_V, PlantParams

OMEGA_MIN_RPM, OMEGA_MAX_RPM = 500.0, 7000.0


def isa_environment(alt_m: float, temp_c: float | None = None, rh_pct: float = 40.0,
                    gust_mps: float = 0.0) -> plant.Environment:
    """ISA pressure at ``alt_m``; air temperature ``temp_c`` (default: the ISA temperature there)."""
    isa = atmosphere.isa(float(alt_m))
    t = float(isa.temp_k) - 273.15 if temp_c is None else float(temp_c)
    return plant.Environment.from_pressure(float(isa.pressure_pa), t, rh_pct, gust_mps)


class HeldLosses(NamedTuple):
    """What a leap holds, per rotor unless noted: the winding and ESC losses (W), the thrust (N: the downwash
    that sets R_th), the vehicle's total bus current (A: the state of charge) and how they were obtained."""
    motor_loss_w: np.ndarray
    esc_loss_w: np.ndarray
    thrust_n: np.ndarray
    bus_current_a: float
    source: str              # "hover_steady" | "burst_mean" | "last_step"


def burst_mean(outs_sum: dict, n_steps: int) -> HeldLosses:
    """The time average over the ``n_steps`` plant steps of the burst before a leap (sums of the steps'
    ``motor_loss_w``, ``esc_loss_w``, ``thrust_n`` per rotor and ``bus_current_a``, as the harness accumulates
    them; the rotor's axial inflow ``climb_mps`` = v_z − gust is averaged by the harness separately)."""
    k = max(int(n_steps), 1)
    return HeldLosses(np.asarray(outs_sum["motor_loss_w"], float) / k, np.asarray(outs_sum["esc_loss_w"], float) / k,
                      np.asarray(outs_sum["thrust_n"], float) / k, float(outs_sum["bus_current_a"]) / k, "burst_mean")


def hover_losses(state, env, P: PlantParams, bus_voltage_v: float, current_limit_a: float = np.inf,
                 motor_temp_c=None, climb_mps: float = 0.0) -> tuple[HeldLosses, bool]:
    """The losses of the steady vertical flight at the held collective: per rotor, ω solved for
    T = (m g + D(v)) / n at the rotor's pitch with the axial inflow v = ``climb_mps`` (0: hover; D the frame's
    vertical drag) in the air of ``env``, then ``plant.steady_state`` there with the winding at ``motor_temp_c``
    (default: the state's). Returns (losses, feasible): not feasible when that point needs more current than
    ``current_limit_a`` (or the motor/ESC rating) or more voltage than the bus gives."""
    n = P.vehicle.n_rotors
    pitch = np.asarray(state.pitch_deg, float)
    tm = np.asarray(state.motor_temp_c if motor_temp_c is None else motor_temp_c, float)
    v = float(climb_mps) if np.isfinite(climb_mps) else 0.0
    t_hover = (P.vehicle.mass_kg * G0_MPS2 + float(vehicle.vertical_drag_n(v, 0.0, env.density_kgm3, P.vehicle))) / n
    w = plant.solve_omega_for_thrust(np.full(pitch.shape, t_hover), pitch, env.density_kgm3, env.temp_c, P.rotor, v)
    if not np.all(np.isfinite(w)):
        return HeldLosses(np.full(pitch.shape, np.nan), np.full(pitch.shape, np.nan), np.full(pitch.shape, np.nan),
                          np.nan, "hover_steady"), False
    op = plant.steady_state(w, pitch, env.density_kgm3, env.temp_c, tm, float(bus_voltage_v), P, climb_mps=v,
                            current_limit_a=current_limit_a)
    ok = bool(np.all(np.asarray(op.voltage_ok)) and np.all(np.asarray(op.current_ok)))
    return HeldLosses(np.asarray(op.p_loss_w, float), np.asarray(op.esc_loss_w, float), np.asarray(op.thrust_n, float),
                      float(np.sum(op.bus_current_a)), "hover_steady"), ok


def held_losses(state, out, env, P: PlantParams, span: float, current_limit_a: float = np.inf,
                burst: HeldLosses | None = None, t_env: float | None = None, climb_mps: float = 0.0) -> HeldLosses:
    """The losses a leap of ``span`` s holds (see :func:`leap` for the maths): the steady hover at the held
    collective (steady vertical flight at ``climb_mps``, the burst's mean axial inflow: 0 for a vehicle that
    holds altitude) with the winding resistance at the leap's mid-span temperature (one predictor-corrector pass);
    where that hover is not feasible (the vehicle cannot hold altitude at this command: current or voltage
    limit), the burst's time average ``burst``; the last step's outputs only when neither is available."""
    v_bus = float(np.asarray(out.bus_voltage_v, float))
    tp = P.thermal
    t_air = env.temp_c if t_env is None else t_env
    h, ok = hover_losses(state, env, P, v_bus, current_limit_a, climb_mps=climb_mps)
    if ok:          # corrector: the copper loss at the mid-span winding temperature (R_w rises with T)
        r_m = thermal.thermal_resistance(env.density_kgm3, vehicle.downwash_mps(h.thrust_n, env.density_kgm3, P.rotor),
                                         tp)
        tm_end = thermal.temperature_after(state.motor_temp_c, h.motor_loss_w, t_air, r_m, tp.c_th_j_per_k, span)
        h2, ok2 = hover_losses(state, env, P, v_bus, current_limit_a,
                               motor_temp_c=0.5 * (np.asarray(state.motor_temp_c, float) + tm_end), climb_mps=climb_mps)
        if ok2:
            return h2
        return h
    if burst is not None:
        return burst
    return HeldLosses(np.asarray(out.motor_loss_w, float), np.asarray(out.esc_loss_w, float),
                      np.asarray(out.thrust_n, float), float(np.asarray(out.bus_current_a, float)), "last_step")


def housing_after(surface, motor_temp_c, p_loss_w, t_env, r_th, c_th, f_surf: float, tau_surf: float, span: float):
    """The housing surface after ``span`` s, exactly, while the winding follows its one-node solution at a constant
    loss: T(t) = T_ss + (T0 − T_ss) e^(−t/τ_w), τ_w = R_th C_th, and the surface lags τ_s dS/dt = g(t) − S toward
    g(t) = T_env + f (T(t) − T_env) = A + B e^(−t/τ_w), A = T_env + f (T_ss − T_env), B = f (T0 − T_ss):

        S(t) = A + K e^(−t/τ_w) + (S0 − A − K) e^(−t/τ_s),   K = B τ_w / (τ_w − τ_s)
        (τ_w = τ_s: S(t) = A + (S0 − A) e^(−t/τ) + B (t/τ) e^(−t/τ)).

    Lagging toward the span's END target instead (S0 pulled toward g(Δ) for the whole span) ignores that the
    target was lower during the span: it overstates the surface by about B'·[τ_s (1 − e^(−Δ/τ_s)) − Δ e^(−Δ/τ_s)]
    for a target ramping at B' K/s — ~0.3 °C at 1 °C/min with a 25 s housing lag and 60 s leaps, the PT1000
    margin that decides a Table 3 trip."""
    t0 = np.asarray(motor_temp_c, float)
    tw = np.asarray(r_th, float) * float(c_th)
    t_ss = thermal.steady_temperature_c(p_loss_w, t_env, r_th)
    a = t_env + f_surf * (t_ss - t_env)
    b = f_surf * (t0 - t_ss)
    s0 = np.asarray(surface, float)
    ew, es = np.exp(-span / tw), np.exp(-span / tau_surf)
    near = np.abs(tw - tau_surf) < 1e-6 * tau_surf
    k = np.where(near, 0.0, b * tw / np.where(near, 1.0, tw - tau_surf))
    general = a + k * ew + (s0 - a - k) * es
    equal = a + (s0 - a) * es + b * (span / tau_surf) * es
    return np.where(near, equal, general)


def leap(state, out, env, P: PlantParams, span: float, surface, f_surf: float, tau_surf: float, t_env: float,
         held: HeldLosses | None = None):
    """(state after ``span`` s at the held command, housing surface temperature): only the slow states move.

    The slow states obey, per rotor, the one-node model the plant steps with

        C_th dT/dt = P_loss(t) - (T - T_env)/R_th(t),

    whose exact solution over the span for constant R_th is

        T(t0+Δ) = T_env + (T(t0) - T_env) e^(-Δ/τ) + (R_th/τ) ∫_0^Δ e^(-(Δ-s)/τ) P_loss(t0+s) ds,  τ = R_th C_th.

    With Δ = 60-120 s ≪ τ ≈ 8 min the weight e^(-(Δ-s)/τ) is nearly flat, so what the leap needs is the
    time-mean loss P̄ of the closed loop over the span: T(t0+Δ) = T_ss + (T(t0) - T_ss) e^(-Δ/τ) with
    T_ss = T_env + P̄ R_th (``thermal.temperature_after``). Holding the loss of the LAST 10 ms step instead
    holds whatever transient that step had (the current accelerating the rotor after the burst's
    re-equilibration, a gust): a bias of several per cent of I² for 60-120 s, repeated every leap.

    P̄ of the closed loop in steady vertical flight: over a span the vehicle's mean acceleration is zero, so the
    mean thrust is the weight plus the frame's drag at the mean vertical airspeed v (v = 0 for a vehicle that
    holds altitude; v is the burst's mean v_z − gust, so a vehicle that drifts is taken at its drift), at the
    collective the controller holds. The losses are functions of (ω, δ, v, T_winding, ρ): at that δ and v,
    ω is fixed by T(ω, δ, v) = (m g + D(v)) / n, so P̄ ≈ P_loss of ``plant.steady_state`` there
    (:func:`hover_losses`) — deterministic, the same rule for every controller, no transient in it. Neglected: the gust-driven fluctuation around that point
    (E[I²] − E[I]², second order in the gust's relative thrust change, ~0.1 %), and the R_th change over
    the span. The copper loss I² R_w(T) grows as the winding warms during the span; the loss is taken at
    the mid-span temperature (predictor: the span at T(t0); corrector: P_loss at (T(t0)+T(t0+Δ))/2), the
    trapezoid value of the loss over a nearly linear temperature ramp. A vehicle that cannot hover at its
    command (the point needs more current than its limit, or more voltage than the bus) is not in that
    hover; it holds the time average of its burst (``held`` from :func:`burst_mean`) instead.

    ``held`` given (from :func:`held_losses`): those losses; None: the last step's outputs (the old rule,
    kept for callers without a burst). ESC temperature likewise with its own R and C; the SOC with the held
    bus current; the housing surface exactly along the winding's exponential (:func:`housing_after`)."""
    tp, rp = P.thermal, P.rotor
    if held is None:
        held = HeldLosses(np.asarray(out.motor_loss_w, float), np.asarray(out.esc_loss_w, float),
                          np.asarray(out.thrust_n, float), float(np.asarray(out.bus_current_a, float)), "last_step")
    v_dw = vehicle.downwash_mps(held.thrust_n, env.density_kgm3, rp)
    r_m = thermal.thermal_resistance(env.density_kgm3, v_dw, tp)
    r_e = thermal.esc_thermal_resistance(env.density_kgm3, v_dw, tp)
    tm = thermal.temperature_after(state.motor_temp_c, held.motor_loss_w, env.temp_c, r_m, tp.c_th_j_per_k, span)
    te = thermal.temperature_after(state.esc_temp_c, held.esc_loss_w, env.temp_c, r_e, tp.esc_c_th_j_per_k, span)
    surface = housing_after(surface, state.motor_temp_c, held.motor_loss_w, t_env, r_m, tp.c_th_j_per_k, f_surf,
                            tau_surf, span)
    soc = float(battery.soc_after(state.soc_frac, held.bus_current_a, span, P.battery))
    return plant.replace_state(state, motor_temp_c=np.asarray(tm, float), esc_temp_c=np.asarray(te, float),
                               soc_frac=soc, time_s=state.time_s + span), surface


def max_thrust_per_rotor_n(env: plant.Environment, params: PlantParams, current_limit_a: float,
                           voltage_v: float = NOMINAL_BUS_V, pitch_deg=None, motor_temp_c: float | None = None,
                           refine: bool = True) -> float:
    """Largest feasible steady thrust of one rotor in ``env``: over the collective range (0.5° grid) or at
    ``pitch_deg``, ω on a 25-rpm grid, then (``refine``) 1-rpm steps and 0.05° around the best point."""
    return max_thrust_point(env, params, current_limit_a, voltage_v, pitch_deg, motor_temp_c, refine)[0]


def max_thrust_at_isa_n(alt_m: float, temp_c: float, rh_pct: float, params: PlantParams, current_limit_a: float,
                        voltage_v: float = NOMINAL_BUS_V) -> float:
    """Largest feasible steady thrust of one rotor at ISA pressure at ``alt_m`` in air at ``temp_c`` / ``rh_pct``
    (the motor at the air temperature): :func:`max_thrust_per_rotor_n` on its 25-rpm grid, no refinement (the
    evaluation's Table 2 capacity)."""
    env = isa_environment(alt_m, temp_c, rh_pct)
    return max_thrust_per_rotor_n(env, params, current_limit_a, voltage_v, refine=False)


def max_thrust_point(env: plant.Environment, params: PlantParams, current_limit_a: float,
                     voltage_v: float = NOMINAL_BUS_V, pitch_deg=None, motor_temp_c: float | None = None,
                     refine: bool = True) -> tuple[float, float, float]:
    """(thrust N, ω rpm, δ °) of the largest feasible steady thrust of one rotor (:func:`max_thrust_per_rotor_n`,
    the same search): the max-thrust set-point. (0, ω, δ) of the first grid point if no point is feasible."""
    r = params.rotor
    tm = env.temp_c if motor_temp_c is None else float(motor_temp_c)

    def best(w, d):
        op = plant.steady_state(w, d, env.density_kgm3, env.temp_c, tm, voltage_v, params,
                                current_limit_a=current_limit_a)
        t = np.where(np.asarray(op.feasible, bool), np.asarray(op.thrust_n, float), 0.0)
        k = np.unravel_index(np.argmax(t), t.shape)
        return float(t[k]), float(np.broadcast_to(w, t.shape)[k]), float(np.broadcast_to(d, t.shape)[k])

    w = np.linspace(OMEGA_MIN_RPM, OMEGA_MAX_RPM, 261)[:, None]
    d = (np.arange(r.pitch_min_deg, r.pitch_max_deg + 1e-9, 0.5) if pitch_deg is None
         else np.array([float(pitch_deg)]))[None, :]
    coarse = best(w, d)
    t0, w0, d0 = coarse
    if not refine or t0 <= 0.0:
        return coarse
    wf = np.clip(np.arange(w0 - 30.0, w0 + 30.0 + 1e-9, 1.0), OMEGA_MIN_RPM, OMEGA_MAX_RPM)[:, None]
    df = (np.clip(np.arange(d0 - 0.5, d0 + 0.5 + 1e-9, 0.05), r.pitch_min_deg, r.pitch_max_deg)
          if pitch_deg is None else np.array([float(pitch_deg)]))[None, :]
    fine = best(wf, df)
    return fine if fine[0] > t0 else coarse
