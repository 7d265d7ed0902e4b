"""First-order thermal models of the motor winding and the ESC.

    C_th dT/dt = P_loss - (T - T_env)/R_th

Thermal resistance to ambient, natural convection in parallel with forced convection by the rotor
downwash v_dw (physics.md: natural convection h ~ rho^0.5; forced convection Nu ~ Re^m, so h ~ rho^m at
equal air speed with m = 0.5..0.8, and h ~ v^n):

    1/R_th = (rho/rho0)^m_nat / R_nat + (rho/rho0)^m (v_dw/v_ref)^n / R_forced

At constant thrust the downwash rises as rho^-1/2 (v = sqrt(T/(2 rho A))), so the forced term falls only
as rho^(m - n/2): the net loss of cooling with altitude is weaker than rho^m (physics.md). This is the
paper's Fig. 1B mechanism (R_th rises as h falls).

For constant P_loss, T_env and R_th over a step dt the solution is exact:

    T(t + dt) = T_ss + (T(t) - T_ss) exp(-dt/(R_th C_th)),   T_ss = T_env + P_loss R_th.

The numbers (R_nat, R_forced, C_th) are assumptions chosen so that the paper's Table 3 condition
(30 min maximum-load hover at 4500 m, 5 C, fixed pitch) ends in 80-100 C; the time constant
R_th C_th is ~8 min (physics.md: a 1-2 kg heavy-lift motor is minutes; not sourced).
"""
from __future__ import annotations

import numpy as np

from .params import RHO0_KGM3, ThermalParams


def _resistance(density_kgm3, downwash_mps, r_nat, r_forced, params: ThermalParams):
    rho_ratio = np.maximum(np.asarray(density_kgm3, dtype=float), 1e-6) / RHO0_KGM3
    v_ratio = np.maximum(np.asarray(downwash_mps, dtype=float), 0.0) / params.v_ref_mps
    conductance = (rho_ratio ** params.nat_density_exponent / r_nat
                   + rho_ratio ** params.forced_density_exponent * v_ratio ** params.forced_velocity_exponent
                   / r_forced)
    return 1.0 / conductance


def thermal_resistance(density_kgm3, downwash_mps, params: ThermalParams):
    """Motor winding-to-ambient thermal resistance R_th (K/W)."""
    return _resistance(density_kgm3, downwash_mps, params.r_nat_k_per_w, params.r_forced_k_per_w, params)


def esc_thermal_resistance(density_kgm3, downwash_mps, params: ThermalParams):
    """ESC-to-ambient thermal resistance (K/W), same form with the ESC's own R_nat, R_forced."""
    return _resistance(density_kgm3, downwash_mps, params.esc_r_nat_k_per_w, params.esc_r_forced_k_per_w, params)


def steady_temperature_c(p_loss_w, t_env_c, r_th):
    """T_ss = T_env + P_loss R_th."""
    return np.asarray(t_env_c, dtype=float) + np.asarray(p_loss_w, dtype=float) * np.asarray(r_th, dtype=float)


def temperature_after(temp_c, p_loss_w, t_env_c, r_th, c_th, dt_s):
    """Exact solution of C_th dT/dt = P_loss - (T - T_env)/R_th after ``dt_s`` seconds."""
    t_ss = steady_temperature_c(p_loss_w, t_env_c, r_th)
    decay = np.exp(-np.asarray(dt_s, dtype=float) / (np.asarray(r_th, dtype=float) * np.asarray(c_th, dtype=float)))
    return t_ss + (np.asarray(temp_c, dtype=float) - t_ss) * decay
