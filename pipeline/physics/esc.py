"""Electronic speed controller: losses between the battery bus and the motor.

    P_cond = I_m^2 R_on                 conduction in the two conducting MOSFETs (R_on: both in series)
    P_sw   = k_sw V_bus I_m             switching: f_sw (t_r + t_f)/2 V I lumped into k_sw
    P_loss = P_cond + P_sw + P_fixed    P_fixed: gate drive and controller
    P_in   = V_m I_m + P_loss,  I_bus = P_in / V_bus,  duty = V_m / V_bus

All three loss terms are assumptions (physics.md: ESC efficiency not sourced, models give 0.90-0.95);
with the default numbers the efficiency is 0.95-0.97 at hover. If ``bus_voltage_v`` is not given the ESC
is taken at full duty (V_bus = V_m).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .params import EscParams


class EscPoint(NamedTuple):
    bus_current_a: np.ndarray
    p_loss_w: np.ndarray
    p_in_w: np.ndarray


def esc_loss_w(motor_current_a, bus_voltage_v, params: EscParams):
    i = np.maximum(np.asarray(motor_current_a, dtype=float), 0.0)
    v = np.asarray(bus_voltage_v, dtype=float)
    return i * i * params.r_on_ohm + params.k_switch * v * i + params.p_fixed_w


def esc_point(motor_current_a, motor_voltage_v, params: EscParams, bus_voltage_v=None) -> EscPoint:
    """Bus current, ESC loss and input power for a motor drawing ``motor_current_a`` at ``motor_voltage_v``."""
    i = np.asarray(motor_current_a, dtype=float)
    v_m = np.asarray(motor_voltage_v, dtype=float)
    v_bus = v_m if bus_voltage_v is None else np.asarray(bus_voltage_v, dtype=float)
    loss = esc_loss_w(i, v_bus, params)
    p_in = v_m * i + loss
    return EscPoint(p_in / np.maximum(v_bus, 1e-9), loss, p_in)
