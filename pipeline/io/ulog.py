"""PX4 ULog reader (pyulog): topics named in the manifest -> canonical streams.

``timestamp`` is µs since boot on the flight computer: ``t_ns = timestamp * 1000``. ``sensor_time`` may
name a field such as ``timestamp_sample`` (unit from ``sensor_time_unit``, ``us`` for ULog). A topic with
several instances (``multi_id``: two barometers, two batteries) keeps ``streams.<s>.instance`` (default 0,
noted). A field holding ``{motor}`` (``esc[{motor}].esc_rpm``) expands over the ESC array: one canonical row
per message and ESC, for the ESCs the message says it has (``esc_count``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .canonical import FileRead, ReaderError, StreamRead, assemble, convert_field
from .manifest import Manifest, StreamSpec
from . import units


def _open(path: Path, topics: list[str] | None):
    from pyulog import ULog

    try:
        return ULog(str(path), message_name_filter_list=topics)
    except Exception as e:  # noqa: BLE001 - pyulog raises bare Exceptions on bad files
        raise ReaderError(f"{path}: not a readable ULog file ({type(e).__name__}: {e})") from None


def motor_indices(data: dict, field_pattern: str) -> list[int]:
    idx = []
    i = 0
    while field_pattern.format(motor=i) in data:
        idx.append(i)
        i += 1
    if "esc_count" in data and len(data["esc_count"]):
        idx = idx[:int(np.max(data["esc_count"]))]
    return idx


def read_ulog(path: str | Path, manifest: Manifest) -> FileRead:
    path = Path(path)
    specs = manifest.streams_for("ulog")
    ulog = _open(path, sorted({s.source for s in specs.values()}))
    out = FileRead(str(path), "ulog", path.stem)
    out.info["topics"] = sorted({d.name for d in ulog.data_list})
    for name, spec in specs.items():
        datasets = sorted((d for d in ulog.data_list if d.name == spec.source), key=lambda d: d.multi_id)
        if not datasets:
            out.missing_streams[name] = f"{path}: no ULog topic {spec.source!r} for stream {name!r}"
            continue
        inst = 0 if spec.instance is None else spec.instance
        chosen = [d for d in datasets if d.multi_id == inst]
        if not chosen:
            out.missing_streams[name] = (f"{path}: topic {spec.source!r} has no instance {inst} "
                                         f"(instances: {[d.multi_id for d in datasets]})")
            continue
        if len(datasets) > 1:
            out.info.setdefault("instances", {})[name] = (
                f"{spec.source} has instances {[d.multi_id for d in datasets]}; kept {inst}")
        out.streams[name] = _stream(path, spec, chosen[0].data)
    return out


def _stream(path: Path, spec: StreamSpec, data: dict) -> StreamRead:
    n_msg = len(data["timestamp"])
    fields = {c: f.pick(lambda name: name.format(motor=0) in data) for c, f in spec.fields.items()}
    patterns = [f.field for f in fields.values() if f.field and "{motor}" in f.field]
    motors = motor_indices(data, patterns[0]) if patterns else [None]
    n_m = len(motors)
    read = StreamRead(frame=None, rows_in=n_msg * n_m)  # type: ignore[arg-type]
    t_us = data["timestamp"].astype(np.int64)
    t_ns = np.repeat(t_us * 1000, n_m)
    if spec.sensor_time in ("none", "publish_time"):
        ts = t_ns.copy()
    elif spec.sensor_time in data:
        scale = units.UNITS[spec.sensor_time_unit].scale * 1e9
        ts = np.repeat(np.round(data[spec.sensor_time].astype(np.float64) * scale).astype(np.int64), n_m)
        unset = ts == 0  # PX4 leaves timestamp_sample 0 when the driver does not know it
        if unset.any():
            read.sentinels["t_sensor_ns"] = int(unset.sum())
            ts = np.where(unset, t_ns, ts)
    else:
        ts = t_ns.copy()
        read.missing_fields["t_sensor_ns"] = spec.sensor_time
    cols: dict[str, np.ndarray] = {}
    for col, fspec in fields.items():
        if fspec.value is not None:
            cols[col] = np.full(len(t_ns), fspec.value)
            continue
        if "{motor}" in fspec.field:
            names = [fspec.field.format(motor=m) for m in motors]
            if not all(nm in data for nm in names):
                read.missing_fields[col] = fspec.field
                read.unmapped_columns.append(col)
                continue
            vals = np.stack([data[nm].astype(np.float64) for nm in names], axis=1).ravel()
        elif fspec.field in data:
            vals = np.repeat(data[fspec.field].astype(np.float64), n_m)
        else:
            read.missing_fields[col] = fspec.field
            read.unmapped_columns.append(col)
            continue
        cols[col] = convert_field(vals, fspec, fspec.unit, read)
    if motors != [None] and "motor" not in cols:
        cols["motor"] = np.tile(np.asarray(motors, dtype=np.float64), n_msg)
    read.frame = assemble(spec.name, path.stem, t_ns, ts, cols, read)
    return read


def inspect_ulog(path: str | Path, topics: list[str]) -> dict[str, dict[str, np.ndarray]]:
    """topic -> {field: values} for instance 0 of each of ``topics`` present (for manifest proposals)."""
    ulog = _open(Path(path), topics)
    out: dict[str, dict[str, np.ndarray]] = {}
    for d in sorted(ulog.data_list, key=lambda d: d.multi_id):
        out.setdefault(d.name, d.data)
    return out
