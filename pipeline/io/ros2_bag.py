"""ROS 2 bag reader (``rosbags``): rosbag2 recordings in MCAP or sqlite3 storage -> canonical streams.

A file of format ``ros2`` is one storage file of a bag (``<bag>/<bag>.mcap``, ``<bag>_0.db3``) or a lone
``.mcap``/``.db3``; ``metadata.yaml`` beside it is not needed (the storage file holds the topics and, since
rosbag2 Iron, the message definitions). Session: the file's stem, or the bag folder's name when the bag's
``metadata.yaml`` splits one recording over several files.

Messages are CDR-encoded ROS messages; their definitions come from the bag itself, else from the ``rosbags``
store, else from ``ros2_types.EXTRA_DEFINITIONS`` (px4_msgs, mavros_msgs); a type none of them knows is
reported by name and its topics are skipped (``FileRead.info['unknown_types']``).

Manifest streams (docs/CONTRACTS.md section 4) for a ``ros2`` file:

- ``source``: a topic, ``{motor}`` for one topic per motor (``/motor_temp/{motor}``);
- ``fields.<column>.field``: a field path of the message, dotted, with ``[i]`` or ``[{motor}]`` into arrays
  (``esc_telemetry[{motor}].rpm``: one canonical row per message and array element); or
  ``<other topic>:<field>`` for a column another topic carries (``/mavros/imu/temperature_baro:temperature``),
  joined to each row at the nearest sensor time within half the stream's median period (no partner: null,
  counted in ``nan_counts``);
- ``sensor_time``: ``header.stamp`` (exact ns), a numeric field with ``sensor_time_unit`` (px4_msgs
  ``timestamp_sample``, us), or ``none``. ``t_ns`` is the bag's receive time. An unset stamp (0) falls back
  to ``t_ns`` and is counted under ``sentinels_to_null.t_sensor_ns``.

Damage: an MCAP bag rosbags refuses (cut short, no footer) is read up to its last whole record with
``mcap_reader.scan_mcap`` and marked salvaged; anything else unreadable is a :class:`ReaderError` (quarantined).

Type semantics (``ros2_types``): ``BatteryState.current`` is negated (ROS: negative when discharging);
GPSRAW ``eph`` is divided by 100; ellipsoidal heights (``NavSatFix.altitude``) become MSL with the manifest's
``site.geoid_undulation_m`` or stay ellipsoidal with a warning (``info['warnings']``).
"""
from __future__ import annotations

import argparse
import re
import struct
import sys
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable

import numpy as np
import yaml

from . import units
from .canonical import FileRead, ReaderError, StreamRead, assemble, convert_field
from .manifest import Manifest, StreamSpec
from .mcap_reader import MAGIC, scan_mcap, topic_pattern
from .ros2_types import ELLIPSOIDAL, EXTRA_DEFINITIONS, FIELD_FACTORS, FIELD_MAPS, ROS2_VOCABULARY, RosCandidate

_INDEX = re.compile(r"\[(\{motor\}|\d+)\]")


# ------------------------------------------------------------------ type stores
@lru_cache(maxsize=1)
def library_store():
    """The rosbags store of the newest ROS 2 distro plus the px4_msgs / mavros_msgs / haarn_msgs definitions."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore  # lazy: rosbags costs ~20-60 ms to import; only ROS 2 bags need it

    store = get_typestore(Stores.LATEST)
    typs: dict = {}
    for name, (text, _src) in EXTRA_DEFINITIONS.items():
        typs.update(get_types_from_msg(text, name))
    store.register(typs)
    return store


def definition_source(msgtype: str) -> str | None:
    """Where the library store's definition of ``msgtype`` comes from (None: unknown)."""
    if msgtype in EXTRA_DEFINITIONS:
        return f"registered from text: {EXTRA_DEFINITIONS[msgtype][1]}"
    if msgtype in library_store().fielddefs:
        return "rosbags store (ROS 2 standard interfaces)"
    return None


def _own_store(connection):
    """A store holding the bag's own definition of this connection's type (None: the bag has none)."""
    from rosbags.interfaces import MessageDefinitionFormat  # lazy: rosbags costs ~20-60 ms to import; only ROS 2 bags need it
    from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore  # lazy: rosbags costs ~20-60 ms to import; only ROS 2 bags need it

    md = connection.msgdef
    if md is None or md.format == MessageDefinitionFormat.NONE or not (md.data or "").strip():
        return None
    if md.format == MessageDefinitionFormat.MSG:
        typs = get_types_from_msg(md.data, connection.msgtype)
    else:
        sep = "=" * 80 + "\n"
        typs = {}
        parts = md.data.split(sep)[1:] if md.data.startswith(f"{sep}IDL: ") else [None]
        for part in parts:
            typs.update(get_types_from_idl(md.data if part is None else part.split("\n", 1)[1]))
    store = get_typestore(Stores.EMPTY)
    store.register(typs)
    return store


# ------------------------------------------------------------------ opening a bag
@dataclass
class Topic:
    name: str
    msgtype: str
    count: int
    definition: str | None = None        # "bag", or where the library's came from; None: unknown type
    note: str | None = None
    connections: list = field(default_factory=list)
    decode: Callable | None = None
    store: Any = None                    # the typestore whose definition decodes it


@dataclass
class Bag:
    path: Path
    storage: str
    topics: dict[str, Topic]
    start_ns: int
    end_ns: int
    messages: int

    @property
    def unknown_types(self) -> dict[str, str]:
        return {t.msgtype: t.note or "unknown type" for t in self.topics.values() if t.decode is None}


def _storage_of(path: Path) -> str:
    return {".mcap": "mcap", ".db3": "sqlite3"}.get(path.suffix.lower(), path.suffix)


def _reader(path: Path):
    from rosbags.rosbag2 import Reader  # lazy: rosbags costs ~20-60 ms to import; only ROS 2 bags need it

    try:
        return Reader(path)
    except Exception as e:  # noqa: BLE001 - rosbags raises its own and OSError/sqlite errors
        raise ReaderError(f"{path}: not a readable ROS 2 bag ({type(e).__name__}: {e})") from None


def open_bag(path: str | Path, first_messages: dict[str, bytes] | None = None) -> Bag:
    """Open a bag (storage file or folder with ``metadata.yaml``), choose a decoder per topic; no messages read.

    Each topic's decoder is the bag's own definition if it decodes the topic's first message, else the
    library's (with a note saying why), else none (``Bag.unknown_types`` names it).
    """
    path = Path(path)
    reader = _reader(path)
    try:
        reader.open()
    except Exception as e:  # noqa: BLE001
        raise ReaderError(f"{path}: not a readable ROS 2 bag ({type(e).__name__}: {e})") from None
    try:
        topics: dict[str, Topic] = {}
        for c in reader.connections:
            t = topics.setdefault(c.topic, Topic(c.topic, c.msgtype, 0))
            t.count += c.msgcount
            t.connections.append(c)
        first: dict[str, bytes] = {}
        with_msgs = [c for c in reader.connections if c.msgcount]
        if with_msgs:
            for c, _ts, raw in reader.messages(connections=with_msgs):
                if c.topic not in first:
                    first[c.topic] = bytes(raw)
                    if len(first) == len({x.topic for x in with_msgs}):
                        break
        for t in topics.values():
            _choose_decoder(t, first.get(t.name))
        if first_messages is not None:
            first_messages.update(first)
        storage = _storage_of(path) if path.is_file() else \
            ("mcap" if any(path.glob("*.mcap")) else "sqlite3" if any(path.glob("*.db3")) else "unknown")
        return Bag(path, storage,
                   topics, int(reader.start_time) if reader.message_count else 0,
                   int(reader.end_time) if reader.message_count else 0, int(reader.message_count))
    finally:
        reader.close()


def _why(e: Exception) -> str:
    text = " ".join(str(e).split())
    return f"{type(e).__name__}: {text[:160]}{'...' if len(text) > 160 else ''}"


def _choose_decoder(t: Topic, sample: bytes | None) -> None:
    serial = {getattr(c.ext, "serialization_format", "cdr") for c in t.connections}
    if serial - {"cdr"}:
        t.note = f"serialization {sorted(serial)} is not CDR"
        return
    notes = []
    try:
        own = _own_store(t.connections[0])
    except Exception as e:  # noqa: BLE001 - a broken embedded definition: note it, try the store
        own = None
        notes.append(f"the bag's own definition does not parse ({_why(e)})")
    lib = library_store() if t.msgtype in library_store().fielddefs else None
    for label, store in (("bag", own), (definition_source(t.msgtype), lib)):
        if store is None:
            continue
        fn = (lambda s: lambda raw: s.deserialize_cdr(raw, t.msgtype))(store)
        if sample is not None:
            try:
                fn(sample)
            except Exception as e:  # noqa: BLE001
                notes.append(f"the {'bag' if label == 'bag' else 'library'}'s definition does not decode the "
                             f"topic's messages ({_why(e)})")
                continue
        t.decode, t.definition, t.store = fn, label, store
        t.note = "; ".join(notes) or None
        return
    if own is None and lib is None:
        notes.append("neither the bag nor the library's store nor ros2_types defines it")
    t.note = "; ".join(notes)


# ------------------------------------------------------------------ field access
def _as_number(v) -> float | int:
    if hasattr(v, "sec") and hasattr(v, "nanosec"):
        return int(v.sec) * 1_000_000_000 + int(v.nanosec)
    if isinstance(v, (bool, np.bool_)):
        return float(v)
    return v


@lru_cache(maxsize=256)
def _parse_path(path: str) -> tuple[tuple[str, str | None], ...]:
    """``esc[{motor}].esc_rpm`` -> [("esc", "{motor}"), ("esc_rpm", None)]."""
    out = []
    for part in path.split("."):
        m = _INDEX.search(part)
        out.append((part[:m.start()], m.group(1)) if m else (part, None))
    return tuple(out)


def get_value(msg, path: str, motor: int | None = None):
    """The value at ``path`` in a deserialized message (None where absent)."""
    obj = msg
    for name, idx in _parse_path(path):
        obj = getattr(obj, name, None)
        if obj is None:
            return None
        if idx is not None:
            i = motor if idx == "{motor}" else int(idx)
            try:
                obj = obj[i]
            except (IndexError, TypeError):
                return None
    return _as_number(obj)


def has_path(msg, path: str) -> bool:
    obj = msg
    for name, idx in _parse_path(path):
        if not hasattr(obj, name):
            return False
        obj = getattr(obj, name)
        if idx is not None:
            try:
                obj = obj[0]
            except (IndexError, TypeError):
                return True   # an empty array still names the field
    return True


# ------------------------------------------------------------------ reading streams
def session_of(path: Path) -> str:
    """File stem; the bag folder's name when its metadata.yaml splits the recording over several files."""
    meta = path.parent / "metadata.yaml"
    if meta.is_file():
        try:
            info = (yaml.safe_load(meta.read_text(encoding="utf-8")) or {}).get("rosbag2_bagfile_information", {})
            files = info.get("relative_file_paths") or []
            if len(files) > 1 and path.name in {Path(f).name for f in files}:
                return path.parent.name
        except Exception:  # noqa: BLE001 - a damaged metadata.yaml: the storage file stands alone
            pass
    return path.stem


def _topics_of(spec: StreamSpec, bag: Bag) -> list[tuple[Topic, int]]:
    pat = topic_pattern(spec.source)
    out = []
    for name in sorted(bag.topics):
        m = pat.match(name)
        if m:
            out.append((bag.topics[name], int(m.group("motor")) if "motor" in pat.groupindex else 0))
    return sorted(out, key=lambda x: x[1])


def _load(path: Path, bag: Bag, topic_names: set[str]) -> dict[str, tuple[np.ndarray, list, int]]:
    """topic -> (receive times ns, decoded messages, undecodable count) for the topics named."""
    reader = _reader(path)
    reader.open()
    out: dict[str, tuple[list, list, int]] = {n: ([], [], 0) for n in topic_names}
    try:
        conns = [c for n in topic_names for c in bag.topics[n].connections]
        if conns:
            decode = {n: bag.topics[n].decode for n in topic_names}
            for c, ts, raw in reader.messages(connections=conns):
                t_list, m_list, bad = out[c.topic]
                try:
                    m = decode[c.topic](raw)
                except Exception:  # noqa: BLE001 - one damaged message: counted, the rest kept
                    out[c.topic] = (t_list, m_list, bad + 1)
                    continue
                t_list.append(ts)
                m_list.append(m)
    finally:
        reader.close()
    return {n: (np.asarray(t, dtype=np.int64), m, b) for n, (t, m, b) in out.items()}


def open_or_salvage(path: Path):
    """(bag, loader, salvage info or None): rosbags where it opens the file, else what a cut MCAP still holds."""
    try:
        bag = open_bag(path)
        return bag, (lambda names: _load(path, bag, names)), None
    except ReaderError:
        if path.suffix.lower() != ".mcap" or (found := salvage_mcap(path)) is None:
            raise
        return found


def salvage_mcap(path: Path):
    """A ROS 2 MCAP that rosbags refuses (cut short: no footer): (bag, loader, salvage info) from the records
    up to the last whole one (``mcap_reader.scan_mcap``), or None if nothing is left to read."""
    from rosbags.interfaces import MessageDefinition, MessageDefinitionFormat  # lazy: rosbags costs ~20-60 ms to import; only ROS 2 bags need it

    scan = scan_mcap(path)                      # ReaderError if not MCAP at all
    if not scan.n_messages:
        return None
    topics: dict[str, Topic] = {}
    first: dict[str, bytes] = {}
    chans: dict[str, list[int]] = {}
    for cid, ch in sorted(scan.channels.items()):
        schema = scan.schemas.get(ch.schema_id)
        fmt = {"ros2msg": MessageDefinitionFormat.MSG, "ros2idl": MessageDefinitionFormat.IDL}.get(
            schema.encoding if schema else "", MessageDefinitionFormat.NONE)
        conn = SimpleNamespace(msgtype=schema.name if schema else "unknown",
                               msgdef=MessageDefinition(fmt, schema.data.decode("utf-8", "replace") if schema else ""),
                               ext=SimpleNamespace(serialization_format=ch.message_encoding), msgcount=0)
        t = topics.setdefault(ch.topic, Topic(ch.topic, conn.msgtype, 0))
        t.count += len(scan.payloads[cid])
        t.connections.append(conn)
        chans.setdefault(ch.topic, []).append(cid)
        if scan.payloads[cid] and ch.topic not in first:
            first[ch.topic] = bytes(scan.payloads[cid][0])
    for t in topics.values():
        _choose_decoder(t, first.get(t.name))
    times = [x for v in scan.log_time.values() for x in v]
    bag = Bag(path, "mcap", topics, min(times), max(times), scan.n_messages)

    def loader(names: set[str]) -> dict[str, tuple[np.ndarray, list, int]]:
        out = {}
        for n in names:
            rows = sorted(((lt, i, cid) for cid in chans[n] for i, lt in enumerate(scan.log_time[cid])),
                          key=lambda r: r[0])
            ts, msgs, bad = [], [], 0
            for lt, i, cid in rows:
                try:
                    msgs.append(topics[n].decode(bytes(scan.payloads[cid][i])))
                    ts.append(lt)
                except Exception:  # noqa: BLE001 - one damaged message: counted
                    bad += 1
            out[n] = (np.asarray(ts, dtype=np.int64), msgs, bad)
        return out

    info = {"reason": scan.stop_reason or "rosbags could not open it", "stopped_at_byte": scan.stop_offset,
            "messages_recovered": scan.n_messages, "corrupt_chunks": scan.corrupt_chunks}
    return bag, loader, info


def _sensor_times(msgs: list, t_ns: np.ndarray, spec: StreamSpec, read: StreamRead) -> np.ndarray:
    if spec.sensor_time in ("none", "publish_time") or not msgs:
        return t_ns.copy()
    if not has_path(msgs[0], spec.sensor_time):
        read.missing_fields["t_sensor_ns"] = spec.sensor_time
        return t_ns.copy()
    raw = [get_value(m, spec.sensor_time) for m in msgs]
    first = getattr(msgs[0], spec.sensor_time.split(".")[0], None)
    is_time = spec.sensor_time.endswith("stamp") or (hasattr(first, "sec") and hasattr(first, "nanosec"))
    if is_time:
        ts = np.asarray([int(v) if v is not None else 0 for v in raw], dtype=np.int64)
    else:
        scale = units.UNITS[spec.sensor_time_unit].scale * 1e9
        ts = np.asarray([int(round(float(v) * scale)) if v is not None else 0 for v in raw], dtype=np.int64)
    unset = ts == 0
    if unset.any():
        read.sentinels["t_sensor_ns"] = read.sentinels.get("t_sensor_ns", 0) + int(unset.sum())
        ts = np.where(unset, t_ns, ts)
    return ts


def _motors(msgs: list, paths: list[str]) -> list[int | None]:
    """Array indices a ``{motor}`` field expands over (bounded by ``esc_count`` where the message has one)."""
    pat = [p for p in paths if "{motor}" in p]
    if not pat or not msgs:
        return [None]
    head = pat[0].split("[{motor}]")[0]
    n = 0
    for m in msgs[:50]:
        arr = get_value(m, head) if "." not in head else None
        if arr is None:
            obj = m
            for part in head.split("."):
                obj = getattr(obj, part, None)
            arr = obj
        k = len(arr) if arr is not None else 0
        count = getattr(m, "esc_count", None)
        if count is not None:
            k = min(k, int(count))
        n = max(n, k)
    return list(range(n))


def _join(values_t: np.ndarray, other_t: np.ndarray, other_v: np.ndarray, tol_ns: float) -> np.ndarray:
    """Each of ``values_t`` -> the value of the nearest ``other_t`` within ``tol_ns`` (NaN where none)."""
    out = np.full(len(values_t), np.nan)
    if not len(other_t) or not len(values_t):
        return out
    order = np.argsort(other_t, kind="stable")
    ot, ov = other_t[order], other_v[order]
    i = np.clip(np.searchsorted(ot, values_t), 1, len(ot)) if len(ot) > 1 else np.zeros(len(values_t), int)
    if len(ot) > 1:
        left, right = i - 1, np.minimum(i, len(ot) - 1)
        pick = np.where(np.abs(values_t - ot[left]) <= np.abs(ot[right] - values_t), left, right)
    else:
        pick = i
    ok = np.abs(ot[pick] - values_t) <= tol_ns
    out[ok] = ov[pick][ok]
    return out


def _factor(msgtype: str, fld: str, col: str, read: StreamRead, info: dict) -> float:
    key = (msgtype, fld.split(".")[-1].split("[")[0])
    if key in FIELD_FACTORS:
        f, why = FIELD_FACTORS[key]
        info.setdefault("conventions", {})[col] = why
        return f
    return 1.0


def read_ros2(path: str | Path, manifest: Manifest) -> FileRead:
    """Read one ROS 2 bag storage file (or bag folder) into the manifest's canonical streams."""
    path = Path(path)
    bag, loader, salvaged = open_or_salvage(path)
    session = session_of(path) if path.is_file() else path.name
    out = FileRead(str(path), "ros2", session)
    out.salvaged = salvaged
    out.info.update(storage=bag.storage, messages=bag.messages,
                    topics={n: {"type": t.msgtype, "messages": t.count, "definition": t.definition}
                            for n, t in sorted(bag.topics.items())})
    unknown = bag.unknown_types
    if unknown:
        out.info["unknown_types"] = unknown
    notes = {n: t.note for n, t in bag.topics.items() if t.note and t.decode is not None}
    if notes:
        out.info["definition_notes"] = notes
    specs = manifest.streams_for("mcap")          # every non-CSV stream; sources are topics here
    wanted: dict[str, list[tuple[Topic, int]]] = {}
    needed: set[str] = set()
    for name, spec in specs.items():
        hits = _topics_of(spec, bag)
        if not hits:
            out.missing_streams[name] = (f"{path}: no topic matches {spec.source!r} of stream {name!r} "
                                         f"(topics: {', '.join(sorted(bag.topics)) or 'none'})")
            continue
        undecodable = [t.name for t, _m in hits if t.decode is None]
        if undecodable:
            out.missing_streams[name] = (f"{path}: stream {name!r}: topic(s) {', '.join(undecodable)} of type "
                                         f"{hits[0][0].msgtype} cannot be decoded ({hits[0][0].note})")
            continue
        wanted[name] = hits
        needed.update(t.name for t, _m in hits)
        for f in spec.fields.values():
            for alt in (f.alternatives or (f,)):
                if alt.field and alt.field.startswith("/") and ":" in alt.field:
                    jt = alt.field.split(":", 1)[0]
                    if jt in bag.topics and bag.topics[jt].decode is not None:
                        needed.add(jt)
    data = loader(needed) if needed else {}
    for n, t in bag.topics.items():
        if n not in needed:
            out.ignored_sources[n] = t.count
    for name, hits in wanted.items():
        out.streams[name] = _stream(path, session, specs[name], hits, data, bag, manifest, out)
    return out


def _stream(path: Path, session: str, spec: StreamSpec, hits: list[tuple[Topic, int]], data: dict, bag: Bag,
            manifest: Manifest, out: FileRead) -> StreamRead:
    read = StreamRead(frame=None, rows_in=0)  # type: ignore[arg-type]
    t_parts, ts_parts, motor_parts = [], [], []
    col_parts: dict[str, list[np.ndarray]] = {c: [] for c in spec.fields}
    geoid = (manifest.site or {}).get("geoid_undulation_m")
    for topic, topic_motor in hits:
        t_ns, msgs, bad = data[topic.name]
        first = msgs[0] if msgs else None
        fields = {c: f.pick(lambda nm: first is not None and (":" in nm and nm.startswith("/")
                                                              or has_path(first, nm.format(motor=0))))
                  for c, f in spec.fields.items()}
        motors = _motors(msgs, [f.field for f in fields.values() if f.field and not f.field.startswith("/")])
        n_m = len(motors)
        read.rows_in += (len(msgs) + bad) * n_m
        if bad:
            read.removed["unparseable"] = read.removed.get("unparseable", 0) + bad * n_m
        if not msgs:
            continue
        ts_msg = _sensor_times(msgs, t_ns, spec, read)
        period = float(np.median(np.diff(np.sort(ts_msg)))) if len(ts_msg) > 1 else 1e9
        t_parts.append(np.repeat(t_ns, n_m))
        ts_parts.append(np.repeat(ts_msg, n_m))
        motor_parts.append(np.tile(np.asarray([topic_motor if m is None else m for m in motors], dtype=np.int64),
                                   len(msgs)))
        for col, fspec in fields.items():
            if fspec.value is not None:
                col_parts[col].append(np.full(len(msgs) * n_m, fspec.value))
                continue
            fld = fspec.field
            if fld.startswith("/") and ":" in fld:
                jtopic, jfield = fld.split(":", 1)
                jt = bag.topics.get(jtopic)
                if jt is None or jtopic not in data or not data[jtopic][1]:
                    read.missing_fields[col] = fld
                    continue
                jt_ns, jmsgs, _jbad = data[jtopic]
                jts = _sensor_times(jmsgs, jt_ns, spec, StreamRead(frame=None, rows_in=0))  # type: ignore[arg-type]
                jv = widen(np.asarray([_float(get_value(m, jfield)) for m in jmsgs]),
                           leaf_type(jt.store, jt.msgtype, jfield))
                vals = np.repeat(_join(ts_msg, jts, jv, 0.5 * period), n_m)
                msgtype, leaf = jt.msgtype, jfield
            else:
                if first is None or not has_path(first, fld.format(motor=0)):
                    read.missing_fields[col] = fld
                    continue
                vals = widen(np.asarray([_float(get_value(m, fld, mo)) for m in msgs for mo in motors]),
                             leaf_type(topic.store, topic.msgtype, fld))
                msgtype, leaf = topic.msgtype, fld
            if (msgtype, leaf) in FIELD_MAPS:
                table, why = FIELD_MAPS[(msgtype, leaf)]
                vals = np.array([table.get(float(v), np.nan) for v in vals])
                out.info.setdefault("conventions", {})[col] = why
            arr = convert_field(vals, fspec, fspec.unit, read) * _factor(msgtype, leaf, col, read, out.info)
            if (msgtype, leaf.split(".")[-1]) in ELLIPSOIDAL and col == "alt_m":
                arr = _to_msl(arr, geoid, path, spec, out)
            col_parts[col].append(arr)
    t = np.concatenate(t_parts) if t_parts else np.zeros(0, np.int64)
    ts = np.concatenate(ts_parts) if ts_parts else np.zeros(0, np.int64)
    cols = {c: np.concatenate(v) for c, v in col_parts.items() if v and len(v) == len(t_parts)}
    if ("{motor}" in spec.source or any("{motor}" in (f.field or "") for f in spec.fields.values())) \
            and "motor" not in cols:
        cols["motor"] = np.concatenate(motor_parts).astype(np.float64) if motor_parts else np.zeros(0)
    for col in list(read.missing_fields):
        if col == "t_sensor_ns":
            continue
        cols.pop(col, None)
        if col not in read.unmapped_columns:
            read.unmapped_columns.append(col)
    read.frame = assemble(spec.name, session, t, ts, cols, read)
    return read


def leaf_type(store, msgtype: str, path: str) -> str | None:
    """The ROS base type (``float32``, ``int32`` ...) of the field at ``path`` of ``msgtype`` (None: not a base type)."""
    if store is None:
        return None
    typ: Any = msgtype
    for name, _idx in _parse_path(path):
        fields = dict(store.fielddefs.get(typ, ([], []))[1]) if isinstance(typ, str) else {}
        desc = fields.get(name)
        if desc is None:
            return None
        node, sub = desc
        if int(node) in (3, 4):          # ARRAY, SEQUENCE: (element desc, length)
            node, sub = sub[0]
        if int(node) == 1:               # BASE: (type, string bound)
            return sub[0]
        typ = sub                        # NAME: a message type
    return None


def widen(values: np.ndarray, base: str | None) -> np.ndarray:
    """float32 values -> float64 through their shortest decimal (0.65 stays 0.65, not 0.6499999762)."""
    if base != "float32":
        return values
    return np.asarray(values, dtype=np.float32).astype(str).astype(np.float64)


def _float(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _to_msl(arr: np.ndarray, geoid, path: Path, spec: StreamSpec, out: FileRead) -> np.ndarray:
    if isinstance(geoid, (int, float)) and not isinstance(geoid, bool):
        out.info.setdefault("conventions", {})["alt_m"] = (
            f"ellipsoidal height (WGS-84) converted to MSL: h - N with N = {float(geoid)} m "
            f"(site.geoid_undulation_m)")
        return arr - float(geoid)
    msg = (f"{path}: stream {spec.name!r}: alt_m comes from an ellipsoidal height (WGS-84, e.g. NavSatFix.altitude) "
           f"and the manifest gives no site.geoid_undulation_m: kept above the ellipsoid, off MSL by the geoid "
           f"undulation N (-107 ... +86 m); set site.geoid_undulation_m from a geoid model at the site")
    out.info.setdefault("warnings", []).append(msg)
    out.info.setdefault("conventions", {})["alt_m"] = "WGS-84 ellipsoidal height, NOT converted to MSL"
    return arr


# ------------------------------------------------------------------ format detection and proposals
def is_ros2_mcap(path: str | Path) -> bool:
    """An MCAP file whose header profile is ``ros2`` or whose channels carry CDR messages."""
    path = Path(path)
    try:
        with path.open("rb") as fh:
            head = fh.read(1 << 16)
    except OSError:
        return False
    if not head.startswith(MAGIC):
        return False
    # Header record: opcode 1, u64 length, string profile, string library
    try:
        op, _ln = struct.unpack_from("<BQ", head, len(MAGIC))
        (n,) = struct.unpack_from("<I", head, len(MAGIC) + 9)
        profile = head[len(MAGIC) + 13:len(MAGIC) + 13 + n].decode("utf-8", "replace") if op == 1 else ""
    except struct.error:
        profile = ""
    return profile == "ros2" or b"\x03\x00\x00\x00cdr" in head


def detect_format(path: str | Path) -> str | None:
    """``ros2`` for a ROS 2 bag's storage file (``.db3``, or an MCAP with CDR messages), else None."""
    p = Path(path)
    if p.suffix.lower() == ".db3":
        return "ros2"
    if p.suffix.lower() == ".mcap" and is_ros2_mcap(p):
        return "ros2"
    return None


_MOTOR_TOPIC = re.compile(r"^(?P<prefix>.*?)(?P<motor>\d+)$")


def _hinted(topics: list[str], hints: tuple[str, ...]) -> list[str]:
    if not hints:
        return topics
    return [t for t in topics if any(h in t.lower() for h in hints)]


def propose_ros2_streams(paths: list[Path], notes: list[str]) -> dict[str, Any]:
    """Manifest ``streams`` for ROS 2 bag files, from their topics' types and ``ROS2_VOCABULARY``."""
    types: dict[str, str] = {}
    unknown: dict[str, str] = {}
    for p in paths:
        try:
            bag, _loader, salvaged = open_or_salvage(Path(p))
        except ReaderError as e:
            notes.append(f"{p.name}: could not be opened ({e})")
            continue
        if salvaged:
            notes.append(f"{p.name}: damaged ({salvaged['reason']}); {salvaged['messages_recovered']} messages "
                         f"readable up to byte {salvaged['stopped_at_byte']}")
        for t, v in bag.topics.items():
            types.setdefault(t, v.msgtype)
        unknown.update(bag.unknown_types)
    for ty, why in sorted(unknown.items()):
        notes.append(f"message type {ty} cannot be decoded ({why}); its topics are ignored")
    by_type: dict[str, list[str]] = {}
    for t in sorted(types):
        by_type.setdefault(types[t], []).append(t)
    streams: dict[str, Any] = {}
    taken: set[str] = set()
    for stream, cands in ROS2_VOCABULARY.items():
        for cand in cands:
            entry = _propose_one(stream, cand, by_type, taken, notes)
            if entry is not None:
                streams[stream] = entry
                break
    lacking = [s for s in ROS2_VOCABULARY if s not in streams]
    if lacking:
        notes.append(f"no topic for stream(s) {', '.join(lacking)} (message types understood: docs/ROS2.md)")
    return streams


def _propose_one(stream: str, cand: RosCandidate, by_type: dict[str, list[str]], taken: set[str],
                 notes: list[str]) -> dict[str, Any] | None:
    # A topic of a single-quantity type (Temperature ...) serves one stream; a multi-field one (EscStatus) several.
    exclusive = bool(cand.hints) or cand.per_motor_topic
    topics = [t for t in _hinted(by_type.get(cand.msgtype, []), cand.hints) if not (exclusive and t in taken)]
    if not topics:
        return None
    if cand.per_motor_topic:
        groups: dict[str, list[str]] = {}
        for t in topics:
            m = _MOTOR_TOPIC.match(t)
            if m:
                groups.setdefault(m.group("prefix"), []).append(t)
        if not groups:
            return None
        prefix = sorted(groups, key=lambda k: (-len(groups[k]), k))[0]
        source = prefix + "{motor}"
        taken.update(groups[prefix])
        notes.append(f"{stream}: topics {prefix}0..{len(groups[prefix]) - 1} ({cand.msgtype}), one per motor")
    else:
        source = topics[0]
        taken.add(source)
        if len(topics) > 1:
            notes.append(f"{stream}: {len(topics)} topics of type {cand.msgtype} ({', '.join(topics)}); "
                         f"took {source}")
    fields: dict[str, Any] = {}
    for col, (fld, unit) in cand.fields.items():
        spec: dict[str, Any] = {"field": fld}
        if unit and unit != "1":
            spec["unit"] = unit
        if col in cand.invalid:
            spec["invalid"] = list(cand.invalid[col])
        fields[col] = spec
        if (cand.msgtype, fld) in ELLIPSOIDAL:
            notes.append(f"{stream}.{col}: {cand.msgtype}.{fld} is height above the WGS-84 ellipsoid, not MSL: "
                         f"add site.geoid_undulation_m (geoid model at the site, e.g. EGM2008) or the altitude "
                         f"stays ellipsoidal (the ingest report warns)")
        if (cand.msgtype, fld) in FIELD_FACTORS:
            notes.append(f"{stream}.{col}: {FIELD_FACTORS[(cand.msgtype, fld)][1]} (done by the reader)")
        if (cand.msgtype, fld) in FIELD_MAPS:
            notes.append(f"{stream}.{col}: {FIELD_MAPS[(cand.msgtype, fld)][1]} (done by the reader)")
    if stream == "gps" and "hdop" not in cand.fields:
        notes.append(f"gps: {cand.msgtype} carries no HDOP, and the GPS gate needs one (hdop < filters.hdop_max): "
                     f"record mavros_msgs/GPSRAW or px4_msgs/SensorGps too, or give a checked constant "
                     f"(fields.hdop: {{value: ...}}); otherwise fusion uses the barometer alone")
    ns = source.rsplit("/", 1)[0] if "/" in source else ""
    for col, join in cand.joins.items():
        partners = [t for t in _hinted(by_type.get(join.msgtype, []), join.hints) if t not in taken]
        if not partners:
            notes.append(f"{stream}: no {join.msgtype} topic for {col}")
            continue
        partners.sort(key=lambda t: (not t.startswith(ns + "/"), t))
        taken.add(partners[0])
        spec = {"field": f"{partners[0]}:{join.field}"}
        if join.unit and join.unit != "1":
            spec["unit"] = join.unit
        fields[col] = spec
        notes.append(f"{stream}.{col}: from {partners[0]} ({join.msgtype}.{join.field}), joined at the nearest "
                     f"header stamp")
    entry: dict[str, Any] = {"source": source, "sensor_time": cand.sensor_time}
    if cand.sensor_time not in ("none", "header.stamp"):
        entry["sensor_time_unit"] = cand.sensor_time_unit
    entry["fields"] = fields
    return entry


def bag_summary(path: str | Path) -> dict[str, Any]:
    """What a bag holds and which canonical streams it lacks (``python -m pipeline.io.ros2_bag PATH``)."""
    path = Path(path)
    bag, _loader, salvaged = open_or_salvage(path)
    notes: list[str] = []
    found = propose_ros2_streams([path], notes)
    lacking = [s for s in ROS2_VOCABULARY if s not in found]
    topics = {n: {"type": t.msgtype, "messages": t.count, "definition": t.definition}
              for n, t in sorted(bag.topics.items())}
    listing = ", ".join(f"{n} [{v['type']}]" for n, v in topics.items())
    sentence = (f"{path}: ROS 2 bag ({bag.storage}), {bag.messages} messages on {len(topics)} topics "
                f"({listing}); "
                + ("maps " + ", ".join(f"{s} <- {e['source']}" for s, e in found.items()) + "; " if found else "")
                + (f"lacks canonical streams {', '.join(lacking)}" if lacking else "lacks no canonical stream"))
    if bag.unknown_types:
        sentence += f"; types it cannot decode: {', '.join(sorted(bag.unknown_types))}"
    if salvaged:
        sentence += f"; damaged: {salvaged['reason']}, {salvaged['messages_recovered']} messages readable"
    return {"path": str(path), "storage": bag.storage, "messages": bag.messages, "topics": topics,
            "unknown_types": bag.unknown_types, "streams_found": found, "streams_lacking": lacking,
            "notes": notes, "salvaged": salvaged, "sentence": sentence}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.io.ros2_bag",
                                 description="list a ROS 2 bag's topics and the canonical streams it has or lacks")
    ap.add_argument("paths", nargs="+", help="bag folders (with metadata.yaml) or .mcap/.db3 files")
    args = ap.parse_args(argv)
    rc = 0
    for p in args.paths:
        try:
            print(bag_summary(p)["sentence"])
        except (ReaderError, FileNotFoundError) as e:
            print(f"ros2_bag: {e}", file=sys.stderr)
            rc = 2
    return rc


if __name__ == "__main__":
    raise SystemExit(main())
