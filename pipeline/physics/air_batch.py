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


def isa_air(alt_m: np.ndarray, temp_c: float, rh_pct: float):
    """(pressure Pa, density kg/m³) arrays at each altitude of ``alt_m``, the air at ``temp_c`` and ``rh_pct``;
    (None, None) if an altitude is not finite or outside the ISA range (atmosphere.isa would raise)."""
    h = np.ascontiguousarray(alt_m, dtype=float)
    p = np.empty(h.shape[0])
    if not isa_pressure_kernel(h, atmosphere.T0_K, atmosphere.LAPSE_K_PER_M, atmosphere.P0_PA,
                               atmosphere.PRESSURE_EXPONENT, ALT_MIN_M, atmosphere.TROPOPAUSE_M, p):
        return None, None
    return p, atmosphere.air_density(p, temp_c, rh_pct)


def pressure_altitude(p: np.ndarray) -> np.ndarray:
    """:func:`.atmosphere.pressure_altitude` (reference sea level) of each element of ``p``, with the scalar
    ``pow`` its scalar call uses (numpy's array power differs in the last bit for some inputs): the same bits
    (tested); NaN where the pressure ratio is negative."""
    c = atmosphere.T0_K / atmosphere.LAPSE_K_PER_M
    e = 1.0 / atmosphere.PRESSURE_EXPONENT
    ratio = (np.asarray(p, dtype=float) / atmosphere.P0_PA).tolist()
    return np.array([c * (1.0 - math.pow(x, e)) if x >= 0.0 else math.nan for x in ratio])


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
