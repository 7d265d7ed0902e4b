"""Propulsion test-stand CSV (RCbenchmark / Tyto exports, and the simulator's chamber CSV).

Real exports vary (see ../shared/reference/formats.md); this reader:

- detects the encoding: a BOM (UTF-8, UTF-16) wins; else strict UTF-8; else cp1252/Latin-1 (so a Latin-1
  ``µ`` byte decodes as ``µ``; a UTF-8 ``µ`` mis-decoded elsewhere as ``Âµ`` is repaired by units.py);
- normalises CR-only and CRLF line endings;
- sniffs the separator from the header (``,`` ``;`` or tab); with ``;`` a decimal comma is accepted;
- parses every header ``Name (unit)``; a manifest field names the header *without* its unit (case and
  spacing ignored) and the unit comes from the header; a unit in the manifest must agree with it;
- converts to canonical units and applies the manifest's sign conventions (``sign: {thrust_n: -1}``).

``t_ns = round(Time_s * 1e9)``; single clock, so ``t_sensor_ns = t_ns``. Trailing empty columns are dropped;
a column that is zero throughout is reported (a sensor that was absent). A row whose time is not a number
is removed (``unparseable_time``); an empty cell in a value column stays null (counted).
"""
from __future__ import annotations

import codecs
import csv
import io
import re
from pathlib import Path

import numpy as np

from .canonical import FileRead, ReaderError, StreamRead, assemble, convert_field
from .manifest import Manifest
from . import units

TIME_HEADER = "time"


class StandCsvError(ReaderError):
    """A CSV that cannot be mapped (wrong unit, no time column, no header)."""


def detect_encoding(raw: bytes) -> str:
    if raw.startswith(codecs.BOM_UTF8):
        return "utf-8-sig"
    if raw.startswith((codecs.BOM_UTF16_LE, codecs.BOM_UTF16_BE)):
        return "utf-16"
    try:
        raw.decode("utf-8")
        return "utf-8"
    except UnicodeDecodeError:
        pass
    try:
        raw.decode("cp1252")
        return "cp1252"
    except UnicodeDecodeError:
        return "latin-1"


def decode_text(raw: bytes) -> tuple[str, str, str]:
    """(text with '\\n' line ends, encoding, line ending name)."""
    enc = detect_encoding(raw)
    text = raw.decode(enc)
    if "\r\n" in text:
        eol = "CRLF" if text.count("\r\n") >= text.count("\r") else "mixed"
    elif "\r" in text:
        eol = "CR"
    else:
        eol = "LF"
    text = text.replace("\r\n", "\n").replace("\r", "\n")
    return text, enc, eol


def sniff_separator(header_line: str) -> str:
    counts = {sep: header_line.count(sep) for sep in (",", ";", "\t")}
    return max(counts, key=lambda s: (counts[s], s == ","))


def _key(name: str) -> str:
    return re.sub(r"\s+", " ", name.strip().lower())


def parse_table(text: str, sep: str, path: Path) -> tuple[list[tuple[str, str | None]], list[list[str]]]:
    rows = list(csv.reader(io.StringIO(text), delimiter=sep))
    rows = [r for r in rows if any(c.strip() for c in r)]
    if not rows:
        raise StandCsvError(f"{path}: empty file (no header line)")
    header = rows[0]
    while header and not header[-1].strip():
        header = header[:-1]   # trailing separator: an empty column
    heads = [units.split_header(h) for h in header]
    body = [r[:len(header)] + [""] * (len(header) - len(r)) for r in rows[1:]]
    return heads, body


def _to_float(cells: list[str], decimal_comma: bool) -> np.ndarray:
    if not decimal_comma:
        try:  # fast path: every cell a number
            return np.array(cells, dtype=np.float64)
        except ValueError:
            pass
    out = np.full(len(cells), np.nan)
    for i, c in enumerate(cells):
        c = c.strip()
        if not c:
            continue
        if decimal_comma:
            c = c.replace(",", ".")
        try:
            out[i] = float(c)
        except ValueError:
            pass
    return out


# Columns where zero throughout means "no sensor" (RPM 0 while the thrust is 9 N: no RPM probe).
ZERO_MEANS_ABSENT = {"omega_rpm", "torque_nm", "thrust_n", "voltage_v", "esc_input_current_a"}
SIGNED = ("thrust_n", "torque_nm")


def _session_sign(vals: np.ndarray, col: str, declared: float | None, read: StreamRead) -> np.ndarray:
    """Decide the sign of ``col`` for this session (one file) and apply it; count rows that disagree.

    The manifest's ``sign.<col>`` wins when given; otherwise the sign of the median of the non-zero values
    decides (a stand that logs thrust negative). Rows whose sign then disagrees with the session's (a
    negative thrust in a positive session) are counted in ``read.signs`` and kept as they are, never flipped.
    """
    fin = np.isfinite(vals) & (vals != 0)
    if declared is not None:
        sign, by = float(declared), "manifest sign"
    else:
        sign = -1.0 if fin.any() and float(np.median(vals[fin])) < 0 else 1.0
        by = f"median of {int(fin.sum())} non-zero value(s)"
    out = vals * sign
    disagree = int((np.isfinite(out) & (out < 0)).sum())
    read.signs[col] = {"sign": int(sign), "decided_by": by, "rows_disagreeing": disagree}
    return out


def read_stand_csv(path: str | Path, manifest: Manifest) -> FileRead:
    path = Path(path)
    raw = path.read_bytes()
    text, enc, eol = decode_text(raw)
    first = text.split("\n", 1)[0]
    sep = sniff_separator(first)
    heads, body = parse_table(text, sep, path)
    out = FileRead(str(path), "stand_csv", path.stem)
    out.info.update({"encoding": enc, "line_ending": eol, "separator": sep, "rows": len(body),
                     "headers": [f"{n} ({u})" if u else n for n, u in heads]})
    index = {_key(n): i for i, (n, _u) in enumerate(heads)}
    if TIME_HEADER not in index:
        raise StandCsvError(f"{path}: no 'Time (s)' column (headers: {', '.join(out.info['headers'])})")
    columns_raw = list(zip(*body)) if body else [() for _ in heads]
    decimal_comma = sep == ";"
    ti = index[TIME_HEADER]
    t_unit = heads[ti][1] or "s"
    floats = [_to_float(list(col), decimal_comma) for col in columns_raw]
    t_s = floats[ti]
    try:
        t_scale = units.UNITS[units.normalize_unit(t_unit)].scale
    except units.UnitError as e:
        raise StandCsvError(f"{path}: column 'Time': {e}") from None
    good_t = ~np.isnan(t_s)
    zero_cols = [heads[i][0] for i, col in enumerate(floats) if i != ti and len(col) and np.all(col == 0)]
    if zero_cols:
        out.info["all_zero_columns"] = zero_cols
    for name, spec in manifest.streams_for("stand_csv").items():
        read = StreamRead(frame=None, rows_in=len(body))  # type: ignore[arg-type]
        if (~good_t).any():
            read.removed["unparseable_time"] = int((~good_t).sum())
        t_ns = np.round(t_s[good_t] * t_scale * 1e9).astype(np.int64)
        cols: dict[str, np.ndarray] = {}
        for col, fspec in spec.fields.items():
            fspec = fspec.pick(lambda name: _key(name) in index)
            if fspec.value is not None:
                cols[col] = np.full(len(t_ns), fspec.value)
                continue
            i = index.get(_key(fspec.field))
            if i is None:
                read.missing_fields[col] = fspec.field
                read.unmapped_columns.append(col)
                continue
            h_unit = heads[i][1]
            try:
                src_unit = units.normalize_unit(h_unit) if h_unit is not None else None
                if src_unit is not None and fspec.unit is not None and src_unit != fspec.unit:
                    raise units.UnitError(f"header unit {h_unit!r} disagrees with the manifest's unit "
                                          f"{fspec.unit!r}")
                unit = src_unit or fspec.unit
                if unit is None:
                    raise units.UnitError("no unit in the header and none in the manifest")
                units.conversion(unit, col)
            except units.UnitError as e:
                raise StandCsvError(f"{path}: column {heads[i][0]!r} (-> {col}): {e}") from None
            vals = floats[i][good_t]
            vals = convert_field(vals, fspec, unit, read)
            if col in ZERO_MEANS_ABSENT and len(vals) and np.all(vals[np.isfinite(vals)] == 0):
                out.info.setdefault("all_zero", {})[f"{name}.{col}"] = (
                    f"column {heads[i][0]!r} is 0 in all {len(vals)} rows: a sensor that was absent, stored null")
                read.unmapped_columns.append(col)
                continue
            if col in SIGNED:
                vals = _session_sign(vals, col, manifest.sign.get(col), read)
            else:
                vals = vals * manifest.sign.get(col, 1.0)
            cols[col] = vals
        read.frame = assemble(name, path.stem, t_ns, t_ns.copy(), cols, read)
        out.streams[name] = read
    return out
