"""The paper's altitude fusion (§3.1): an extended Kalman filter of barometric and GPS altitude.

State and model, in the paper's symbols::

    x_k = [H_k, v_k, a_k]^T                    altitude (m), vertical speed (m/s), vertical acceleration (m/s²)
    x_k = F x_{k-1} + w_k,   w_k ~ N(0, Q)      constant-acceleration prediction
        | 1  Δt  Δt²/2 |
    F = | 0  1   Δt    |
        | 0  0   1     |
    z_k = [H_bar,k, H_gps,k]^T = H x_k + v_k,   v_k ~ N(0, R)
    H = | 1 0 0 |          R = diag(σ_bar², σ_gps²),   σ_gps = σ_gps0 · max(HDOP, HDOP_min)
        | 1 0 0 |

``Q = diag(q_H, q_v, q_a) · Δt`` (``fusion.q_*``: variance rates per second, so the filter behaves the same
at any tick rate). Both models are linear, so the "extended" filter's Jacobians are F and H themselves.

Barometric altitude. ``H_bar = pressure_altitude(p)`` (ISA, ``pipeline.physics.atmosphere``) differs from
the true altitude by a slowly varying bias (sensor offset, weather, non-standard temperature). Two modes
(``fusion.bias_mode``):

* ``"calibrated"`` — the paper's 3-state filter. The bias ``b`` is calibrated once per session against GPS
  as the median of ``H_bar - H_gps`` over the gps-ok ticks of the first ``fusion.bias_init_s`` seconds,
  and ``H_bar - b`` is the measurement. This mode is the one compared with filterpy.
* ``"state"`` (default) — a 4th state ``b_k`` (random walk, ``Q_bb = q_b·Δt``) with baro row
  ``[1 0 0 1]``: the filter keeps calibrating the barometer against GPS while it flies. Initial ``b`` is the
  same median.

Update. R is diagonal, so the joint update equals two sequential scalar updates (baro, then GPS) —
``S = h P hᵀ + r``, ``K = P hᵀ / S``, ``x += K (z - h x)``, ``P -= K (h P)`` — which the numba kernel
evaluates with the algebra written out in scalars (no matrices, no allocation per step).

Gating. The GPS innovation ``ν = H_gps - h x`` (after the baro update) is rejected when its Mahalanobis
distance ``ν² / (h P hᵀ + σ_g²)`` exceeds ``fusion.gate_chi2`` (a GPS jump does not drag the estimate), with
``σ_g = gate_sigma_gps0_m · HDOP`` the per-fix GPS noise. The update itself weights GPS with the larger
``σ_gps``: the 20 Hz ticks hold several interpolated copies of each fix, whose errors are correlated over
tens of seconds, so treating each as independent at σ_g would over-trust GPS. After
``fusion.gate_reset_s`` seconds of consecutive rejections the GPS is trusted again (the baro may have
drifted, not the GPS). ``gate_chi2 <= 0`` switches gating off. A missing measurement (NaN, or
``gps_ok`` False) is skipped; a time step longer than ``fusion.reset_gap_s`` re-initialises H, v, a.

Use: :func:`run_ekf` (batch over an aligned frame, per session), :class:`AltitudeEKF` (one tick at a
time) and :class:`AltitudeEKFBatch` (one tick of many independent filters in one call: the closed loop's
batch of vehicles, ``pipeline.closedloop.harness.run_batch``). All three call the same compiled step, so they agree
exactly (tested bit for bit).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numba import njit

from ..physics.atmosphere import pressure_altitude
from ..config import reject_unknown_keys
from .timebase import NS_PER_S


class FusionError(ValueError):
    """Bad input to the fusion (missing column, unsorted time, unknown option)."""


@dataclass(frozen=True)
class FusionParams:
    """``params.yaml`` section ``fusion`` (units in the names)."""

    bias_mode: str = "state"          # "state" (4-state, bias tracked) | "calibrated" (paper's 3 states)
    sigma_baro_m: float = 0.35        # σ_bar of the 20 Hz, anti-aliased barometric altitude
    sigma_gps0_m: float = 10.0        # σ_gps = σ_gps0 · HDOP: inflated, 20 Hz ticks carry correlated GPS errors
    gate_sigma_gps0_m: float = 1.5    # per-fix GPS noise (· HDOP) of the innovation gate
    hdop_min: float = 0.5
    q_h_m2ps: float = 1e-4            # variance rates per second of H, v, a, b
    q_v_m2ps3: float = 0.01
    q_a_m2ps5: float = 0.5
    q_b_m2ps: float = 1e-3
    p0_h_m2: float = 4.0              # initial variances
    p0_v_m2ps2: float = 1.0
    p0_a_m2ps4: float = 1.0
    p0_b_m2: float = 2.0             # ~ the spread of a 30 s median of correlated GPS errors
    gate_chi2: float = 9.0            # ν²/S threshold (3 σ); <= 0 disables gating
    gate_reset_s: float = 10.0
    reset_gap_s: float = 1.0
    bias_init_s: float = 30.0
    p_ref_pa: float = 101325.0        # reference pressure of the ISA pressure altitude

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> "FusionParams":
        d = dict(d or {})
        reject_unknown_keys(d, cls, "params.yaml fusion", FusionError)
        out = cls(**d)
        if out.bias_mode not in ("state", "calibrated"):
            raise FusionError(f"params.yaml fusion.bias_mode: {out.bias_mode!r} is not 'state' or 'calibrated'")
        return out

    @property
    def n_state(self) -> int:
        return 4 if self.bias_mode == "state" else 3

    def cfg(self) -> np.ndarray:
        """The float vector the compiled kernel reads (order fixed by the ``_C_*`` indices)."""
        return np.array([self.q_h_m2ps, self.q_v_m2ps3, self.q_a_m2ps5, self.q_b_m2ps, self.sigma_baro_m ** 2,
                         self.sigma_gps0_m, self.hdop_min, self.gate_chi2, self.gate_reset_s,
                         self.p0_h_m2, self.p0_v_m2ps2, self.p0_a_m2ps4, self.p0_b_m2,
                         self.gate_sigma_gps0_m], dtype=np.float64)


# Indices into the cfg vector and the small state vector ``st`` (initialised, bias fixed, gated time).
(_C_QH, _C_QV, _C_QA, _C_QB, _C_RB, _C_SG0, _C_HMIN, _C_GATE, _C_GRESET, _C_P0H, _C_P0V, _C_P0A, _C_P0B,
 _C_GSG0) = range(14)
_S_INIT, _S_BIAS, _S_GATED_S, _S_KEEPB = range(4)
# Layout of the one float buffer ``b`` the compiled step reads and updates in place: x (4), P (4x4,
# row-major), st (4), cfg (14), n_state, the last GPS flag. One array, no views: the cheapest call from Python.
_B_X, _B_P, _B_ST, _B_CFG = 0, 4, 20, 24
_B_N = _B_CFG + 14
_B_FLAG = _B_N + 1
_B_SIZE = _B_FLAG + 1


@njit(cache=True, nogil=True)
def _init_state(b, n, h0, bias0, keep_bias):
    """(Re)start the filter at altitude ``h0``; keep the bias state and its variance if ``keep_bias``."""
    b[_B_X + 0] = h0
    b[_B_X + 1] = 0.0
    b[_B_X + 2] = 0.0
    for i in range(3):
        for j in range(n):
            b[_B_P + 4 * i + j] = 0.0
            b[_B_P + 4 * j + i] = 0.0
    b[_B_P + 4 * 0 + 0] = b[_B_CFG + _C_P0H]
    b[_B_P + 4 * 1 + 1] = b[_B_CFG + _C_P0V]
    b[_B_P + 4 * 2 + 2] = b[_B_CFG + _C_P0A]
    if n == 4 and not keep_bias:
        b[_B_X + 3] = bias0
        b[_B_P + 4 * 3 + 3] = b[_B_CFG + _C_P0B]


@njit(cache=True, nogil=True)
def _predict(b, n, dt):
    """x = F x, P = F P Fᵀ + Q·Δt, written out (F is the identity on the bias state)."""
    h = 0.5 * dt * dt
    b[_B_X + 0] = b[_B_X + 0] + dt * b[_B_X + 1] + h * b[_B_X + 2]
    b[_B_X + 1] = b[_B_X + 1] + dt * b[_B_X + 2]
    # A = F P (rows 0 and 1 change), then P = A Fᵀ (columns 0 and 1 change).
    for j in range(n):
        b[_B_P + 4 * 0 + j] = b[_B_P + 4 * 0 + j] + dt * b[_B_P + 4 * 1 + j] + h * b[_B_P + 4 * 2 + j]
        b[_B_P + 4 * 1 + j] = b[_B_P + 4 * 1 + j] + dt * b[_B_P + 4 * 2 + j]
    for i in range(n):
        b[_B_P + 4 * i + 0] = b[_B_P + 4 * i + 0] + dt * b[_B_P + 4 * i + 1] + h * b[_B_P + 4 * i + 2]
        b[_B_P + 4 * i + 1] = b[_B_P + 4 * i + 1] + dt * b[_B_P + 4 * i + 2]
    b[_B_P + 4 * 0 + 0] += b[_B_CFG + _C_QH] * dt
    b[_B_P + 4 * 1 + 1] += b[_B_CFG + _C_QV] * dt
    b[_B_P + 4 * 2 + 2] += b[_B_CFG + _C_QA] * dt
    if n == 4:
        b[_B_P + 4 * 3 + 3] += b[_B_CFG + _C_QB] * dt


@njit(cache=True, nogil=True, inline="always")
def _downdate(b, i, j, d):
    """P[i, j] -= d and its mirror P[j, i] = P[i, j] (i < j; P symmetric)."""
    b[_B_P + 4 * i + j] -= d
    b[_B_P + 4 * j + i] = b[_B_P + 4 * i + j]


@njit(cache=True, nogil=True)
def _scalar_update(b, n, with_bias, z, r, gate_chi2, r_gate):
    """One scalar measurement with row h = e_0 (+ e_3 if ``with_bias``). Returns False if gated out."""
    ph0 = b[_B_P + 4 * 0 + 0]
    ph1 = b[_B_P + 4 * 1 + 0]
    ph2 = b[_B_P + 4 * 2 + 0]
    ph3 = 0.0
    if n == 4:
        ph3 = b[_B_P + 4 * 3 + 0]
    hx = b[_B_X + 0]
    if with_bias:
        ph0 += b[_B_P + 4 * 0 + 3]
        ph1 += b[_B_P + 4 * 1 + 3]
        ph2 += b[_B_P + 4 * 2 + 3]
        ph3 += b[_B_P + 4 * 3 + 3]
        hx += b[_B_X + 3]
    s = (ph0 + ph3 if with_bias else ph0) + r
    nu = z - hx
    if gate_chi2 > 0.0 and nu * nu / (s - r + r_gate) > gate_chi2:
        return False
    k0 = ph0 / s
    k1 = ph1 / s
    k2 = ph2 / s
    k3 = ph3 / s
    b[_B_X + 0] += k0 * nu
    b[_B_X + 1] += k1 * nu
    b[_B_X + 2] += k2 * nu
    if n == 4:
        b[_B_X + 3] += k3 * nu
    # P -= K (h P) = K (P hᵀ)ᵀ  (P symmetric): each entry of the upper triangle once, then its mirror
    b[_B_P + 4 * 0 + 0] -= k0 * ph0
    _downdate(b, 0, 1, k0 * ph1)
    _downdate(b, 0, 2, k0 * ph2)
    b[_B_P + 4 * 1 + 1] -= k1 * ph1
    _downdate(b, 1, 2, k1 * ph2)
    b[_B_P + 4 * 2 + 2] -= k2 * ph2
    if n == 4:
        _downdate(b, 0, 3, k0 * ph3)
        _downdate(b, 1, 3, k1 * ph3)
        _downdate(b, 2, 3, k2 * ph3)
        b[_B_P + 4 * 3 + 3] -= k3 * ph3
    return True


@njit(cache=True, nogil=True)
def _step(b, n, dt, z_baro, z_gps, gps_ok, hdop):
    """One tick. ``z_baro`` is the raw ISA altitude (m); returns 0 no GPS, 1 GPS used, 2 GPS gated.

    ``st[_S_INIT]`` = 0 until the first usable measurement starts the filter; ``st[_S_BIAS]`` is the fixed
    baro bias of the 3-state mode (or the initial bias of the 4-state mode).
    """
    have_b = not np.isnan(z_baro)
    have_g = gps_ok and not np.isnan(z_gps)
    bias = b[_B_ST + _S_BIAS]
    if b[_B_ST + _S_INIT] == 0.0:
        # Start from the barometer with its GPS-calibrated bias (a median over many fixes), not from a
        # single GPS fix that may be a jump; GPS only when there is no baro.
        if have_b:
            _init_state(b, n, z_baro - bias, bias, b[_B_ST + _S_KEEPB] != 0.0)
        elif have_g:
            _init_state(b, n, z_gps, bias, b[_B_ST + _S_KEEPB] != 0.0)
        else:
            return 0
        b[_B_ST + _S_INIT] = 1.0
        b[_B_ST + _S_GATED_S] = 0.0
    elif dt > 0.0:
        _predict(b, n, dt)
    if have_b:
        if n == 4:
            _scalar_update(b, n, True, z_baro, b[_B_CFG + _C_RB], 0.0, 0.0)
        else:
            _scalar_update(b, n, False, z_baro - bias, b[_B_CFG + _C_RB], 0.0, 0.0)
    if not have_g:
        return 0
    hd = max(hdop if not np.isnan(hdop) else 1.0, b[_B_CFG + _C_HMIN])
    sg = b[_B_CFG + _C_SG0] * hd
    sgg = b[_B_CFG + _C_GSG0] * hd
    gate = b[_B_CFG + _C_GATE]
    if b[_B_ST + _S_GATED_S] >= b[_B_CFG + _C_GRESET]:
        gate = 0.0                        # rejected for too long: trust the GPS again
    if _scalar_update(b, n, False, z_gps, sg * sg, gate, sgg * sgg):
        b[_B_ST + _S_GATED_S] = 0.0
        return 1
    b[_B_ST + _S_GATED_S] += dt
    return 2


@njit(cache=True, nogil=True)
def _run(t_s, z_baro, z_gps, gps_ok, hdop, restart, bias0, n, cfg, reset_gap_s,
         out_h, out_v, out_a, out_b, out_gps):
    """Batch loop over ticks; ``restart[i]`` starts a new session at tick i with baro bias ``bias0[i]``."""
    b = np.zeros(_B_SIZE)
    b[_B_CFG:_B_CFG + 14] = cfg
    b[_B_N] = n
    n_reset = 0
    for i in range(len(t_s)):
        dt = 0.0
        if restart[i]:
            b[_B_ST + _S_INIT] = 0.0
            b[_B_ST + _S_BIAS] = bias0[i]
            b[_B_ST + _S_KEEPB] = 0.0
        else:
            dt = t_s[i] - t_s[i - 1]
            if dt > reset_gap_s and b[_B_ST + _S_INIT] != 0.0:
                # A long hole (rows removed upstream): restart H, v, a; keep the learnt bias.
                b[_B_ST + _S_INIT] = 0.0
                b[_B_ST + _S_KEEPB] = 1.0
                if n == 4:
                    b[_B_ST + _S_BIAS] = b[_B_X + 3]
                n_reset += 1
        out_gps[i] = _step(b, n, dt, z_baro[i], z_gps[i], gps_ok[i], hdop[i])
        if b[_B_ST + _S_INIT] == 0.0:
            out_h[i] = np.nan
            out_v[i] = np.nan
            out_a[i] = np.nan
            out_b[i] = np.nan
        else:
            out_h[i] = b[_B_X]
            out_v[i] = b[_B_X + 1]
            out_a[i] = b[_B_X + 2]
            out_b[i] = b[_B_X + 3] if n == 4 else b[_B_ST + _S_BIAS]
    return n_reset


@njit(cache=True, nogil=True)
def _online_step(buf, z_baro_m, z_gps_m, hdop, dt_s):
    """:func:`_step` on one buffer (the online filter); stores the GPS flag and returns the fused altitude
    (NaN until initialised)."""
    zg = float(z_gps_m)
    buf[_B_FLAG] = _step(buf, int(buf[_B_N]), float(dt_s), float(z_baro_m), zg, not np.isnan(zg), float(hdop))
    if buf[_B_ST + _S_INIT] == 0.0:
        return np.nan
    return buf[_B_X]


@njit(cache=True, nogil=True)
def _batch_online_step(bufs, rows, z_baro_m, z_gps_m, hdop, dt_s, out_h, out_v):
    """:func:`_online_step` for the filters ``bufs[rows[k]]`` (one row of ``bufs`` per filter), inputs and
    outputs indexed by k: ``out_h`` the fused altitude, ``out_v`` the vertical speed (both NaN until that
    filter is initialised). The filters are independent: the same arithmetic as one call per filter.
    Returns -1, or the first k whose row is outside ``bufs`` (nothing done from there on)."""
    for k in range(rows.shape[0]):
        r = rows[k]
        if r < 0 or r >= bufs.shape[0]:
            return k
        zg = z_gps_m[k]
        bufs[r, _B_FLAG] = _step_s(bufs, r, bufs[r, _B_N] == 4.0, dt_s, z_baro_m[k], zg, not np.isnan(zg), hdop[k])
        if bufs[r, _B_ST + _S_INIT] == 0.0:
            out_h[k] = np.nan
            out_v[k] = np.nan
        else:
            out_h[k] = bufs[r, _B_X]
            out_v[k] = bufs[r, _B_X + 1]
    return -1


@njit(cache=True, nogil=True)
def _batch_estimate(bufs, rows, z_baro_m, z_gps_m, hdop, dt_s, out_h, out_v):
    """The closed loop's EKF call per tick (``pipeline.closedloop.harness._Batch._estimate``):
    :func:`_batch_online_step` and the loop's reading of it in the same pass over the filters: ``out_h`` the fused
    altitude or, where that is not finite (the filter not yet initialised), the barometer's ``z_baro_m``; ``out_v``
    the vertical speed, 0 while the filter is not initialised. Returns -1, or the first k whose row is outside
    ``bufs`` (nothing done from there on). Here, not in the harness: numba's on-disk cache of a function does not
    notice an edit to another module's function it calls (``_step_s``)."""
    for k in range(rows.shape[0]):
        r = rows[k]
        if r < 0 or r >= bufs.shape[0]:
            return k
        zb = z_baro_m[k]
        zg = z_gps_m[k]
        bufs[r, _B_FLAG] = _step_s(bufs, r, bufs[r, _B_N] == 4.0, dt_s, zb, zg, not np.isnan(zg), hdop[k])
        if bufs[r, _B_ST + _S_INIT] == 0.0:
            out_h[k] = zb
            out_v[k] = 0.0
        else:
            h = bufs[r, _B_X]
            out_h[k] = h if np.isfinite(h) else zb
            out_v[k] = bufs[r, _B_X + 1]
    return -1


@njit(cache=True, nogil=True, inline="always")
def _upd_s(four, with_bias, x0, x1, x2, x3, p00, p01, p02, p03, p10, p11, p12, p13, p20, p21, p22, p23,
           p30, p31, p32, p33, z, r, gate_chi2, r_gate):
    """:func:`_scalar_update` on scalars (registers, not the buffer): the same operations in the same order.
    ``four``: the 4-state filter (n == 4). Returns (used, x0..x3, p00..p33)."""
    ph0 = p00
    ph1 = p10
    ph2 = p20
    ph3 = 0.0
    if four:
        ph3 = p30
    hx = x0
    if with_bias:
        ph0 += p03
        ph1 += p13
        ph2 += p23
        ph3 += p33
        hx += x3
    s = (ph0 + ph3 if with_bias else ph0) + r
    nu = z - hx
    if gate_chi2 > 0.0 and nu * nu / (s - r + r_gate) > gate_chi2:
        return (False, x0, x1, x2, x3, p00, p01, p02, p03, p10, p11, p12, p13, p20, p21, p22, p23,
                p30, p31, p32, p33)
    k0 = ph0 / s
    k1 = ph1 / s
    k2 = ph2 / s
    k3 = ph3 / s
    x0 += k0 * nu
    x1 += k1 * nu
    x2 += k2 * nu
    if four:
        x3 += k3 * nu
    p00 -= k0 * ph0
    p01 = p10 = p01 - k0 * ph1
    p02 = p20 = p02 - k0 * ph2
    p11 -= k1 * ph1
    p12 = p21 = p12 - k1 * ph2
    p22 -= k2 * ph2
    if four:
        p03 = p30 = p03 - k0 * ph3
        p13 = p31 = p13 - k1 * ph3
        p23 = p32 = p23 - k2 * ph3
        p33 -= k3 * ph3
    return (True, x0, x1, x2, x3, p00, p01, p02, p03, p10, p11, p12, p13, p20, p21, p22, p23,
            p30, p31, p32, p33)


@njit(cache=True, nogil=True, inline="always")
def _fx(a, b, c, dt, h):
    """(a + dt·b + h·c, b + dt·c), h = dt²/2: the first two entries of F·(a, b, c) for F = [[1, dt, h], [0, 1, dt],
    [0, 0, 1]] — the state, rows 0 and 1 of one column of F·P, or columns 0 and 1 of one row of A·Fᵀ (inlined)."""
    return a + dt * b + h * c, b + dt * c


@njit(cache=True, nogil=True, inline="always")
def _step_s(b, row, four, dt, z_baro, z_gps, gps_ok, hdop):
    """:func:`_step` on filter ``row`` of the batch buffer ``b`` (one row per filter; the row indexed, not sliced
    into a view: ~9 ns less per filter step) with the state held in scalars: the row is read once and written once,
    the loops over
    the state unrolled, every arithmetic operation the one ``_step`` makes, in the same order (so the result is
    bit-identical: no fast-math, tested against :class:`AltitudeEKF`). Entries ``_step`` does not touch (the
    bias row and column of the 3-state filter) are written back unchanged.

    One function, not split (longer than the 80 lines of the rest of ``pipeline/``): the unrolled update keeps
    its 20 state scalars in one compiled frame; a split would pass them through tuples and break the one-to-one
    reading against ``_step``."""
    have_b = not np.isnan(z_baro)
    have_g = gps_ok and not np.isnan(z_gps)
    bias = b[row, _B_ST + _S_BIAS]
    x0 = b[row, _B_X]
    x1 = b[row, _B_X + 1]
    x2 = b[row, _B_X + 2]
    x3 = b[row, _B_X + 3]
    p00 = b[row, _B_P]
    p01 = b[row, _B_P + 1]
    p02 = b[row, _B_P + 2]
    p03 = b[row, _B_P + 3]
    p10 = b[row, _B_P + 4]
    p11 = b[row, _B_P + 5]
    p12 = b[row, _B_P + 6]
    p13 = b[row, _B_P + 7]
    p20 = b[row, _B_P + 8]
    p21 = b[row, _B_P + 9]
    p22 = b[row, _B_P + 10]
    p23 = b[row, _B_P + 11]
    p30 = b[row, _B_P + 12]
    p31 = b[row, _B_P + 13]
    p32 = b[row, _B_P + 14]
    p33 = b[row, _B_P + 15]
    if b[row, _B_ST + _S_INIT] == 0.0:
        if have_b:
            h0 = z_baro - bias
        elif have_g:
            h0 = z_gps
        else:
            return 0
        # _init_state
        x0 = h0
        x1 = 0.0
        x2 = 0.0
        p00 = p01 = p02 = p10 = p11 = p12 = p20 = p21 = p22 = 0.0
        if four:
            p03 = p13 = p23 = p30 = p31 = p32 = 0.0
        p00 = b[row, _B_CFG + _C_P0H]
        p11 = b[row, _B_CFG + _C_P0V]
        p22 = b[row, _B_CFG + _C_P0A]
        if four and not (b[row, _B_ST + _S_KEEPB] != 0.0):
            x3 = bias
            p33 = b[row, _B_CFG + _C_P0B]
        b[row, _B_ST + _S_INIT] = 1.0
        b[row, _B_ST + _S_GATED_S] = 0.0
    elif dt > 0.0:
        # _predict: x = F x; rows 0, 1 of A = F P, then columns 0, 1 of A Fᵀ
        h = 0.5 * dt * dt
        x0, x1 = _fx(x0, x1, x2, dt, h)
        p00, p10 = _fx(p00, p10, p20, dt, h)
        p01, p11 = _fx(p01, p11, p21, dt, h)
        p02, p12 = _fx(p02, p12, p22, dt, h)
        if four:
            p03, p13 = _fx(p03, p13, p23, dt, h)
        p00, p01 = _fx(p00, p01, p02, dt, h)
        p10, p11 = _fx(p10, p11, p12, dt, h)
        p20, p21 = _fx(p20, p21, p22, dt, h)
        if four:
            p30, p31 = _fx(p30, p31, p32, dt, h)
        p00 += b[row, _B_CFG + _C_QH] * dt
        p11 += b[row, _B_CFG + _C_QV] * dt
        p22 += b[row, _B_CFG + _C_QA] * dt
        if four:
            p33 += b[row, _B_CFG + _C_QB] * dt
    if have_b:
        if four:
            r = _upd_s(four, True, x0, x1, x2, x3, p00, p01, p02, p03, p10, p11, p12, p13, p20, p21, p22, p23,
                       p30, p31, p32, p33, z_baro, b[row, _B_CFG + _C_RB], 0.0, 0.0)
        else:
            r = _upd_s(four, False, x0, x1, x2, x3, p00, p01, p02, p03, p10, p11, p12, p13, p20, p21, p22, p23,
                       p30, p31, p32, p33, z_baro - bias, b[row, _B_CFG + _C_RB], 0.0, 0.0)
        (_, x0, x1, x2, x3, p00, p01, p02, p03, p10, p11, p12, p13, p20, p21, p22, p23,
         p30, p31, p32, p33) = r
    flag = 0
    if have_g:
        hd = max(hdop if not np.isnan(hdop) else 1.0, b[row, _B_CFG + _C_HMIN])
        sg = b[row, _B_CFG + _C_SG0] * hd
        sgg = b[row, _B_CFG + _C_GSG0] * hd
        gate = b[row, _B_CFG + _C_GATE]
        if b[row, _B_ST + _S_GATED_S] >= b[row, _B_CFG + _C_GRESET]:
            gate = 0.0
        r = _upd_s(four, False, x0, x1, x2, x3, p00, p01, p02, p03, p10, p11, p12, p13, p20, p21, p22, p23,
                   p30, p31, p32, p33, z_gps, sg * sg, gate, sgg * sgg)
        (used, x0, x1, x2, x3, p00, p01, p02, p03, p10, p11, p12, p13, p20, p21, p22, p23,
         p30, p31, p32, p33) = r
        if used:
            b[row, _B_ST + _S_GATED_S] = 0.0
            flag = 1
        else:
            b[row, _B_ST + _S_GATED_S] += dt
            flag = 2
    b[row, _B_X] = x0
    b[row, _B_X + 1] = x1
    b[row, _B_X + 2] = x2
    b[row, _B_X + 3] = x3
    b[row, _B_P] = p00
    b[row, _B_P + 1] = p01
    b[row, _B_P + 2] = p02
    b[row, _B_P + 3] = p03
    b[row, _B_P + 4] = p10
    b[row, _B_P + 5] = p11
    b[row, _B_P + 6] = p12
    b[row, _B_P + 7] = p13
    b[row, _B_P + 8] = p20
    b[row, _B_P + 9] = p21
    b[row, _B_P + 10] = p22
    b[row, _B_P + 11] = p23
    b[row, _B_P + 12] = p30
    b[row, _B_P + 13] = p31
    b[row, _B_P + 14] = p32
    b[row, _B_P + 15] = p33
    return flag


class AltitudeEKF:
    """The filter one tick at a time (closed-loop use). Same compiled step as :func:`run_ekf`.

    ``step(z_baro_m, z_gps_m, hdop, dt_s)``: ``z_baro_m`` the raw ISA pressure altitude, ``z_gps_m`` NaN when
    there is no usable GPS fix. Returns the fused altitude H (NaN until a first measurement arrived).
    ``x`` and ``P`` are views of the one buffer the compiled step updates in place (one array argument per
    call: the Python-to-numba call is most of the cost of a step).
    """

    def __init__(self, params: FusionParams | dict | None = None, baro_bias_m: float = 0.0,
                 _buffer: np.ndarray | None = None):
        self.params = params if isinstance(params, FusionParams) else FusionParams.from_dict(params)
        self.n = self.params.n_state
        self._cfg = self.params.cfg()
        # ``_buffer``: a row of an :class:`AltitudeEKFBatch` (this object is then a view of that member)
        self._buf = np.zeros(_B_SIZE) if _buffer is None else _buffer
        self._buf[:] = 0.0
        self._buf[_B_CFG:_B_CFG + 14] = self._cfg
        self._buf[_B_N] = self.n
        self.x = self._buf[_B_X:_B_X + 4]
        self.P = self._buf[_B_P:_B_P + 16].reshape(4, 4)
        self._st = self._buf[_B_ST:_B_ST + 4]
        self._st[_S_BIAS] = baro_bias_m

    @property
    def last_gps(self) -> int:
        """0 no GPS at the last step, 1 GPS used, 2 GPS gated."""
        return int(self._buf[_B_FLAG])

    @property
    def initialized(self) -> bool:
        return bool(self._st[_S_INIT])

    @property
    def state(self) -> np.ndarray:
        """[H, v, a] (and b in the 4-state mode)."""
        return self.x[: self.n].copy()

    @property
    def covariance(self) -> np.ndarray:
        return self.P[: self.n, : self.n].copy()

    def step(self, z_baro_m: float, z_gps_m: float = np.nan, hdop: float = np.nan, dt_s: float = 0.05) -> float:
        return _online_step(self._buf, float(z_baro_m), float(z_gps_m), float(hdop), float(dt_s))

    def __getstate__(self):
        return {"params": self.params, "buf": self._buf.copy()}

    def __setstate__(self, state):
        self.__init__(state["params"])
        self._buf[:] = state["buf"]


class AltitudeEKFBatch:
    """``n_filters`` independent :class:`AltitudeEKF` filters (same params) advanced one tick in ONE compiled
    call: the closed loop's vehicles of a batch (``pipeline.closedloop.harness.run_batch``). The Python-to-numba call
    of a single step (~0.5 µs) is most of its cost, so one call per tick for the whole batch divides it by the
    batch size. Filter i is exactly the filter one :class:`AltitudeEKF` would be: the same buffer layout, and
    ``_step_s``, the scalar transcription of ``_step`` (same operations in the same order, the state in
    registers; tested bit for bit against :class:`AltitudeEKF` and to 1e-9 m against filterpy).
    The closed loop does not call :meth:`step`: ``harness._Batch._estimate`` passes the buffers ``_bufs`` and its
    member arrays straight to :func:`_batch_estimate` (the same ``_step_s`` per filter plus the loop's read-out, in
    one compiled call; no conversions, no Python between). (The former ``step_packed``, a flat list of floats in and
    out, had no user left and is gone.)

    ``step(rows, z_baro_m, z_gps_m, hdop, dt_s)``: ``rows`` the filters to advance (int array), the three
    inputs arrays aligned with ``rows`` (``z_gps_m`` NaN where there is no usable fix), one ``dt_s`` for all.
    Returns (H, v) arrays aligned with ``rows``, NaN for a filter not yet initialised. ``reset(i, bias)``
    restarts filter i as ``AltitudeEKF(params, baro_bias_m=bias)`` would; ``member(i)`` is an
    :class:`AltitudeEKF` view of filter i (its ``state``, ``covariance``, ``last_gps``, ``initialized``).
    """

    def __init__(self, n_filters: int, params: FusionParams | dict | None = None, baro_bias_m=0.0):
        self.params = params if isinstance(params, FusionParams) else FusionParams.from_dict(params)
        self._bufs = np.zeros((int(n_filters), _B_SIZE))
        bias = np.broadcast_to(np.asarray(baro_bias_m, dtype=float), (int(n_filters),))
        self._members = [AltitudeEKF(self.params, float(bias[i]), _buffer=self._bufs[i])
                         for i in range(int(n_filters))]

    def __len__(self) -> int:
        return len(self._members)

    def member(self, i: int) -> AltitudeEKF:
        return self._members[i]

    def reset(self, i: int, baro_bias_m: float = 0.0) -> None:
        self._members[i] = AltitudeEKF(self.params, baro_bias_m, _buffer=self._bufs[i])

    def initialized(self, rows) -> np.ndarray:
        return self._bufs[np.asarray(rows, dtype=np.int64), _B_ST + _S_INIT] != 0.0

    def step(self, rows, z_baro_m, z_gps_m, hdop, dt_s: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
        rows = np.asarray(rows, dtype=np.int64)
        zb = np.asarray(z_baro_m, dtype=np.float64)
        zg = np.asarray(z_gps_m, dtype=np.float64)
        hd = np.asarray(hdop, dtype=np.float64)
        if not (zb.shape == zg.shape == hd.shape == rows.shape):
            raise ValueError(f"AltitudeEKFBatch.step: rows {rows.shape}, z_baro_m {zb.shape}, z_gps_m {zg.shape} "
                             f"and hdop {hd.shape} must have one shape")
        out_h = np.empty(rows.shape[0])
        out_v = np.empty(rows.shape[0])
        bad = _batch_online_step(self._bufs, rows, zb, zg, hd, float(dt_s), out_h, out_v)
        if bad >= 0:
            raise IndexError(f"AltitudeEKFBatch.step: row {int(rows[bad])} (position {bad}) is not a filter "
                             f"0..{len(self._members) - 1} (filters before it were advanced)")
        return out_h, out_v


def initial_bias_m(t_s: np.ndarray, alt_baro_m: np.ndarray, gps_alt_m: np.ndarray, gps_ok: np.ndarray,
                   window_s: float) -> tuple[float, int]:
    """Median of ``H_bar - H_gps`` over the gps-ok ticks of the first ``window_s`` s that have both
    (extended to the whole session when that window has none). Returns (bias, ticks used); (0, 0) if none."""
    both = gps_ok & np.isfinite(alt_baro_m) & np.isfinite(gps_alt_m)
    if not both.any():
        return 0.0, 0
    t_first = t_s[both][0]
    sel = both & (t_s <= t_first + window_s)
    d = alt_baro_m[sel] - gps_alt_m[sel]
    return float(np.median(d)), int(sel.sum())


def run_ekf(frame: pd.DataFrame, params: FusionParams | dict | None = None) -> tuple[pd.DataFrame, dict]:
    """Fuse an aligned frame (CONTRACTS §6) per session; returns (fused frame, counts).

    Adds ``alt_baro_m`` (raw ISA pressure altitude), ``alt_fused_m`` (H_fusion), ``vz_mps``, ``az_mps2``,
    ``baro_bias_m`` (estimated H_bar - H) and ``gps_used`` (GPS update applied). Rows are kept one per tick.
    """
    p = params if isinstance(params, FusionParams) else FusionParams.from_dict(params)
    for col in ("session", "t_ns", "pressure_pa", "gps_alt_m", "gps_ok", "hdop"):
        if col not in frame.columns:
            raise FusionError(f"aligned frame: column {col!r} missing (needed by the EKF)")
    # no ``.copy()``: pandas 3 copies on write, and only new columns are assigned below (issue 15: a second full
    # copy of the aligned frame)
    out = frame.reset_index(drop=True)
    n = len(out)
    session = out["session"].astype(str).to_numpy()
    t_ns = out["t_ns"].to_numpy(dtype=np.int64)
    restart = np.ones(n, dtype=np.bool_)
    if n > 1:
        restart[1:] = session[1:] != session[:-1]
        bad = np.flatnonzero(~restart[1:] & (np.diff(t_ns) <= 0))
        if bad.size:
            i = int(bad[0]) + 1
            raise FusionError(f"aligned frame: t_ns not increasing within session {session[i]!r} at row {i} "
                              f"(t_ns={t_ns[i]})")
    t_s = (t_ns - (t_ns[0] if n else 0)).astype(np.float64) / NS_PER_S
    alt_baro = np.asarray(pressure_altitude(out["pressure_pa"].to_numpy(dtype=np.float64), p.p_ref_pa), float)
    gps = out["gps_alt_m"].to_numpy(dtype=np.float64)
    ok = out["gps_ok"].fillna(False).to_numpy(dtype=np.bool_)
    hdop = out["hdop"].to_numpy(dtype=np.float64)
    bias0 = np.zeros(n)
    bias_info = {}
    starts = np.flatnonzero(restart)
    # each session runs to the next restart (not a search of the rest of the frame per session: O(sessions x rows))
    for start, stop in zip(starts.tolist(), [*starts[1:].tolist(), n]):
        sl = slice(start, stop)
        b, used = initial_bias_m(t_s[sl], alt_baro[sl], gps[sl], ok[sl], p.bias_init_s)
        bias0[start] = b
        bias_info[str(session[start])] = {"baro_bias_init_m": b, "bias_ticks": used}
    h, v, a, b = (np.empty(n) for _ in range(4))
    gps_flag = np.zeros(n, dtype=np.int64)
    n_reset = _run(t_s, alt_baro, gps, ok, hdop, restart, bias0, p.n_state, p.cfg(), p.reset_gap_s,
                   h, v, a, b, gps_flag)
    out["alt_baro_m"] = alt_baro
    out["alt_fused_m"] = h
    out["vz_mps"] = v
    out["az_mps2"] = a
    out["baro_bias_m"] = b
    out["gps_used"] = gps_flag == 1
    counts = {"ticks": n, "gps_ok_ticks": int(ok.sum()), "gps_used_ticks": int((gps_flag == 1).sum()),
              "gps_gated_ticks": int((gps_flag == 2).sum()), "filter_restarts": int(n_reset),
              "ticks_without_estimate": int(np.isnan(h).sum()), "sessions": bias_info,
              "bias_mode": p.bias_mode}
    return out, counts
