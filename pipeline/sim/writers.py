"""Writers of the raw files a real campaign brings: zstd MCAP with JSON-schema channels, and test-stand CSV.

Both are byte-deterministic: the MCAP header names a fixed library string (no version, no wall clock),
messages are written in (log_time, channel order, sequence) order, JSON payloads come from ``orjson``
(shortest round-trip float repr, fixed key order), and CSV floats are rounded to a fixed number of decimals.
"""
from __future__ import annotations

import io
import struct
from importlib.metadata import version
from itertools import repeat
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import orjson
import pandas as pd
from mcap.opcode import Opcode
from mcap.writer import CompressionType, IndexType, Writer

from .. import atomicio

MCAP_LIBRARY = "haarn-sim"        # fixed: the default embeds the mcap package version
MCAP_CHUNK_BYTES = 1 << 20
_MCAP_VERSION = version("mcap")


@dataclass
class Channel:
    """One MCAP channel: topic, JSON schema, and its messages as columns (one row per message).

    ``fields`` maps a payload field name to ``(array, unit, decimals)``; ``decimals`` None keeps integers.
    """

    topic: str
    schema_name: str
    fields: dict[str, tuple[np.ndarray, str, int | None]]
    log_time_ns: np.ndarray
    publish_time_ns: np.ndarray
    description: str = ""

    def __post_init__(self) -> None:
        n = len(self.log_time_ns)
        if len(self.publish_time_ns) != n:
            raise ValueError(f"{self.topic}: log_time and publish_time lengths differ")
        for name, (arr, _unit, _dec) in self.fields.items():
            if len(arr) != n:
                raise ValueError(f"{self.topic}: field {name!r} has {len(arr)} values for {n} messages")
        if n and np.any(np.diff(self.log_time_ns) < 0):
            raise ValueError(f"{self.topic}: log_time goes backwards (a recorder logs in arrival order)")

    @property
    def n(self) -> int:
        return len(self.log_time_ns)

    def json_schema(self) -> bytes:
        props = {}
        for name, (arr, unit, dec) in self.fields.items():
            kind = "integer" if dec is None else "number"
            props[name] = {"type": kind, "description": unit}
        schema = {"$schema": "http://json-schema.org/draft-07/schema#", "title": self.schema_name,
                  "description": self.description, "type": "object", "properties": props,
                  "required": list(self.fields)}
        return orjson.dumps(schema)

    def payloads(self) -> list[bytes]:
        """One JSON object per message, fields in order: the bytes of ``orjson.dumps(dict(zip(names, row)))``
        per row, built from one ``orjson.dumps`` per column (a number's text does not depend on where it
        sits) and joined per row."""
        names = list(self.fields)
        cols = []
        for name in names:
            arr, _unit, dec = self.fields[name]
            if dec is None:
                vals = np.asarray(arr).astype(np.int64).tolist()
            else:
                vals = np.round(np.asarray(arr, dtype=np.float64), dec)
                if not np.all(np.isfinite(vals)):
                    raise ValueError(f"{self.topic}: field {name!r} has non-finite values")
                vals = vals.tolist()
            cols.append(orjson.dumps(vals)[1:-1].split(b",") if vals else [])
        if not names:
            return [b"{}"] * self.n
        keys = [(b"{" if i == 0 else b",") + orjson.dumps(name) + b":" for i, name in enumerate(names)]
        parts = []
        for key, col in zip(keys, cols):
            parts += [repeat(key), col]
        parts.append(repeat(b"}"))
        return list(map(b"".join, zip(*parts)))


def mcap_bytes(channels: list[Channel], metadata: dict[str, str] | None = None, batched: bool = True) -> bytes:
    """Serialise channels into one chunked, zstd-compressed MCAP file, messages in log_time order.

    ``batched`` frames the messages in numpy (the same bytes as the library's ``add_message`` loop, which
    ``batched=False`` runs)."""
    buf = io.BytesIO()
    writer = Writer(buf, chunk_size=MCAP_CHUNK_BYTES, compression=CompressionType.ZSTD)
    writer.start(profile="", library=MCAP_LIBRARY)
    ids = []
    schema_ids: dict[tuple[str, bytes], int] = {}
    for ch in channels:
        key = (ch.schema_name, ch.json_schema())
        if key not in schema_ids:
            schema_ids[key] = writer.register_schema(name=ch.schema_name, encoding="jsonschema", data=key[1])
        ids.append(writer.register_channel(topic=ch.topic, message_encoding="json", schema_id=schema_ids[key]))
    if metadata:
        writer.add_metadata("haarn", {str(k): str(v) for k, v in metadata.items()})
    log = np.concatenate([ch.log_time_ns for ch in channels]).astype(np.int64)
    pub = np.concatenate([ch.publish_time_ns for ch in channels]).astype(np.int64)
    which = np.concatenate([np.full(ch.n, i, dtype=np.int64) for i, ch in enumerate(channels)])
    seq = np.concatenate([np.arange(ch.n, dtype=np.int64) for ch in channels])
    payloads: list[bytes] = []
    for ch in channels:
        payloads.extend(ch.payloads())
    order = np.lexsort((seq, which, log))          # log_time, then channel, then sequence
    cid = np.asarray(ids, dtype=np.int64)[which[order]]
    if batched and _batched_writer_supported(writer):
        _add_messages_batched(writer, cid, log[order], pub[order], seq[order], [payloads[k] for k in order.tolist()])
    else:       # another mcap version: the library's own message loop (same bytes, ~20x slower)
        for k in order.tolist():
            writer.add_message(channel_id=ids[which[k]], log_time=int(log[k]), data=payloads[k],
                               publish_time=int(pub[k]), sequence=int(seq[k]))
    writer.finish()
    return buf.getvalue()


# ------------------------------------------------------------------ batched message records (same bytes)
# ``Writer.add_message`` costs ~80 us of Python per message (record framing, the chunk's message index, the
# statistics); a flight has ~150,000 messages. The batched path frames every message record with numpy,
# cuts the chunks where the library would (a chunk closes after the first message that takes its size over
# ``chunk_size``), and hands each chunk to the writer's own chunk finalizer (compression, chunk record,
# chunk index, message indexes). It reaches into the writer's private state, so it runs only for the mcap
# version whose ``Writer`` it was checked against (tests/test_sim_writers.py compares the bytes with the
# library loop); any other version takes the loop.
_MSG_HEADER = np.dtype([("op", "u1"), ("len", "<u8"), ("channel", "<u2"), ("seq", "<u4"), ("log", "<u8"),
                        ("pub", "<u8")])


def _batched_writer_supported(writer: Writer) -> bool:
    return (_MCAP_VERSION == "1.6.0" and hasattr(writer, "_Writer__finalize_chunk")
            and getattr(writer, "_Writer__chunk_builder", None) is not None
            and (writer._Writer__index_types & IndexType.MESSAGE))


class _MessageIndexBlock:
    """A chunk's message index of one channel, serialised in one piece (the bytes of ``MessageIndex.write``)."""

    def __init__(self, channel_id: int, log: np.ndarray, offset: np.ndarray):
        self.channel_id = channel_id
        self.pairs = np.stack([log, offset], axis=1).astype("<u8")

    def write(self, stream) -> None:
        body = self.pairs.tobytes()
        stream.write(struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 6 + len(body), self.channel_id, len(body)))
        stream.write(body)


def _message_records(cid, log, pub, seq, data: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """Every message record (opcode, length, channel, sequence, log, publish, payload) back to back, and the
    start offset of each record (plus the end)."""
    n = len(data)
    plen = np.fromiter(map(len, data), dtype=np.int64, count=n)
    hsz = _MSG_HEADER.itemsize
    starts = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(plen + hsz, out=starts[1:])
    head = np.empty(n, dtype=_MSG_HEADER)
    head["op"] = Opcode.MESSAGE
    head["len"] = plen + (hsz - 9)
    head["channel"], head["seq"], head["log"], head["pub"] = cid, seq, log, pub
    out = np.empty(int(starts[-1]), dtype=np.uint8)
    is_head = np.zeros(len(out), dtype=bool)
    pos = (starts[:-1, None] + np.arange(hsz)).ravel()
    is_head[pos] = True
    out[pos] = head.view(np.uint8)
    out[~is_head] = np.frombuffer(b"".join(data), dtype=np.uint8)
    return out, starts


def _add_messages_batched(writer: Writer, cid, log, pub, seq, data: list[bytes]) -> None:
    """What ``writer.add_message`` does for each message in turn, in chunk-sized batches."""
    n = len(data)
    if n == 0:
        return
    records, starts = _message_records(cid, log, pub, seq, data)
    stats, builder = writer._Writer__statistics, writer._Writer__chunk_builder
    first = stats.message_count == 0
    stats.message_start_time = int(log.min()) if first else min(stats.message_start_time, int(log.min()))
    stats.message_end_time = max(stats.message_end_time, int(log.max()))
    uniq, first_at, counts = np.unique(cid, return_index=True, return_counts=True)
    for k in np.argsort(first_at, kind="stable"):          # the counts' dict keeps first-seen channel order
        stats.channel_message_counts[int(uniq[k])] += int(counts[k])
    stats.message_count += n
    i = 0
    while i < n:
        base = builder.count                     # the schemas and channels open the first chunk
        j = int(np.searchsorted(starts, starts[i] + writer._Writer__chunk_size - base, side="right"))
        j = min(max(j, i + 1), n)                # messages i..j-1 go into this chunk
        builder.record_writer.write(records[starts[i]:starts[j]].data)
        lo, cc = log[i:j], cid[i:j]
        at = base + starts[i:j] - starts[i]
        builder.message_start_time = int(lo.min()) if builder.num_messages == 0 else min(
            builder.message_start_time, int(lo.min()))
        builder.message_end_time = max(builder.message_end_time, int(lo.max()))
        ch_u, ch_first = np.unique(cc, return_index=True)
        for c in ch_u[np.argsort(ch_first, kind="stable")]:
            mask = cc == c
            builder.message_indices[int(c)] = _MessageIndexBlock(int(c), lo[mask], at[mask])
        builder.num_messages += j - i
        if builder.count > writer._Writer__chunk_size:
            writer._Writer__finalize_chunk()
        i = j


def write_mcap(path: Path, channels: list[Channel], metadata: dict[str, str] | None = None) -> int:
    """Write an MCAP file atomically; returns the number of messages."""
    atomicio.write_bytes(path, mcap_bytes(channels, metadata))
    return sum(ch.n for ch in channels)


# --------------------------------------------------------------------------------------- test-stand CSV
#: RCbenchmark-like column headers (name and unit), in file order, with the decimals written.
STAND_COLUMNS: list[tuple[str, str, int]] = [
    ("Time (s)", "time_s", 3),
    ("ESC signal (µs)", "esc_us", 0),
    ("Thrust (N)", "thrust", 1),
    ("Torque (N·m)", "torque", 3),
    ("Voltage (V)", "voltage", 2),
    ("Current (A)", "current", 2),
    ("Motor Electrical Speed (RPM)", "rpm", 0),
    ("Pitch (deg)", "pitch", 2),
    ("Chamber Pressure (kPa)", "pressure_kpa", 3),
    ("Chamber Temperature (°C)", "chamber_temp", 2),
    ("Relative Humidity (%)", "rh", 1),
    ("Motor Temperature (°C)", "motor_temp", 2),
]


def stand_csv_text(columns: dict[str, np.ndarray]) -> str:
    """Render a test-stand export: UTF-8, ``,`` separator, ``\\n`` line ends, units in the headers."""
    missing = [key for _h, key, _d in STAND_COLUMNS if key not in columns]
    if missing:
        raise ValueError(f"stand CSV: missing columns {missing}")
    data = {}
    for header, key, dec in STAND_COLUMNS:
        vals = np.round(np.asarray(columns[key], dtype=np.float64), dec)
        data[header] = vals.astype(np.int64) if dec == 0 else vals
    return pd.DataFrame(data).to_csv(index=False, lineterminator="\n")


def write_stand_csv(path: Path, columns: dict[str, np.ndarray]) -> int:
    """Write a test-stand CSV atomically; returns the number of rows."""
    text = stand_csv_text(columns)
    atomicio.write_text(path, text)
    return len(next(iter(columns.values())))
