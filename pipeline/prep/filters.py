"""Quality filters of the prepare stage, each counting what it removes in a :class:`~pipeline.ledger.Ledger`.

Per stream, before resampling (rows = messages):

* missing timestamp — ``t_ns`` is NA;
* duplicate timestamp — a message whose stamp repeats an earlier one of the same channel (session, motor):
  the sender stamp ``t_sensor_ns`` identifies a sample (a re-sent message keeps it), else ``t_ns``;
* backwards timestamp — within a channel, the messages not on the longest non-decreasing subsequence of
  ``t_ns`` in file order: the fewest removals that leave the FC stamps monotone (a single corrupt stamp costs
  one row, not every row after it);
* NaN values — a message with no finite value at all (single NaN cells stay; the resampler skips them);
* physical range — a value outside ``filters.ranges`` (``[lo, hi]`` per column, ``stream.column`` overrides).

Per 20 Hz tick, after resampling (rows = ticks):

* SOC — the paper kept battery state of charge at 70 ± 5 % in all flights and filtered the samples outside
  (§4). The prepare stage only *marks* them (``soc_ok``): the EKF runs on the whole flight, since the filter's
  baro-bias estimate needs every GPS fix there is and the battery's state does not change the altitude.
  The fuse stage then removes the ticks with ``|soc_pct - soc_center_pct| > soc_halfwidth_pct`` (its ledger,
  reason ``soc_out_of_range``); ticks without a SOC value (battery gap) are kept and stay marked by
  ``gap_battery``; a campaign without a battery stream records "not applicable".
* GPS gate — fix type ≥ ``gps_min_fix`` and HDOP < ``hdop_max`` (the paper accepted HDOP < 2.0): it removes no
  row; it sets ``gps_ok`` so the EKF skips the GPS measurement of that tick.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from numba import njit

from ..ledger import Ledger
from ..config import reject_unknown_keys

DEFAULT_RANGES: dict[str, list[float]] = {
    "pressure_pa": [20_000.0, 110_000.0], "temp_c": [-60.0, 150.0], "rh_pct": [0.0, 100.0],
    "alt_m": [-500.0, 9_000.0], "hdop": [0.0, 100.0], "fix": [0.0, 8.0], "sats": [0.0, 64.0],
    "omega_rpm": [0.0, 30_000.0], "esc_input_current_a": [-100.0, 500.0],
    "battery_current_a": [-100.0, 500.0], "voltage_v": [0.0, 120.0],
    "soc_pct": [0.0, 100.0], "pitch_deg": [-45.0, 60.0], "thrust_n": [-100.0, 5_000.0],
    "torque_nm": [-50.0, 500.0], "ambient.temp_c": [-60.0, 70.0], "duty": [0.0, 1.0],
}
KEY_COLUMNS = {"t_ns", "t_sensor_ns", "t_log_ns", "session", "motor", "clock_outlier"}


class FilterError(ValueError):
    """Bad filter configuration or input."""


@dataclass(frozen=True)
class FilterParams:
    soc_center_pct: float = 70.0
    soc_halfwidth_pct: float = 5.0
    hdop_max: float = 2.0
    gps_min_fix: int = 3
    ranges: dict = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> "FilterParams":
        d = dict(d or {})
        reject_unknown_keys(d, cls, "params.yaml filters", FilterError)
        for key in d.get("ranges") or {}:
            if key.split(".")[-1] == "current_a":
                raise FilterError(f"params.yaml filters.ranges.{key}: 'current_a' was renamed; use "
                                  f"'esc_input_current_a' (ESC, stand) or 'battery_current_a' (battery)")
        return cls(**d)

    def range_for(self, stream: str, column: str) -> tuple[float, float] | None:
        table = {**DEFAULT_RANGES, **(self.ranges or {})}
        r = table.get(f"{stream}.{column}", table.get(column))
        if r is None:
            return None
        if len(r) != 2 or r[0] > r[1]:
            raise FilterError(f"params.yaml filters.ranges: {stream}.{column} must be [lo, hi], got {r}")
        return float(r[0]), float(r[1])


@njit(cache=True)
def _lnds_mask(t):
    """Mask of one longest non-decreasing subsequence of ``t`` (patience sorting, O(n log n))."""
    n = len(t)
    tails = np.empty(n, dtype=np.int64)       # index of the smallest tail of each length
    prev = np.full(n, -1, dtype=np.int64)
    length = 0
    for i in range(n):
        lo, hi = 0, length
        while lo < hi:                         # first tail with value > t[i]
            mid = (lo + hi) // 2
            if t[tails[mid]] <= t[i]:
                lo = mid + 1
            else:
                hi = mid
        if lo > 0:
            prev[i] = tails[lo - 1]
        tails[lo] = i
        if lo == length:
            length += 1
    keep = np.zeros(n, dtype=np.bool_)
    k = tails[length - 1] if length else -1
    while k >= 0:
        keep[k] = True
        k = prev[k]
    return keep


def monotone_mask(t: np.ndarray) -> np.ndarray:
    t = np.asarray(t, dtype=np.int64)
    if len(t) == 0 or np.all(np.diff(t) >= 0):
        return np.ones(len(t), dtype=bool)
    return _lnds_mask(t)


def _groups(df: pd.DataFrame) -> list[np.ndarray]:
    keys = [k for k in ("session", "motor") if k in df.columns]
    if not keys or len(df) == 0:
        return [np.arange(len(df))]
    return [np.sort(ix) for ix in df.groupby(keys, sort=True, dropna=False).indices.values()]


def timestamp_filter(df: pd.DataFrame, stream: str, ledger: Ledger) -> pd.DataFrame:
    """Remove missing, duplicate and backwards timestamps per channel (file order); counts in ``ledger``."""
    df = df.reset_index(drop=True)
    missing = df["t_ns"].isna().to_numpy()
    ledger.remove("missing_timestamp", int(missing.sum()))
    df = df[~missing].reset_index(drop=True)
    df["t_ns"] = df["t_ns"].astype(np.int64)
    has_sensor = "t_sensor_ns" in df.columns and not df["t_sensor_ns"].isna().all() and \
        not np.array_equal(df["t_sensor_ns"].fillna(-1).to_numpy(np.int64), df["t_ns"].to_numpy(np.int64))
    stamp = df["t_sensor_ns"] if has_sensor else df["t_ns"]
    keep = np.ones(len(df), dtype=bool)
    n_dup = n_back = 0
    t_all = df["t_ns"].to_numpy(np.int64)
    for ix in _groups(df):
        dup = pd.Series(stamp.to_numpy()[ix]).duplicated(keep="first").to_numpy()
        n_dup += int(dup.sum())
        rest = ix[~dup]
        mono = monotone_mask(t_all[rest])
        n_back += int((~mono).sum())
        keep[ix[dup]] = False
        keep[rest[~mono]] = False
    ledger.remove("duplicate_timestamp", n_dup)
    ledger.remove("backwards_timestamp", n_back)
    return df[keep].reset_index(drop=True)


def value_filter(df: pd.DataFrame, stream: str, p: FilterParams, ledger: Ledger) -> pd.DataFrame:
    """Remove messages without any finite value and messages with a value outside its physical range."""
    df = df.reset_index(drop=True)
    cols = [c for c in df.columns if c not in KEY_COLUMNS]
    if not cols:
        ledger.remove("nan_values", 0)
        return df
    vals = df[cols].apply(pd.to_numeric, errors="coerce").to_numpy(dtype=np.float64)
    finite = np.isfinite(vals)
    no_value = ~finite.any(axis=1)
    ledger.remove("nan_values", int(no_value.sum()))
    keep = ~no_value
    for j, c in enumerate(cols):
        r = p.range_for(stream, c)
        if r is None:
            continue
        bad = keep & finite[:, j] & ((vals[:, j] < r[0]) | (vals[:, j] > r[1]))
        ledger.remove(f"out_of_range:{c}", int(bad.sum()))
        keep &= ~bad
    return df[keep].reset_index(drop=True)


def gps_gate(frame: pd.DataFrame, p: FilterParams) -> tuple[pd.DataFrame, dict[str, int]]:
    """Set ``gps_ok``: finite altitude, fix ≥ gps_min_fix, HDOP < hdop_max. Removes no row."""
    out = frame.copy()
    n = len(out)
    if "gps_alt_m" not in out.columns or out["gps_alt_m"].isna().all():
        out["gps_ok"] = np.zeros(n, dtype=bool)
        return out, {"applicable": False, "gps_ok": 0, "no_gps_value": n, "fix_rejected": 0, "hdop_rejected": 0}
    alt = out["gps_alt_m"].to_numpy(dtype=float)
    fix = out["fix"].to_numpy(dtype=float) if "fix" in out.columns else np.full(n, np.nan)
    hdop = out["hdop"].to_numpy(dtype=float) if "hdop" in out.columns else np.full(n, np.nan)
    have = np.isfinite(alt)
    fix_ok = np.isfinite(fix) & (fix >= p.gps_min_fix)
    hdop_ok = np.isfinite(hdop) & (hdop < p.hdop_max)
    ok = have & fix_ok & hdop_ok
    out["gps_ok"] = ok
    return out, {"applicable": True, "gps_ok": int(ok.sum()), "no_gps_value": int((~have).sum()),
                 "fix_rejected": int((have & ~fix_ok).sum()),
                 "hdop_rejected": int((have & fix_ok & ~hdop_ok).sum())}


def soc_outside_window(frame: pd.DataFrame, p: FilterParams) -> np.ndarray:
    """Ticks whose SOC is known and lies outside soc_center ± soc_halfwidth."""
    if "soc_pct" not in frame.columns:
        return np.zeros(len(frame), dtype=bool)
    soc = frame["soc_pct"].to_numpy(dtype=float)
    return np.isfinite(soc) & (np.abs(soc - p.soc_center_pct) > p.soc_halfwidth_pct)


def mark_soc_window(frame: pd.DataFrame, p: FilterParams) -> pd.DataFrame:
    """Add ``soc_ok`` (False where the SOC is known and outside the window); removes nothing."""
    out = frame.copy()
    out["soc_ok"] = ~soc_outside_window(frame, p)
    return out


def soc_filter(frame: pd.DataFrame, p: FilterParams, ledger: Ledger, battery_present: bool = True,
               ) -> pd.DataFrame:
    """Remove ticks whose SOC lies outside soc_center ± soc_halfwidth (see module docstring)."""
    if not battery_present or "soc_pct" not in frame.columns or not np.isfinite(
            frame["soc_pct"].to_numpy(dtype=float)).any():
        ledger.note("soc filter: not applicable (no battery stream)")
        ledger.remove("soc_out_of_range", 0)
        return frame
    bad = soc_outside_window(frame, p)
    ledger.remove("soc_out_of_range", int(bad.sum()))
    return frame[~bad].reset_index(drop=True)
