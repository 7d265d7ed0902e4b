"""12S 22 Ah LiPo pack: open-circuit voltage vs state of charge, internal resistance, sag.

    OCV(SOC) = n_s * interp(SOC, table)        per-cell rest-voltage table, 3.0-4.2 V (physics.md range;
                                               curve shape: typical LiPo discharge curve, assumption)
    V = OCV - I R_pack,  R_pack = R_int / n_p  (parallel strings share the current)
    dSOC/dt = -I / (3600 C n_p)

R_int (pack, incl. wiring) is an assumption (physics.md: not sourced). A tethered supply
(``tether_voltage_v``) is a stiff source: V = V_tether, SOC unchanged.
"""
from __future__ import annotations

import numpy as np

from .params import BatteryParams


def open_circuit_voltage(soc_frac, params: BatteryParams):
    """Pack rest voltage (V) at state of charge ``soc_frac`` (0..1, clipped)."""
    soc = np.clip(np.asarray(soc_frac, dtype=float), 0.0, 1.0)
    return params.n_series * np.interp(soc, params.ocv_soc, params.ocv_cell_v)


def pack_resistance_ohm(params: BatteryParams) -> float:
    return params.r_internal_ohm / params.n_parallel


def terminal_voltage(soc_frac, current_a, params: BatteryParams):
    """V = OCV(SOC) - I R (sag under discharge current ``current_a``; a tether gives its fixed voltage)."""
    i = np.asarray(current_a, dtype=float)
    if params.tether_voltage_v is not None:
        return np.full(np.broadcast(np.asarray(soc_frac), i).shape, float(params.tether_voltage_v))
    return open_circuit_voltage(soc_frac, params) - i * pack_resistance_ohm(params)


def soc_after(soc_frac, current_a, dt_s, params: BatteryParams):
    """Coulomb counting: SOC - I dt/(3600 C n_p) (unchanged on a tether)."""
    if params.tether_voltage_v is not None:
        return np.asarray(soc_frac, dtype=float)
    charge_as = 3600.0 * params.capacity_ah * params.n_parallel
    return np.clip(np.asarray(soc_frac, dtype=float) - np.asarray(current_a, dtype=float) * dt_s / charge_as, 0.0, 1.0)
