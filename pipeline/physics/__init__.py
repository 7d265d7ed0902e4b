"""The plant physics, once: atmosphere, rotor, motor, ESC, battery, thermal, vehicle, and the plant that
combines them (steady operating points and the closed-loop step). Parameters in :mod:`.params`.

The submodules are imported when first used (``from pipeline.physics import plant`` or ``physics.plant``), not
with the package: ``plant`` and ``rotor`` load numba and compile or load their kernels, which a stage that reads
only ``atmosphere`` or ``params`` (ingest through ``io.units``, dataset, the reports) does not need
(``tests/test_stage_imports.py``)."""
from __future__ import annotations

import importlib

from .params import (BatteryParams, EscParams, MotorParams, PlantParams, RotorParams, ThermalParams,
                     VehicleParams)

_SUBMODULES = ("atmosphere", "battery", "esc", "motor", "params", "plant", "rotor", "thermal", "vehicle")

__all__ = ["atmosphere", "battery", "esc", "motor", "params", "plant", "rotor", "thermal", "vehicle",
           "PlantParams", "RotorParams", "MotorParams", "EscParams", "BatteryParams", "ThermalParams",
           "VehicleParams"]


def __getattr__(name: str):
    """``pipeline.physics.<submodule>`` on first access (PEP 562)."""
    if name in _SUBMODULES:
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
