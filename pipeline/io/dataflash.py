"""ArduPilot DataFlash ``.BIN`` reader (pymavlink ``DFReader``): messages -> canonical streams.

Time bases: ``TimeUS`` (µs since boot, ArduPilot >= 3.3) or ``TimeMS`` (ms since boot, ArduCopter 3.x);
single clock, so ``t_sensor_ns = t_ns``. Old ``GPS`` messages carry ``TimeMS`` as *GPS time of week* and
``T`` as ms since boot: ``T`` is used there. Which time field each stream used is in ``info.time_base``.

pymavlink applies the format multipliers (``c`` = ×0.01, ``L`` = ×1e-7 ...). Units come from the log's
FMTU/UNIT/MULT records where present (newer logs); a manifest unit that disagrees with the log's unit is an
error naming the file, message and field; logs without FMTU (older firmware) use the manifest's unit.
Instances (``ESC`` Instance, ``BARO`` I, ``BAT`` Instance) are a field: map ``motor: {field: Instance}`` for
ESC, or keep one instance with ``streams.<s>.instance``. Second sensors logged as their own message
(``BAR2``, ``GPS2``) are their own sources.

A mapped field that is zero in every message (``CURR`` Volt/Curr without a power module) is a sensor that
was not fitted: stored null and named in ``info.all_zero``, never used as data. A stream whose every mapped
field is all-zero is left out with that reason. A file whose last record is cut (a logger that lost power)
is read to the last whole message and reported as salvaged with the number of messages recovered.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .canonical import FileRead, ReaderError, StreamRead, assemble, convert_field
from .manifest import Manifest
from . import units

INSTANCE_FIELDS = ("Instance", "Inst", "I", "C")
ZERO_MEANS_ABSENT = {"pressure_pa", "voltage_v", "esc_input_current_a", "battery_current_a", "omega_rpm", "alt_m",
                     "temp_c", "soc_pct", "hdop"}


def _open(path: Path):
    from pymavlink import DFReader  # lazy: pymavlink costs ~70 ms to import; only DataFlash logs need it

    try:
        return DFReader.DFReader_binary(str(path), zero_time_base=False)
    except Exception as e:  # noqa: BLE001
        raise ReaderError(f"{path}: not a readable DataFlash log ({type(e).__name__}: {e})") from None


def time_field(msg_type: str, columns) -> tuple[str, str] | None:
    """(field, unit) of the since-boot time of a message: TimeUS, else old GPS ``T``, else TimeMS."""
    cols = set(columns)
    if "TimeUS" in cols:
        return "TimeUS", "us"
    if msg_type.startswith("GPS") and "T" in cols and "TimeMS" in cols:
        return "T", "ms"          # ArduCopter 3.x GPS: TimeMS is GPS time of week, T is since boot
    if "TimeMS" in cols:
        return "TimeMS", "ms"
    return None


def collect(path: Path, types: set[str]) -> tuple[dict[str, dict[str, list]], dict[str, dict[str, str]],
                                                  dict | None]:
    """type -> {column: values}, type -> {column: unit from FMTU}, and the salvage note (None: read whole)."""
    log = _open(path)
    cols: dict[str, dict[str, list]] = {}
    salvage = None
    n = 0
    while True:
        try:
            m = log.recv_match(type=list(types))
        except Exception as e:  # noqa: BLE001 - a corrupt tail: keep what was read
            salvage = {"reason": f"stopped at a corrupt record at byte {getattr(log, 'offset', '?')} "
                                 f"({type(e).__name__}: {e})"}
            break
        if m is None:
            break
        if m.get_type() == "BAD_DATA":
            continue
        n += 1
        t = m.get_type()
        fmt = m.get_fieldnames()
        d = cols.setdefault(t, {c: [] for c in fmt})
        for c in d:
            d[c].append(getattr(m, c, np.nan))
    if salvage is None:
        end, size = last_whole_record(path, log.formats)
        if size - end > 0:
            salvage = {"reason": f"the file ends inside a record ({size - end} byte(s) after the last whole "
                                 f"message at byte {end:,} of {size:,})", "bytes_lost": int(size - end)}
    if salvage is not None:
        salvage["messages_recovered"] = n
    unit_of: dict[str, dict[str, str]] = {}
    for t in cols:
        fmt = log.formats[log.name_to_id[t]]
        if fmt.units:
            unit_of[t] = {c: fmt.get_unit(c) for c in fmt.columns if fmt.get_unit(c)}
    return cols, unit_of, salvage


def last_whole_record(path: Path, formats: dict) -> tuple[int, int]:
    """(end of the last whole record, file size): walks the record headers ``A3 95 <id>`` with each type's
    length from the log's FMT records; bytes that are not a header are skipped, as DFReader does."""
    raw = Path(path).read_bytes()
    size, off, end = len(raw), 0, 0
    lengths = {i: getattr(f, "len", 0) for i, f in formats.items()}
    while off + 3 <= size:
        if raw[off] != 0xA3 or raw[off + 1] != 0x95 or not lengths.get(raw[off + 2]):
            off += 1
            continue
        n = lengths[raw[off + 2]]
        if off + n > size:
            break
        off += n
        end = off
    return end, size


def read_dataflash(path: str | Path, manifest: Manifest) -> FileRead:
    path = Path(path)
    specs = manifest.streams_for("dataflash")
    cols, unit_of, salvage = collect(path, {s.source for s in specs.values()})
    out = FileRead(str(path), "dataflash", path.stem)
    out.info["messages"] = {t: len(next(iter(d.values()))) if d else 0 for t, d in sorted(cols.items())}
    if salvage:
        out.salvaged = salvage
    for name, spec in specs.items():
        data = cols.get(spec.source)
        n_msg = len(next(iter(data.values()))) if data else 0
        if not n_msg:
            out.missing_streams[name] = f"{path}: stream {name!r}: no {spec.source} messages in the log"
            continue
        tf = time_field(spec.source, data)
        if tf is None:
            out.missing_streams[name] = (f"{path}: stream {name!r}: {spec.source}: {n_msg:,} messages without a "
                                         f"time field (TimeUS, TimeMS or T; fields: {', '.join(data)})")
            continue
        out.info.setdefault("time_base", {})[name] = f"{spec.source}.{tf[0]} ({tf[1]} since boot)"
        try:
            out.streams[name] = _stream(path, spec, data, tf, unit_of, out)
        except ReaderError as e:
            if "disagrees with the manifest" in str(e):
                raise
            out.missing_streams[name] = str(e)
        except Exception as e:  # noqa: BLE001 - one malformed message type must not take the others down
            out.missing_streams[name] = (f"{path}: stream {name!r}: {spec.source}: {n_msg:,} messages with "
                                         f"{tf[0]} could not be read ({type(e).__name__}: {e})")
    return out


def _stream(path, spec, data, tf, unit_of, out) -> StreamRead:
    arr = {c: np.asarray(v) for c, v in data.items()}
    n_msg = len(arr[tf[0]])
    keep = np.ones(n_msg, dtype=bool)
    if spec.instance is not None:
        inst_field = next((f for f in INSTANCE_FIELDS if f in arr), None)
        if inst_field is not None:
            keep = arr[inst_field].astype(np.int64) == spec.instance
    read = StreamRead(frame=None, rows_in=int(len(keep)))  # type: ignore[arg-type]
    if (~keep).any():
        read.removed["other_instance"] = int((~keep).sum())
    scale = int(round(units.UNITS[tf[1]].scale * 1e9))
    t_ns = arr[tf[0]][keep].astype(np.int64) * scale
    stream_cols: dict[str, np.ndarray] = {}
    zero: list[str] = []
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
        if col in ZERO_MEANS_ABSENT and len(vals) and np.all(vals == 0):
            zero.append(f"{fspec.field}")
            out.info.setdefault("all_zero", {})[f"{spec.name}.{col}"] = (
                f"{spec.source}.{fspec.field} is 0 in all {len(vals):,} messages: no sensor, stored null")
            read.unmapped_columns.append(col)
            continue
        stream_cols[col] = convert_field(vals, fspec, unit, read)
    if not stream_cols:
        raise ReaderError(f"{path}: stream {spec.name!r}: {spec.source}: {n_msg:,} messages with {tf[0]}, but "
                          + (f"{', '.join(zero)} are 0 in every message (no sensor fitted)" if zero else
                             f"none of the mapped fields is present (fields: {', '.join(arr)})"))
    read.frame = assemble(spec.name, path.stem, t_ns, t_ns.copy(), stream_cols, read)
    return read


def inspect_dataflash(path: str | Path, types: set[str]):
    """(type -> {column: values}, type -> {column: FMTU unit}) for manifest proposals."""
    cols, unit_of, _ = collect(Path(path), types)
    return {t: {c: np.asarray(v) for c, v in d.items()} for t, d in cols.items()}, unit_of
