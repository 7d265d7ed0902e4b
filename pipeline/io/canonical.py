"""What every reader returns: canonical stream frames plus an account of what was read and lost.

A reader maps one source file onto the canonical streams its manifest names. :func:`assemble` turns
raw per-stream arrays into the canonical frame: ``t_ns``, ``t_sensor_ns`` (int64 ns), ``session``, then
every canonical column of the stream (float64; ``motor`` int64; ``fix``/``sats`` nullable Int64), unmapped
columns null, rows stably sorted by ``t_ns`` (ties keep file order, so per-motor rows stay in order).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from schemas.streams import STREAM_COLUMNS, column_dtype

from . import units
from .manifest import FieldSpec


class ReaderError(RuntimeError):
    """A file cannot be read at all (it is quarantined with this message as its reason)."""


class ManifestFieldError(ReaderError):
    """The manifest names a field the file's source does not have and that cannot be optional (a misspelling,
    e.g. ``sensor_time: timestamp_smaple``): an error of the manifest, raised for the whole campaign."""


@dataclass
class StreamRead:
    """One stream read from one file."""

    frame: pd.DataFrame
    rows_in: int                               # canonical rows produced by the source, before removal
    removed: dict[str, int] = field(default_factory=dict)
    unmapped_columns: list[str] = field(default_factory=list)   # canonical columns with no source
    missing_fields: dict[str, str] = field(default_factory=dict)  # column -> source field absent in file
    nan_counts: dict[str, int] = field(default_factory=dict)     # nulls per column (kept)
    sentinels: dict[str, int] = field(default_factory=dict)      # sentinel values turned into nulls
    duplicate_t: int = 0                       # rows whose (motor, t_ns) repeats the previous row's
    backwards_t: int = 0                       # rows whose t_ns is below the previous row's, file order
    units: dict[str, str] = field(default_factory=dict)          # column -> source unit converted from
    nonfinite: dict[str, int] = field(default_factory=dict)      # +-inf cells stored null (bad values)
    signs: dict[str, dict] = field(default_factory=dict)          # stand: sign decided for this session


@dataclass
class FileRead:
    """Everything one reader got out of one file."""

    path: str
    format: str
    session: str
    streams: dict[str, StreamRead] = field(default_factory=dict)
    missing_streams: dict[str, str] = field(default_factory=dict)  # stream -> why (sentence)
    salvaged: dict[str, Any] | None = None
    ignored_sources: dict[str, int] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)


def time_order_counts(t_ns: np.ndarray, group: np.ndarray | None = None) -> tuple[int, int]:
    """(duplicates, backwards steps) of ``t_ns`` in file order, within each ``group`` (e.g. motor)."""
    if len(t_ns) < 2:
        return 0, 0
    if group is None:
        d = np.diff(t_ns)
        return int((d == 0).sum()), int((d < 0).sum())
    dup = back = 0
    for g in np.unique(group):
        dd, bb = time_order_counts(t_ns[group == g])
        dup += dd
        back += bb
    return dup, back


def convert_field(values: Any, spec: FieldSpec, unit: str | None, read: StreamRead) -> np.ndarray:
    """Source values -> canonical unit, sentinel values -> NaN (counted in ``read.sentinels``)."""
    arr = np.asarray(values, dtype=np.float64)
    if spec.invalid:
        bad = np.isin(arr, np.asarray(spec.invalid, dtype=np.float64))
        if bad.any():
            read.sentinels[spec.column] = read.sentinels.get(spec.column, 0) + int(bad.sum())
            arr = np.where(bad, np.nan, arr)
    unit = unit or units.canonical_unit(spec.column)
    read.units[spec.column] = unit
    return units.convert(arr, unit, spec.column)


def assemble(stream: str, session: str, t_ns: np.ndarray, t_sensor_ns: np.ndarray,
             columns: dict[str, np.ndarray], read: StreamRead) -> pd.DataFrame:
    """Build the canonical frame of ``stream`` (stable-sorted by ``t_ns``) and fill ``read``'s counts."""
    n = len(t_ns)
    t_ns = np.asarray(t_ns, dtype=np.int64)
    t_sensor_ns = np.asarray(t_sensor_ns, dtype=np.int64)
    data: dict[str, Any] = {"t_ns": t_ns, "t_sensor_ns": t_sensor_ns,
                            "session": np.full(n, session, dtype=object)}
    for col in STREAM_COLUMNS[stream]:
        dtype = column_dtype(col)
        if col in columns:
            vals = np.asarray(columns[col], dtype=np.float64)
        else:
            if col == "motor":
                vals = np.zeros(n)
            else:
                vals = np.full(n, np.nan)
                if col not in read.unmapped_columns:
                    read.unmapped_columns.append(col)
        inf = np.isinf(vals)
        if inf.any():   # an infinite cell is a bad value: stored null and counted, never a traceback
            read.nonfinite[col] = read.nonfinite.get(col, 0) + int(inf.sum())
            vals = np.where(inf, np.nan, vals)
        nan = int(np.isnan(vals).sum())
        if nan and col in columns:
            read.nan_counts[col] = read.nan_counts.get(col, 0) + nan
        if dtype == "int64":
            data[col] = np.nan_to_num(vals, nan=-1).astype(np.int64)
        elif dtype == "Int64":
            ok = ~np.isnan(vals)
            data[col] = pd.array(np.where(ok, np.round(np.where(ok, vals, 0)), 0).astype(np.int64),
                                 dtype="Int64")
            data[col][~ok] = pd.NA
        else:
            data[col] = vals
    df = pd.DataFrame(data)
    df["session"] = df["session"].astype(str)
    motor = df["motor"].to_numpy() if "motor" in df else None
    read.duplicate_t, read.backwards_t = time_order_counts(t_ns, motor)
    order = np.argsort(t_ns, kind="stable")
    df = df.iloc[order].reset_index(drop=True)
    return df
