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

Use: :func:`run_ekf` (batch over an aligned frame, per session) and :class:`AltitudeEKF` (one tick at a
time, for the closed loop). Both call the same compiled step, so they agree exactly.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numba import njit

from .physics.atmosphere import pressure_altitude
from .config import reject_unknown_keys

NS_PER_S = 1_000_000_000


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


@njit(cache=True)
def _init_state(x, P, n, h0, bias0, cfg, keep_bias):
    """(Re)start the filter at altitude ``h0``; keep the bias state and its variance if ``keep_bias``."""
    x[0] = h0
    x[1] = 0.0
    x[2] = 0.0
    for i in range(3):
        for j in range(n):
            P[i, j] = 0.0
            P[j, i] = 0.0
    P[0, 0] = cfg[_C_P0H]
    P[1, 1] = cfg[_C_P0V]
    P[2, 2] = cfg[_C_P0A]
    if n == 4 and not keep_bias:
        x[3] = bias0
        P[3, 3] = cfg[_C_P0B]


@njit(cache=True)
def _predict(x, P, n, dt, cfg):
    """x = F x, P = F P Fᵀ + Q·Δt, written out (F is the identity on the bias state)."""
    h = 0.5 * dt * dt
    x[0] = x[0] + dt * x[1] + h * x[2]
    x[1] = x[1] + dt * x[2]
    # A = F P (rows 0 and 1 change), then P = A Fᵀ (columns 0 and 1 change).
    for j in range(n):
        P[0, j] = P[0, j] + dt * P[1, j] + h * P[2, j]
        P[1, j] = P[1, j] + dt * P[2, j]
    for i in range(n):
        P[i, 0] = P[i, 0] + dt * P[i, 1] + h * P[i, 2]
        P[i, 1] = P[i, 1] + dt * P[i, 2]
    P[0, 0] += cfg[_C_QH] * dt
    P[1, 1] += cfg[_C_QV] * dt
    P[2, 2] += cfg[_C_QA] * dt
    if n == 4:
        P[3, 3] += cfg[_C_QB] * dt


@njit(cache=True)
def _scalar_update(x, P, n, with_bias, z, r, gate_chi2, r_gate):
    """One scalar measurement with row h = e_0 (+ e_3 if ``with_bias``). Returns False if gated out."""
    ph0 = P[0, 0]
    ph1 = P[1, 0]
    ph2 = P[2, 0]
    ph3 = 0.0
    if n == 4:
        ph3 = P[3, 0]
    hx = x[0]
    if with_bias:
        ph0 += P[0, 3]
        ph1 += P[1, 3]
        ph2 += P[2, 3]
        ph3 += P[3, 3]
        hx += x[3]
    s = (ph0 + ph3 if with_bias else ph0) + r
    nu = z - hx
    if gate_chi2 > 0.0 and nu * nu / (s - r + r_gate) > gate_chi2:
        return False
    k0 = ph0 / s
    k1 = ph1 / s
    k2 = ph2 / s
    k3 = ph3 / s
    x[0] += k0 * nu
    x[1] += k1 * nu
    x[2] += k2 * nu
    if n == 4:
        x[3] += k3 * nu
    # P -= K (h P) = K (P hᵀ)ᵀ  (P symmetric)
    P[0, 0] -= k0 * ph0
    P[0, 1] -= k0 * ph1
    P[0, 2] -= k0 * ph2
    P[1, 1] -= k1 * ph1
    P[1, 2] -= k1 * ph2
    P[2, 2] -= k2 * ph2
    P[1, 0] = P[0, 1]
    P[2, 0] = P[0, 2]
    P[2, 1] = P[1, 2]
    if n == 4:
        P[0, 3] -= k0 * ph3
        P[1, 3] -= k1 * ph3
        P[2, 3] -= k2 * ph3
        P[3, 3] -= k3 * ph3
        P[3, 0] = P[0, 3]
        P[3, 1] = P[1, 3]
        P[3, 2] = P[2, 3]
    return True


@njit(cache=True)
def _step(x, P, n, st, cfg, dt, z_baro, z_gps, gps_ok, hdop):
    """One tick. ``z_baro`` is the raw ISA altitude (m); returns 0 no GPS, 1 GPS used, 2 GPS gated.

    ``st[_S_INIT]`` = 0 until the first usable measurement starts the filter; ``st[_S_BIAS]`` is the fixed
    baro bias of the 3-state mode (or the initial bias of the 4-state mode).
    """
    have_b = not np.isnan(z_baro)
    have_g = gps_ok and not np.isnan(z_gps)
    bias = st[_S_BIAS]
    if st[_S_INIT] == 0.0:
        # Start from the barometer with its GPS-calibrated bias (a median over many fixes), not from a
        # single GPS fix that may be a jump; GPS only when there is no baro.
        if have_b:
            _init_state(x, P, n, z_baro - bias, bias, cfg, st[_S_KEEPB] != 0.0)
        elif have_g:
            _init_state(x, P, n, z_gps, bias, cfg, st[_S_KEEPB] != 0.0)
        else:
            return 0
        st[_S_INIT] = 1.0
        st[_S_GATED_S] = 0.0
    elif dt > 0.0:
        _predict(x, P, n, dt, cfg)
    if have_b:
        if n == 4:
            _scalar_update(x, P, n, True, z_baro, cfg[_C_RB], 0.0, 0.0)
        else:
            _scalar_update(x, P, n, False, z_baro - bias, cfg[_C_RB], 0.0, 0.0)
    if not have_g:
        return 0
    hd = max(hdop if not np.isnan(hdop) else 1.0, cfg[_C_HMIN])
    sg = cfg[_C_SG0] * hd
    sgg = cfg[_C_GSG0] * hd
    gate = cfg[_C_GATE]
    if st[_S_GATED_S] >= cfg[_C_GRESET]:
        gate = 0.0                        # rejected for too long: trust the GPS again
    if _scalar_update(x, P, n, False, z_gps, sg * sg, gate, sgg * sgg):
        st[_S_GATED_S] = 0.0
        return 1
    st[_S_GATED_S] += dt
    return 2


@njit(cache=True)
def _run(t_s, z_baro, z_gps, gps_ok, hdop, restart, bias0, n, cfg, reset_gap_s,
         out_h, out_v, out_a, out_b, out_gps):
    """Batch loop over ticks; ``restart[i]`` starts a new session at tick i with baro bias ``bias0[i]``."""
    x = np.zeros(4)
    P = np.zeros((4, 4))
    st = np.zeros(4)
    n_reset = 0
    for i in range(len(t_s)):
        dt = 0.0
        if restart[i]:
            st[_S_INIT] = 0.0
            st[_S_BIAS] = bias0[i]
            st[_S_KEEPB] = 0.0
        else:
            dt = t_s[i] - t_s[i - 1]
            if dt > reset_gap_s and st[_S_INIT] != 0.0:
                # A long hole (rows removed upstream): restart H, v, a; keep the learnt bias.
                st[_S_INIT] = 0.0
                st[_S_KEEPB] = 1.0
                if n == 4:
                    st[_S_BIAS] = x[3]
                n_reset += 1
        out_gps[i] = _step(x, P, n, st, cfg, dt, z_baro[i], z_gps[i], gps_ok[i], hdop[i])
        if st[_S_INIT] == 0.0:
            out_h[i] = np.nan
            out_v[i] = np.nan
            out_a[i] = np.nan
            out_b[i] = np.nan
        else:
            out_h[i] = x[0]
            out_v[i] = x[1]
            out_a[i] = x[2]
            out_b[i] = x[3] if n == 4 else st[_S_BIAS]
    return n_reset


class AltitudeEKF:
    """The filter one tick at a time (closed-loop use). Same compiled step as :func:`run_ekf`.

    ``step(z_baro_m, z_gps_m, hdop, dt_s)``: ``z_baro_m`` the raw ISA pressure altitude, ``z_gps_m`` NaN when
    there is no usable GPS fix. Returns the fused altitude H (NaN until a first measurement arrived).
    """

    def __init__(self, params: FusionParams | dict | None = None, baro_bias_m: float = 0.0):
        self.params = params if isinstance(params, FusionParams) else FusionParams.from_dict(params)
        self.n = self.params.n_state
        self._cfg = self.params.cfg()
        self.x = np.zeros(4)
        self.P = np.zeros((4, 4))
        self._st = np.zeros(4)
        self._st[_S_BIAS] = baro_bias_m
        self.last_gps = 0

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
        ok = not np.isnan(z_gps_m)
        self.last_gps = _step(self.x, self.P, self.n, self._st, self._cfg, float(dt_s), float(z_baro_m),
                              float(z_gps_m), ok, float(hdop))
        return float(self.x[0]) if self.initialized else float("nan")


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
    out = frame.reset_index(drop=True).copy()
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
    for start in np.flatnonzero(restart):
        stop = n if not (restart[start + 1:]).any() else start + 1 + int(np.flatnonzero(restart[start + 1:])[0])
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
