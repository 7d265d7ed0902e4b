"""Atmosphere: ISA troposphere and air density from measured pressure, temperature and humidity.

ISA / US Standard Atmosphere 1976, troposphere, geopotential altitude H (physics.md):

    T(H) = T0 - L H,   p(H) = p0 (T/T0)^(g0/(L R)),   rho = p/(R T)

with T0 = 288.15 K, p0 = 101325 Pa, L = 0.0065 K/m, R = 287.05287 J/(kg K), g0 = 9.80665 m/s^2
(g0/(L R) = 5.25588; the paper's Eq. (1) is the density form rho0 (T/T0)^(g0/(L R) - 1)).

Humid air (physics.md): Tetens saturation pressure es = 610.78 exp(17.27 t/(t + 237.3)) Pa over water
(t >= 0 C), es = 610.78 exp(21.875 t/(t + 265.5)) Pa over ice (t < 0 C); vapour pressure e = RH es;
mixing ratio r = 0.622 e/(p - e); virtual temperature Tv = T (1 + r/0.622)/(1 + r); rho = p/(R Tv).

Viscosity by Sutherland's law mu = 1.458e-6 T^1.5/(T + 110.4) Pa s (US Std. Atm. 1976); speed of sound
a = sqrt(gamma R T), gamma = 1.4.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

T0_K = 288.15
P0_PA = 101325.0
RHO0_KGM3 = 1.225
LAPSE_K_PER_M = 0.0065
R_AIR = 287.05287
G0 = 9.80665
GAMMA = 1.4
PRESSURE_EXPONENT = G0 / (LAPSE_K_PER_M * R_AIR)   # 5.25588
TROPOPAUSE_M = 11000.0
EPSILON = 0.622        # ratio of gas constants, water vapour / dry air


class Isa(NamedTuple):
    temp_k: np.ndarray
    pressure_pa: np.ndarray
    density_kgm3: np.ndarray


def isa(alt_m) -> Isa:
    """ISA troposphere at geopotential altitude ``alt_m`` (scalar or array, -1000..11000 m)."""
    h = np.asarray(alt_m, dtype=float)
    if np.any(~np.isfinite(h)) or np.any(h < -1000.0) or np.any(h > TROPOPAUSE_M):
        bad = h[~np.isfinite(h) | (h < -1000.0) | (h > TROPOPAUSE_M)] if h.ndim else h
        raise ValueError(f"atmosphere.isa: alt_m must be finite and within -1000..11000 m (troposphere); "
                         f"got {np.ravel(bad)[:5]}")
    temp_k = T0_K - LAPSE_K_PER_M * h
    pressure_pa = P0_PA * (temp_k / T0_K) ** PRESSURE_EXPONENT
    density = pressure_pa / (R_AIR * temp_k)
    return Isa(temp_k, pressure_pa, density)


def saturation_vapour_pressure_pa(temp_c):
    """Tetens' formula, over water for t >= 0 C and over ice below (physics.md)."""
    t = np.asarray(temp_c, dtype=float)
    water = 610.78 * np.exp(17.27 * t / (t + 237.3))
    ice = 610.78 * np.exp(21.875 * t / (t + 265.5))
    return np.where(t >= 0.0, water, ice)


def air_density(pressure_pa, temp_c, rh_pct=0.0):
    """Density of humid air (kg/m^3) from pressure (Pa), temperature (deg C) and relative humidity (%)."""
    p = np.asarray(pressure_pa, dtype=float)
    t = np.asarray(temp_c, dtype=float)
    rh = np.clip(np.asarray(rh_pct, dtype=float), 0.0, 100.0)
    if np.any(p <= 0):
        raise ValueError("atmosphere.air_density: pressure_pa must be positive")
    e = rh / 100.0 * saturation_vapour_pressure_pa(t)
    e = np.minimum(e, 0.99 * p)
    r = EPSILON * e / (p - e)
    temp_k = t + 273.15
    virtual_temp_k = temp_k * (1.0 + r / EPSILON) / (1.0 + r)
    return p / (R_AIR * virtual_temp_k)


def pressure_altitude(pressure_pa, p_ref_pa=P0_PA):
    """Altitude (m) at which the ISA pressure equals ``pressure_pa``, relative to the level of ``p_ref_pa``.

    Inverse of the ISA pressure law: H = (T0/L) (1 - (p/p_ref)^(L R/g0)).
    """
    p = np.asarray(pressure_pa, dtype=float)
    return (T0_K / LAPSE_K_PER_M) * (1.0 - (p / np.asarray(p_ref_pa, dtype=float)) ** (1.0 / PRESSURE_EXPONENT))


def dynamic_viscosity(temp_k):
    """Sutherland's law, Pa s."""
    t = np.asarray(temp_k, dtype=float)
    return 1.458e-6 * t ** 1.5 / (t + 110.4)


def speed_of_sound(temp_k):
    """a = sqrt(gamma R T), m/s."""
    return np.sqrt(GAMMA * R_AIR * np.asarray(temp_k, dtype=float))
