"""PX4 ULog reader (pyulog): topics named in the manifest -> canonical streams.

``timestamp`` is µs since boot on the flight computer: ``t_ns = timestamp * 1000``. ``sensor_time`` may
name a field such as ``timestamp_sample`` (unit from ``sensor_time_unit``, ``us`` for ULog).

- **PX4's ``timestamp_sample`` is the flight computer's own clock** (the driver stamps the sample with
  ``hrt_absolute_time()``), not a sender clock: there is no second clock to fit, and fitting one would take
  the processing delay (``timestamp - timestamp_sample``, 10-25 ms on the cube orange's baro) for a clock
  offset and subtract the declared link floor from it. So the sample time *is* the aligned time:
  ``t_ns = t_sensor_ns = timestamp_sample`` (a single-clock stream, as CONTRACTS §4 writes single-clock
  sources; the alignment leaves it as it is, ``method: none``). Where PX4 left it 0 (unknown) the publish
  ``timestamp`` stands in, counted (``sentinels``). Named in ``info.sample_time_on_fc_clock``.

- **Each topic on its own.** A stream whose topic is absent, empty, malformed or (``esc_status``) has no
  ESCs is reported by name in ``missing_streams`` and left out; the other streams go on.
- **Multi-instance rule.** A topic with several instances (``multi_id``: two barometers, two batteries)
  keeps ``streams.<s>.instance`` (default: the lowest ``multi_id`` present, normally 0); which one was kept
  and which were left is written to ``info.instances``.
- **ESC arrays.** A field holding ``{motor}`` (``esc[{motor}].esc_rpm``) expands over the ESC array: one
  canonical row per message and ESC, for the ESCs each message says it has (``esc_count``, per message);
  an ESC slot whose RPM, current and voltage are zero in every message is an unused slot (reported, left out).
- **All-zero columns.** A mapped field that is zero in every message is a sensor that was not fitted: it is
  stored null and named in ``info.all_zero``, never used as data.
- **Truncated files.** The message headers are walked; a file whose last message is cut is read to its last
  whole message and reported as salvaged (bytes lost, messages recovered), as MCAP salvage is.
- **Appended and tagged logs** are read whole (pyulog merges appended data sections).
"""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from pipeline.config import nearest_key

from . import units
from .canonical import FileRead, ManifestFieldError, ReaderError, StreamRead, assemble, convert_field
from .manifest import Manifest, StreamSpec

ULOG_MAGIC = b"ULog\x01\x12\x35"
KNOWN_SENSOR_TIMES = ("timestamp_sample",)   # sensor-clock fields some PX4 versions log and others do not
#: Sample-time fields that PX4 stamps on the flight computer's own clock: the sample instant itself, not a
#: sender clock (module docstring).
FC_CLOCK_SENSOR_TIMES = ("timestamp_sample",)
# Columns where zero in every message means "no sensor" (a real reading is never exactly 0 throughout).
ZERO_MEANS_ABSENT = {"pressure_pa", "voltage_v", "esc_input_current_a", "battery_current_a", "omega_rpm", "alt_m",
                     "temp_c", "soc_pct", "hdop"}


def scan_messages(path: Path) -> dict:
    """Walk the ULog message headers: whole messages, and the bytes of a cut last message (0 if whole)."""
    raw = path.read_bytes()
    if not raw.startswith(ULOG_MAGIC[:4]):
        raise ReaderError(f"{path}: not a ULog file (the first bytes are {raw[:8]!r}, not 'ULog')")
    size, off, n = len(raw), 16, 0
    while off + 3 <= size:
        (msg_size,) = struct.unpack_from("<H", raw, off)
        end = off + 3 + msg_size
        if end > size:
            break
        off, n = end, n + 1
    return {"messages": n, "bytes": size, "whole_bytes": off, "cut_bytes": size - off}


def _open(path: Path, topics: list[str] | None):
    from pyulog import ULog   # lazy: only a .ulg file needs pyulog (0.2 s to import, measured)

    try:
        return ULog(str(path), message_name_filter_list=topics)
    except Exception as e:  # noqa: BLE001 - pyulog raises bare Exceptions on bad files
        raise ReaderError(f"{path}: not a readable ULog file ({type(e).__name__}: {e})") from None


def motor_indices(data: dict, field_pattern: str) -> list[int]:
    """ESC slots the topic has (``esc[0]..esc[k]``), limited to the largest ``esc_count`` of any message."""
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
    scan = scan_messages(path)
    ulog = _open(path, sorted({s.source for s in specs.values()}))
    out = FileRead(str(path), "ulog", path.stem)
    out.info["topics"] = sorted({d.name for d in ulog.data_list})
    if scan["cut_bytes"]:
        out.salvaged = {"reason": f"the file ends inside a message ({scan['cut_bytes']} byte(s) after the last "
                                  f"whole message at byte {scan['whole_bytes']:,} of {scan['bytes']:,})",
                        "messages_recovered": scan["messages"], "bytes_lost": scan["cut_bytes"]}
    if getattr(ulog, "file_corruption", False):
        out.info["corruption"] = "pyulog found corrupt data inside the file and skipped it"
    for name, spec in specs.items():
        datasets = sorted((d for d in ulog.data_list if d.name == spec.source), key=lambda d: d.multi_id)
        if not datasets:
            have = f" (the file's topics: {', '.join(out.info['topics'][:12])})" if out.info["topics"] else \
                " (the file holds no data messages)"
            out.missing_streams[name] = f"{path}: stream {name!r}: no ULog topic {spec.source!r}{have}"
            continue
        ids = [d.multi_id for d in datasets]
        inst = ids[0] if spec.instance is None else spec.instance
        chosen = [d for d in datasets if d.multi_id == inst]
        if not chosen:
            out.missing_streams[name] = (f"{path}: stream {name!r}: topic {spec.source!r} has no instance {inst} "
                                         f"(instances: {ids}); set streams.{name}.instance")
            continue
        if len(datasets) > 1:
            out.info.setdefault("instances", {})[name] = (
                f"{spec.source} has instances {ids}; kept {inst} "
                f"({'streams.' + name + '.instance' if spec.instance is not None else 'the lowest'})")
        try:
            read = _stream(path, spec, chosen[0].data, out)
        except ManifestFieldError:
            raise
        except ReaderError as e:
            out.missing_streams[name] = str(e)
            continue
        except Exception as e:  # noqa: BLE001 - one malformed topic must not take the others down
            out.missing_streams[name] = (f"{path}: stream {name!r}: topic {spec.source!r} could not be read "
                                         f"({type(e).__name__}: {e})")
            continue
        out.streams[name] = read
    return out


def _live_motors(where: str, spec: StreamSpec, data: dict, fields: dict, out: FileRead,
                 n_msg: int) -> tuple[list[int | None], np.ndarray | None]:
    """(the ESC slots with telemetry, or [None] for a topic without {motor} fields; per-message esc_count)."""
    patterns = [f.field for f in fields.values() if f.field and "{motor}" in f.field]
    if not patterns:
        return [None], None
    per_msg_count = None
    slots = motor_indices(data, patterns[0])
    if "esc_count" in data:
        per_msg_count = np.asarray(data["esc_count"]).astype(np.int64)
    if not slots:
        cnt = int(np.max(per_msg_count)) if per_msg_count is not None else 0
        raise ReaderError(f"{where}: no ESCs (esc_count = {cnt} in all {n_msg} message(s)); "
                          f"the vehicle logged no ESC telemetry")
    # An ESC slot that is zero in every message (rpm, current, voltage) is not a fitted ESC.
    live = []
    for m in slots:
        vals = [data.get(f.field.format(motor=m)) for f in fields.values() if f.field and "{motor}" in f.field]
        if any(v is not None and np.any(np.asarray(v, dtype=np.float64) != 0) for v in vals):
            live.append(m)
    if len(live) < len(slots):
        out.info.setdefault("esc_slots", {})[spec.name] = (
            f"{spec.source}: ESC slot(s) {sorted(set(slots) - set(live))} are zero in every message "
            f"(esc_count up to {len(slots)}): left out as unfitted")
    if not live:
        raise ReaderError(f"{where}: every ESC slot {slots} is zero in all {n_msg} message(s) "
                          f"(no ESC telemetry)")
    return live, per_msg_count


def _sensor_times(path: Path, spec: StreamSpec, data: dict, t_ns: np.ndarray, n_m: int, valid: np.ndarray,
                  read: StreamRead) -> np.ndarray:
    """t_sensor_ns per row: the topic's sample time field, else the log time (counted where it stands in)."""
    if spec.sensor_time in ("none", "publish_time"):
        return t_ns.copy()
    if spec.sensor_time in data:
        scale = units.UNITS[spec.sensor_time_unit].scale * 1e9
        ts = np.repeat(np.round(data[spec.sensor_time].astype(np.float64) * scale).astype(np.int64), n_m)
        unset = (ts == 0) & valid  # PX4 leaves timestamp_sample 0 when the driver does not know it
        if unset.any():
            read.sentinels["t_sensor_ns"] = int(unset.sum())
        return np.where(ts == 0, t_ns, ts)
    if spec.sensor_time in KNOWN_SENSOR_TIMES:
        # A field older firmware does not log (timestamp_sample): the log time stands in, counted.
        read.missing_fields["t_sensor_ns"] = spec.sensor_time
        return t_ns.copy()
    fields_ = [k for k in data if "timestamp" in k] or list(data)
    near = nearest_key(spec.sensor_time, fields_)
    raise ManifestFieldError(
        f"{path}: streams.{spec.name}.sensor_time: {spec.sensor_time!r} is not a field of topic {spec.source!r}"
        + (f" (did you mean {near!r}?)" if near else "") + f"; its time fields: {', '.join(fields_[:8])}")


def _per_motor_values(spec: StreamSpec, col: str, fspec, data: dict, motors: list, n_msg: int,
                      out: FileRead) -> np.ndarray | None:
    """A {motor} field of every live ESC, message-major; an ESC whose sensor reads 0 throughout -> null."""
    names = [fspec.field.format(motor=m) for m in motors]
    if not all(nm in data for nm in names):
        return None
    per = np.stack([np.asarray(data[nm], dtype=np.float64) for nm in names], axis=1)
    if col in ZERO_MEANS_ABSENT:   # one ESC whose e.g. RPM is 0 in every message: no RPM sensor there
        dead = [m for j, m in enumerate(motors) if np.all(per[:, j] == 0)]
        if dead and len(dead) < len(motors):
            per[:, [motors.index(m) for m in dead]] = np.nan
            out.info.setdefault("all_zero", {})[f"{spec.name}.{col}[{','.join(map(str, dead))}]"] = (
                f"{spec.source}.{fspec.field.format(motor=dead[0])}"
                f"{' (and ' + str(len(dead) - 1) + ' more ESC)' if len(dead) > 1 else ''} is 0 in all "
                f"{n_msg} message(s): no sensor on ESC {dead}, stored null")
    return per.ravel()


def _columns(spec: StreamSpec, fields: dict, data: dict, motors: list, n_msg: int, n_rows: int,
             valid: np.ndarray, read: StreamRead, out: FileRead) -> dict[str, np.ndarray]:
    """The stream's canonical columns (converted to canonical units); unmapped ones are counted in ``read``."""
    n_m = len(motors)
    cols: dict[str, np.ndarray] = {}
    for col, fspec in fields.items():
        if fspec.value is not None:
            cols[col] = np.full(n_rows, fspec.value)
            continue
        if "{motor}" in fspec.field:
            vals = _per_motor_values(spec, col, fspec, data, motors, n_msg, out)
        elif fspec.field in data:
            vals = np.repeat(np.asarray(data[fspec.field], dtype=np.float64), n_m)
        else:
            vals = None
        if vals is None:
            read.missing_fields[col] = fspec.field
            read.unmapped_columns.append(col)
            continue
        if col in ZERO_MEANS_ABSENT and len(vals[valid]) and np.all(vals[valid][np.isfinite(vals[valid])] == 0):
            out.info.setdefault("all_zero", {})[f"{spec.name}.{col}"] = (
                f"{spec.source}.{fspec.field} is 0 in all {int(valid.sum())} message(s): no sensor, stored null")
            read.unmapped_columns.append(col)
            continue
        cols[col] = convert_field(vals, fspec, fspec.unit, read)
    return cols


def _stream(path: Path, spec: StreamSpec, data: dict, out: FileRead) -> StreamRead:
    where = f"{path}: stream {spec.name!r}: topic {spec.source!r}"
    if "timestamp" not in data:
        raise ReaderError(f"{where} has no 'timestamp' field")
    n_msg = len(data["timestamp"])
    if n_msg == 0:
        raise ReaderError(f"{where} has 0 messages")
    fields = {c: f.pick(lambda name: name.format(motor=0) in data) for c, f in spec.fields.items()}
    motors, per_msg_count = _live_motors(where, spec, data, fields, out, n_msg)
    n_m = len(motors)
    # Per message, the ESCs it says it has: slot m is valid where m < esc_count.
    if motors != [None] and per_msg_count is not None:
        valid = (np.asarray(motors)[None, :] < per_msg_count[:, None]).ravel()
    else:
        valid = np.ones(n_msg * n_m, dtype=bool)
    read = StreamRead(frame=None, rows_in=int(valid.sum()))  # type: ignore[arg-type]
    if not valid.any():
        raise ReaderError(f"{where}: esc_count is 0 in all {n_msg} message(s) (no ESCs)")
    t_us = np.asarray(data["timestamp"]).astype(np.int64)
    t_ns = np.repeat(t_us * 1000, n_m)
    ts = _sensor_times(path, spec, data, t_ns, n_m, valid, read)
    if spec.sensor_time in FC_CLOCK_SENSOR_TIMES and spec.sensor_time in data:
        t_ns = ts.copy()            # the sample instant on the FC's clock: the aligned time, one clock
        out.info.setdefault("sample_time_on_fc_clock", {})[spec.name] = (
            f"{spec.source}.{spec.sensor_time} is on the flight computer's clock: t_ns = t_sensor_ns = it "
            f"(no sender clock to fit)")
    cols = _columns(spec, fields, data, motors, n_msg, len(t_ns), valid, read, out)
    if motors != [None] and "motor" not in cols:
        cols["motor"] = np.tile(np.asarray(motors, dtype=np.float64), n_msg)
    if (~valid).any():
        t_ns, ts = t_ns[valid], ts[valid]
        cols = {c: v[valid] for c, v in cols.items()}
    read.frame = assemble(spec.name, path.stem, t_ns, ts, cols, read)
    return read

def inspect_ulog(path: str | Path, topics: list[str]) -> dict[str, dict[str, np.ndarray]]:
    """topic -> {field: values} for the lowest instance of each of ``topics`` present (for proposals)."""
    ulog = _open(Path(path), topics)
    out: dict[str, dict[str, np.ndarray]] = {}
    for d in sorted(ulog.data_list, key=lambda d: d.multi_id):
        if len(d.data.get("timestamp", ())):
            out.setdefault(d.name, d.data)
    return out


def instances_of(path: str | Path, topics: list[str]) -> dict[str, list[int]]:
    """topic -> the multi_ids present (for the proposal's multi-instance note)."""
    ulog = _open(Path(path), topics)
    out: dict[str, list[int]] = {}
    for d in ulog.data_list:
        out.setdefault(d.name, []).append(d.multi_id)
    return {k: sorted(v) for k, v in out.items()}
