"""MCAP reader: topics named in the manifest -> canonical streams.

Speed: the file is scanned record by record with ``struct`` (no per-message objects), unordered; the
payloads of each channel are parsed in one batched ``orjson`` call (a JSON array built by joining them),
columns are built with numpy and sorted once (stable) by ``t_ns``. ``t_ns`` is the MCAP ``log_time``
(flight computer), ``t_sensor_ns`` the ``publish_time`` (sender's clock) or a payload field.

Salvage: a file cut short (the recorder lost power) or with a corrupt tail has no footer or summary; the
scan reads forward from the start and keeps every message up to the last whole record/chunk, then marks
the file ``salvaged`` with the number of messages recovered and where it stopped. A chunk whose framing
is intact but whose content cannot be decompressed is skipped and counted. A file with no MCAP magic is a
:class:`ReaderError` (quarantined by the ingest stage).

Protobuf channels (``message_encoding: protobuf``, schema a FileDescriptorSet) are decoded with
``google.protobuf`` into dicts (``google.protobuf.Timestamp`` -> ``{sec, nsec}``).
"""
from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from .canonical import FileRead, ReaderError, StreamRead, assemble, convert_field
from .manifest import Manifest, StreamSpec
from . import units

MAGIC = b"\x89MCAP0\r\n"
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")           # channel_id, sequence, log_time, publish_time
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_DATA_END = 1, 2, 3, 4, 5, 6, 15


@dataclass
class Channel:
    id: int
    topic: str
    message_encoding: str
    schema_id: int


@dataclass
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class McapScan:
    """Raw content of an MCAP file: channels, schemas and, per channel, times and payloads."""

    channels: dict[int, Channel] = field(default_factory=dict)
    schemas: dict[int, Schema] = field(default_factory=dict)
    log_time: dict[int, list[int]] = field(default_factory=dict)
    publish_time: dict[int, list[int]] = field(default_factory=dict)
    payloads: dict[int, list[bytes]] = field(default_factory=dict)
    complete: bool = False               # a footer was reached
    stop_reason: str | None = None       # why the scan stopped early
    stop_offset: int | None = None
    corrupt_chunks: int = 0
    n_messages: int = 0


def _string(buf, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    return bytes(buf[pos + 4:pos + 4 + n]).decode("utf-8"), pos + 4 + n


def _read_schema(buf, pos: int, scan: McapScan) -> None:
    (sid,) = _U16.unpack_from(buf, pos)
    name, p = _string(buf, pos + 2)
    enc, p = _string(buf, p)
    (n,) = _U32.unpack_from(buf, p)
    scan.schemas[sid] = Schema(sid, name, enc, bytes(buf[p + 4:p + 4 + n]))


def _read_channel(buf, pos: int, scan: McapScan) -> None:
    cid, sid = struct.unpack_from("<HH", buf, pos)
    topic, p = _string(buf, pos + 4)
    enc, p = _string(buf, p)
    scan.channels[cid] = Channel(cid, topic, enc, sid)
    scan.log_time.setdefault(cid, [])
    scan.publish_time.setdefault(cid, [])
    scan.payloads.setdefault(cid, [])


def _scan_records(buf, start: int, end: int, scan: McapScan, wanted: set[int] | None,
                  top_level: bool) -> int:
    """Scan records in ``buf[start:end]``; return the offset after the last whole record."""
    pos = start
    rec_unpack = _REC.unpack_from
    msg_unpack = _MSG.unpack_from
    lt_of, pt_of, pl_of = scan.log_time, scan.publish_time, scan.payloads
    while pos + 9 <= end:
        op, ln = rec_unpack(buf, pos)
        body = pos + 9
        nxt = body + ln
        if nxt > end:
            if top_level and scan.complete:   # cut inside the summary: every data record was read
                return pos
            if top_level:
                scan.stop_reason = f"record at byte {pos} (opcode {op}) is cut short: needs {ln} bytes, " \
                                   f"{end - body} left"
                scan.stop_offset = pos
            else:
                raise ValueError(f"record overruns its chunk at {pos}")
            return pos
        if op == OP_MESSAGE:
            cid, _seq, lt, pt = msg_unpack(buf, body)
            if wanted is None or cid in wanted:
                # setdefault: a channel whose record was in a lost chunk is known again from the summary
                lt_of.setdefault(cid, []).append(lt)
                pt_of.setdefault(cid, []).append(pt)
                pl_of.setdefault(cid, []).append(buf[body + 22:nxt])
            scan.n_messages += 1
        elif op == OP_CHUNK:
            _scan_chunk(buf, body, nxt, scan, wanted)
        elif op == OP_CHANNEL:
            _read_channel(buf, body, scan)
            if wanted is not None:
                wanted.update(scan.channels)   # refined by the caller's topic filter below
        elif op == OP_SCHEMA:
            _read_schema(buf, body, scan)
        elif op == OP_FOOTER:
            scan.complete = True
            return nxt
        elif op == OP_DATA_END and top_level:
            # Data complete; read on through the summary, which repeats every schema and channel (so a
            # corrupt chunk that held them does not cost the messages of the chunks after it).
            scan.complete = True
        pos = nxt
    if top_level and pos < end and not scan.complete:
        scan.stop_reason = f"file ends inside a record header at byte {pos}"
        scan.stop_offset = pos
    return pos


def _scan_chunk(buf, body: int, end: int, scan: McapScan, wanted) -> None:
    try:
        # message_start_time, message_end_time, uncompressed_size, uncompressed_crc
        _s, _e, usize, _crc = struct.unpack_from("<QQQI", buf, body)
        compression, p = _string(buf, body + 28)
        (n,) = _U64.unpack_from(buf, p)
        data = buf[p + 8:p + 8 + n]
        if compression == "zstd":
            import zstandard  # lazy: only zstd-compressed chunks need zstandard
            data = zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=usize)
        elif compression == "lz4":
            import lz4.frame  # type: ignore[import-not-found]  # lazy: lz4 is not a dependency; only lz4 chunks need it
            data = lz4.frame.decompress(bytes(data))
        elif compression not in ("", "none"):
            raise ValueError(f"unsupported chunk compression {compression!r}")
        else:
            data = bytes(data)
        # Parse into a scratch scan first so a chunk that fails half way adds nothing.
        part = McapScan(channels=scan.channels, schemas=scan.schemas,
                        log_time={c: [] for c in scan.channels}, publish_time={c: [] for c in scan.channels},
                        payloads={c: [] for c in scan.channels})
        _scan_records(data, 0, len(data), part, wanted, top_level=False)
    except Exception:  # noqa: BLE001 - any failure inside one chunk: skip that chunk, count it
        scan.corrupt_chunks += 1
        return
    for cid in part.log_time:
        scan.log_time.setdefault(cid, []).extend(part.log_time[cid])
        scan.publish_time.setdefault(cid, []).extend(part.publish_time[cid])
        scan.payloads.setdefault(cid, []).extend(part.payloads[cid])
    scan.n_messages += part.n_messages


def scan_mcap(path: str | Path) -> McapScan:
    """Read every record of an MCAP file forward from its start (no summary needed)."""
    buf = Path(path).read_bytes()
    if not buf.startswith(MAGIC):
        raise ReaderError(f"{path}: not an MCAP file (no MCAP magic at its start)")
    scan = McapScan()
    _scan_records(memoryview(buf), len(MAGIC), len(buf), scan, None, top_level=True)
    if not scan.complete and scan.stop_reason is None:
        scan.stop_reason = "no footer (file ends after the last whole record)"
        scan.stop_offset = len(buf)
    return scan


# ---------------------------------------------------------------- decoding payloads
def _proto_class(schema: Schema):
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory  # lazy: only protobuf-encoded MCAP channels need protobuf

    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    for fd in fds.file:
        pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def _proto_to_dict(msg) -> dict[str, Any]:
    if msg.DESCRIPTOR.full_name in ("google.protobuf.Timestamp", "google.protobuf.Duration"):
        return {"sec": msg.seconds, "nsec": msg.nanos}
    out: dict[str, Any] = {}
    for fd, value in msg.ListFields():
        if fd.message_type is not None:
            if fd.is_repeated:
                out[fd.name] = [_proto_to_dict(v) for v in value]
            else:
                out[fd.name] = _proto_to_dict(value)
        else:
            out[fd.name] = list(value) if fd.is_repeated else value
    # proto3 scalars at their default value are not "set": give them explicitly
    for fd in msg.DESCRIPTOR.fields:
        if fd.name not in out and fd.message_type is None and not fd.is_repeated:
            out[fd.name] = getattr(msg, fd.name)
    return out


def decode_payloads(payloads: list, channel: Channel, schema: Schema | None) -> tuple[list, np.ndarray]:
    """Decode payloads into dicts; return (dicts, ok-mask). Unparseable payloads give ``None``."""
    n = len(payloads)
    if channel.message_encoding == "protobuf":
        if schema is None or schema.encoding != "protobuf":
            raise ReaderError(f"topic {channel.topic}: protobuf messages without a protobuf schema")
        cls = _proto_class(schema)
        dicts, ok = [], np.ones(n, dtype=bool)
        for i, p in enumerate(payloads):
            try:
                dicts.append(_proto_to_dict(cls.FromString(bytes(p))))
            except Exception:  # noqa: BLE001
                dicts.append(None)
                ok[i] = False
        return dicts, ok
    if channel.message_encoding != "json":
        raise ReaderError(f"topic {channel.topic}: message encoding {channel.message_encoding!r} "
                          f"is not supported (json, protobuf)" + ("; a ROS 2 bag: give it format ros2"
                                                          if channel.message_encoding == "cdr" else ""))
    try:
        dicts = orjson.loads(b"[" + b",".join(payloads) + b"]")
        if len(dicts) == n:
            return dicts, np.array([isinstance(d, dict) for d in dicts], dtype=bool)
    except orjson.JSONDecodeError:
        pass
    dicts, ok = [], np.ones(n, dtype=bool)   # slow path: find the bad ones
    for i, p in enumerate(payloads):
        try:
            d = orjson.loads(p)
        except orjson.JSONDecodeError:
            d = None
        ok[i] = isinstance(d, dict)
        dicts.append(d if ok[i] else None)
    return dicts, ok


def _getter(path: str):
    parts = path.split(".")
    if len(parts) == 1:
        return lambda d: d.get(path)

    def get(d):
        for p in parts:
            if not isinstance(d, dict):
                return None
            d = d.get(p)
        return d
    return get


def field_values(dicts: list, name: str) -> tuple[np.ndarray, bool]:
    """Values of ``name`` (dotted path for nested fields) as float64; (values, present-anywhere)."""
    get = _getter(name)
    raw = [get(d) for d in dicts]
    present = any(v is not None for v in raw)
    try:
        return np.array(raw, dtype=np.float64), present
    except (TypeError, ValueError):
        out = np.full(len(raw), np.nan)
        for i, v in enumerate(raw):
            if isinstance(v, dict) and "sec" in v:
                out[i] = float(v["sec"]) * 1e9 + float(v.get("nsec", 0))
            else:
                try:
                    out[i] = float(v)
                except (TypeError, ValueError):
                    pass
        return out, present


def topic_pattern(source: str) -> re.Pattern:
    """``/esc/{motor}`` -> a regex capturing the motor index."""
    return re.compile("^" + re.escape(source).replace(r"\{motor\}", r"(?P<motor>\d+)") + "$")


# ---------------------------------------------------------------- canonical streams
def read_mcap(path: str | Path, manifest: Manifest) -> FileRead:
    path = Path(path)
    session = path.stem
    scan = scan_mcap(path)
    out = FileRead(str(path), "mcap", session)
    out.info["messages"] = scan.n_messages
    if not scan.complete:
        out.salvaged = {"reason": scan.stop_reason, "stopped_at_byte": scan.stop_offset,
                        "messages_recovered": scan.n_messages, "corrupt_chunks": scan.corrupt_chunks}
    elif scan.corrupt_chunks:
        out.salvaged = {"reason": f"{scan.corrupt_chunks} corrupt chunk(s) skipped",
                        "messages_recovered": scan.n_messages, "corrupt_chunks": scan.corrupt_chunks}
    specs = manifest.streams_for("mcap")
    patterns = {name: topic_pattern(s.source) for name, s in specs.items()}
    matched: dict[str, list[tuple[Channel, int]]] = {name: [] for name in specs}
    for cid, ch in sorted(scan.channels.items()):
        hit = False
        for name, pat in patterns.items():
            m = pat.match(ch.topic)
            if m:
                matched[name].append((ch, int(m.group("motor")) if "motor" in pat.groupindex else 0))
                hit = True
                break
        if not hit:
            out.ignored_sources[ch.topic] = len(scan.log_time.get(cid, []))
    for name, spec in specs.items():
        if not matched[name]:
            out.missing_streams[name] = (f"{path}: no channel matches topic {spec.source!r} of stream {name!r} "
                                         f"(topics: {', '.join(sorted(c.topic for c in scan.channels.values()))})")
            continue
        out.streams[name] = _stream_from_channels(path, session, spec, matched[name], scan)
    return out


def _stream_from_channels(path: Path, session: str, spec: StreamSpec,
                          channels: list[tuple[Channel, int]], scan: McapScan) -> StreamRead:
    read = StreamRead(frame=None, rows_in=0)  # type: ignore[arg-type]
    t_parts, ts_parts, motor_parts = [], [], []
    col_parts: dict[str, list[np.ndarray]] = {c: [] for c in spec.fields}
    for ch, motor in channels:
        payloads = scan.payloads.get(ch.id, [])
        n = len(payloads)
        read.rows_in += n
        if n == 0:
            continue
        lt = np.array(scan.log_time[ch.id], dtype=np.uint64).astype(np.int64)
        pt = np.array(scan.publish_time[ch.id], dtype=np.uint64).astype(np.int64)
        dicts, ok = decode_payloads(payloads, ch, scan.schemas.get(ch.schema_id))
        bad = int((~ok).sum())
        if bad:
            read.removed["unparseable"] = read.removed.get("unparseable", 0) + bad
            dicts = [d for d, k in zip(dicts, ok) if k]
            lt, pt = lt[ok], pt[ok]
        if spec.sensor_time == "publish_time":
            ts = pt
        elif spec.sensor_time == "none":
            ts = lt
        else:
            vals, _ = field_values(dicts, spec.sensor_time)
            keep = ~np.isnan(vals)
            if (~keep).any():
                read.removed["no_sensor_time"] = read.removed.get("no_sensor_time", 0) + int((~keep).sum())
                dicts = [d for d, k in zip(dicts, keep) if k]
                lt, vals = lt[keep], vals[keep]
            is_struct = any(isinstance(_getter(spec.sensor_time)(d), dict) for d in dicts[:1])
            scale = 1.0 if is_struct else units.UNITS[spec.sensor_time_unit].scale * 1e9
            ts = np.round(vals * scale).astype(np.int64)
        t_parts.append(lt)
        ts_parts.append(ts)
        motor_parts.append(np.full(len(lt), motor, dtype=np.int64))
        for col, fspec in spec.fields.items():
            fspec = fspec.pick(lambda name: bool(dicts) and _getter(name)(dicts[0]) is not None)
            if fspec.value is not None:
                col_parts[col].append(np.full(len(lt), fspec.value))
                continue
            vals, present = field_values(dicts, fspec.field)
            if not present and len(dicts):
                read.missing_fields[col] = fspec.field
            col_parts[col].append(convert_field(vals, fspec, fspec.unit, read))
    t = np.concatenate(t_parts) if t_parts else np.zeros(0, np.int64)
    ts = np.concatenate(ts_parts) if ts_parts else np.zeros(0, np.int64)
    cols = {c: np.concatenate(v) for c, v in col_parts.items() if v}
    if "{motor}" in spec.source and "motor" not in cols:
        cols["motor"] = np.concatenate(motor_parts) if motor_parts else np.zeros(0)
    for col in list(read.missing_fields):
        cols.pop(col, None)  # absent everywhere: an unmapped column, not a column of NaN values
        read.unmapped_columns.append(col)
    read.frame = assemble(spec.name, session, t, ts, cols, read)
    return read
