"""Variable-pitch propeller by blade-element/momentum theory (BEMT) in hover and axial climb.

Symbols (Leishman, *Principles of Helicopter Aerodynamics*, 2nd ed., ch. 3): radius R, disk area A,
solidity sigma = Nb c/(pi R), rotational speed Omega, tip speed Omega R, non-dimensional radius r = y/R,
inflow ratio lambda = (V_c + v_i)/(Omega R), climb ratio lambda_c = V_c/(Omega R), inflow angle
phi = lambda/r. Coefficients use the helicopter convention C_T = T/(rho A (Omega R)^2),
C_P = P/(rho A (Omega R)^3) (propeller convention: C_T,prop = (pi^3/4) C_T; C_P,prop = (pi^4/4) C_P).

Blade: collective delta (the ``pitch_deg`` of the public API, the pitch at 0.75 R) on a linear twist,
theta(r) = delta + theta_tw (r - 0.75). Section angle of attack alpha = theta - phi.

Lift: cl = s (alpha - alpha_0) with the secant slope s = a_M g(alpha - alpha_0), where
a_M = a / sqrt(1 - M^2) (Prandtl-Glauert, M = Omega R r / a_sound) and the smooth stall factor
g(x) = (1 + |x/(alpha_s - alpha_0)|^p)^(-1/p) (lift saturates at about a_M (alpha_s - alpha_0) above the
stall angle; smooth so optimisers can differentiate through it).

Inflow per annulus: momentum dC_T = 4 F lambda (lambda - lambda_c) r dr equals blade element
dC_T = (sigma/2) cl r^2 dr, a quadratic in lambda with the closed-form root (Leishman eq. 3.131 with
Prandtl's tip loss F = (2/pi) arccos(exp(-Nb (1 - r)/(2 lambda))) and climb)

    lambda = -b/2 + sqrt(b^2/4 + sigma s (theta - alpha_0) r/(8F)),   b = sigma s/(8F) - lambda_c,

which for s = a, F = 1, lambda_c = 0 is lambda = (sigma a/16)(sqrt(1 + 32 theta r/(sigma a)) - 1).
s and F depend on lambda, so a fixed number (5) of fixed-point iterations is done: a fixed count keeps
the loads a smooth function of every input and parameter (finite-difference Jacobians stay clean); the
thrust is then within ~1e-4 of the fully converged value (checked over the whole envelope).

Implementation: one numba kernel loops over points and stations (no temporaries: ~0.4 us per point per
station, so 1e6 (omega, delta) points with 12 stations take ~5 s; a 6-rotor call ~30 us).

Profile drag: cd = cd0 (Re/Re_ref)^(-k_Re) + cd2 alpha^2 + k_s ramp(alpha - alpha_s)^2
+ k_M ramp(M - M_crit)^4, with Re = rho Omega R r c/mu (Sutherland viscosity), the Reynolds-number
effect (Deters, Ananda & Selig, AIAA 2014-2151: small-propeller efficiency rises with Re; the exponent
is not sourced: assumption), Lock's fourth-power drag rise above the critical Mach number from Korn's
equation M_crit = kappa - t/c - cl/10 - (0.1/80)^(1/3) (Mason, *Configuration Aerodynamics*), and a
post-stall drag rise. ramp(x) = w ln(1 + e^(x/w)) is a smooth max(x, 0).

Loads (small-angle BEMT): dC_T = (sigma/2)(cl - cd phi) r^2 dr, dC_P = (sigma/2)(cl phi + cd) r^3 dr,
T = C_T rho A (Omega R)^2, P = C_P rho A (Omega R)^3, Q = P/Omega.

Why pitch and speed trade off at altitude: at constant thrust a fixed-pitch rotor keeps C_T, hence the
same angles of attack, and only spins faster (Omega ~ rho^-1/2): its torque is nearly altitude-independent
and its power rises as rho^-1/2 (physics.md invariant). What breaks this invariance, and makes a best
pitch other than the sea-level one, is the drop in Reynolds number (cd0 rises), the rise in tip Mach
(drag rise, lower M_crit at high cl) and the motor (iron losses rise with speed, copper with torque).
Note the paper's claims that "thrust is proportional to rho" (thrust loss > 35 % at 4000 m) and its
Eq. (3) omega_comp = omega_req sqrt(rho0/rho) hold only at fixed speed and pitch, and for a
fixed-pitch rotor respectively; with variable pitch the thrust is recovered at other (omega, delta).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import numba
import numpy as np

from .params import RotorParams

_N_ITER = 5
_MACH_CLIP = 0.9
_RAMP_MACH = 0.01
_RAMP_ALPHA = float(np.deg2rad(1.0))


class RotorLoads(NamedTuple):
    thrust_n: np.ndarray
    torque_nm: np.ndarray
    power_w: np.ndarray
    ct: np.ndarray              # helicopter convention T/(rho A (Omega R)^2)
    cp: np.ndarray              # helicopter convention P/(rho A (Omega R)^3)
    tip_mach: np.ndarray
    reynolds_75: np.ndarray
    alpha_75_deg: np.ndarray    # geometric angle of attack at 0.75 R
    stalled: np.ndarray         # alpha at 0.75 R above the stall angle


def stations(params: RotorParams):
    """Mid-points r_i and width dr of the radial stations from the root cut-out to the tip."""
    return _stations_cached(params.root_cutout_frac, params.n_stations)


@functools.lru_cache(maxsize=32)
def _stations_cached(root_cutout_frac: float, n_stations: int):
    edges = np.linspace(root_cutout_frac, 1.0, int(n_stations) + 1)
    r = 0.5 * (edges[1:] + edges[:-1])
    r.flags.writeable = False
    return r, float(edges[1] - edges[0])


def _interp_weights(r, r_eval=0.75):
    i = int(np.clip(np.searchsorted(r, r_eval) - 1, 0, len(r) - 2))
    w = (r_eval - r[i]) / (r[i + 1] - r[i])
    return i, w


@numba.njit(cache=True, nogil=True)
def _bemt_kernel(omega, pitch, rho, temp_k, climb, radius, chord, n_blades, r, dr, i75, w75, twist, alpha0,
                 lift_slope, alpha_stall, sharpness, cd0, cd2, re_ref, k_re, stall_drag, korn, tc_tip, k_mach,
                 n_iter, thrust, torque, power, ct, cp, tip_mach, re75, alpha75):
    """The BEMT of the module docstring for flat arrays (one loop over points, one over stations)."""
    sigma = n_blades * chord / (np.pi * radius)
    area = np.pi * radius * radius
    alpha_s_e = alpha_stall - alpha0
    korn_offset = (0.1 / 80.0) ** (1.0 / 3.0)
    n_st = r.shape[0]
    for k in range(omega.shape[0]):
        om = abs(omega[k])
        tk = temp_k[k]
        a_sound = np.sqrt(1.4 * 287.05287 * tk)
        mu = 1.458e-6 * tk ** 1.5 / (tk + 110.4)
        v_tip = om * radius
        lam_c = climb[k] / max(v_tip, 1e-3)
        m_tip = v_tip / a_sound
        sum_ct = 0.0
        sum_cp = 0.0
        a_lo = 0.0
        a_hi = 0.0
        for j in range(n_st):
            rj = r[j]
            theta = pitch[k] + twist * (rj - 0.75)
            theta_e = theta - alpha0
            mach = m_tip * rj
            a_m = lift_slope / np.sqrt(1.0 - min(mach, _MACH_CLIP) ** 2)
            s = a_m
            f_tip = 1.0
            lam = 1e-6
            for it in range(n_iter + 1):
                b = sigma * s / (8.0 * f_tip) - lam_c
                disc = max(0.25 * b * b + sigma * s * theta_e * rj / (8.0 * f_tip), 0.0)
                lam = max(-0.5 * b + np.sqrt(disc), 1e-6)
                if it == n_iter:
                    break
                alpha_e = theta_e - lam / rj
                f_tip = max((2.0 / np.pi) * np.arccos(np.exp(-0.5 * n_blades * (1.0 - rj) / lam)), 1e-3)
                s = a_m * (1.0 + abs(alpha_e / alpha_s_e) ** sharpness) ** (-1.0 / sharpness)
            phi = lam / rj
            alpha_e = theta_e - phi
            alpha = alpha_e + alpha0
            cl = s * alpha_e
            reyn = rho[k] * v_tip * rj * chord / mu
            cd0_eff = cd0 * (max(reyn, 1.0) / re_ref) ** (-k_re)
            mach_crit = korn - tc_tip - abs(cl) / 10.0 - korn_offset
            x_st = (alpha - alpha_stall) / _RAMP_ALPHA
            ramp_st = _RAMP_ALPHA * (max(x_st, 0.0) + np.log1p(np.exp(-abs(x_st))))
            x_m = (mach - mach_crit) / _RAMP_MACH
            ramp_m = _RAMP_MACH * (max(x_m, 0.0) + np.log1p(np.exp(-abs(x_m))))
            cd = cd0_eff + cd2 * alpha * alpha + stall_drag * ramp_st * ramp_st + k_mach * ramp_m ** 4
            sum_ct += (cl - cd * phi) * rj * rj
            sum_cp += (cl * phi + cd) * rj * rj * rj
            if j == i75:
                a_lo = alpha
            elif j == i75 + 1:
                a_hi = alpha
        c_t = 0.5 * sigma * dr * sum_ct
        c_p = 0.5 * sigma * dr * sum_cp
        ct[k] = c_t
        cp[k] = c_p
        thrust[k] = c_t * rho[k] * area * v_tip * v_tip
        power[k] = c_p * rho[k] * area * v_tip ** 3
        torque[k] = c_p * rho[k] * area * radius ** 3 * om * om
        tip_mach[k] = m_tip
        re75[k] = rho[k] * 0.75 * v_tip * chord / mu
        alpha75[k] = (1.0 - w75) * a_lo + w75 * a_hi


@functools.lru_cache(maxsize=64)
def _kernel_constants(p: RotorParams) -> tuple:
    r, dr = _stations_cached(p.root_cutout_frac, p.n_stations)
    i75, w75 = _interp_weights(r)
    return (p.radius_m, p.chord_m, float(p.n_blades), r, dr, i75, w75, float(np.deg2rad(p.twist_deg_per_r)),
            float(np.deg2rad(p.alpha_zero_lift_deg)), p.lift_slope_per_rad, float(np.deg2rad(p.alpha_stall_deg)),
            p.stall_sharpness, p.cd0, p.cd2_per_rad2, p.reynolds_ref, p.reynolds_exponent, p.stall_drag_coeff,
            p.korn_kappa, p.tip_thickness_ratio, p.mach_drag_coeff, _N_ITER)


def _loads_flat(omega_rpm, pitch_deg, density, temp_c, climb, params: RotorParams) -> RotorLoads:
    """rotor_loads for contiguous 1-D float arrays of equal length (the step function's fast path)."""
    n = omega_rpm.shape[0]
    outs = [np.empty(n) for _ in range(8)]
    _bemt_kernel(omega_rpm * (np.pi / 30.0), pitch_deg * (np.pi / 180.0), density, temp_c + 273.15, climb,
                 *_kernel_constants(params), *outs)
    thrust, torque, power, ct, cp, tip_mach, re75, alpha75 = outs
    alpha75_deg = alpha75 * (180.0 / np.pi)
    return RotorLoads(thrust, torque, power, ct, cp, tip_mach, re75, alpha75_deg, alpha75_deg > params.alpha_stall_deg)


def rotor_loads(omega_rpm, pitch_deg, density_kgm3, temp_c, params: RotorParams, climb_mps=0.0) -> RotorLoads:
    """Thrust, torque and power of one rotor; all arguments broadcast (see module docstring)."""
    arrays = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in
                                   (omega_rpm, pitch_deg, density_kgm3, temp_c, climb_mps)))
    shape = arrays[0].shape
    flat = [np.ascontiguousarray(a).reshape(-1) for a in arrays]
    loads = _loads_flat(*flat, params)
    return RotorLoads(*(np.asarray(x).reshape(shape) for x in loads))


def ideal_power_w(thrust_n, density_kgm3, params: RotorParams):
    """Momentum-theory hover power T^1.5/sqrt(2 rho A)."""
    t = np.maximum(np.asarray(thrust_n, dtype=float), 0.0)
    return t ** 1.5 / np.sqrt(2.0 * np.asarray(density_kgm3, dtype=float) * params.disk_area_m2)


def figure_of_merit(loads: RotorLoads, density_kgm3, params: RotorParams):
    """FM = P_ideal/P_shaft (hover)."""
    return ideal_power_w(loads.thrust_n, density_kgm3, params) / np.maximum(loads.power_w, 1e-12)
