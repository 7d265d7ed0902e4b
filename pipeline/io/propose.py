"""Propose a ``campaign.yaml`` for a folder of foreign files (PX4 ULog, ArduPilot .BIN, test-stand CSV,
the simulator's MCAP) by matching what the files hold against the vocabularies in ``vocabulary.py``.

The proposal is a starting point a person reviews: it lists each file, maps every stream it recognises,
picks among alternative field names/units the one present and physically plausible (ranges from
``schemas.streams``), proposes sign conventions for stands that log thrust negative, and says in
``notes`` what it decided and what is missing.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from schemas.streams import STREAM_MODELS

from . import units
from .canonical import ReaderError
from .dataflash import inspect_dataflash
from .manifest import KINDS, MANIFEST_NAME
from .mcap_reader import decode_payloads, field_values, scan_mcap, topic_pattern
from .ros2_bag import detect_format, propose_ros2_streams
from .stand_csv import _to_float, decode_text, parse_table, sniff_separator
from .ulog import inspect_ulog, instances_of
from .vocabulary import EXTENSIONS, VOCABULARIES, Candidate


# Streams labels or fusion need, per kind, and what a user can do when the files lack them.
NEEDED: dict[str, dict[str, str]] = {
    "chamber": {
        "stand": "Labels need thrust, torque, RPM, current and voltage from a stand export (Time (s), Thrust (N) ...).",
        "ambient": ("Labels need the air temperature (and pressure, humidity): if the lab's conditions were "
                    "constant, give them as constants, e.g. `ambient: {source: csv, fields: {temp_c: {value: 21}, "
                    "pressure_pa: {value: 101325}}}` with the real values (the commented block at the end of "
                    "campaign.yaml); without them the label stage skips this campaign."),
    },
    "flight": {
        "baro": "Fusion needs barometric pressure (ULog vehicle_air_data/sensor_baro, DataFlash BARO).",
        "gps": "Fusion needs GPS altitude (ULog vehicle_gps_position/sensor_gps, DataFlash GPS).",
        "esc": "Labels need per-motor RPM and current (ULog esc_status, DataFlash ESC): without ESC telemetry "
               "the label stage skips this campaign.",
    },
}


def plausible_range(stream: str, column: str) -> tuple[float, float] | None:
    col = STREAM_MODELS[stream].to_schema().columns.get(column)
    for check in (col.checks if col is not None else []):
        stats = check.statistics or {}
        if "min_value" in stats and "max_value" in stats:
            return float(stats["min_value"]), float(stats["max_value"])
    return None


def _inspect(path: Path, fmt: str) -> dict[str, dict[str, np.ndarray]]:
    """source -> {field: sample values} for one file."""
    if fmt == "ulog":
        topics = sorted({c.source for cands in VOCABULARIES["ulog"].values() for c in cands})
        return inspect_ulog(path, topics)
    if fmt == "dataflash":
        types = {c.source for cands in VOCABULARIES["dataflash"].values() for c in cands}
        data, unit_of = inspect_dataflash(path, types)
        for t, cols in unit_of.items():
            data.setdefault(t, {})["__units__"] = cols  # type: ignore[assignment]
        return data
    if fmt == "stand_csv":
        text, _enc, _eol = decode_text(path.read_bytes())
        sep = sniff_separator(text.split("\n", 1)[0])
        heads, body = parse_table(text, sep, path)
        cols = list(zip(*body)) if body else [() for _ in heads]
        out = {n.strip().lower(): _to_float(list(c), sep == ";") for (n, _u), c in zip(heads, cols)}
        out["__units__"] = {n.strip().lower(): u for n, u in heads}  # type: ignore[assignment]
        return {"csv": out}
    if fmt == "mcap":
        scan = scan_mcap(path)
        out: dict[str, dict[str, np.ndarray]] = {}
        for cid, ch in scan.channels.items():
            dicts, ok = decode_payloads(scan.payloads[cid][:200], ch, scan.schemas.get(ch.schema_id))
            dicts = [d for d, k in zip(dicts, ok) if k]
            keys = sorted({k for d in dicts for k in d})
            out[ch.topic] = {k: field_values(dicts, k)[0] for k in keys}
        return out
    raise ValueError(f"unknown format {fmt!r}")


def _source_present(cand: Candidate, sources: dict[str, dict]) -> str | None:
    if "{motor}" in cand.source:
        pat = topic_pattern(cand.source)
        hits = sorted(s for s in sources if pat.match(s))
        return hits[0] if hits else None
    if cand.source == "csv":
        return "csv" if "csv" in sources else None
    return cand.source if cand.source in sources else None


def _degenerate(v: np.ndarray | None) -> bool:
    if v is None or not np.issubdtype(np.asarray(v).dtype, np.number):
        return False
    v = np.asarray(v, dtype=np.float64)
    return bool(np.all(np.isnan(v)) or np.all(v[~np.isnan(v)] == 0))


ZERO: dict[str, Any] = {"__all_zero__": True}   # _choose_field: the field is there but holds no data


def _choose_field(stream: str, column: str, alts, data: dict, log_units: dict, notes: list[str],
                  where: str, csv: bool = False) -> dict[str, Any] | None:
    """First alternative present, not all zero/null, whose converted median is physically plausible."""
    present = []
    for fld, unit in alts:
        key = fld.lower() if csv else fld
        sample_key = key.format(motor=0) if "{motor}" in key else key
        if sample_key in data:
            present.append((fld, unit, data[sample_key]))
    if not present:
        return None
    lively = [p for p in present if not _degenerate(p[2])]
    if not lively:
        n = len(np.asarray(present[0][2]))
        notes.append(f"{where}: {'/'.join(dict.fromkeys(f for f, _u, _v in present))} is 0 (or empty) in all "
                     f"{n:,} messages: a sensor that was not fitted; {stream}.{column} left out")
        return ZERO
    rng = plausible_range(stream, column)
    for fld, unit, vals in lively:
        key = fld.lower() if csv else fld
        unit = units.normalize_unit(log_units.get(key) or unit) if (log_units.get(key) or unit) else ""
        if rng and unit not in ("",) and vals is not None and np.issubdtype(np.asarray(vals).dtype, np.number):
            v = np.asarray(vals, dtype=np.float64)
            v = v[np.isfinite(v)]
            if len(v):
                med = float(np.median(units.convert(v, unit, column)))
                if not (rng[0] <= med <= rng[1]):
                    notes.append(f"{where}: {fld} in {unit} gives median {med:.4g} for {column}, outside "
                                 f"{rng}; trying the next alternative")
                    continue
        spec: dict[str, Any] = {"field": fld}
        if unit and unit != "1" and not csv:  # CSV: the reader takes the unit from each file's header
            spec["unit"] = unit
        return spec
    fld, unit, _ = lively[0]
    notes.append(f"{where}: no alternative for {column} is physically plausible; kept {fld} ({unit}) — check it")
    spec = {"field": fld}
    if unit and unit != "1" and not csv:
        spec["unit"] = unit
    return spec


def _propose_fields(stream: str, cand: Candidate, per_file: list, notes: list[str], absent: dict,
                    csv: bool) -> tuple[dict[str, Any], bool]:
    """(fields of ``cand`` found in the files, whether its sensor time is in them); unmatched fields -> ``absent``."""
    fields: dict[str, Any] = {}
    for column, alts in cand.fields.items():
        chosen: list[dict[str, Any]] = []
        for path, hit, data in per_file:
            log_units = {k: v for k, v in (data.get("__units__") or {}).items() if v}
            spec = _choose_field(stream, column, alts, data, log_units, notes, f"{path.name}: {hit}", csv=csv)
            if spec is None:
                absent.setdefault((hit, stream, column, ", ".join(f for f, _u in alts)), []).append(path.name)
                continue
            if spec is ZERO:
                continue
            if column in cand.invalid:
                spec["invalid"] = list(cand.invalid[column])
            if spec not in chosen:
                chosen.append(spec)
        if chosen:
            fields[column] = chosen[0] if len(chosen) == 1 else chosen
    has_sensor_time = any(cand.sensor_time in data for _p, _hit, data in per_file)
    return fields, has_sensor_time


def _stream_entry(cand: Candidate, fields: dict[str, Any], has_sensor_time: bool) -> dict[str, Any]:
    entry: dict[str, Any] = {"source": cand.source, "sensor_time": cand.sensor_time}
    if cand.sensor_time not in ("none", "publish_time"):
        if has_sensor_time:
            entry["sensor_time_unit"] = cand.sensor_time_unit
        else:
            entry["sensor_time"] = "none"
    entry["fields"] = fields
    return entry


def _stand_signs(fields: dict[str, Any], per_file: list, sign: dict[str, int], notes: list[str]) -> None:
    """A stand's thrust or torque column that is mostly negative: propose sign -1."""
    for col in ("thrust_n", "torque_nm"):
        spec = fields.get(col)
        if isinstance(spec, dict):
            v = np.concatenate([np.asarray(d.get(spec["field"].lower(), []), dtype=np.float64)
                                for _p, _h, d in per_file])
            v = v[np.isfinite(v) & (v != 0)]
            if len(v) and np.median(v) < 0:
                sign[col] = -1
                notes.append(f"{col} is mostly negative: proposing sign -1")


def _propose_format(fmt: str, paths: list[Path], streams: dict[str, Any], sign: dict[str, int], absent: dict,
                    notes: list[str]) -> None:
    """Add to ``streams`` the streams the files of one format hold (first matching candidate per stream)."""
    inspected: list[tuple[Path, dict]] = []
    for path in paths:
        try:
            inspected.append((path, _inspect(path, fmt)))
        except (ReaderError, ValueError, OSError) as e:
            notes.append(f"{path.name}: could not be inspected ({e})")
    for stream, cands in VOCABULARIES[fmt].items():
        if stream in streams:
            continue
        for cand in cands:
            per_file = [(p, _source_present(cand, src), src) for p, src in inspected]
            per_file = [(p, hit, src[hit]) for p, hit, src in per_file if hit is not None]
            if not per_file:
                continue
            fields, has_sensor_time = _propose_fields(stream, cand, per_file, notes, absent, csv=fmt == "stand_csv")
            if not fields or set(fields) <= {"motor"}:
                continue
            streams[stream] = _stream_entry(cand, fields, has_sensor_time)
            if len(per_file) < len(inspected):
                lacking = sorted({p.name for p, _ in inspected} - {p.name for p, _h, _d in per_file})
                notes.append(f"{stream}: {cand.source} is absent from {', '.join(lacking)}")
            if fmt == "stand_csv" and stream == "stand":
                _stand_signs(fields, per_file, sign, notes)
            break


def _absent_notes(absent: dict, streams: dict[str, Any], notes: list[str]) -> None:
    for (hit, stream, column, tried), names in absent.items():
        if stream in streams:
            where = names[0] if len(names) == 1 else f"{len(names)} files ({', '.join(names[:3])}"\
                + (", ..." if len(names) > 3 else "") + ")"
            notes.append(f"{stream}.{column}: {hit} in {where} has no such field (tried {tried})")


def _ulog_instance_notes(paths: list[Path], streams: dict[str, Any], notes: list[str]) -> None:
    """A ULog topic with several instances: say which one the reader keeps."""
    for path in paths:
        try:
            inst = instances_of(path, sorted({st["source"] for st in streams.values()}))
        except ReaderError:
            continue
        for stream, st in streams.items():
            ids = inst.get(st["source"], [])
            if len(ids) > 1:
                notes.append(f"{path.name}: {st['source']} has instances {ids}: the reader keeps "
                             f"{ids[0]} (set streams.{stream}.instance to choose another)")


def propose_manifest(folder: str | Path, kind: str, campaign_id: str | None = None) -> dict[str, Any]:
    """A manifest mapping for the files in ``folder``; ``notes`` says what was decided and what is missing."""
    folder = Path(folder)
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r} is not one of {', '.join(KINDS)}")
    files = sorted(p for p in folder.rglob("*") if p.is_file() and p.suffix.lower() in EXTENSIONS
                   and p.name != MANIFEST_NAME and not p.name.startswith("."))
    notes: list[str] = []
    if not files:
        raise ValueError(f"{folder}: no file with a known ending ({', '.join(EXTENSIONS)})")
    fmt_of = {p: detect_format(p) or EXTENSIONS[p.suffix.lower()] for p in files}  # ROS 2 bags: .db3, CDR .mcap
    by_format: dict[str, list[Path]] = {}
    for p in files:
        by_format.setdefault(fmt_of[p], []).append(p)
    streams: dict[str, Any] = {}
    sign: dict[str, int] = {}
    absent: dict[tuple[str, str, str, str], list[str]] = {}   # (source, stream, column, tried) -> files
    for fmt, paths in by_format.items():
        if fmt == "ros2":
            streams.update({k: v for k, v in propose_ros2_streams(paths, notes).items() if k not in streams})
        else:
            _propose_format(fmt, paths, streams, sign, absent, notes)
    _absent_notes(absent, streams, notes)
    _ulog_instance_notes(by_format.get("ulog", []), streams, notes)
    for stream in [s_ for s_ in NEEDED.get(kind, ()) if s_ not in streams]:
        notes.append(f"{stream}: not in the files. {NEEDED[kind][stream]}")
    proposal: dict[str, Any] = {
        "schema_version": 1, "id": campaign_id or folder.name, "kind": kind,
        "description": f"proposed from {len(files)} file(s) in {folder.name}",
        "site": {}, "vehicle": {}, "rig": {},
        "files": [{"path": str(p.relative_to(folder)), "format": fmt_of[p]} for p in files],
        "streams": streams,
    }
    if sign:
        proposal["sign"] = sign
    if kind == "flight":
        notes.append("vehicle.mass_kg is unknown: add it, or thrust labels cannot be computed")
    proposal["notes"] = notes
    return proposal
