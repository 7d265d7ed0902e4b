"""The per-tick static optimum: a bound on every controller's ETE by construction (issue 19, item 1).

For each 20 Hz tick k of a run, with the TRUE conditions of that tick — air density ρ_k and temperature, the
rotor's axial inflow speed c_k = mean(v_z − gust), the motor temperature T_m,k and the bus voltage V_k — and the
thrust the rotor actually delivered, T_k (the tick's mean), the bound power is

    P*_k = n · min_{δ ∈ C_k} P_bus(ω_δ, δ)    with ω_δ solved exactly so that T(ω_δ, δ; ρ_k, c_k) = T_k,

over the candidate collectives C_k = {δ_k (the pitch actually flown, always), δ*(T_k) ± 0.05° (the static
optimum of a 0.1°-grid search at the run's air, where feasible)}. Because the flown pitch is always a
candidate, P*_k ≤ P_static(δ_k, T_k) — the steady power of the point the controller flew — and

    ETE_bound = Σ T_k / Σ P*_k  ≥  Σ T_k / Σ P_k = ETE_controller

whenever the controller's mean power is at least the static power of the point it flew (steady state: the
rotor's kinetic energy and the thermal state do not drift over the window). The search candidates make the
bound tight: it is the least bus power that delivers the thrust actually delivered at that tick. Its ratio is
tested with no slack (tests/test_evaluate_metrics.py). It is *not* the in-loop oracle (a truth-fed controller,
``pipeline.control.oracle``), which flies its own trajectory and can be beaten.
"""
from __future__ import annotations

from functools import lru_cache

import numpy as np
import pandas as pd

from ..physics import plant, rotor
from ..physics.params import PlantParams

THRUST_STEP_N = 2.0      # per rotor: the δ*(T) candidate table's thrust step


@lru_cache(maxsize=512)
def _pitch_table(t_lo: float, t_hi: float, rho_key: float, temp_key: float, tm_key: float, v_key: float,
                 params: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """δ*(T) on a thrust grid [t_lo, t_hi] at rounded air/motor/bus conditions: a 0.5° search, then 0.05°
    within ±0.5° of its best (candidates only: rounding never changes the validity of the bound, each candidate
    is re-solved exactly at the tick's own conditions)."""
    thrust = np.arange(t_lo, t_hi + 1e-9, THRUST_STEP_N)
    r = params.rotor
    coarse = plant.best_pitch_for_thrust(thrust, rho_key, temp_key, tm_key, v_key, params,
                                         pitch_grid_deg=np.arange(r.pitch_min_deg, r.pitch_max_deg + 1e-9, 0.5))
    fine = np.clip(np.asarray(coarse.pitch_deg, float)[:, None] + np.arange(-0.5, 0.5 + 1e-9, 0.05)[None, :],
                   r.pitch_min_deg, r.pitch_max_deg)
    args = [np.full(fine.shape, v) for v in (rho_key, temp_key, tm_key, v_key)]
    om = plant.solve_omega_for_thrust(thrust[:, None], fine, args[0], args[1], r)
    op = plant.steady_state(np.nan_to_num(om, nan=0.0), fine, *args, params)
    cost = np.where(np.isfinite(om) & np.asarray(op.feasible, bool), np.asarray(op.p_elec_w, float), np.inf)
    k = np.argmin(cost, axis=1)
    d = fine[np.arange(len(thrust)), k]
    return thrust, np.where(np.isfinite(cost[np.arange(len(thrust)), k]), d, np.nan)


def _solve_omega(thrust, pitch, rho, temp, climb, omega0, params: PlantParams, n_iter: int = 12):
    """ω with T(ω, δ) = thrust, from omega0, to a relative thrust residual < 1e-10 (NaN: no positive thrust)."""
    omega = np.array(np.broadcast_to(omega0, np.broadcast(thrust, pitch).shape), float)
    for _ in range(n_iter):
        t = rotor.rotor_loads(omega, pitch, rho, temp, params.rotor, climb).thrust_n
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.clip(thrust / t, 0.25, 4.0)
        omega = np.where(t > 0, omega * np.sqrt(ratio), np.nan)
        if np.nanmax(np.abs(ratio - 1.0), initial=0.0) < 1e-10:
            break
    return omega


def bound_power_w(ticks: pd.DataFrame, params: PlantParams, n_rotors: int | None = None,
                  from_s: float = 0.0) -> np.ndarray:
    """P*_k (total, W) for every full-rate row of ``ticks`` at t ≥ ``from_s`` (harness columns; NaN elsewhere)."""
    n = int(n_rotors or params.vehicle.n_rotors)
    out = np.full(len(ticks), np.nan)
    live = ~ticks["leap"].to_numpy(bool) & (ticks["t_s"].to_numpy(float) >= from_s)
    if not live.any():
        return out
    d = ticks[live]
    T = d.thrust_n.to_numpy(float) / n
    rho, tc = d.density_kgm3.to_numpy(float), d.air_temp_c.to_numpy(float)
    climb, tm = d.climb_air_mps.to_numpy(float), d.motor_temp_mean_c.to_numpy(float)
    vb, pitch, w0 = d.bus_voltage_v.to_numpy(float), d.pitch_deg.to_numpy(float), d.omega_rpm.to_numpy(float)
    fin = np.isfinite(T)
    block = 10 * THRUST_STEP_N                     # tables by 20 N blocks: runs of a scenario share them
    b_lo = int(np.floor(np.min(T[fin], initial=20.0) / block))
    b_hi = int(np.floor(np.max(T[fin], initial=20.0) / block))
    keys = (round(float(np.median(rho)), 3), round(float(np.median(tc))), 5.0 * round(float(np.median(tm)) / 5.0),
            round(float(np.median(vb))))
    parts = [_pitch_table(max(b * block, THRUST_STEP_N), (b + 1) * block, *keys, params)
             for b in range(max(b_lo, 0), max(b_hi, 0) + 1)]
    t_grid = np.concatenate([p[0] for p in parts])
    table = np.concatenate([p[1] for p in parts])
    good = np.isfinite(table)
    if good.sum() >= 2:
        d_star = np.interp(T, t_grid[good], table[good], left=np.nan, right=np.nan)
    else:
        d_star = np.full(len(T), np.nan)
    cand = np.stack([pitch, d_star - 0.05, d_star + 0.05], axis=1)           # (N, 3); column 0: flown pitch
    cand = np.clip(cand, params.rotor.pitch_min_deg, params.rotor.pitch_max_deg)
    cand[:, 1:] = np.where(np.isfinite(d_star)[:, None], cand[:, 1:], pitch[:, None])
    col = lambda a: a[:, None]
    omega = _solve_omega(col(T), cand, col(rho), col(tc), col(climb), col(w0), params)
    op = plant.steady_state(np.nan_to_num(omega, nan=0.0), cand, col(rho), col(tc), col(tm), col(vb), params,
                            climb_mps=col(climb))
    p = np.where(np.isfinite(omega), np.asarray(op.p_elec_w, float), np.inf)
    # search candidates count only where the static point is feasible; the flown pitch always counts
    p[:, 1:] = np.where(np.asarray(op.feasible, bool)[:, 1:], p[:, 1:], np.inf)
    out[live] = n * p.min(axis=1)
    return out


def ete_share(ticks: pd.DataFrame, steady_from_s: float) -> dict:
    """ETE of the run, ETE of its bound and their ratio over the steady window (ticks need ``p_bound_w``)."""
    from ..physics.params import G0_MPS2

    d = ticks[(ticks.t_s >= steady_from_s) & ~ticks.leap]
    thr = d.thrust_n.to_numpy(float) / G0_MPS2 * 1000.0
    ete = float(thr.sum() / d.p_elec_w.sum())
    ete_b = float(thr.sum() / d.p_bound_w.sum())
    return {"ete_bound_g_per_w": ete_b, "ete_share_of_bound": ete / ete_b}
