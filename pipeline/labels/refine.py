"""Step 2 of the search (paper §3.2): the exact local refinement around the grid's best δ.

At that δ and its two grid neighbours ω is re-solved on the exact rotor (Newton on ln T(ln ω) from the
table's speed, with the table's slope s = d ln C_T/d ln M, then secant steps; a sample stops once
|T/T_req - 1| <= :data:`EXACT_THRUST_RTOL`, at most ``exact_iter`` steps), the three exact powers give a
parabola whose vertex is evaluated too; if a neighbour is infeasible the feasibility boundary between them is
bisected (``boundary_iter`` halvings) because constrained optima sit on it. The best exact feasible point is
the label. :func:`refine` runs the numba kernel :func:`_refine_kernel` (sample by sample, each exact point
through the rotor's own BEMT kernel, stopping per sample); :func:`refine_reference` (all samples at once, on
:func:`pipeline.physics.plant.steady_state`) is the reference it is tested against
(tests/test_label_kernels.py: the same points to rounding).
"""
from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np

from ..physics import plant, rotor
from ..physics.params import G0_MPS2, PlantParams
from .grid import GridGuide
from .problem import LabelConfig, LabelInputs
from .table import RotorTable


#: the exact thrust solve stops once |T/T_req - 1| <= this (~0.01 rpm of speed: the resolution the former
#: fixed three iterations reached; see exact_solve)
EXACT_THRUST_RTOL = 1e-5


def exact_solve(thrust_req, pitch, omega0, inp: LabelInputs, params: PlantParams, n_iter: int, slope=None,
                rtol: float = EXACT_THRUST_RTOL):
    """Exact thrust solve at fixed pitch, then the plant's operating point. Returns (op, speed resolution).

    Newton on ln T(ln omega) = ln T_req: the first step with the slope d ln T/d ln omega = 2 + s, s the table's
    d ln C_T/d ln M there (``slope``; 0 gives the plain fixed point omega <- omega sqrt(T_req/T)), later steps
    with the secant slope of the last two exact points. A sample stops as soon as its thrust is within
    ``rtol`` of T_req; at most ``n_iter`` steps (``1 + n_iter`` rotor evaluations), and the rotor loads of the
    last point are those of the operating point (not evaluated again). The resolution returned is the speed
    error the final thrust residual implies, omega |T/T_req - 1|/(2 + s).
    """
    n = len(inp)
    pitch = np.ascontiguousarray(np.broadcast_to(np.asarray(pitch, dtype=float), (n,)))
    omega = np.array(np.broadcast_to(np.asarray(omega0, dtype=float), (n,)), dtype=float)
    rho, tc = inp.density_kgm3, inp.temp_c
    loads = [np.array(x) for x in rotor.rotor_loads(omega, pitch, rho, tc, params.rotor)]
    g0 = 2.0 + (np.zeros(n) if slope is None else np.clip(np.nan_to_num(np.asarray(slope, dtype=float)), -1.0, 2.0))
    prev_w, prev_t = omega.copy(), loads[0].copy()
    for it in range(n_iter):
        t = loads[0]
        act = np.flatnonzero(~(np.abs(t / thrust_req - 1.0) <= rtol))
        if not act.size:
            break
        w, tt = omega[act], t[act]
        g = g0[act]
        if it:
            with np.errstate(divide="ignore", invalid="ignore"):
                sec = (np.log(np.maximum(tt, 1e-9) / np.maximum(prev_t[act], 1e-9)) / np.log(w / prev_w[act]))
            g = np.where(np.isfinite(sec) & (sec > 1.0) & (sec < 4.0), sec, g)
        new = w * np.clip(thrust_req[act] / np.maximum(tt, 1e-9), 0.25, 4.0) ** (1.0 / g)
        prev_w[act], prev_t[act] = w, tt
        omega[act] = new
        sub = rotor.rotor_loads(new, pitch[act], rho[act], tc[act], params.rotor)
        for arr, v in zip(loads, sub):
            arr[act] = v
    loads = rotor.RotorLoads(*loads)
    op = plant.steady_state(omega, pitch, rho, tc, inp.motor_temp_c, inp.bus_voltage_v, params,
                            current_limit_a=inp.cap(), loads=loads)
    resolution = np.abs(omega) * np.abs(loads.thrust_n / thrust_req - 1.0) / g0
    return op, resolution


def better(op_new, op_best, thrust_req, tol):
    """Mask where the new exact point is feasible, on thrust, and cheaper than the best so far."""
    on_thrust = np.abs(op_new.thrust_n - thrust_req) <= tol * thrust_req
    good = op_new.feasible & on_thrust & np.isfinite(op_new.p_elec_w)
    if op_best is None:
        return good
    best_ok = op_best.feasible & (np.abs(op_best.thrust_n - thrust_req) <= tol * thrust_req)
    return good & (~best_ok | (op_new.p_elec_w < op_best.p_elec_w))


def merge(mask, new, best):
    return type(new)(*(np.where(mask, n, b) for n, b in zip(new, best)))


def take_rows(op, sel):
    """The rows ``sel`` of an OperatingPoint."""
    return type(op)(*(np.asarray(x)[sel] for x in op))


def assign_rows(op, sel, sub):
    """A copy of OperatingPoint ``op`` with rows ``sel`` replaced by those of ``sub``."""
    out = type(op)(*(np.asarray(b).copy() for b in op))
    for b, s in zip(out, sub):
        b[sel] = s
    return out


def refine_reference(inp: LabelInputs, grid: GridGuide, params: PlantParams, table: RotorTable, config: LabelConfig):
    """Exact refinement around grid index ``grid.best_i``; returns (op, ok, speed resolution, bracket)."""
    n_p = table.shape[0]
    treq, tol = inp.thrust_req_n, config.thrust_tol_frac
    pitch_of = table.pitch_deg
    idx = [np.clip(grid.best_i + k, 0, n_p - 1) for k in (-1, 0, 1)]
    ops, steps = [], []
    for t, ii in enumerate(idx):
        om0 = grid.omega3[:, t]
        om0 = np.where(np.isfinite(om0), om0, grid.omega3[:, 1])
        op, st = exact_solve(treq, pitch_of[ii], om0, inp, params, config.exact_iter, grid.slope3[:, t])
        ops.append(op)
        steps.append(st)
    best = ops[1]
    for op in (ops[0], ops[2]):
        best = merge(better(op, best, treq, tol), op, best)
    best, st_v = _vertex_step(inp, ops, idx, best, grid.slope3[:, 1], params, table, config)
    steps.append(st_v)
    best, bracket = _boundary_step(inp, ops, idx, best, grid.slope3[:, 1], params, table, config)
    best_ok = best.feasible & (np.abs(best.thrust_n - treq) <= tol * treq)
    return best, best_ok, np.maximum.reduce(steps), bracket


def _vertex_step(inp: LabelInputs, ops, idx, best, slope_c, params: PlantParams, table: RotorTable,
                 config: LabelConfig):
    """The vertex of the parabola through the three exact powers (interior points only), solved exactly
    where it exists and kept where it is better; returns (best, speed resolution of the vertex or 0)."""
    treq, tol = inp.thrust_req_n, config.thrust_tol_frac
    p_m, p_0, p_p = (np.where(o.feasible, o.p_elec_w, np.nan) for o in ops)
    denom = p_m - 2.0 * p_0 + p_p
    with np.errstate(invalid="ignore", divide="ignore"):
        shift = 0.5 * (p_m - p_p) / denom
    vertex_ok = np.isfinite(shift) & (denom > 0) & (np.abs(shift) < 1.0) & (idx[0] != idx[1]) & (idx[2] != idx[1])
    steps = np.zeros(len(inp))
    sel = np.flatnonzero(vertex_ok)      # only where a vertex exists: each sample's solve is its own
    if not sel.size:
        return best, steps
    pitch_v = table.pitch_deg[idx[1][sel]] + shift[sel] * config.pitch_step_deg
    sub_best = take_rows(best, sel)
    op_v, steps[sel] = exact_solve(treq[sel], pitch_v, sub_best.omega_rpm, inp.take(sel), params,
                                    config.exact_iter, slope_c[sel])
    return assign_rows(best, sel, merge(better(op_v, sub_best, treq[sel], tol), op_v, sub_best)), steps


def _boundary_step(inp: LabelInputs, ops, idx, best, slope_c, params: PlantParams, table: RotorTable,
                   config: LabelConfig):
    """Between the centre (feasible) and an infeasible neighbour, bisect the feasibility boundary
    (constrained optima sit on it); returns (best, width of the bisected bracket, 0 where no boundary)."""
    tol = config.thrust_tol_frac
    pitch_of = table.pitch_deg
    bracket = np.zeros(len(inp))
    for side in (0, 2):
        need = ops[1].feasible & ~ops[side].feasible & (idx[side] != idx[1])
        if not need.any():
            continue
        sel = np.flatnonzero(need)
        sub = inp.take(sel)
        good_p = pitch_of[idx[1][sel]].astype(float)
        bad_p = pitch_of[idx[side][sel]].astype(float)
        om = ops[1].omega_rpm[sel]
        sub_best = take_rows(best, sel)
        for _ in range(config.boundary_iter):
            mid = 0.5 * (good_p + bad_p)
            op_mid, _st = exact_solve(sub.thrust_req_n, mid, om, sub, params, config.exact_iter, slope_c[sel])
            feas = op_mid.feasible & (np.abs(op_mid.thrust_n - sub.thrust_req_n) <= tol * sub.thrust_req_n)
            good_p = np.where(feas, mid, good_p)
            bad_p = np.where(feas, bad_p, mid)
            om = np.where(feas, op_mid.omega_rpm, om)
            sub_best = merge(better(op_mid, sub_best, sub.thrust_req_n, tol), op_mid, sub_best)
        bracket[sel] = np.maximum(bracket[sel], np.abs(good_p - bad_p))
        best = assign_rows(best, sel, sub_best)
    return best, bracket


# One exact point of the refinement, a row of 8 floats: speed, pitch, thrust, bus power, motor current, ETE,
# feasible (1/0) and the speed resolution of its thrust solve.
_OMEGA, _PITCH, _THRUST, _POWER, _CURRENT, _ETE, _FEASIBLE, _STEP = range(8)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _exact_point(omega_rpm, pitch_deg, rho, temp_c, motor_temp_c, bus_v, i_lim, rc, mc, buf, out):
    """:func:`pipeline.physics.plant.steady_state` of one point (the rotor by the BEMT kernel itself, on the
    one-element rows of ``buf``: the same loads as ``rotor.rotor_loads``) into ``out``; returns the thrust."""
    buf[0, 0], buf[1, 0] = omega_rpm * (np.pi / 30.0), pitch_deg * (np.pi / 180.0)
    buf[2, 0], buf[3, 0], buf[4, 0] = rho, temp_c + 273.15, 0.0
    rotor._bemt_kernel(buf[0], buf[1], buf[2], buf[3], buf[4], rc[0], rc[1], rc[2], rc[3], rc[4], rc[5], rc[6],
                       rc[7], rc[8], rc[9], rc[10], rc[11], rc[12], rc[13], rc[14], rc[15], rc[16], rc[17], rc[18],
                       rc[19], rc[20], buf[5], buf[6], buf[7], buf[8], buf[9], buf[10], buf[11], buf[12])
    thrust, torque, tip_mach, alpha75_deg = buf[5, 0], buf[6, 0], buf[10, 0], buf[12, 0] * (180.0 / np.pi)
    kt, r20, alpha_cu, k_h, k_e, omega_s, r_on, k_sw, p_fixed, max_duty, mach_max, stall_deg, p_min, p_max = mc
    omega = omega_rpm * (np.pi / 30.0)                     # motor.motor_point, esc.esc_point
    r_w = r20 * (1.0 + alpha_cu * (motor_temp_c - 20.0))
    current = (torque + (k_h * np.tanh(omega / omega_s) + k_e * omega)) / kt
    voltage = kt * omega + current * r_w
    i_pos = max(current, 0.0)
    p_in = voltage * current + (i_pos * i_pos * r_on + k_sw * bus_v * i_pos + p_fixed)
    feasible = (voltage <= max_duty * bus_v and current <= i_lim and tip_mach <= mach_max
                and pitch_deg >= p_min and pitch_deg <= p_max and not alpha75_deg > stall_deg)
    out[_OMEGA], out[_PITCH], out[_THRUST], out[_POWER], out[_CURRENT] = omega_rpm, pitch_deg, thrust, p_in, current
    out[_ETE] = (thrust / G0_MPS2 * 1000.0) / max(p_in, 1e-9)
    out[_FEASIBLE] = 1.0 if feasible else 0.0
    return thrust


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _solve_point(treq, pitch_deg, omega0, slope, env, n_iter, rtol, rc, mc, buf, out):
    """:func:`exact_solve` of one sample (the same Newton/secant steps and stopping rule) into ``out``."""
    rho, temp_c, motor_temp_c, bus_v, i_lim = env
    omega = omega0
    thrust = _exact_point(omega, pitch_deg, rho, temp_c, motor_temp_c, bus_v, i_lim, rc, mc, buf, out)
    g0 = 2.0 + min(max(0.0 if np.isnan(slope) else slope, -1.0), 2.0)
    prev_w, prev_t = omega, thrust
    for it in range(n_iter):
        if abs(thrust / treq - 1.0) <= rtol:
            break
        g = g0
        if it:
            sec = np.log(max(thrust, 1e-9) / max(prev_t, 1e-9)) / np.log(omega / prev_w)
            if np.isfinite(sec) and sec > 1.0 and sec < 4.0:
                g = sec
        new = omega * min(max(treq / max(thrust, 1e-9), 0.25), 4.0) ** (1.0 / g)
        prev_w, prev_t = omega, thrust
        omega = new
        thrust = _exact_point(omega, pitch_deg, rho, temp_c, motor_temp_c, bus_v, i_lim, rc, mc, buf, out)
    out[_STEP] = abs(omega) * abs(thrust / treq - 1.0) / g0


@numba.njit(cache=True, nogil=True)
def _on_thrust(pt, treq, tol):
    return pt[_FEASIBLE] > 0.0 and abs(pt[_THRUST] - treq) <= tol * treq


@numba.njit(cache=True, nogil=True)
def _keep_better(new, best, treq, tol):
    """:func:`better` and :func:`merge` of one sample: ``best`` becomes ``new`` where that is better."""
    if _on_thrust(new, treq, tol) and np.isfinite(new[_POWER]) and (
            not _on_thrust(best, treq, tol) or new[_POWER] < best[_POWER]):
        best[:] = new


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _refine_one(treq, env, best_i, omega3, slope3, pitch, step_deg, n_iter, rtol, boundary_iter, tol, rc, mc, buf,
                pts, best):
    """:func:`refine_reference` of one sample: the exact solves at the best grid pitch and its neighbours (``pts``
    rows 0-2), the parabola vertex (row 3), the bisection of a feasibility boundary (row 4); the best exact
    point into ``best``. Returns the width of the bisected bracket (0: no boundary)."""
    n_p = pitch.shape[0]
    idx = (max(best_i - 1, 0), best_i, min(best_i + 1, n_p - 1))
    for t in (1, 0, 2):
        if t != 1 and idx[t] == idx[1]:     # a neighbour clipped onto the centre: the same solve, its result
            pts[t, :] = pts[1, :]
            continue
        om0 = omega3[t] if np.isfinite(omega3[t]) else omega3[1]
        _solve_point(treq, pitch[idx[t]], om0, slope3[t], env, n_iter, rtol, rc, mc, buf, pts[t])
    best[:] = pts[1]
    _keep_better(pts[0], best, treq, tol)
    _keep_better(pts[2], best, treq, tol)
    p_m = pts[0, _POWER] if pts[0, _FEASIBLE] > 0.0 else np.nan
    p_0 = pts[1, _POWER] if pts[1, _FEASIBLE] > 0.0 else np.nan
    p_p = pts[2, _POWER] if pts[2, _FEASIBLE] > 0.0 else np.nan
    denom = p_m - 2.0 * p_0 + p_p
    shift = 0.5 * (p_m - p_p) / denom
    pts[3, _STEP] = 0.0
    if np.isfinite(shift) and denom > 0 and abs(shift) < 1.0 and idx[0] != idx[1] and idx[2] != idx[1]:
        _solve_point(treq, pitch[idx[1]] + shift * step_deg, best[_OMEGA], slope3[1], env, n_iter, rtol, rc, mc,
                     buf, pts[3])
        _keep_better(pts[3], best, treq, tol)
    bracket = 0.0
    for side in (0, 2):
        if not (pts[1, _FEASIBLE] > 0.0 and not pts[side, _FEASIBLE] > 0.0 and idx[side] != idx[1]):
            continue
        good_p, bad_p, om = pitch[idx[1]], pitch[idx[side]], pts[1, _OMEGA]
        for _ in range(boundary_iter):
            mid = 0.5 * (good_p + bad_p)
            _solve_point(treq, mid, om, slope3[1], env, n_iter, rtol, rc, mc, buf, pts[4])
            if _on_thrust(pts[4], treq, tol):
                good_p, om = mid, pts[4, _OMEGA]
            else:
                bad_p = mid
            _keep_better(pts[4], best, treq, tol)
        bracket = max(bracket, abs(good_p - bad_p))
    return bracket


@numba.njit(cache=True, nogil=True)
def _refine_kernel(treq, rho, temp_c, motor_temp_c, bus_v, i_lim, best_i, omega3, slope3, pitch, step_deg, n_iter,
                   rtol, boundary_iter, tol, rc, mc, best_out, domega_out, bracket_out):
    """:func:`refine_reference` sample by sample (rows of ``best_out``: the point layout of :func:`_exact_point`)."""
    buf = np.empty((13, 1))
    pts = np.empty((5, 8))
    for k in range(treq.shape[0]):
        env = (rho[k], temp_c[k], motor_temp_c[k], bus_v[k], i_lim[k])
        bracket_out[k] = _refine_one(treq[k], env, best_i[k], omega3[k], slope3[k], pitch, step_deg, n_iter, rtol,
                                     boundary_iter, tol, rc, mc, buf, pts, best_out[k])
        domega_out[k] = max(pts[0, _STEP], pts[1, _STEP], pts[2, _STEP], pts[3, _STEP])


class BestPoint(NamedTuple):
    """The label's exact point (the fields of :class:`pipeline.physics.plant.OperatingPoint` it uses)."""

    omega_rpm: np.ndarray
    pitch_deg: np.ndarray
    thrust_n: np.ndarray
    p_elec_w: np.ndarray
    current_a: np.ndarray
    ete_g_per_w: np.ndarray
    feasible: np.ndarray


def refine(inp: LabelInputs, grid: GridGuide, params: PlantParams, table: RotorTable, config: LabelConfig):
    """:func:`refine_reference` in the numba kernel :func:`_refine_kernel` (the same solves, stopping rules and choices,
    sample by sample); returns (BestPoint, ok, speed resolution, bracket)."""
    rp, mp, ep = params.rotor, params.motor, params.esc
    n = len(inp)
    c = lambda x: np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), (n,)))
    i_lim = np.minimum(min(mp.i_max_a, ep.current_limit_a), c(inp.cap()))
    mc = (float(mp.kt_nm_per_a), float(mp.r20_ohm), float(mp.alpha_cu_per_k), float(mp.k_h_nm), float(mp.k_e_nms),
          float(mp.friction_omega_rad_s), float(ep.r_on_ohm), float(ep.k_switch), float(ep.p_fixed_w),
          float(ep.max_duty), float(rp.tip_mach_max), float(rp.alpha_stall_deg), float(rp.pitch_min_deg),
          float(rp.pitch_max_deg))
    best, domega, bracket = np.empty((n, 8)), np.empty(n), np.empty(n)
    _refine_kernel(c(inp.thrust_req_n), c(inp.density_kgm3), c(inp.temp_c), c(inp.motor_temp_c),
                   c(inp.bus_voltage_v), i_lim, grid.best_i, grid.omega3, grid.slope3,
                   np.ascontiguousarray(table.pitch_deg, dtype=float), float(config.pitch_step_deg),
                   int(config.exact_iter), float(EXACT_THRUST_RTOL), int(config.boundary_iter),
                   float(config.thrust_tol_frac), rotor._kernel_constants(rp), mc, best, domega, bracket)
    point = BestPoint(*(best[:, j] for j in range(_FEASIBLE)), best[:, _FEASIBLE] > 0.0)
    treq, tol = inp.thrust_req_n, config.thrust_tol_frac
    return point, point.feasible & (np.abs(point.thrust_n - treq) <= tol * treq), domega, bracket
