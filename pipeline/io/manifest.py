"""``campaign.yaml``: parse and validate a raw campaign's manifest (docs/CONTRACTS.md section 4).

Every problem is reported as a sentence naming the file and the key, e.g.
``data/raw/x/campaign.yaml: streams.esc.fields.omega_rpm: unit 'rmp' is not a known unit (known: ...)``;
all problems of a manifest are collected and raised together as one :class:`ManifestError`.
"""
from __future__ import annotations

import glob
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from schemas.streams import DEPRECATED_COLUMNS, STREAM_COLUMNS

from pipeline.config import nearest_key, unknown_key_sentence

from . import units

MANIFEST_NAME = "campaign.yaml"
FORMATS = ("mcap", "stand_csv", "ulog", "dataflash", "ros2")
KINDS = ("flight", "chamber")
TOP_KEYS = ("schema_version", "id", "kind", "description", "site", "vehicle", "rig", "files", "streams", "sign",
            "notes")
SITE_KEYS = ("name", "alt_m", "lat_deg", "lon_deg", "description",
             "geoid_undulation_m")   # m, geoid above the WGS-84 ellipsoid (ROS 2 NavSatFix altitude -> MSL)
VEHICLE_KEYS = ("name", "mass_kg", "n_rotors", "description")
STREAM_KEYS = ("source", "sensor_time", "sensor_time_unit", "fields", "instance")
FIELD_KEYS = ("field", "unit", "value", "invalid")
SIGNED_COLUMNS = ("thrust_n", "torque_nm", "esc_input_current_a", "omega_rpm", "voltage_v", "pitch_deg")
#: ``sign:`` keys retired for the new canonical name (the stand's current).
DEPRECATED_SIGN = {"current_a": "esc_input_current_a"}


class ManifestError(ValueError):
    """A campaign folder or its manifest cannot be used; the message is one sentence per problem."""


@dataclass(frozen=True)
class FieldSpec:
    column: str                       # canonical column
    field: str | None = None          # source field / header name / DataFlash column
    unit: str | None = None           # source unit (canonical spelling); None: read from the file
    value: float | None = None        # constant column
    invalid: tuple[float, ...] = ()   # sentinel values meaning "unknown" (become NaN, counted)
    alternatives: tuple["FieldSpec", ...] = ()  # a list in the manifest: first whose field a file has

    def pick(self, has) -> "FieldSpec":
        """The first alternative whose field ``has(field)`` is true in this file (else the first)."""
        for alt in self.alternatives:
            if alt.field is not None and has(alt.field):
                return alt
        return self.alternatives[0] if self.alternatives else self


@dataclass(frozen=True)
class StreamSpec:
    name: str
    source: str                       # mcap topic (may hold {motor}); ulog topic; dataflash message; "csv"
    fields: dict[str, FieldSpec]
    sensor_time: str = "none"         # publish_time | none | <field name>
    sensor_time_unit: str = "ns"
    instance: int | None = None       # ULog multi_id / DataFlash instance to keep (None: all / the only one)


@dataclass(frozen=True)
class FileSpec:
    path: str
    format: str


@dataclass
class Manifest:
    id: str
    kind: str
    folder: Path
    path: Path
    files: list[FileSpec]
    streams: dict[str, StreamSpec]
    description: str = ""
    site: dict[str, Any] = field(default_factory=dict)
    vehicle: dict[str, Any] = field(default_factory=dict)
    rig: dict[str, Any] = field(default_factory=dict)
    sign: dict[str, float] = field(default_factory=dict)
    schema_version: int = 1
    deprecations: list[str] = field(default_factory=list)   # one sentence per retired name still used

    def resolve_files(self) -> list[tuple[Path, str]]:
        """Every (file, format) the manifest names, globs expanded, sorted, each file once."""
        out: list[tuple[Path, str]] = []
        seen: set[Path] = set()
        for spec in self.files:
            for p in sorted(glob.glob(str(self.folder / spec.path), recursive=True)):
                path = Path(p)
                if path.is_file() and path not in seen:
                    seen.add(path)
                    out.append((path, spec.format))
        return out

    def streams_for(self, fmt: str) -> dict[str, StreamSpec]:
        """Streams a file of format ``fmt`` can hold: ``source: csv`` streams live in CSV files only."""
        if fmt == "stand_csv":
            return {k: s for k, s in self.streams.items() if s.source == "csv"}
        return {k: s for k, s in self.streams.items() if s.source != "csv"}


def _field_spec(where: str, column: str, raw: Any, errors: list[str]) -> FieldSpec | None:
    if isinstance(raw, list):
        # Alternatives (old and new firmware field names): each file uses the first it has.
        alts = [_field_spec(f"{where}[{i}]", column, r, errors) for i, r in enumerate(raw)]
        alts = [a for a in alts if a is not None]
        if not alts:
            errors.append(f"{where}: an empty list of alternatives")
            return None
        first = alts[0]
        return FieldSpec(column, first.field, first.unit, first.value, first.invalid, tuple(alts))
    if isinstance(raw, str):
        raw = {"field": raw}
    if not _mapping_with_keys(raw, where, FIELD_KEYS, f"a mapping like {{field: name, unit: U}}, got {raw!r}", errors):
        return None
    if ("field" in raw) == ("value" in raw):
        errors.append(f"{where}: give exactly one of 'field' or 'value'")
        return None
    unit = raw.get("unit")
    if unit is not None:
        try:
            unit = units.normalize_unit(str(unit))
            units.conversion(unit, column)
        except units.UnitError as e:
            errors.append(f"{where}: {e}")
            return None
    value = raw.get("value")
    if value is not None and not isinstance(value, (int, float)):
        errors.append(f"{where}: value {value!r} is not a number")
        return None
    invalid = raw.get("invalid", [])
    if not isinstance(invalid, list):
        invalid = [invalid]
    return FieldSpec(column, None if raw.get("field") is None else str(raw["field"]), unit,
                     None if value is None else float(value), tuple(float(v) for v in invalid))


def _mapping_with_keys(raw: Any, where: str, keys, expected: str, errors: list[str]) -> bool:
    """Whether ``raw`` is a mapping (else "expected <expected>"); each key not in ``keys`` is an error too."""
    if not isinstance(raw, dict):
        errors.append(f"{where}: expected {expected}")
        return False
    errors += [unknown_key_sentence(where, k, keys) for k in raw if k not in keys]
    return True


def _deprecated(where: str, old: str, new: str) -> str:
    return (f"{where}.{old}: '{old}' is a deprecated canonical name, read as '{new}'; rename it to '{new}' "
            f"in the file")


def _stream_spec(where: str, name: str, raw: Any, errors: list[str],
                 deprecations: list[str] | None = None) -> StreamSpec | None:
    if name not in STREAM_COLUMNS:
        near = nearest_key(name, STREAM_COLUMNS)
        errors.append(f"{where}: {name!r} is not a canonical stream{f' (did you mean {near!r}?)' if near else ''}"
                      f" (known: {', '.join(STREAM_COLUMNS)})")
        return None
    if not _mapping_with_keys(raw, where, STREAM_KEYS, "a mapping with 'source' and 'fields'", errors):
        return None
    source = raw.get("source")
    if not isinstance(source, str) or not source:
        errors.append(f"{where}.source: missing (an MCAP topic, ULog topic, DataFlash message or 'csv')")
        return None
    fields_raw = raw.get("fields")
    if not isinstance(fields_raw, dict) or not fields_raw:
        errors.append(f"{where}.fields: missing or empty (canonical column -> {{field, unit}})")
        return None
    fields: dict[str, FieldSpec] = {}
    for column, fraw in fields_raw.items():
        if (name, column) in DEPRECATED_COLUMNS:
            new = DEPRECATED_COLUMNS[(name, column)]
            if deprecations is not None:
                deprecations.append(_deprecated(f"{where}.fields", column, new))
            if new in fields_raw:
                errors.append(f"{where}.fields: both '{column}' (deprecated) and '{new}' are mapped; keep '{new}'")
                continue
            column = new
        if column not in STREAM_COLUMNS[name]:
            near = nearest_key(column, STREAM_COLUMNS[name])
            errors.append(f"{where}.fields.{column}: not a column of stream {name!r}"
                          f"{f' (did you mean {near!r}?)' if near else ''} "
                          f"(columns: {', '.join(STREAM_COLUMNS[name])})")
            continue
        spec = _field_spec(f"{where}.fields.{column}", column, fraw, errors)
        if spec is not None:
            fields[column] = spec
    sensor_time = str(raw.get("sensor_time", "none"))
    if sensor_time.lower() in ("null", "false"):
        sensor_time = "none"
    st_unit = str(raw.get("sensor_time_unit", "ns"))
    try:
        st_unit = units.normalize_unit(st_unit)
        if units.UNITS[st_unit].dimension != "time":
            raise units.UnitError(f"unit {st_unit!r} is not a time unit")
    except units.UnitError as e:
        errors.append(f"{where}.sensor_time_unit: {e}")
    instance = raw.get("instance")
    if instance is not None and not isinstance(instance, int):
        errors.append(f"{where}.instance: {instance!r} is not an integer")
        instance = None
    return StreamSpec(name, source, fields, sensor_time, st_unit, instance)


def parse_manifest(data: Any, folder: Path, path: Path) -> Manifest:
    """Validate the mapping read from ``path``; raise :class:`ManifestError` listing every problem."""
    errors: list[str] = []
    deprecations: list[str] = []
    if not isinstance(data, dict):
        raise ManifestError(f"{path}: expected a YAML mapping at the top level")
    for key in data:
        if key not in TOP_KEYS:
            errors.append(unknown_key_sentence("", str(key), TOP_KEYS).lstrip(": "))
    for section, keys in (("site", SITE_KEYS), ("vehicle", VEHICLE_KEYS)):
        sec = data.get(section)
        if sec is not None and not isinstance(sec, dict):
            errors.append(f"{section}: expected a mapping, got {sec!r}")
        for k in (sec or {}) if isinstance(sec, dict) else ():
            if k not in keys:
                errors.append(unknown_key_sentence(section, str(k), keys))
    for key in ("id", "kind", "files", "streams"):
        if key not in data:
            errors.append(f"{key}: missing (required keys: id, kind, files, streams)")
    kind = data.get("kind")
    if kind is not None and kind not in KINDS:
        errors.append(f"kind: {kind!r} is not one of {', '.join(KINDS)}")
    files: list[FileSpec] = []
    for i, f in enumerate(data.get("files") or []):
        if not isinstance(f, dict) or "path" not in f or "format" not in f:
            errors.append(f"files[{i}]: expected {{path: ..., format: ...}}, got {f!r}")
            continue
        if f["format"] not in FORMATS:
            errors.append(f"files[{i}].format: {f['format']!r} is not one of {', '.join(FORMATS)}")
            continue
        files.append(FileSpec(str(f["path"]), str(f["format"])))
    streams: dict[str, StreamSpec] = {}
    raw_streams = data.get("streams") or {}
    if not isinstance(raw_streams, dict):
        errors.append("streams: expected a mapping of canonical stream -> spec")
        raw_streams = {}
    for name, raw in raw_streams.items():
        spec = _stream_spec(f"streams.{name}", str(name), raw, errors, deprecations)
        if spec is not None:
            streams[str(name)] = spec
    sign = data.get("sign") or {}
    clean_sign: dict[str, float] = {}
    for col, s in (sign.items() if isinstance(sign, dict) else []):
        if col in DEPRECATED_SIGN:
            deprecations.append(_deprecated("sign", col, DEPRECATED_SIGN[col]))
            col = DEPRECATED_SIGN[col]
        if col not in SIGNED_COLUMNS:
            errors.append(unknown_key_sentence("sign", str(col), SIGNED_COLUMNS))
        elif s not in (-1, 1):
            errors.append(f"sign.{col}: {s!r} must be +1 or -1")
        else:
            clean_sign[str(col)] = float(s)
    vehicle = data.get("vehicle") or {}
    vehicle = vehicle if isinstance(vehicle, dict) else {}
    mass = vehicle.get("mass_kg")
    if mass is not None and (isinstance(mass, bool) or not isinstance(mass, (int, float))):
        errors.append(f"vehicle.mass_kg: {mass!r} is not a number (take-off mass in kg)")
    elif mass is not None and not (mass > 0 and mass < float("inf")):
        errors.append(f"vehicle.mass_kg: {mass!r} must be a positive, finite mass in kg")
    if errors:
        raise ManifestError("\n".join(f"{path}: {e}" for e in errors))
    return Manifest(id=str(data["id"]), kind=str(kind), folder=folder, path=path, files=files,
                    streams=streams, description=str(data.get("description", "")),
                    site=dict(data.get("site") or {}), vehicle=dict(vehicle), rig=dict(data.get("rig") or {}),
                    sign=clean_sign, schema_version=int(data.get("schema_version", 1)),
                    deprecations=[f"{path}: {d}" for d in deprecations])


def read_manifest_data(path: str | Path) -> Any:
    """The content of a ``campaign.yaml`` as written, not validated (None for an empty file); raise
    :class:`ManifestError` when it is not YAML. :func:`load_manifest` validates it; ``haarn campaign add`` reads
    a user's own manifest with it (kept byte for byte, checked by the ingest that follows)."""
    try:
        return yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except yaml.YAMLError as e:
        raise ManifestError(f"{path}: not valid YAML: {e}") from None


def load_manifest(folder: str | Path, *, require_files: bool = True) -> Manifest:
    """Read and validate ``<folder>/campaign.yaml``; raise :class:`ManifestError` with sentences.

    ``require_files=False`` skips the check that ``files`` match files in the folder: for a reader of the
    manifest alone (the label stage reads ``vehicle``; it depends on ``campaign.yaml``, not on the raw files)."""
    folder = Path(folder)
    path = folder / MANIFEST_NAME
    if not folder.is_dir():
        raise ManifestError(f"{folder}: campaign folder does not exist")
    if not path.is_file():
        present = sorted(p.name for p in folder.iterdir())
        what = "the folder is empty" if not present else f"it holds {', '.join(present[:8])}"
        raise ManifestError(f"{folder}: no {MANIFEST_NAME} manifest ({what}); add the files with "
                            f"`haarn campaign add`, which proposes one (docs/campaigns.md)")
    m = parse_manifest(read_manifest_data(path), folder, path)
    if require_files and not m.resolve_files():
        raise ManifestError(f"{path}: files: {', '.join(f.path for f in m.files) or '(none)'} match no file "
                            f"in {folder}")
    return m


def dump_manifest(data: dict[str, Any]) -> str:
    """YAML text of a manifest mapping (key order kept)."""
    return yaml.safe_dump(data, sort_keys=False, allow_unicode=True)
