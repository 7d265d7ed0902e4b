"""The per-step static optimum: a bound on every controller's ETE by construction (issue 19, item 1).

Why a per-tick static optimum was not a bound (measured, Table 1 scenario, 4000 m, seed 7, window 10-20 s):
the bus power a controller draws is not the static power of the point it flies. At each 10 ms plant step the
motor delivers the rotor's aerodynamic torque *plus* its inertial torque J dω/dt, so while the rotor slows
down its kinetic energy pays for part of the thrust. The in-loop oracle's ω drifts down over the window
(ΔKE = -96 J over 6 rotors): it drew 12.6 W (0.16 %) less than the static power of the very points it flew,
which is all of its 100.16 % "share" of the per-tick bound; the autopilot -23 W (0.29 %). The other candidates
are small and were measured too: Jensen (tick means of thrust and inflow instead of the steps' own values)
1.7e-6 (oracle) to 3e-5 (PID) of the power; the rotor model has no dynamic-inflow state; bus voltage and
motor temperature are the step's own below. (Altitude / potential energy is in the bound already: the
inflow of each step is its true v_z - gust, so a descending vehicle is also credited in the bound.)

The bound, per plant step i of a run, with the step's TRUE conditions — per rotor r its speed ω, collective δ
and motor temperature T_m at the step's start (the plant evaluates a step's outputs there), the thrust T_ir
it delivered, and the step's air density, air temperature, axial inflow c_i = v_z - gust and bus voltage —

    P_static,i = Σ_r P_bus(ω_ir, δ_ir)                the static bus power of the point flown
    P*_i       = Σ_r min(P_static,ir, min_{δ ∈ C_ir} P_bus(ω_δ, δ))   ω_δ solved so that T(ω_δ, δ) = T_ir
    P_bound,i  = P_i - (P_static,i - P*_i)  =  P*_i + (P_i - P_static,i)

with C_ir = {δ*_ir}: the static optimum pitch of a 0.5° then 0.05° grid search at the run's median conditions,
interpolated in thrust, refined per tick and rotor by the vertex of a parabola through the exact static powers at
it and ±0.1° at the tick's mean conditions; a candidate counts only where its exact point at the step's own
conditions is feasible and delivers T_ir to 1e-9 (tested: P* within 1e-5 of the continuous static optimum);
P_i is the bus power the plant drew. (The flown point's static thrust, numpy BEMT, equals the step kernel's T_ir
to ~1e-12: the two are tested to agree within 1e-9.) P_i - P_static,i is the step's *transient* bus power (the rotor's acceleration through
motor and ESC; zero in steady state, summed per run as ``transient_pct``); P_static,i - P*_i ≥ 0 is what the
static optimum would have saved at that step (the flown point is a candidate of the minimum). Hence, for any
run — steady, limit cycle or transient alike, no applicability criterion —

    Σ P_bound,i ≤ Σ P_i     so     ETE_bound = Σ T / Σ P_bound  ≥  Σ T / Σ P = ETE_controller,

exactly, also in floating point (per tick the saving, a mean of non-negative numbers, is subtracted from the
tick's own logged power, and floating-point sums are monotone). The bound is the least bus power that delivers
the thrust actually delivered at each step's true state, given the rotor's own transient power. It is *not*
the in-loop oracle (a controller with a truth-fed set-point search, ``pipeline.control.oracle``), which flies its
own trajectory and can be beaten. No navigation enters the bound: it is computed after the run from the run's own
logged TRUE plant steps, the same way for every controller (the oracle's altitude hold, like every other's, is fed
the EKF; ``pipeline.closedloop.harness._Batch._demand``), so it carries no truth-versus-EKF asymmetry. Per run,
:func:`bound_ticks` also reports the net rotor kinetic-energy change over the window (``delta_ke_j``) and
``transient_pct`` = Σ (P_i - P_static,i) / Σ P_i: how far from steady the run was.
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
                 params: PlantParams, climb_key: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """δ*(T) on a thrust grid [t_lo, t_hi] at rounded air/motor/bus/inflow conditions: a 0.5° search, then 0.05°
    within ±0.5° of its best (candidates only: rounding never changes the validity of the bound, each candidate
    is re-solved exactly at the tick's own conditions)."""
    thrust = np.arange(t_lo, t_hi + 1e-9, THRUST_STEP_N)
    r = params.rotor
    coarse = plant.best_pitch_for_thrust(thrust, rho_key, temp_key, tm_key, v_key, params,
                                         pitch_grid_deg=np.arange(r.pitch_min_deg, r.pitch_max_deg + 1e-9, 0.5),
                                         climb_mps=climb_key)
    fine = np.clip(np.asarray(coarse.pitch_deg, float)[:, None] + np.arange(-0.5, 0.5 + 1e-9, 0.05)[None, :],
                   r.pitch_min_deg, r.pitch_max_deg)
    args = [np.full(fine.shape, v) for v in (rho_key, temp_key, tm_key, v_key)]
    om = plant.solve_omega_for_thrust(thrust[:, None], fine, args[0], args[1], r, climb_key)
    op = plant.steady_state(np.nan_to_num(om, nan=0.0), fine, *args, params, climb_mps=climb_key)
    cost = np.where(np.isfinite(om) & np.asarray(op.feasible, bool), np.asarray(op.p_elec_w, float), np.inf)
    k = np.argmin(cost, axis=1)
    d = fine[np.arange(len(thrust)), k]
    return thrust, np.where(np.isfinite(cost[np.arange(len(thrust)), k]), d, np.nan)


def _solve_omega(thrust, pitch, rho, temp, climb, omega0, params: PlantParams, n_iter: int = 12,
                 tol: float = 1e-10):
    """ω with T(ω, δ) = thrust, from omega0, to a relative thrust residual < ``tol`` (NaN: no positive thrust or
    not converged). Secant steps in ω² (thrust is nearly linear in ω² at fixed pitch and inflow; the first step
    is the fixed point ω ← ω·sqrt(T*/T)); each element leaves the iteration as soon as it has converged."""
    shape = np.broadcast(thrust, pitch, rho, temp, climb, omega0).shape
    tgt, d, rh, tc, cl, w0 = (np.broadcast_to(np.asarray(v, float), shape).ravel() for v in
                              (thrust, pitch, rho, temp, climb, omega0))
    out = np.full(tgt.shape, np.nan)
    act = np.flatnonzero(np.isfinite(tgt) & (tgt > 0) & np.isfinite(w0) & (w0 > 0))
    x = w0[act] ** 2
    x_prev = t_prev = None
    for _ in range(n_iter):
        if not len(act):
            break
        t = rotor.rotor_loads(np.sqrt(x), d[act], rh[act], tc[act], params.rotor, cl[act]).thrust_n
        t = np.asarray(t, float)
        with np.errstate(divide="ignore", invalid="ignore"):
            res = t / tgt[act] - 1.0
            done = np.abs(res) < tol
            out[act[done]] = np.sqrt(x[done])
            fixed = x * np.clip(tgt[act] / t, 0.0625, 16.0)
            if x_prev is None:
                x_new = fixed
            else:
                sec = x + (tgt[act] - t) * (x - x_prev) / (t - t_prev)
                ok = np.isfinite(sec) & (sec > 0.25 * x) & (sec < 4.0 * x)
                x_new = np.where(ok, sec, fixed)
        keep = ~done & (t > 0) & np.isfinite(x_new)
        act, x_prev, t_prev, x = act[keep], x[keep], t[keep], x_new[keep]
    return out.reshape(shape)


def _static_optimum(T, omega, pitch, tm, rho, tc, climb, vb, group, params: PlantParams):
    """(P_static, P*) per element (W, one rotor): the flown point's static bus power and the least static bus
    power delivering the same thrust at the same conditions (flat arrays of one length; ``group``: the tick of
    each element, whose mean conditions seed the speed solve)."""
    flown = plant.steady_state(omega, pitch, rho, tc, tm, vb, params, climb_mps=climb)
    p_flown = np.asarray(flown.p_elec_w, float)
    p_star = p_flown.copy()
    fin = np.isfinite(T) & (T > 0)
    if not fin.any():
        return p_flown, p_star
    block = 10 * THRUST_STEP_N                     # tables by 20 N blocks: runs of a scenario share them
    b_lo = int(np.floor(np.min(T[fin]) / block))
    b_hi = int(np.floor(np.max(T[fin]) / block))
    keys = (round(float(np.median(rho)), 3), round(float(np.median(tc))), 5.0 * round(float(np.median(tm)) / 5.0),
            round(float(np.median(vb))))
    parts = [_pitch_table(max(b * block, THRUST_STEP_N), (b + 1) * block, *keys, params)
             for b in range(max(b_lo, 0), max(b_hi, 0) + 1)]
    t_grid = np.concatenate([q[0] for q in parts])
    table = np.concatenate([q[1] for q in parts])
    good = np.isfinite(table)
    if good.sum() < 2:
        return p_flown, p_star
    # the candidate: the table's static optimum pitch at the element's thrust (any valid candidate keeps the
    # bound a bound; this one makes it tight)
    r = params.rotor
    cand = np.clip(np.interp(T, t_grid[good], table[good], left=np.nan, right=np.nan), r.pitch_min_deg,
                   r.pitch_max_deg)
    ok = np.isfinite(cand) & fin
    if not ok.any():
        return p_flown, p_star
    idx = np.flatnonzero(ok)
    # per (tick, rotor) group, at the group's mean thrust and conditions (a tick's air and inflow barely move):
    # the table's pitch refined by the vertex of a parabola through the exact static powers at it and ±0.1°
    # (up to ±0.3° away),
    # then ω for the step's own thrust seeded from the group's (scaled by sqrt(T))
    _, inv = np.unique(group[idx], return_inverse=True)
    cnt = np.bincount(inv)
    gm = lambda v: np.bincount(inv, weights=np.asarray(v, float)[idx]) / cnt
    gT, gd, grho, gtc, gcl, gtm, gvb = gm(T), gm(cand), gm(rho), gm(tc), gm(climb), gm(tm), gm(vb)
    h = 0.1
    trio = np.clip(gd[:, None] + np.array([-h, 0.0, h])[None, :], r.pitch_min_deg, r.pitch_max_deg)
    c2 = lambda v: v[:, None]
    # to 1e-7 here: these powers only place the vertex (an error of 1e-7 P moves it by ~1e-4°); every candidate
    # is solved to 1e-10 at its step below
    w3 = _solve_omega(c2(gT), trio, c2(grho), c2(gtc), c2(gcl), c2(gm(omega)), params, tol=1e-7)
    op3 = plant.steady_state(np.nan_to_num(w3, nan=0.0), trio, c2(grho), c2(gtc), c2(gtm), c2(gvb), params,
                             climb_mps=c2(gcl))
    p3 = np.where(np.isfinite(w3) & np.asarray(op3.feasible, bool), np.asarray(op3.p_elec_w, float), np.nan)
    den = p3[:, 0] - 2.0 * p3[:, 1] + p3[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        shift = 0.5 * (p3[:, 0] - p3[:, 2]) / den
    vertex = np.isfinite(shift) & (den > 0) & (np.abs(shift) <= 3.0)     # up to 0.3° from the table's pitch
    lowest = np.nanargmin(np.where(np.isfinite(p3), p3, np.inf), axis=1)
    g_pitch = np.where(vertex, gd + shift * h, trio[np.arange(len(gd)), lowest])
    w_g = np.where(vertex, np.nan, w3[np.arange(len(gd)), lowest])
    need = vertex
    if need.any():
        w_g[need] = _solve_omega(gT[need], g_pitch[need], grho[need], gtc[need], gcl[need], w3[need, 1], params,
                                 tol=1e-7)
    cand[idx] = np.clip(g_pitch[inv], r.pitch_min_deg, r.pitch_max_deg)
    seed = np.nan_to_num(w_g[inv], nan=1.0) * np.sqrt(T[idx] / gT[inv])
    seed = np.where(np.isfinite(w_g[inv]), seed, omega[idx])
    sel = lambda a: np.asarray(a, float)[idx]
    om = _solve_omega(sel(T), cand[idx], sel(rho), sel(tc), sel(climb), seed, params)
    op = plant.steady_state(np.nan_to_num(om, nan=0.0), cand[idx], sel(rho), sel(tc), sel(tm), sel(vb), params,
                            climb_mps=sel(climb))
    with np.errstate(invalid="ignore", divide="ignore"):
        on_thrust = np.abs(np.asarray(op.thrust_n, float) / sel(T) - 1.0) <= 1e-9    # converged: the same thrust
    p = np.where(np.isfinite(om) & on_thrust & np.asarray(op.feasible, bool), np.asarray(op.p_elec_w, float),
                 np.inf)
    p_star[idx] = np.minimum(p_flown[idx], p)
    return p_flown, p_star


def bound_ticks(ticks: pd.DataFrame, steps: dict, params: PlantParams, from_s: float = 0.0):
    """Per tick of ``ticks`` at t ≥ ``from_s`` (not a leap): ``p_bound_w`` and ``p_transient_w`` (NaN elsewhere
    and where a tick has no logged plant step), from the run's logged plant steps ``steps`` (RunResult.substeps);
    and the run's diagnostics over those ticks: transient_pct, delta_ke_j, steps."""
    n_t = len(ticks)
    p_bound = np.full(n_t, np.nan)
    p_trans = np.full(n_t, np.nan)
    diag = {"steps": 0, "transient_pct": float("nan"), "delta_ke_j": float("nan")}
    if steps is None or not len(steps["tick"]) or not n_t:
        return p_bound, p_trans, diag
    live_tick = ~ticks["leap"].to_numpy(bool) & (ticks["t_s"].to_numpy(float) >= from_s)
    k = np.asarray(steps["tick"], np.int64)
    use = (k < n_t) & live_tick[np.minimum(k, n_t - 1)]
    if not use.any():
        return p_bound, p_trans, diag
    k = k[use]
    g = {key: np.asarray(v)[use] for key, v in steps.items() if key != "tick"}
    om, pitch, tm, thr = g["omega_rpm"], g["pitch_deg"], g["motor_temp_c"], g["thrust_n"]
    n_rot = om.shape[1]
    # identical rotors (no per-rotor fault): one column stands for all of them, exactly
    same = all(np.array_equal(a, np.repeat(a[:, :1], n_rot, axis=1)) for a in (om, pitch, tm, thr))
    cols = 1 if same else n_rot
    rep = lambda v: np.repeat(np.asarray(v, float)[:, None], cols, axis=1).ravel()
    flat = lambda a: np.ascontiguousarray(a[:, :cols]).ravel()
    group = (k[:, None] * cols + np.arange(cols)[None, :]).ravel()
    p_flown, p_star = _static_optimum(flat(thr), flat(om), flat(pitch), flat(tm), rep(g["density_kgm3"]),
                                      rep(g["air_temp_c"]), rep(g["climb_air_mps"]), rep(g["bus_voltage_v"]),
                                      group, params)
    mult = n_rot if same else 1
    p_static = mult * p_flown.reshape(-1, cols).sum(axis=1)
    saving = mult * (p_flown - p_star).reshape(-1, cols).sum(axis=1)        # >= 0 element-wise
    saving = np.maximum(saving, 0.0)
    transient = g["p_elec_w"] - p_static
    n_per = np.bincount(k, minlength=n_t)
    has = n_per > 0
    mean = lambda v: np.bincount(k, weights=v, minlength=n_t)[has] / n_per[has]
    p_tick = ticks["p_elec_w"].to_numpy(float)
    p_bound[has] = p_tick[has] - np.maximum(mean(saving), 0.0)
    p_trans[has] = mean(transient)
    J = params.rotor.inertia_kgm2 + params.motor.rotor_inertia_kgm2
    w = om * (np.pi / 30.0)
    diag = {"steps": int(len(k)),
            "transient_pct": float(100.0 * transient.sum() / g["p_elec_w"].sum()),
            # from the first logged step's start to the last one's start (one step short of the window's end)
            "delta_ke_j": float(0.5 * J * (np.sum(w[-1] ** 2) - np.sum(w[0] ** 2)))}
    return p_bound, p_trans, diag
