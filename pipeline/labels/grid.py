"""Step 1 of the search (paper §3.2): the exhaustive ETE grid over δ.

For every sample and every δ of the grid (step Δδ = ``pitch_step_deg``) the tip Mach with
C_T M² = τ = T_req/(ρ A a²) is solved on the rotor table (fixed point M <- sqrt(τ/C_T(M)), ``table_iter``
sweeps); motor, ESC and the limits are evaluated at those exact-thrust points and the least bus power feasible
δ is kept. :func:`grid_guide` runs the numba kernel :func:`_grid_kernel` (sample by sample, all pitches of a
sample per fixed-point sweep, the samples in the order of their air cell so that neighbours reuse the same
table rows; it keeps only what the refinement needs: the least-power pitch and its neighbours' speeds and
slopes); :func:`grid_stage_reference` is its numpy form (every sample x every pitch as 2-D arrays), the
reference it is tested against (tests/test_label_kernels.py). :func:`max_thrust_pair` is the fallback label
where no δ delivers T_req feasibly.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ..physics import esc, motor, plant
from ..physics.params import PlantParams
from .problem import LabelConfig, LabelInputs
from .table import RotorTable, air_weights, table_lookup


@dataclass
class GridGuide:
    """What the refinement needs of the grid stage, per sample: the least-cost pitch index ``best_i``
    (np.argmin semantics: the first minimum; 0 where none is feasible), ``any_ok``, the table speed
    ``omega3`` and slope s = d ln C_T/d ln M ``slope3`` at the pitch indices best_i - 1, best_i, best_i + 1
    (clipped to the grid), and the samples' kappa cell and speed of sound. ``omega_full``/``cost_full``:
    the (n, n_pitch) arrays, only when asked for (tests, :func:`grid_stage`)."""

    best_i: np.ndarray
    any_ok: np.ndarray
    omega3: np.ndarray
    slope3: np.ndarray
    k_idx: np.ndarray
    k_w: np.ndarray
    a: np.ndarray
    omega_full: np.ndarray | None = None
    cost_full: np.ndarray | None = None


def grid_guide(inp: LabelInputs, params: PlantParams, table: RotorTable, config: LabelConfig,
               full: bool = False) -> GridGuide:
    """:func:`grid_stage` in the numba kernel :func:`_grid_kernel`: the argmin over the pitches and the
    neighbours' speeds and slopes are taken in the kernel (the (n, n_pitch) arrays are written only if
    ``full``)."""
    rp, mp, ep = params.rotor, params.motor, params.esc
    n = len(inp)
    n_p, n_m, n_k = table.shape
    k_idx, k_w, a = air_weights(inp, params, table)
    cap = np.full(n, np.inf) if inp.current_cap_a is None else np.asarray(inp.current_cap_a, dtype=float)
    n_full = n if full else 0
    omega_full, cost_full = np.empty((n_full, n_p)), np.empty((n_full, n_p))
    best_i, any_ok = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.bool_)
    omega3, slope3 = np.empty((n, 3)), np.empty((n, 3))
    c = lambda x: np.ascontiguousarray(x, dtype=float)
    _grid_kernel(c(inp.thrust_req_n), c(inp.density_kgm3), c(a), c(inp.motor_temp_c), c(inp.bus_voltage_v), c(cap),
                 np.ascontiguousarray(k_idx[:, 0]), c(k_w[:, 0]), table.ct, table.cp, table.alpha_75_deg,
                 c(table.pitch_deg), n_m, n_k, float(table.mach[0]), float(table.mach[1] - table.mach[0]),
                 float(table.mach[-1]), int(config.table_iter), float(rp.disk_area_m2), float(rp.radius_m),
                 float(mp.kt_nm_per_a), float(mp.r20_ohm), float(mp.alpha_cu_per_k), float(mp.k_h_nm),
                 float(mp.k_e_nms), float(mp.friction_omega_rad_s), float(ep.r_on_ohm), float(ep.k_switch),
                 float(ep.p_fixed_w), float(ep.max_duty), float(min(mp.i_max_a, ep.current_limit_a)),
                 float(rp.tip_mach_max), float(rp.alpha_stall_deg), float(rp.pitch_min_deg), float(rp.pitch_max_deg),
                 np.lexsort((inp.thrust_req_n / inp.density_kgm3, k_idx[:, 0])), omega_full, cost_full,
                 best_i, any_ok, omega3, slope3)
    return GridGuide(best_i, any_ok, omega3, slope3, k_idx, k_w, a, omega_full if full else None,
                     cost_full if full else None)


def grid_stage(inp: LabelInputs, params: PlantParams, table: RotorTable, config: LabelConfig):
    """Exact-thrust points for every sample x every grid pitch on the table; returns the guide arrays
    (omega_rpm (n, n_pitch), cost (n, n_pitch) with inf where infeasible, k_idx, k_w, speed of sound)."""
    grid = grid_guide(inp, params, table, config, full=True)
    return grid.omega_full, grid.cost_full, grid.k_idx, grid.k_w, grid.a


@numba.njit(cache=True, nogil=True)
def _lookup(arr, base, n_k, k_w, f):
    v00, v01 = arr[base], arr[base + 1]
    v10, v11 = arr[base + n_k], arr[base + n_k + 1]
    lo = v00 + k_w * (v01 - v00)
    hi = v10 + k_w * (v11 - v10)
    return lo + f * (hi - lo), lo, hi


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _table_mach(t_ct, tau, kk, kw, n_p, n_m, n_k, m0, dm, m_last, table_iter, machs):
    """The fixed point M <- sqrt(tau/C_T(M)) at every pitch row from M = 0.3, all pitches per sweep
    (independent: the CPU overlaps them). The first sweep's cell and weight are those of M = 0.3 at every
    pitch, computed once. ``error_model="numpy"``: a division raises no Python error (none can divide by
    zero here: dm > 0, ct > 1e-6), which lets LLVM vectorise the sweep."""
    m_cap = m_last + 1.0
    if table_iter < 1:
        for i in range(n_p):
            machs[i] = 0.3
        return
    pos0 = (0.3 - m0) / dm
    j0 = min(max(int(np.floor(pos0)), 0), n_m - 2)
    f0 = pos0 - j0
    for i in range(n_p):
        ct, _lo, _hi = _lookup(t_ct, (i * n_m + j0) * n_k + kk, n_k, kw, f0)
        mach = np.sqrt(tau / max(ct, 1e-6)) if ct > 1e-6 else np.inf
        machs[i] = min(mach, m_cap)
    for _ in range(table_iter - 1):
        for i in range(n_p):
            pos = (machs[i] - m0) / dm
            j = min(max(int(np.floor(pos)), 0), n_m - 2)
            ct, _lo, _hi = _lookup(t_ct, (i * n_m + j) * n_k + kk, n_k, kw, pos - j)
            mach = np.sqrt(tau / max(ct, 1e-6)) if ct > 1e-6 else np.inf
            machs[i] = min(mach, m_cap)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _table_slope(t_ct, mach, i, kk, kw, n_m, n_k, m0, dm, m_last):
    """s = d ln C_T/d ln M of the table at pitch row ``i`` and tip Mach ``mach`` (clipped to the table)."""
    mach_c = min(mach, m_last)
    pos = (mach_c - m0) / dm
    j = min(max(int(np.floor(pos)), 0), n_m - 2)
    ct, lo, hi = _lookup(t_ct, (i * n_m + j) * n_k + kk, n_k, kw, pos - j)
    return (hi - lo) / dm * mach_c / ct if ct > 1e-6 else 0.0


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _grid_kernel(treq, rho, a, tm, vb, cap, k_idx, k_w, t_ct, t_cp, t_alpha, pitch, n_m, n_k, m0, dm, m_last,
                 table_iter, area, radius, kt, r20, alpha_cu, k_h, k_e, omega_s, r_on, k_sw, p_fixed, max_duty,
                 i_rating, mach_max, alpha_stall, pitch_min, pitch_max, order, omega_out, cost_out,
                 best_out, any_out, omega3, slope3):
    """Scalar form of :func:`grid_stage_reference` (same operations, same order) for one sample at a time,
    the samples in the sequence ``order`` (similar air and thrust after one another: the same table cells).
    Per sample the least-cost pitch (first minimum, as np.argmin) and its neighbours' speeds and slopes;
    ``omega_out``/``cost_out`` are written when they have a row per sample (else pass shape (0, n_pitch))."""
    n_p = pitch.shape[0]
    full = omega_out.shape[0] > 0
    machs = np.empty(n_p)
    omegas = np.empty(n_p)
    for q in range(order.shape[0]):
        k = order[q]
        tau = treq[k] / (rho[k] * area * a[k] * a[k])
        r_w = r20 * (1.0 + alpha_cu * (tm[k] - 20.0))
        i_lim = min(i_rating, cap[k])
        kk, kw = k_idx[k], k_w[k]
        _table_mach(t_ct, tau, kk, kw, n_p, n_m, n_k, m0, dm, m_last, table_iter, machs)
        best, best_cost = 0, np.inf
        for i in range(n_p):
            mach = machs[i]
            reachable = mach <= m_last
            mach_c = min(mach, m_last)
            pos = (mach_c - m0) / dm
            j = min(max(int(np.floor(pos)), 0), n_m - 2)
            base = (i * n_m + j) * n_k + kk
            f = pos - j
            v_tip = mach_c * a[k]
            omega_rad = v_tip / radius
            omega_rpm = omega_rad * (30.0 / np.pi)
            omegas[i] = omega_rpm
            cost = np.inf
            # the limits in the order of their cost (an infeasible point costs inf whatever its power): those
            # that need no table value, the stall (one table value), the current, the duty
            if reachable and mach_c <= mach_max and pitch[i] >= pitch_min and pitch[i] <= pitch_max:
                alpha, _lo, _hi = _lookup(t_alpha, base, n_k, kw, f)
                if alpha <= alpha_stall:
                    cp, _lo, _hi = _lookup(t_cp, base, n_k, kw, f)
                    torque = cp * rho[k] * area * radius ** 3 * omega_rad ** 2
                    # motor.motor_point, esc.esc_point
                    omega = omega_rpm * (np.pi / 30.0)
                    q_loss = k_h * np.tanh(omega / omega_s) + k_e * omega
                    current = (torque + q_loss) / kt
                    if current <= i_lim:
                        voltage = kt * omega + current * r_w
                        i_pos = max(current, 0.0)
                        p_in = voltage * current + (i_pos * i_pos * r_on + k_sw * vb[k] * i_pos + p_fixed)
                        if voltage <= max_duty * vb[k]:
                            cost = p_in
            if cost < best_cost:
                best, best_cost = i, cost
            if full:
                omega_out[k, i] = omega_rpm
                cost_out[k, i] = cost
        best_out[k] = best
        any_out[k] = best_cost < np.inf
        for t in range(3):
            i = min(max(best + t - 1, 0), n_p - 1)
            omega3[k, t] = omegas[i]
            slope3[k, t] = _table_slope(t_ct, machs[i], i, kk, kw, n_m, n_k, m0, dm, m_last)


def grid_stage_reference(inp: LabelInputs, params: PlantParams, table: RotorTable, config: LabelConfig):
    """numpy reference of :func:`grid_stage` (every sample x every grid pitch as 2-D arrays)."""
    rp = params.rotor
    n_p = table.shape[0]
    k_idx, k_w, a = air_weights(inp, params, table)
    tau = (inp.thrust_req_n / (inp.density_kgm3 * rp.disk_area_m2 * a * a))[:, None]
    rows = np.arange(n_p)[None, :]
    mach = np.full((len(inp), n_p), 0.3)
    for _ in range(config.table_iter):
        (ct,) = table_lookup(table, rows, mach, k_idx, k_w, (table.ct,))
        mach = np.where(ct > 1e-6, np.sqrt(tau / np.maximum(ct, 1e-6)), np.inf)
        mach = np.minimum(mach, table.mach[-1] + 1.0)
    reachable = mach <= table.mach[-1]
    mach_c = np.minimum(mach, table.mach[-1])
    cp, alpha = table_lookup(table, rows, mach_c, k_idx, k_w, (table.cp, table.alpha_75_deg))
    rho = inp.density_kgm3[:, None]
    v_tip = mach_c * a[:, None]
    omega_rad = v_tip / rp.radius_m
    torque = cp * rho * rp.disk_area_m2 * rp.radius_m ** 3 * omega_rad ** 2
    omega_rpm = omega_rad * (30.0 / np.pi)
    cost, ok = electrical_cost(omega_rpm, torque, mach_c, alpha, table.pitch_deg[None, :], inp, params, 1)
    ok &= reachable
    return omega_rpm, np.where(ok, cost, np.inf), k_idx, k_w, a


def electrical_cost(omega_rpm, torque, mach, alpha, pitch, inp: LabelInputs, params: PlantParams, axis_dims):
    """Bus power and the plant's feasibility masks from motor + ESC physics at given rotor loads.

    The same four masks and stall test as :func:`pipeline.physics.plant.steady_state` (used for the exact
    label); here on table loads, to guide the search only.
    """
    ex = (slice(None),) + (None,) * axis_dims
    tm, vb = inp.motor_temp_c[ex], inp.bus_voltage_v[ex]
    mpt = motor.motor_point(omega_rpm, torque, tm, params.motor)
    ep = esc.esc_point(mpt.current_a, mpt.voltage_v, params.esc, bus_voltage_v=vb)
    i_lim = min(params.motor.i_max_a, params.esc.current_limit_a)
    if inp.current_cap_a is not None:
        i_lim = np.minimum(i_lim, inp.current_cap_a[ex])
    ok = ((mpt.voltage_v <= params.esc.max_duty * vb) & (mpt.current_a <= i_lim)
          & (mach <= params.rotor.tip_mach_max) & (alpha <= params.rotor.alpha_stall_deg)
          & (pitch >= params.rotor.pitch_min_deg) & (pitch <= params.rotor.pitch_max_deg))
    return ep.p_in_w, ok


def max_thrust_pair(inp: LabelInputs, params: PlantParams, table: RotorTable, k_idx, k_w, a, config: LabelConfig):
    """The feasible pair of largest thrust (for samples whose T_req no feasible pair delivers)."""
    rp = params.rotor
    n_p, n_m, _ = table.shape
    rows = np.arange(n_p)[None, :]
    n = len(inp)
    # Largest feasible table Mach per pitch (feasibility is monotone in speed at fixed pitch: bisection).
    lo = np.zeros((n, n_p), dtype=np.int64)
    hi = np.full((n, n_p), n_m - 1, dtype=np.int64)

    def feasible_at(j):
        mach = table.mach[j]
        ct, cp, alpha = table_lookup(table, rows, mach, k_idx, k_w, (table.ct, table.cp, table.alpha_75_deg))
        omega_rad = mach * a[:, None] / rp.radius_m
        torque = cp * inp.density_kgm3[:, None] * rp.disk_area_m2 * rp.radius_m ** 3 * omega_rad ** 2
        _, ok = electrical_cost(omega_rad * 30.0 / np.pi, torque, mach, alpha, table.pitch_deg[None, :], inp,
                                 params, 1)
        thrust = ct * inp.density_kgm3[:, None] * rp.disk_area_m2 * (mach * a[:, None]) ** 2
        return ok, thrust, omega_rad * 30.0 / np.pi

    ok0, _, _ = feasible_at(lo)
    for _ in range(int(np.ceil(np.log2(n_m))) + 1):
        mid = (lo + hi + 1) // 2
        ok, _, _ = feasible_at(mid)
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid - 1)
    ok, thrust, omega = feasible_at(lo)
    thrust = np.where(ok & ok0, thrust, -np.inf)
    best_i = np.argmax(thrust, axis=1)
    r = np.arange(n)
    pitch = table.pitch_deg[best_i]
    om = omega[r, best_i]
    om = np.where(np.isfinite(thrust[r, best_i]), om, 0.0)
    # Exact plant check: back the speed off until the exact plant calls it feasible.
    op = plant.steady_state(om, pitch, inp.density_kgm3, inp.temp_c, inp.motor_temp_c, inp.bus_voltage_v, params,
                            current_limit_a=inp.cap())
    for _ in range(40):
        bad = ~op.feasible & (om > 0)
        if not bad.any():
            break
        om = np.where(bad, om * 0.995, om)
        op = plant.steady_state(om, pitch, inp.density_kgm3, inp.temp_c, inp.motor_temp_c, inp.bus_voltage_v,
                                params, current_limit_a=inp.cap())
    return op
