"""Write small ArduPilot DataFlash ``.BIN`` logs byte by byte (the layout pymavlink's DFReader reads).

A log is a sequence of messages ``0xA3 0x95 <id> <payload>``; ``FMT`` (id 128) messages declare each type's
name, struct format and column names. Used to test the readers on layouts whose real logs carry no stated
licence (ArduCopter 3.x ``TimeMS``/``CURR``) and on damage (a cut last record).
"""
from __future__ import annotations

import struct

HEAD = b"\xa3\x95"
STRUCT = {"B": "B", "b": "b", "H": "H", "h": "h", "I": "I", "i": "i", "Q": "Q", "q": "q", "f": "f",
          "c": "h", "C": "H", "e": "i", "E": "I", "L": "i", "M": "B", "n": "4s", "N": "16s", "Z": "64s"}
SCALE = {"c": 100.0, "C": 100.0, "e": 100.0, "E": 100.0, "L": 1e7}


def fmt_message(msg_id: int, name: str, fmt: str, columns: str) -> bytes:
    length = 3 + struct.calcsize("<" + "".join(STRUCT[c] for c in fmt))
    return HEAD + bytes([0x80]) + struct.pack("<BB4s16s64s", msg_id, length, name.encode(), fmt.encode(),
                                              columns.encode())


def data_message(msg_id: int, fmt: str, values) -> bytes:
    packed = []
    for c, v in zip(fmt, values):
        packed.append(int(round(v * SCALE[c])) if c in SCALE else (int(v) if STRUCT[c] not in ("f",) else float(v)))
    return HEAD + bytes([msg_id]) + struct.pack("<" + "".join(STRUCT[c] for c in fmt), *packed)


def write_log(types: dict[str, tuple[int, str, str]], rows: list[tuple[str, tuple]]) -> bytes:
    """``types``: name -> (id, format, columns); ``rows``: (name, values) in log order. Returns the bytes."""
    out = [fmt_message(i, n, f, c) for n, (i, f, c) in types.items()]
    for name, values in rows:
        i, f, _ = types[name]
        out.append(data_message(i, f, values))
    return b"".join(out)


# ArduCopter 3.1-like layout: TimeMS (ms since boot), CURR with Volt in cV, GPS TimeMS = time of week, T = boot ms.
COPTER_31 = {
    "BARO": (130, "Ifff", "TimeMS,Alt,Press,Temp"),
    "GPS": (131, "BIHBcLLeeEefI", "Status,TimeMS,Week,NSats,HDop,Lat,Lng,RelAlt,Alt,Spd,GCrs,VZ,T"),
    "CURR": (132, "Ihhh", "TimeMS,Volt,Curr,Vcc"),
}


def copter31_log(n: int = 200, volt_cv: bool = True, current_zero: bool = True) -> bytes:
    """``n`` BARO at 10 Hz, GPS at 5 Hz, CURR at 10 Hz; CURR.Curr all zero (no power module current)."""
    rows = []
    for k in range(n):
        t_ms = 60_000 + 100 * k
        rows.append(("BARO", (t_ms, 1.0 + 0.01 * k, 95_000.0 - 0.1 * k, 24.0)))
        rows.append(("CURR", (t_ms, 1150 if volt_cv else 0, 0 if current_zero else 500, 500)))
        if k % 2 == 0:
            rows.append(("GPS", (3, 400_000_000 + 100 * k, 1818, 9, 1.2, 42.85, -2.69, 1.0, 540.0 + 0.01 * k,
                                 0.0, 0.0, 0.0, t_ms)))
    return write_log(COPTER_31, rows)
