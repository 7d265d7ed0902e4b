"""Air, quasi-static hold (leap) and maximum-thrust helpers shared by the closed-loop harness
(``pipeline.scenarios``) and the envelope (``pipeline.closedloop.envelope``): physics only, no controller.

* :func:`isa_environment` — the air of an ISA altitude (optionally at another temperature), as the harness
  and the envelope both build it;
* :func:`leap` — hold a command for ``span`` seconds while only the slow states advance exactly (winding and
  ESC temperatures by the one-node thermal model with the losses of the last step, housing lag, state of
  charge): the quasi-static leap of the 30-minute thermal runs;
* :func:`max_thrust_per_rotor_n` — the largest feasible steady thrust of one rotor (ω × collective grid, or at
  one fixed collective), refined to a few rpm so that no closed-loop run can beat it by the grid's step.
"""
from __future__ import annotations

import numpy as np

from . import atmosphere, battery, plant, thermal, vehicle
from .params import NOMINAL_BUS_V, PlantParams

OMEGA_MIN_RPM, OMEGA_MAX_RPM = 500.0, 7000.0


def isa_environment(alt_m: float, temp_c: float | None = None, rh_pct: float = 40.0,
                    gust_mps: float = 0.0) -> plant.Environment:
    """ISA pressure at ``alt_m``; air temperature ``temp_c`` (default: the ISA temperature there)."""
    isa = atmosphere.isa(float(alt_m))
    t = float(isa.temp_k) - 273.15 if temp_c is None else float(temp_c)
    return plant.Environment.from_pressure(float(isa.pressure_pa), t, rh_pct, gust_mps)


def leap(state, out, env, P: PlantParams, span: float, surface, f_surf: float, tau_surf: float, t_env: float):
    """(state after ``span`` s at the held command, housing surface temperature): only the slow states move."""
    tp, rp = P.thermal, P.rotor
    v_dw = vehicle.downwash_mps(out.thrust_n, env.density_kgm3, rp)
    r_m = thermal.thermal_resistance(env.density_kgm3, v_dw, tp)
    r_e = thermal.esc_thermal_resistance(env.density_kgm3, v_dw, tp)
    tm = thermal.temperature_after(state.motor_temp_c, out.motor_loss_w, env.temp_c, r_m, tp.c_th_j_per_k, span)
    te = thermal.temperature_after(state.esc_temp_c, out.esc_loss_w, env.temp_c, r_e, tp.esc_c_th_j_per_k, span)
    target = t_env + f_surf * (tm - t_env)
    surface = target - (target - surface) * np.exp(-span / tau_surf)
    soc = float(battery.soc_after(state.soc_frac, out.bus_current_a, span, P.battery))
    return plant.replace_state(state, motor_temp_c=np.asarray(tm, float), esc_temp_c=np.asarray(te, float),
                               soc_frac=soc, time_s=state.time_s + span), surface


def max_thrust_per_rotor_n(env: plant.Environment, params: PlantParams, current_limit_a: float,
                           voltage_v: float = NOMINAL_BUS_V, pitch_deg=None, motor_temp_c: float | None = None,
                           refine: bool = True) -> float:
    """Largest feasible steady thrust of one rotor in ``env``: over the collective range (0.5° grid) or at
    ``pitch_deg``, ω on a 25-rpm grid, then (``refine``) 1-rpm steps and 0.05° around the best point."""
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
    t0, w0, d0 = best(w, d)
    if not refine or t0 <= 0.0:
        return t0
    wf = np.clip(np.arange(w0 - 30.0, w0 + 30.0 + 1e-9, 1.0), OMEGA_MIN_RPM, OMEGA_MAX_RPM)[:, None]
    df = (np.clip(np.arange(d0 - 0.5, d0 + 0.5 + 1e-9, 0.05), r.pitch_min_deg, r.pitch_max_deg)
          if pitch_deg is None else np.array([float(pitch_deg)]))[None, :]
    return max(t0, best(wf, df)[0])
