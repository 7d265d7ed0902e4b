"""Brushless DC motor (KV120) in steady state, as a DC-equivalent machine.

    Kt = 60/(2 pi Kv)                     torque constant, N m/A (= back-EMF constant, V s/rad)
    Q_loss(omega) = k_h s(omega) + k_e omega    loss torque: hysteresis + bearing friction (k_h) and
                                          eddy currents + windage (k_e); s(omega) = tanh(omega/omega_s)
    I = (Q + Q_loss)/Kt                   so the no-load current is I0(omega) = Q_loss/Kt
    R(T) = R20 (1 + alpha_20 (T - 20))    copper, alpha_20 = 0.00393 /K (physics.md)
    E = Kt omega,  V = E + I R(T)
    P_shaft = Q omega, P_iron = Q_loss omega = k_h s omega + k_e omega^2, P_copper = I^2 R
    P_elec = V I = P_shaft + P_iron + P_copper   (exact: V I = Kt omega I + I^2 R = omega (Q + Q_loss) + I^2 R)

Limits: ``current_ok`` is I <= I_max (continuous rating, assumption); the voltage limit
E + I R <= max_duty V_bus is checked in :mod:`pipeline.physics.plant`, where the bus voltage is known.
Magnet weakening with temperature (Kt falls ~0.1 %/K for NdFeB) is not modelled (assumption).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .params import MotorParams


class MotorPoint(NamedTuple):
    current_a: np.ndarray
    back_emf_v: np.ndarray
    voltage_v: np.ndarray
    p_shaft_w: np.ndarray
    p_copper_w: np.ndarray
    p_iron_w: np.ndarray
    p_loss_w: np.ndarray
    p_elec_w: np.ndarray


def winding_resistance_ohm(winding_temp_c, params: MotorParams):
    """R(T) = R20 (1 + alpha_20 (T - 20))."""
    return params.r20_ohm * (1.0 + params.alpha_cu_per_k * (np.asarray(winding_temp_c, dtype=float) - 20.0))


def loss_torque_nm(omega_rad_s, params: MotorParams):
    """Q_loss = k_h tanh(omega/omega_s) + k_e omega (N m)."""
    w = np.asarray(omega_rad_s, dtype=float)
    return params.k_h_nm * np.tanh(w / params.friction_omega_rad_s) + params.k_e_nms * w


def no_load_current_a(omega_rpm, params: MotorParams):
    """I0(omega) = Q_loss(omega)/Kt."""
    return loss_torque_nm(np.asarray(omega_rpm, dtype=float) * (np.pi / 30.0), params) / params.kt_nm_per_a


def motor_point(omega_rpm, torque_nm, winding_temp_c, params: MotorParams) -> MotorPoint:
    """Steady-state current, voltage and losses delivering shaft torque ``torque_nm`` at ``omega_rpm``."""
    omega = np.asarray(omega_rpm, dtype=float) * (np.pi / 30.0)
    q = np.asarray(torque_nm, dtype=float)
    kt = params.kt_nm_per_a
    r = winding_resistance_ohm(winding_temp_c, params)
    q_loss = loss_torque_nm(omega, params)
    current = (q + q_loss) / kt
    back_emf = kt * omega
    voltage = back_emf + current * r
    p_shaft = q * omega
    p_iron = q_loss * omega
    p_copper = current * current * r
    p_loss = p_iron + p_copper
    p_elec = voltage * current
    return MotorPoint(current, back_emf, voltage, p_shaft, p_copper, p_iron, p_loss, p_elec)
