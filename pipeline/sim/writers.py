"""Writers of the raw files a real campaign brings: zstd MCAP with JSON-schema channels, and test-stand CSV.

Both are byte-deterministic: the MCAP header names a fixed library string (no version, no wall clock),
messages are written in (log_time, channel order, sequence) order, JSON payloads come from ``orjson``
(shortest round-trip float repr, fixed key order), and CSV floats are rounded to a fixed number of decimals.
"""
from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import orjson
import pandas as pd
from mcap.writer import CompressionType, Writer

from .. import atomicio

MCAP_LIBRARY = "haarn-sim"        # fixed: the default embeds the mcap package version
MCAP_CHUNK_BYTES = 1 << 20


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
        names = list(self.fields)
        cols = []
        for name in names:
            arr, _unit, dec = self.fields[name]
            if dec is None:
                cols.append(np.asarray(arr).astype(np.int64).tolist())
            else:
                vals = np.round(np.asarray(arr, dtype=np.float64), dec)
                if not np.all(np.isfinite(vals)):
                    raise ValueError(f"{self.topic}: field {name!r} has non-finite values")
                cols.append(vals.tolist())
        dumps = orjson.dumps
        return [dumps(dict(zip(names, row))) for row in zip(*cols)]


def mcap_bytes(channels: list[Channel], metadata: dict[str, str] | None = None) -> bytes:
    """Serialise channels into one chunked, zstd-compressed MCAP file, messages in log_time order."""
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
    for k in order.tolist():
        writer.add_message(channel_id=ids[which[k]], log_time=int(log[k]), data=payloads[k],
                           publish_time=int(pub[k]), sequence=int(seq[k]))
    writer.finish()
    return buf.getvalue()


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
