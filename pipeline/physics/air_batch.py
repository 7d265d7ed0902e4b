"""The air at each vehicle of a batch, per control tick (the closed-loop harness, ``pipeline.closedloop.harness``):
ISA pressure at each altitude and the humid-air density there, bit-identical to :func:`.atmosphere.isa` +
:func:`.atmosphere.air_density` per vehicle, and the barometric altitude of each measured pressure, bit-identical
to :func:`.atmosphere.pressure_altitude` per vehicle.

Why compiled and not :func:`.atmosphere.isa` on the array: numpy's array power rounds differently from the scalar
libm ``pow`` (the one ``math.pow`` and numpy's scalar path call) in the last bit for a few per cent of inputs, and
the harness must give the same bits as the single-vehicle environment (tests/test_closed_loop_batch.py). The
kernel lives here rather than in :mod:`.atmosphere` so that the readers importing the ISA law do not import numba.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from . import atmosphere

ALT_MIN_M = -1000.0      # the ISA range of atmosphere.isa: -1000 m .. the tropopause


def isa_air(alt_m: np.ndarray, temp_c: float, rh_pct: float, p_out: np.ndarray | None = None,
            rho_out: np.ndarray | None = None):
    """(pressure Pa, density kg/m³) arrays at each altitude of ``alt_m``, the air at ``temp_c`` and ``rh_pct``;
    (None, None) if an altitude is not finite or outside the ISA range (atmosphere.isa would raise). ``p_out``,
    ``rho_out``: contiguous float arrays of the altitudes' length to write them into (new arrays without)."""
    h = np.ascontiguousarray(alt_m, dtype=float)
    p = np.empty(h.shape[0]) if p_out is None else p_out
    rho = np.empty(h.shape[0]) if rho_out is None else rho_out
    e_sat, temp_k = _vapour(float(temp_c), float(rh_pct))
    ok = isa_air_kernel(h, atmosphere.T0_K, atmosphere.LAPSE_K_PER_M, atmosphere.P0_PA, atmosphere.PRESSURE_EXPONENT,
                        ALT_MIN_M, atmosphere.TROPOPAUSE_M, e_sat, temp_k, atmosphere.EPSILON, atmosphere.R_AIR, p, rho)
    if ok == 0:
        return None, None
    if ok < 0:                  # a non-positive pressure: air_density raises its error
        return p, atmosphere.air_density(p, temp_c, rh_pct)
    return p, rho


_VAPOUR: dict = {}


def _vapour(temp_c: float, rh_pct: float) -> tuple[float, float]:
    """The parts of :func:`.atmosphere.air_density` that depend on the air's temperature and humidity only, computed
    by it exactly (its numpy calls on the same scalars): (rh/100·e_sat(T), T + 273.15); cached per (T, RH)."""
    key = (temp_c, rh_pct)
    hit = _VAPOUR.get(key)
    if hit is None:
        t = np.asarray(temp_c, dtype=float)
        rh = np.clip(np.asarray(rh_pct, dtype=float), 0.0, 100.0)
        hit = (float(rh / 100.0 * atmosphere.saturation_vapour_pressure_pa(t)), float(t + 273.15))
        if len(_VAPOUR) > 4096:
            _VAPOUR.clear()
        _VAPOUR[key] = hit
    return hit


@numba.njit(cache=True, nogil=True)
def isa_air_kernel(h, t0, lapse, p0, e, h_min, h_max, e_sat, temp_k, eps, r_air, p, rho):
    """:func:`isa_pressure_kernel` and then :func:`.atmosphere.air_density` per element (its operations in its
    order on the vapour pressure and temperature of :func:`_vapour`; the same bits, tested): 1 when done, 0 (p and
    rho unset) if an altitude is not finite or outside [h_min, h_max], -1 if a pressure is not positive (rho
    unset)."""
    if not isa_pressure_kernel(h, t0, lapse, p0, e, h_min, h_max, p):
        return 0
    for i in range(h.shape[0]):
        if p[i] <= 0.0:
            return -1
    for i in range(h.shape[0]):
        x = 0.99 * p[i]
        ei = x if x < e_sat else e_sat              # np.minimum(e, 0.99 p) (NaN propagates)
        if x != x:
            ei = x
        r = eps * ei / (p[i] - ei)
        virtual_temp_k = temp_k * (1.0 + r / eps) / (1.0 + r)
        rho[i] = p[i] / (r_air * virtual_temp_k)
    return 1


def pressure_altitude(p: np.ndarray) -> np.ndarray:
    """:func:`.atmosphere.pressure_altitude` (reference sea level) of each element of ``p``, with the scalar
    ``pow`` its scalar call uses (numpy's array power differs in the last bit for some inputs): the same bits
    (tested); NaN where the pressure ratio is negative."""
    x = np.ascontiguousarray(p, dtype=float).reshape(-1)
    out = np.empty(x.shape[0])
    _pressure_altitude_kernel(x, atmosphere.P0_PA, atmosphere.T0_K / atmosphere.LAPSE_K_PER_M,
                              1.0 / atmosphere.PRESSURE_EXPONENT, out)
    return out


@numba.njit(cache=True, nogil=True)
def _pressure_altitude_kernel(p, p0, c, e, out):
    """c·(1 − (p/p0)^e) per element with the scalar libm ``pow`` (what ``math.pow`` calls), NaN where p/p0 < 0."""
    for i in range(p.shape[0]):
        x = p[i] / p0
        out[i] = c * (1.0 - math.pow(x, e)) if x >= 0.0 else math.nan


@numba.njit(cache=True, nogil=True)
def isa_pressure_kernel(h, t0, lapse, p0, e, h_min, h_max, p):
    """p = p0·((t0 − L·h)/t0)^e per element with the scalar libm ``pow`` (the call ``math.pow`` makes: the same
    bits, tested); False (p unset) if an altitude is not finite or outside [h_min, h_max]."""
    for i in range(h.shape[0]):
        if not (np.isfinite(h[i]) and h[i] >= h_min and h[i] <= h_max):
            return False
    for i in range(h.shape[0]):
        p[i] = p0 * math.pow((t0 - lapse * h[i]) / t0, e)
    return True
