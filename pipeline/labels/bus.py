"""Which column of a fused frame the labels take the bus voltage V from (a module of its own: the dataset stage
reads it without importing the search's numba kernels)."""
from __future__ import annotations


def bus_voltage_column(columns, kind: str) -> str:
    """A flight's battery voltage where logged, else the supply's ``voltage_v`` (the stand, or an ESC's bus
    reading)."""
    return "battery_voltage_v" if kind == "flight" and "battery_voltage_v" in columns else "voltage_v"
