"""The simulator's true plant: one production unit of the simulated vehicle, not its datasheet (issue 12).

``vehicles/<name>.yaml`` gives the datasheet values and, under ``unit_to_unit``, the spread of a production
unit around them (1 sigma, relative or absolute, each with its source). The simulated unit is one seeded draw
from that spread (:func:`pipeline.vehicles.perturbed_plant`, seeded by ``seed`` and the vehicle's name), so the
calibration is tested where the answer is not handed to it: its starting point and every field it does not
fit are the datasheet's, the data come from the unit. Every simulated campaign of the vehicle flies the same
unit (one rig, one vehicle); the evaluation's closed loop flies it too.
"""
from __future__ import annotations

from pathlib import Path

from ..physics.params import PlantParams
from ..vehicles import DEFAULT_VEHICLE, load_vehicle, perturbed_plant


def simulated_vehicle(params: dict) -> str:
    return str((params.get("simulation") or {}).get("vehicle") or DEFAULT_VEHICLE)


def true_plant(params: dict, root: Path | None = None) -> tuple[PlantParams, str, dict[str, float]]:
    """(true plant, vehicle name, the draw {field: relative or absolute deviation}) of the simulated vehicle."""
    name = simulated_vehicle(params)
    vehicle = load_vehicle(name, params, root)
    plant, drawn = perturbed_plant(vehicle, int(params.get("seed", 0)))
    return plant, name, drawn
