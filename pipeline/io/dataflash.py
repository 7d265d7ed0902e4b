"""ArduPilot DataFlash ``.BIN`` reader (pymavlink ``DFReader``): messages -> canonical streams.

``TimeUS`` is µs since boot: ``t_ns = TimeUS * 1000`` and, single clock, ``t_sensor_ns = t_ns``. pymavlink
applies the format multipliers (``c`` = ×0.01, ``L`` = ×1e-7 ...). Units come from the log's FMTU/UNIT/MULT
records where present (newer logs); a manifest unit that disagrees with the log's unit is an error naming
the file, message and field; logs without FMTU (older firmware) use the manifest's unit. Instances
(``ESC`` Instance, ``BARO`` I, ``BAT`` Instance) are a field: map ``motor: {field: Instance}`` for ESC, or
keep one instance with ``streams.<s>.instance``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .canonical import FileRead, ReaderError, StreamRead, assemble, convert_field
from .manifest import Manifest
from . import units

INSTANCE_FIELDS = ("Instance", "Inst", "I", "C")


def _open(path: Path):
    from pymavlink import DFReader

    try:
        return DFReader.DFReader_binary(str(path), zero_time_base=False)
    except Exception as e:  # noqa: BLE001
        raise ReaderError(f"{path}: not a readable DataFlash log ({type(e).__name__}: {e})") from None


def collect(path: Path, types: set[str]) -> tuple[dict[str, dict[str, list]], dict[str, dict[str, str]], str | None]:
    """type -> {column: values}, type -> {column: unit from FMTU}, and why reading stopped early (or None)."""
    log = _open(path)
    cols: dict[str, dict[str, list]] = {}
    stopped = None
    while True:
        try:
            m = log.recv_match(type=list(types))
        except Exception as e:  # noqa: BLE001 - a corrupt tail: keep what was read
            stopped = f"stopped at a corrupt record ({type(e).__name__}: {e})"
            break
        if m is None:
            break
        t = m.get_type()
        fmt = m.get_fieldnames()
        d = cols.setdefault(t, {c: [] for c in fmt})
        for c in d:
            d[c].append(getattr(m, c, np.nan))
    unit_of: dict[str, dict[str, str]] = {}
    for t in cols:
        fmt = log.formats[log.name_to_id[t]]
        if fmt.units:
            unit_of[t] = {c: fmt.get_unit(c) for c in fmt.columns if fmt.get_unit(c)}
    return cols, unit_of, stopped


def read_dataflash(path: str | Path, manifest: Manifest) -> FileRead:
    path = Path(path)
    specs = manifest.streams_for("dataflash")
    cols, unit_of, stopped = collect(path, {s.source for s in specs.values()})
    out = FileRead(str(path), "dataflash", path.stem)
    if stopped:
        out.salvaged = {"reason": stopped}
    for name, spec in specs.items():
        data = cols.get(spec.source)
        if not data or not data.get("TimeUS"):
            out.missing_streams[name] = f"{path}: no {spec.source} messages for stream {name!r}"
            continue
        arr = {c: np.asarray(v) for c, v in data.items()}
        keep = np.ones(len(arr["TimeUS"]), dtype=bool)
        if spec.instance is not None:
            inst_field = next((f for f in INSTANCE_FIELDS if f in arr), None)
            if inst_field is not None:
                keep = arr[inst_field].astype(np.int64) == spec.instance
        read = StreamRead(frame=None, rows_in=int(len(keep)))  # type: ignore[arg-type]
        if (~keep).any():
            read.removed["other_instance"] = int((~keep).sum())
        t_ns = arr["TimeUS"][keep].astype(np.int64) * 1000
        stream_cols: dict[str, np.ndarray] = {}
        for col, fspec in spec.fields.items():
            fspec = fspec.pick(lambda name: name in arr)
            if fspec.value is not None:
                stream_cols[col] = np.full(len(t_ns), fspec.value)
                continue
            if fspec.field not in arr:
                read.missing_fields[col] = fspec.field
                read.unmapped_columns.append(col)
                continue
            log_unit = unit_of.get(spec.source, {}).get(fspec.field)
            unit = fspec.unit
            if log_unit:
                try:
                    lu = units.normalize_unit(log_unit)
                except units.UnitError:
                    lu = None
                if lu is not None and unit is not None and lu != unit and \
                        units.conversion(lu, col) != units.conversion(unit, col):
                    raise ReaderError(f"{path}: {spec.source}.{fspec.field} (-> {col}): the log's FMTU unit "
                                      f"{log_unit!r} disagrees with the manifest's unit {unit!r}")
                unit = unit or lu
            vals = arr[fspec.field][keep].astype(np.float64)
            stream_cols[col] = convert_field(vals, fspec, unit, read)
        read.frame = assemble(name, path.stem, t_ns, t_ns.copy(), stream_cols, read)
        out.streams[name] = read
    return out


def inspect_dataflash(path: str | Path, types: set[str]):
    """(type -> {column: values}, type -> {column: FMTU unit}) for manifest proposals."""
    cols, unit_of, _ = collect(Path(path), types)
    return {t: {c: np.asarray(v) for c, v in d.items()} for t, d in cols.items()}, unit_of
