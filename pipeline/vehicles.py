"""Vehicles as data: ``vehicles/<name>.yaml`` holds what a user reads off datasheets (issue 12).

A vehicle file gives every field of :class:`pipeline.physics.params.PlantParams` as ``{value, unit, source}``::

    name: haarn-hex-50kg
    description: the paper's 50 kg hexacopter ...
    datasheet:
      rotor:
        diameter_m: {value: 0.8128, unit: m, source: "32 in propeller [geometry]"}
        ...
    unit_to_unit:                 # optional: spread of a production unit around the datasheet (the simulator's)
      motor.kv_rpm_per_v: {rel_sigma: 0.03, source: "..."}
      rotor.alpha_zero_lift_deg: {abs_sigma: 0.3, unit: deg, source: "..."}

Every field must be there (a missing one would silently take the paper's vehicle's number, which is what
issue 12 is about), its ``unit`` must be the unit the field's name carries (``diameter_m`` is in m; a value in
inches is converted by the user, not guessed), and its ``source`` says where the number comes from. A source
starting with ``CHECK`` (what ``haarn vehicle new`` writes) marks a value copied from another vehicle and not
yet checked; such fields are listed in the calibration report.

Vehicles are registered in ``params.yaml`` ``vehicles: {<name>: {file: vehicles/<name>.yaml}}`` (the
``calibrate`` stage is a ``foreach`` over them) and each campaign names its vehicle (``campaigns.<id>.vehicle``
and ``vehicle.name`` in its ``campaign.yaml``).
"""
from __future__ import annotations

import json
import math
import re
import zlib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .config import Paths, unknown_key_sentence
from .physics.params import (BatteryParams, EscParams, MotorParams, PlantParams, RotorParams, ThermalParams,
                             VehicleParams)

DEFAULT_VEHICLE = "haarn-hex-50kg"
VEHICLES_DIR = "vehicles"
PARTS = {"rotor": RotorParams, "motor": MotorParams, "esc": EscParams, "battery": BatteryParams,
         "thermal": ThermalParams, "vehicle": VehicleParams}
TOP_KEYS = ("name", "description", "datasheet", "unit_to_unit", "notes")
FIELD_KEYS = ("value", "unit", "source")
SPREAD_KEYS = ("rel_sigma", "abs_sigma", "unit", "source")
NAME_RE = re.compile(r"^[a-z0-9][a-z0-9_.-]{0,63}$")

# The unit a field's name carries (longest suffix first); fields without one are dimensionless ("1").
_SUFFIX_UNITS = [("_deg_per_r", "deg"), ("_per_rad2", "1/rad^2"), ("_per_rad", "1/rad"), ("_rpm_per_v", "rpm/V"),
                 ("_k_per_w", "K/W"), ("_j_per_k", "J/K"), ("_per_k", "1/K"), ("_deg_s", "deg/s"),
                 ("_rad_s", "rad/s"), ("_kgm2", "kg m^2"), ("_nms", "N m s"), ("_nm", "N m"), ("_mps", "m/s"),
                 ("_m2", "m^2"), ("_ohm", "ohm"), ("_kg", "kg"), ("_deg", "deg"), ("_ah", "Ah"), ("_m", "m"),
                 ("_a", "A"), ("_v", "V"), ("_w", "W"), ("_s", "s")]


class VehicleError(ValueError):
    """A vehicle file or registration cannot be used; one sentence per problem, naming the file and field."""


def expected_unit(name: str) -> str:
    """The unit of a PlantParams field, from its name (``diameter_m`` -> ``m``, ``cd0`` -> ``1``)."""
    for suffix, unit in _SUFFIX_UNITS:
        if name.endswith(suffix):
            return unit
    return "1"


@dataclass(frozen=True)
class Spread:
    rel_sigma: float | None
    abs_sigma: float | None
    source: str


@dataclass(frozen=True)
class Vehicle:
    name: str
    description: str
    path: Path
    datasheet: PlantParams
    sources: dict[str, str]                       # "part.field" -> source note
    spreads: dict[str, Spread] = field(default_factory=dict)
    notes: str = ""

    @property
    def unchecked(self) -> list[str]:
        """Fields whose source still says CHECK (copied by ``haarn vehicle new``, not yet read off a datasheet)."""
        return sorted(k for k, s in self.sources.items() if s.strip().upper().startswith("CHECK"))

    @property
    def fixed_pitch(self) -> bool:
        r = self.datasheet.rotor
        return r.pitch_max_deg - r.pitch_min_deg < 1e-9


def validate_name(name: str) -> str:
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise VehicleError(f"vehicle name {name!r}: use lower-case letters, digits, '-', '_' or '.' "
                           "(up to 64, starting with a letter or digit)")
    return name


def vehicle_path(name: str, root: Path | None = None) -> Path:
    return Paths(root).root / VEHICLES_DIR / f"{validate_name(name)}.yaml"


def calibrated_path(name: str, root: Path | None = None) -> Path:
    """The calibrate@<vehicle> stage's output: ``models/vehicles/<name>.json``."""
    return Paths(root).models / "vehicles" / f"{validate_name(name)}.json"


def _number(value: Any, where: str, errors: list[str], integer: bool = False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        errors.append(f"{where}: value {value!r} is not a number")
        return None
    if not math.isfinite(float(value)):
        errors.append(f"{where}: value {value!r} is not finite")
        return None
    if integer:
        if float(value) != int(value):
            errors.append(f"{where}: value {value!r} must be a whole number")
            return None
        return int(value)
    return float(value)


def _datasheet_field(e: Any, fname: str, fdef, key: str, where: str, errors: list[str],
                     sources: dict[str, str], source_key: str, values: dict[str, Any]) -> None:
    """One ``{value, unit, source}`` entry of the datasheet into ``values`` (problems into ``errors``)."""
    if not isinstance(e, dict):
        errors.append(f"{where}: {key}: expected {{value, unit, source}}, got {e!r}")
        return
    errors += [unknown_key_sentence(f"{where}: {key}", str(k), FIELD_KEYS) for k in e if k not in FIELD_KEYS]
    unit, src = e.get("unit"), e.get("source")
    want = expected_unit(fname)
    if str(unit) != want:
        errors.append(f"{where}: {key}: unit {unit!r}, but this field is in {want!r} "
                      "(convert the value; units are not guessed)")
    if not isinstance(src, str) or not src.strip():
        errors.append(f"{where}: {key}: source missing (datasheet, measurement or [assumption] note)")
    else:
        sources[source_key] = src.strip()
    value = e.get("value")
    default = fdef.default
    if fname == "tether_voltage_v":
        values[fname] = None if value is None else _number(value, f"{where}: {key}", errors)
    elif isinstance(default, tuple):
        if not isinstance(value, list) or not value:
            errors.append(f"{where}: {key}: value must be a list of numbers")
            return
        nums = [_number(v, f"{where}: {key}", errors) for v in value]
        values[fname] = tuple(nums) if None not in nums else None
    else:
        values[fname] = _number(value, f"{where}: {key}", errors, integer=isinstance(default, int))


def _datasheet(sheet: dict, where: str, errors: list[str]) -> tuple[dict[str, dict[str, Any]], dict[str, str]]:
    """(part -> field values, 'part.field' -> source) of the datasheet."""
    kwargs: dict[str, dict[str, Any]] = {}
    sources: dict[str, str] = {}
    for part, cls in PARTS.items():
        entries = sheet.get(part)
        if not isinstance(entries, dict):
            errors.append(f"{where}: datasheet.{part}: missing (every field of {part} is required)")
            continue
        known = {f.name: f for f in fields(cls)}
        errors += [unknown_key_sentence(f"{where}: datasheet.{part}", str(k), known) for k in entries
                   if k not in known]
        values: dict[str, Any] = {}
        for fname, fdef in known.items():
            key = f"datasheet.{part}.{fname}"
            if fname not in entries:
                errors.append(f"{where}: {key}: missing ({{value, unit: {expected_unit(fname)}, source}})")
                continue
            _datasheet_field(entries[fname], fname, fdef, key, where, errors, sources, f"{part}.{fname}", values)
        kwargs[part] = values
    return kwargs, sources


def _spreads(uu: Any, where: str, errors: list[str]) -> dict[str, Spread]:
    """``unit_to_unit``: 'part.field' -> the production spread of that parameter."""
    spreads: dict[str, Spread] = {}
    if not isinstance(uu, dict):
        errors.append(f"{where}: unit_to_unit: expected a mapping 'part.field': {{rel_sigma, source}}")
        uu = {}
    for key, e in uu.items():
        part, _, fname = str(key).partition(".")
        if part not in PARTS or fname not in {f.name for f in fields(PARTS[part])}:
            errors.append(f"{where}: unit_to_unit.{key}: not a datasheet field (part.field, e.g. motor.r20_ohm)")
            continue
        if not isinstance(e, dict):
            errors.append(f"{where}: unit_to_unit.{key}: expected {{rel_sigma, source}}")
            continue
        errors += [unknown_key_sentence(f"{where}: unit_to_unit.{key}", str(k), SPREAD_KEYS) for k in e
                   if k not in SPREAD_KEYS]
        rel, ab = e.get("rel_sigma"), e.get("abs_sigma")
        if (rel is None) == (ab is None):
            errors.append(f"{where}: unit_to_unit.{key}: give exactly one of rel_sigma (fraction) or abs_sigma")
            continue
        if ab is not None and str(e.get("unit")) != expected_unit(fname):
            errors.append(f"{where}: unit_to_unit.{key}: abs_sigma needs unit {expected_unit(fname)!r}")
        sig = _number(rel if rel is not None else ab, f"{where}: unit_to_unit.{key}", errors)
        if sig is not None and sig < 0:
            errors.append(f"{where}: unit_to_unit.{key}: sigma {sig} must be >= 0")
        if not isinstance(e.get("source"), str) or not e["source"].strip():
            errors.append(f"{where}: unit_to_unit.{key}: source missing")
        if sig is not None:
            spreads[str(key)] = Spread(sig if rel is not None else None, sig if ab is not None else None,
                                       str(e.get("source", "")).strip())
    return spreads


def parse_vehicle(data: Any, path: Path) -> Vehicle:
    """A :class:`Vehicle` from a loaded YAML mapping; every problem of the file in one :class:`VehicleError`."""
    where = str(path)
    if not isinstance(data, dict):
        raise VehicleError(f"{where}: expected a mapping with name, description, datasheet")
    errors = [unknown_key_sentence(where, str(k), TOP_KEYS) for k in data if k not in TOP_KEYS]
    name = data.get("name")
    try:
        validate_name(name)
    except VehicleError as exc:
        errors.append(f"{where}: name: {exc}")
    if isinstance(name, str) and path.suffix == ".yaml" and path.stem != name:
        errors.append(f"{where}: name {name!r} differs from the file name {path.stem!r}")
    sheet = data.get("datasheet")
    if not isinstance(sheet, dict):
        raise VehicleError("\n".join(errors + [f"{where}: datasheet: missing (a mapping of the parts "
                                               f"{', '.join(PARTS)})"]))
    errors += [unknown_key_sentence(f"{where}: datasheet", str(k), PARTS) for k in sheet if k not in PARTS]
    kwargs, sources = _datasheet(sheet, where, errors)
    spreads = _spreads(data.get("unit_to_unit") or {}, where, errors)
    if errors:
        raise VehicleError("\n".join(errors))
    try:
        plant = PlantParams(**{p: PARTS[p](**v) for p, v in kwargs.items()})
    except (TypeError, ValueError) as exc:
        raise VehicleError(f"{where}: datasheet: {exc}") from exc
    r = plant.rotor
    if r.pitch_max_deg < r.pitch_min_deg:
        raise VehicleError(f"{where}: datasheet.rotor: pitch_max_deg {r.pitch_max_deg} < pitch_min_deg "
                           f"{r.pitch_min_deg} (a fixed-pitch rotor has both equal)")
    return Vehicle(str(name), str(data.get("description") or ""), path, plant, sources, spreads,
                   str(data.get("notes") or ""))


def load_vehicle_file(path: Path) -> Vehicle:
    path = Path(path)
    if not path.is_file():
        raise VehicleError(f"{path}: no such vehicle file (`haarn vehicle new NAME --from {DEFAULT_VEHICLE}` "
                           "scaffolds one)")
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise VehicleError(f"{path}: not valid YAML ({exc})") from exc
    return parse_vehicle(data, path)


def registered(params: dict) -> dict[str, dict[str, Any]]:
    """``params.yaml`` ``vehicles``: name -> {file}. Without the section: the default vehicle alone."""
    reg = params.get("vehicles")
    if reg is None:
        return {DEFAULT_VEHICLE: {"file": f"{VEHICLES_DIR}/{DEFAULT_VEHICLE}.yaml"}}
    if not isinstance(reg, dict):
        raise VehicleError("params.yaml vehicles: expected a mapping {name: {file: vehicles/<name>.yaml}}")
    for name, entry in reg.items():
        validate_name(name)
        if not isinstance(entry, dict) or set(entry) - {"file"} or "file" not in entry:
            raise VehicleError(f"params.yaml vehicles.{name}: expected {{file: vehicles/{name}.yaml}}, got {entry!r}")
    return reg


def load_vehicle(name: str, params: dict | None = None, root: Path | None = None) -> Vehicle:
    """The registered vehicle ``name`` (its file from ``params.yaml`` ``vehicles``)."""
    paths = Paths(root)
    reg = registered(params if params is not None else {})
    if name not in reg:
        raise VehicleError(f"params.yaml vehicles: no vehicle {name!r} (registered: {', '.join(sorted(reg))}); "
                           f"`haarn vehicle new {name} --from {DEFAULT_VEHICLE}` scaffolds and registers one")
    file = Path(reg[name]["file"])
    return load_vehicle_file(file if file.is_absolute() else paths.root / file)


def campaign_vehicle(params: dict, campaign: str) -> str:
    """The vehicle a registered campaign names (``campaigns.<id>.vehicle``; default: the paper's vehicle)."""
    entry = (params.get("campaigns") or {}).get(campaign) or {}
    return str(entry.get("vehicle") or DEFAULT_VEHICLE)


def chamber_campaigns(params: dict, vehicle: str) -> list[str]:
    return sorted(c for c, e in (params.get("campaigns") or {}).items()
                  if (e or {}).get("kind") == "chamber" and campaign_vehicle(params, c) == vehicle)


# ------------------------------------------------------------------------------------------- the true plant
def perturbed_plant(vehicle: Vehicle, seed: int) -> tuple[PlantParams, dict[str, float]]:
    """A production unit of ``vehicle``: each field with a ``unit_to_unit`` spread drawn once, seeded by the
    vehicle's name and ``seed`` (z ~ N(0, 1) clipped to +-2). Returns (plant, {field: factor or offset})."""
    rng = np.random.default_rng([int(seed), zlib.crc32(vehicle.name.encode())])
    changes: dict[str, dict[str, Any]] = {}
    drawn = {}
    for key in sorted(vehicle.spreads):
        sp = vehicle.spreads[key]
        z = float(np.clip(rng.standard_normal(), -2.0, 2.0))
        part, fname = key.split(".", 1)
        nominal = getattr(getattr(vehicle.datasheet, part), fname)
        if sp.rel_sigma is not None:
            value = nominal * (1.0 + sp.rel_sigma * z)
            drawn[key] = sp.rel_sigma * z
        else:
            value = nominal + sp.abs_sigma * z
            drawn[key] = sp.abs_sigma * z
        changes.setdefault(part, {})[fname] = float(value)
    return vehicle.datasheet.replace(**changes), drawn


# ------------------------------------------------------------------------------------------- writing files
def _yaml_scalar(v: Any) -> str:
    if isinstance(v, str):          # JSON strings are valid YAML inside a flow mapping (commas, colons)
        return json.dumps(v, ensure_ascii=False)
    return yaml.safe_dump(v, default_flow_style=True, width=10_000).strip().removesuffix("...").strip()


def vehicle_text(name: str, description: str, plant: PlantParams, sources: dict[str, str],
                 spreads: dict[str, Spread] | None = None, header: str = "", notes: str = "") -> str:
    """The YAML text of a vehicle file (one line per field, units and sources inline)."""
    lines = [f"# {line}".rstrip() for line in header.splitlines()] if header else []
    lines += [f"name: {name}", f"description: {_yaml_scalar(description)}"]
    if notes:
        lines.append(f"notes: {_yaml_scalar(notes)}")
    lines.append("datasheet:")
    for part, cls in PARTS.items():
        lines.append(f"  {part}:")
        obj = getattr(plant, part)
        for f in fields(cls):
            v = getattr(obj, f.name)
            v = list(v) if isinstance(v, tuple) else v
            src = sources.get(f"{part}.{f.name}", "[assumption]")
            lines.append(f"    {f.name}: {{value: {_yaml_scalar(v)}, unit: {_yaml_scalar(expected_unit(f.name))}, "
                         f"source: {_yaml_scalar(src)}}}")
    if spreads:
        lines.append("# Unit-to-unit spread of a production unit around the datasheet (1 sigma): the simulator's true")
        lines.append("# plant draws one unit from it (pipeline/vehicles.py perturbed_plant).")
        lines.append("unit_to_unit:")
        for key, sp in spreads.items():
            if sp.rel_sigma is not None:
                body = f"rel_sigma: {_yaml_scalar(sp.rel_sigma)}"
            else:
                body = f"abs_sigma: {_yaml_scalar(sp.abs_sigma)}, unit: {_yaml_scalar(expected_unit(key.split('.', 1)[1]))}"
            lines.append(f"  {key}: {{{body}, source: {_yaml_scalar(sp.source)}}}")
    return "\n".join(lines) + "\n"


def scaffold(name: str, base: Vehicle) -> str:
    """``haarn vehicle new NAME --from BASE``: every field of BASE, each source marked CHECK."""
    validate_name(name)
    sources = {k: f"CHECK (copied from {base.name}: {v})" for k, v in base.sources.items()}
    header = (f"Vehicle {name}: scaffolded from {base.name} by `haarn vehicle new`.\n"
              "Replace every value with your unit's datasheet or measurement and its source; a source that still\n"
              "starts with CHECK is listed as unchecked in reports/calibration.md. Units are fixed by the field names.\n"
              "Fixed-pitch propeller: pitch_min_deg = pitch_max_deg = fixed_pitch_deg.")
    return vehicle_text(name, f"TODO: describe {name}", base.datasheet, sources, None, header)

