"""Clock alignment: put every message on the flight computer's (FC) clock at its true sample instant.

Each message carries two stamps: ``t_sensor`` (the sender's clock, MCAP ``publish_time``) and ``t_log``
(the FC's reception time, MCAP ``log_time``, the ``t_ns`` of a canonical stream). With the sample's true
FC instant ``t``, a sender clock that is offset and drifts linearly, and a transport latency ``L ≥ 0``::

    t      = c + (1 + β) · (t_sensor - t_sensor,0)          (the clock model to estimate: c, β)
    t_log  = t + L,   L = L_0 + ℓ,  ℓ ≥ 0                     (L_0: the link's latency floor)

so ``y = t_log - t_sensor`` as a function of ``x = t_sensor - t_sensor,0`` is the line ``c' + β x`` plus a
non-negative noise ``ℓ`` (exponential jitter, rare large spikes), with ``c' = c - t_sensor,0 + L_0``. The line
is the *lower envelope* of the points (x, y). It is fitted as the linear programme

    minimise Σ_i (y_i - c' - β x_i)   subject to   y_i ≥ c' + β x_i  for every inlier i

(Moon, Skelly & Towsley, "Estimation and removal of clock skew from network delay measurements",
INFOCOM 1999). Its optimum is the edge of the lower convex hull of the points above the mean ``x̄``, so it
is solved exactly by a monotone-chain hull of the x-sorted points (O(n log n), no iterative solver; a
test checks it against ``scipy.optimize.linprog``). Positive outliers (latency spikes)
cannot move a lower envelope; negative ones (a corrupt stamp arriving "before it was sent") are removed
first: a trimmed least-squares line through block minima gives a robust reference and samples below it by
more than ``max(outlier_min_ms, outlier_mad_k·σ)`` are outliers. Messages with an implausible latency (above
``max_latency_ms``) are outliers too. An outlier keeps its FC stamp minus the stream's median latency.

The floor ``L_0`` is not identifiable from the stamps (it shifts every ``t`` by the same amount): it is
declared per stream (``align.latency_floor_ms``, e.g. from a link bench test or the campaign's notes) and
subtracted: ``t̂ = t_sensor + c' + β x - L_0``.

Clock jumps (a sender clock reset or step) show as a persistent step in the block minima of ``y``: the
step statistic ``D_j = median(e_{j+1..j+k}) - median(e_{j-k+1..j})`` of the detrended block minima
exceeds ``max(jump_min_ms, jump_mad_k·σ_Δ)``; the exact message is the one whose ``Δy`` is closest to the
step. The stream is split there and each segment gets its own line. Streams without a sender clock
(``t_sensor == t_log``: test stands, CSV) are taken as they are.

Residuals reported per stream are the estimated latencies above the floor, ``ℓ̂ = y - envelope(x)``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from numba import njit

NS_PER_MS = 1_000_000
GROUP_KEYS = ("session", "motor")


class AlignError(ValueError):
    """A stream that cannot be aligned (missing columns, no samples)."""


@dataclass(frozen=True)
class AlignParams:
    """Clock-fit part of ``params.yaml`` section ``align`` (resample keys live in the same section)."""

    latency_floor_ms: dict = field(default_factory=lambda: {"default": 0.0})
    block_size: int = 25
    min_samples: int = 20
    jump_min_ms: float = 5.0
    jump_mad_k: float = 10.0
    jump_window_blocks: int = 5
    outlier_min_ms: float = 2.0
    outlier_mad_k: float = 10.0
    max_latency_ms: float = 500.0

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> "AlignParams":
        d = dict(d or {})
        names = {f.name for f in cls.__dataclass_fields__.values()}
        kw = {k: v for k, v in d.items() if k in names}
        return cls(**kw)

    def floor_ns(self, stream: str) -> int:
        table = self.latency_floor_ms or {}
        ms = table.get(stream, table.get(stream.split("/")[0], table.get("default", 0.0)))
        return int(round(float(ms) * NS_PER_MS))


@dataclass
class ClockFit:
    """The fitted clock of one stream channel (session, motor)."""

    t_hat_ns: np.ndarray            # aligned time of every message, int64
    latency_ns: np.ndarray          # ℓ̂ per message (NaN for outliers)
    outlier: np.ndarray             # bool per message
    segments: list[dict]            # per segment: start, stop (message indices), offset_ns, drift_ppm
    method: str                     # "envelope" | "constant" | "none"

    @property
    def n_jumps(self) -> int:
        return max(len(self.segments) - 1, 0)


# ------------------------------------------------------------------------------------------- envelope
@njit(cache=True)
def _lower_hull(x, y):
    """Indices of the lower convex hull of points sorted by x (Andrew's monotone chain)."""
    n = len(x)
    hull = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        while m >= 2:
            o = hull[m - 2]
            a = hull[m - 1]
            cross = (x[a] - x[o]) * (y[i] - y[o]) - (y[a] - y[o]) * (x[i] - x[o])
            if cross <= 0.0:
                m -= 1
            else:
                break
        hull[m] = i
        m += 1
    return hull[:m]


def envelope_line(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(intercept, slope) of the LP lower envelope: the lower-hull edge that spans the mean of x."""
    order = np.argsort(x, kind="stable")
    xs, ys = x[order], y[order]
    if len(xs) == 1 or xs[-1] == xs[0]:
        return float(ys.min()), 0.0
    hull = _lower_hull(xs, ys)
    xm = float(xs.mean())
    hx = xs[hull]
    k = int(np.searchsorted(hx, xm, side="right")) - 1
    k = min(max(k, 0), len(hull) - 2)
    i, j = hull[k], hull[k + 1]
    if xs[j] == xs[i]:
        return float(min(ys[i], ys[j])), 0.0
    slope = (ys[j] - ys[i]) / (xs[j] - xs[i])
    return float(ys[i] - slope * xs[i]), float(slope)


def _block_minima(x: np.ndarray, y: np.ndarray, block: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, start index) of the minimum of y in consecutive blocks of ``block`` messages."""
    n = len(y)
    nb = n // block
    if nb == 0:
        return x[:0], y[:0], np.zeros(0, dtype=np.int64)
    yb = y[: nb * block].reshape(nb, block)
    arg = yb.argmin(axis=1) + np.arange(nb) * block
    return x[arg], y[arg], np.arange(nb) * block


def _robust_line(x: np.ndarray, y: np.ndarray, iters: int = 4) -> tuple[float, float, float]:
    """Trimmed least squares (3·MAD rejection, a few passes): (intercept, slope, robust σ of residuals)."""
    keep = np.ones(len(x), dtype=bool)
    a, b = float(np.median(y)), 0.0
    for _ in range(iters):
        if keep.sum() >= 2 and np.ptp(x[keep]) > 0:
            b, a = np.polyfit(x[keep], y[keep], 1)
        else:
            a, b = float(np.median(y[keep])) if keep.any() else a, 0.0
        r = y - (a + b * x)
        sigma = 1.4826 * float(np.median(np.abs(r[keep] - np.median(r[keep])))) if keep.any() else 0.0
        new = np.abs(r - np.median(r[keep])) <= max(3.0 * sigma, 1.0)
        if new.sum() < 2 or np.array_equal(new, keep):
            break
        keep = new
    r = y - (a + b * x)
    sigma = 1.4826 * float(np.median(np.abs(r[keep] - np.median(r[keep])))) if keep.any() else 0.0
    return float(a), float(b), sigma


def detect_jumps(x: np.ndarray, y: np.ndarray, p: AlignParams) -> list[int]:
    """Message indices (in arrival order) where a clock step starts; see the module docstring."""
    k = p.jump_window_blocks
    xb, yb, starts = _block_minima(x, y, p.block_size)
    nb = len(yb)
    if nb < 2 * k + 1:
        return []
    slopes = np.diff(yb) / np.where(np.diff(xb) == 0, 1.0, np.diff(xb))
    e = yb - float(np.median(slopes)) * xb
    de = np.diff(e)
    sigma = 1.4826 * float(np.median(np.abs(de - np.median(de))))
    thr = max(p.jump_min_ms * NS_PER_MS, p.jump_mad_k * sigma)
    d = np.zeros(nb - 1)
    for j in range(nb - 1):
        d[j] = np.median(e[j + 1: j + 1 + k]) - np.median(e[max(j - k + 1, 0): j + 1])
    above = np.abs(d) > thr
    found = []                                   # (block boundary, step, message index)
    j = 0
    while j < nb - 1:
        if not above[j]:
            j += 1
            continue
        run_end = j
        while run_end + 1 < nb - 1 and above[run_end + 1] and np.sign(d[run_end + 1]) == np.sign(d[j]):
            run_end += 1
        best = j + int(np.argmax(np.abs(d[j: run_end + 1])))
        step = float(d[best])
        lo = int(starts[max(j - 1, 0)]) + 1
        hi = min(int(starts[min(run_end + 2, nb - 1)]) + p.block_size, len(y))
        found.append((best, step, _split_index(x, y, lo, hi, float(np.median(slopes)),
                                               float(np.median(e[max(best - k + 1, 0): best + 1])), step)))
        j = run_end + 1
    # A burst of corrupt stamps looks like a step down and straight back up: not a clock jump.
    jumps = []
    i = 0
    while i < len(found):
        if i + 1 < len(found) and found[i + 1][0] - found[i][0] <= 2 * k \
                and abs(found[i][1] + found[i + 1][1]) < thr:
            i += 2
            continue
        jumps.append(found[i][2])
        i += 1
    return sorted(set(i for i in jumps if 0 < i < len(y)))


def _split_index(x, y, lo, hi, slope, level_before, step):
    """The first message after a clock step of ``step`` (ns in y) inside messages ``[lo, hi)``.

    With r = y - slope·x: an upward step leaves pre-step messages below the new level, so the split
    follows the last message with r < level_before + step/2; a downward step puts post-step messages
    below the old level, so the split is the first message with r < level_before + step/2.
    """
    r = y[lo:hi] - slope * x[lo:hi]
    mid = level_before + step / 2.0
    below = np.flatnonzero(r < mid)
    if step > 0:
        return lo + (int(below[-1]) + 1 if below.size else 0)
    return lo + (int(below[0]) if below.size else 0)


def _fit_segment(x: np.ndarray, y: np.ndarray, p: AlignParams) -> tuple[float, float, np.ndarray, str]:
    """(intercept, slope, outlier mask, method) of one jump-free segment."""
    n = len(x)
    outlier = np.zeros(n, dtype=bool)
    if n < p.min_samples:
        # Too few messages for a drift: a constant offset at the lowest plausible delay.
        return float(np.median(np.sort(y)[: max(1, n // 4)])), 0.0, outlier, "constant"
    block = max(2, min(p.block_size, n // 8))
    xb, yb, _ = _block_minima(x, y, block)
    a0, b0, sigma = _robust_line(xb, yb)
    r = y - (a0 + b0 * x)
    outlier = (r < -max(p.outlier_min_ms * NS_PER_MS, p.outlier_mad_k * sigma)) | \
              (r > p.max_latency_ms * NS_PER_MS)
    if (~outlier).sum() < 2:
        return a0, b0, outlier, "constant"
    a, b = envelope_line(x[~outlier], y[~outlier])
    return a, b, outlier, "envelope"


def fit_clock(t_sensor_ns: np.ndarray, t_log_ns: np.ndarray, params: AlignParams | None = None,
              floor_ns: int = 0) -> ClockFit:
    """Fit the clock of one channel from its (publish, log) stamp pairs, in arrival order."""
    p = params or AlignParams()
    ts = np.asarray(t_sensor_ns, dtype=np.int64)
    tl = np.asarray(t_log_ns, dtype=np.int64)
    n = len(ts)
    if n == 0:
        return ClockFit(np.zeros(0, np.int64), np.zeros(0), np.zeros(0, bool), [], "none")
    if np.array_equal(ts, tl):
        return ClockFit(tl.copy(), np.zeros(n), np.zeros(n, bool), [{"start": 0, "stop": n, "offset_ns": 0,
                        "drift_ppm": 0.0}], "none")
    y_int = tl - ts
    y0 = int(y_int[0])
    yf = (y_int - y0).astype(np.float64)
    bounds = [0, *detect_jumps((ts - ts[0]).astype(np.float64), yf, p), n]
    t_hat = np.empty(n, dtype=np.int64)
    lat = np.full(n, np.nan)
    outlier = np.zeros(n, dtype=bool)
    segments = []
    methods = set()
    for s, e in zip(bounds[:-1], bounds[1:]):
        xs0 = int(ts[s:e].min())
        x = (ts[s:e] - xs0).astype(np.float64)
        y = yf[s:e]
        a, b, out, method = _fit_segment(x, y, p)
        methods.add(method)
        env = a + b * x
        t_hat[s:e] = ts[s:e] + y0 + np.rint(env).astype(np.int64) - floor_ns
        lat[s:e] = np.where(out, np.nan, y - env)
        outlier[s:e] = out
        segments.append({"start": int(s), "stop": int(e), "n": int(e - s), "outliers": int(out.sum()),
                         "offset_ns": int(-(y0 + round(a) - floor_ns)),
                         "drift_ppm": float(-b / (1.0 + b) * 1e6), "t_sensor0_ns": xs0, "method": method})
    if outlier.any():
        # Salvage: a message whose stamps disagree keeps its FC stamp minus the typical latency.
        typical = np.nanmedian(lat) if np.isfinite(lat).any() else 0.0
        t_hat[outlier] = tl[outlier] - floor_ns - int(round(typical))
    method = "envelope" if "envelope" in methods else "constant"
    return ClockFit(t_hat, lat, outlier, segments, method)


# ------------------------------------------------------------------------------------------- streams
def _channels(df: pd.DataFrame) -> list[str]:
    return [k for k in GROUP_KEYS if k in df.columns]


def align_stream(df: pd.DataFrame, stream: str, params: AlignParams | None = None,
                 ) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Replace ``t_ns`` by the aligned time (per session and motor channel); return (frame, report).

    The frame keeps its rows (``t_log_ns`` keeps the FC reception stamp, ``clock_outlier`` flags salvaged
    messages) and is re-sorted by (session, [motor,] t_ns). The report holds per channel the segments
    (offset, drift), jump and outlier counts, and latency residual percentiles in ms.
    """
    p = params or AlignParams()
    if "t_ns" not in df.columns:
        raise AlignError(f"stream {stream!r}: column 't_ns' missing")
    if "session" not in df.columns:
        raise AlignError(f"stream {stream!r}: column 'session' missing")
    out = df.reset_index(drop=True).copy()
    out["t_log_ns"] = out["t_ns"].astype(np.int64)
    if "t_sensor_ns" not in out.columns:
        out["t_sensor_ns"] = out["t_log_ns"]
    tsens = out["t_sensor_ns"]
    if tsens.isna().any():
        # No sender stamp on some rows: they keep their FC stamp (single clock).
        out["t_sensor_ns"] = tsens.fillna(out["t_log_ns"])
    out["t_sensor_ns"] = out["t_sensor_ns"].astype(np.int64)
    out["clock_outlier"] = False
    floor = p.floor_ns(stream)
    keys = _channels(out)
    channels = {}
    all_lat = []
    for key, idx in out.groupby(keys, sort=True).indices.items():
        idx = np.sort(idx)
        fit = fit_clock(out["t_sensor_ns"].to_numpy()[idx], out["t_log_ns"].to_numpy()[idx], p,
                        floor if not np.array_equal(out["t_sensor_ns"].to_numpy()[idx],
                                                    out["t_log_ns"].to_numpy()[idx]) else 0)
        out.loc[idx, "t_ns"] = fit.t_hat_ns
        out.loc[idx, "clock_outlier"] = fit.outlier
        lat_ms = fit.latency_ns[np.isfinite(fit.latency_ns)] / NS_PER_MS
        all_lat.append(lat_ms)
        name = "/".join(str(k) for k in (key if isinstance(key, tuple) else (key,)))
        channels[name] = {"method": fit.method, "n": int(len(idx)), "jumps": fit.n_jumps,
                          "outliers": int(fit.outlier.sum()), "segments": fit.segments,
                          **_percentiles(lat_ms)}
    lat = np.concatenate(all_lat) if all_lat else np.zeros(0)
    report = {"stream": stream, "latency_floor_ms": floor / NS_PER_MS, "channels": channels,
              "n": int(len(out)), "jumps": int(sum(c["jumps"] for c in channels.values())),
              "outliers": int(sum(c["outliers"] for c in channels.values())),
              "method": sorted({c["method"] for c in channels.values()}), **_percentiles(lat)}
    out["t_ns"] = out["t_ns"].astype(np.int64)
    sort_keys = ["session", *(["motor"] if "motor" in out.columns else []), "t_ns"]
    out = out.sort_values(sort_keys, kind="stable").reset_index(drop=True)
    return out, report


def _percentiles(lat_ms: np.ndarray) -> dict[str, float | None]:
    if len(lat_ms) == 0:
        return {"residual_p50_ms": None, "residual_p99_ms": None, "residual_max_ms": None}
    return {"residual_p50_ms": float(np.percentile(lat_ms, 50)), "residual_p99_ms": float(np.percentile(lat_ms, 99)),
            "residual_max_ms": float(lat_ms.max())}


def apply_clock_model(t_sensor_ns: np.ndarray, t_log_ns: np.ndarray, channel_report: dict,
                      floor_ns: int = 0) -> np.ndarray:
    """Re-evaluate a channel's fitted model (from ``align_stream``'s report) on its messages in arrival
    order: used by validation to compare with independent clocks without re-fitting."""
    ts = np.asarray(t_sensor_ns, np.int64)
    out = np.asarray(t_log_ns, np.int64).copy()
    for seg in channel_report["segments"]:
        s, e = seg["start"], seg["stop"]
        beta = -seg["drift_ppm"] * 1e-6 / (1.0 + seg["drift_ppm"] * 1e-6)
        x = (ts[s:e] - seg["t_sensor0_ns"]).astype(np.float64) if "t_sensor0_ns" in seg else 0.0
        out[s:e] = ts[s:e] - seg["offset_ns"] + np.rint(beta * x).astype(np.int64)
    return out
