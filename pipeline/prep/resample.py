"""Gap-aware resampling of aligned streams onto the common 20 Hz grid (paper §3.2: "downsampled to a
uniform frequency of 20 Hz").

Grid. Per session, ticks ``t_k = k·Δ`` (Δ = 1/``rate_hz``, absolute multiples so grids of different runs
line up) over the span where the required streams (``align.required_streams``, those present) overlap.

Slow streams (median interval ≥ Δ) are interpolated linearly between the bracketing samples; integer
columns (``fix``, ``sats``) hold the previous sample.

Fast streams (median interval < Δ) are low-pass filtered before sampling, never plainly decimated: the
samples are interpolated onto a uniform grid at their own rate f_s, filtered by a zero-phase Butterworth
low-pass (``scipy.signal.butter`` order N = ``aa_order``, cut-off f_c = ``aa_cutoff_hz``, applied forward
and backward by ``sosfiltfilt``), then interpolated at the ticks. The forward-backward response is

    |H(f)|² = 1 / (1 + (f/f_c)^(2N))      (zero phase)

(magnitude, as the filter runs twice; analog prototype — the digital filter, by the bilinear transform, is
steeper). With N = 4, f_c = 8 Hz and a 50 Hz barometer (``scipy.signal.sosfreqz``): -0.0 dB at 2 Hz, -6 dB at
8 Hz, -20 dB at the 10 Hz Nyquist frequency of the grid, -120 dB at 20 Hz (the band that would fold onto 0 Hz). Stretches too short for the filter's edge padding use a centred moving mean of width
Δ instead (|H(f)| = |sinc(f Δ)|: first null at 20 Hz).

Gaps. A tick gets a value only if the samples that bracket it are at most ``max_gap`` apart, or a sample
lies within half a tick of it; ``max_gap = align.max_gap_s[stream]`` where the stream has its own entry (a
hard limit), else ``max(align.max_gap_s.default, gap_factor · median interval)``.

Sparse streams (median interval > ``SPARSE_PERIODS`` = 5 ticks, e.g. a 0.5 Hz test-stand step export): a
tick with a sample within half a tick takes that sample's value (no blend of two step plateaus); and when
such a stream defines the grid, the grid is the ticks nearest its samples, so N samples give N rows, not
the 40 × N an interpolated 20 Hz grid would invent.
Otherwise the stream's columns are NaN at that tick and ``gap_<stream>`` is True: no value is invented
across a gap. Per-motor streams are resampled per motor and then reduced over motors (mean, or max for
the motor temperature); a tick is a gap if any motor's value is.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from scipy import signal

from .align import AlignParams
from ..config import reject_unknown_keys
from .timebase import DEFAULT_GRID_RATE_HZ, NS_PER_S, SPARSE_PERIODS, is_sparse

#: canonical stream -> {stream column: aligned-frame column} (CONTRACTS §6)
STREAM_COLUMNS: dict[str, dict[str, str]] = {
    "baro": {"pressure_pa": "pressure_pa", "temp_c": "baro_temp_c"},
    "gps": {"alt_m": "gps_alt_m", "hdop": "hdop", "fix": "fix", "sats": "sats"},
    "ambient": {"temp_c": "amb_temp_c", "rh_pct": "rh_pct", "pressure_pa": "amb_pressure_pa"},
    "battery": {"voltage_v": "battery_voltage_v", "battery_current_a": "battery_current_a", "soc_pct": "soc_pct"},
    "esc": {"omega_rpm": "omega_rpm", "esc_input_current_a": "esc_input_current_a", "voltage_v": "voltage_v"},
    "motor_temp": {"temp_c": "motor_temp_c"},
    "pitch": {"pitch_deg": "pitch_deg"},
    "stand": {"thrust_n": "thrust_n", "torque_nm": "torque_nm", "voltage_v": "voltage_v",
              "esc_input_current_a": "esc_input_current_a", "omega_rpm": "omega_rpm", "pitch_deg": "pitch_deg"},
}
#: columns that hold their last value instead of being interpolated or filtered
HOLD_COLUMNS = {"fix", "sats"}
#: reduction over motors of per-motor streams
MOTOR_REDUCE = {"motor_temp_c": "max"}


@dataclass(frozen=True)
class ResampleParams:
    rate_hz: float = DEFAULT_GRID_RATE_HZ
    max_gap_s: dict = field(default_factory=lambda: {"default": 0.5})
    gap_factor: float = 2.5
    aa_cutoff_hz: float = 8.0
    aa_order: int = 4
    required_streams: tuple = ("baro", "stand")

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> "ResampleParams":
        d = dict(d or {})
        names = set(cls.__dataclass_fields__)

        class _Both:  # the params' align section feeds both dataclasses: the union of the keys the two read
            __dataclass_fields__ = {**AlignParams.__dataclass_fields__, **cls.__dataclass_fields__}
        reject_unknown_keys(d, _Both, "params.yaml align")
        kw = {k: v for k, v in d.items() if k in names}
        if "required_streams" in kw:
            kw["required_streams"] = tuple(kw["required_streams"])
        return cls(**kw)

    @property
    def period_ns(self) -> int:
        return int(round(NS_PER_S / self.rate_hz))

    def gap_ns(self, stream: str, median_dt_ns: float) -> int:
        """Longest interval interpolated across: ``max_gap_s[stream]`` when the stream has its own entry (a hard
        limit), else ``max(max_gap_s.default, gap_factor · median interval)``."""
        table = self.max_gap_s or {}
        if stream in table:
            return int(float(table[stream]) * NS_PER_S)
        s = float(table.get("default", 0.5))
        return int(max(s * NS_PER_S, self.gap_factor * median_dt_ns))


def grid(t_start_ns: int, t_end_ns: int, period_ns: int) -> np.ndarray:
    """Ticks k·period inside [t_start, t_end]."""
    k0 = -(-int(t_start_ns) // period_ns)
    k1 = int(t_end_ns) // period_ns
    return np.arange(k0, k1 + 1, dtype=np.int64) * period_ns


def sparse_ticks(t_ns: np.ndarray, lo: int, hi: int, period_ns: int) -> np.ndarray | None:
    """For a sparse stream (e.g. a 0.5 Hz test-stand step export), the ticks nearest its samples (what it
    holds), instead of every tick of its span; None when the stream is not sparse."""
    if not is_sparse(t_ns, period_ns):
        return None
    t = np.sort(np.asarray(t_ns, dtype=np.int64))
    ticks = np.unique(np.round(t / period_ns).astype(np.int64) * period_ns)
    return ticks[(ticks >= lo - period_ns // 2) & (ticks <= hi + period_ns // 2)]


def session_grids(streams: dict[str, pd.DataFrame], p: ResampleParams) -> dict[str, np.ndarray]:
    """Per session, the ticks over the overlap of the required streams present (else of all streams).

    When the first such stream is sparse (median interval > ``SPARSE_PERIODS`` ticks: a step export at
    0.5 Hz), the session's ticks are those nearest its samples, so that 1 sample stays 1 row (no 40 ticks
    interpolated between two step plateaus)."""
    required = [s for s in p.required_streams if s in streams and len(streams[s])]
    use = required or [s for s in streams if len(streams[s])]
    if not use:
        return {}      # no stream with rows: an empty grid (the campaign flows on with 0 ticks, counted)
    sessions = sorted(set().union(*(set(streams[s]["session"].astype(str)) for s in use)))
    out = {}
    for sess in sessions:
        lo, hi = -np.inf, np.inf
        for s in use:
            t = streams[s].loc[streams[s]["session"].astype(str) == sess, "t_ns"]
            if len(t) == 0:
                lo, hi = 1, 0
                break
            lo, hi = max(lo, int(t.min())), min(hi, int(t.max()))
        if hi < lo:
            out[sess] = np.zeros(0, dtype=np.int64)
            continue
        first = streams[use[0]]
        sparse = sparse_ticks(first.loc[first["session"].astype(str) == sess, "t_ns"].to_numpy(), lo, hi,
                              p.period_ns)
        out[sess] = sparse if sparse is not None else grid(lo, hi, p.period_ns)
    return out


def _valid_ticks(t: np.ndarray, ticks: np.ndarray, max_gap_ns: int, tol_ns: int) -> np.ndarray:
    """True where the bracketing samples are ≤ max_gap apart or a sample is within tol of the tick."""
    if len(t) == 0:
        return np.zeros(len(ticks), dtype=bool)
    j = np.searchsorted(t, ticks, side="right")           # t[j-1] <= tick < t[j]
    prev = np.where(j > 0, t[np.maximum(j - 1, 0)], np.iinfo(np.int64).min // 2)
    nxt = np.where(j < len(t), t[np.minimum(j, len(t) - 1)], np.iinfo(np.int64).max // 2)
    near = np.minimum(ticks - prev, nxt - ticks) <= tol_ns
    bracket = (j > 0) & (j < len(t)) & ((nxt - prev) <= max_gap_ns)
    return near | bracket


def _hold(t: np.ndarray, v: np.ndarray, ticks: np.ndarray) -> np.ndarray:
    j = np.searchsorted(t, ticks, side="right") - 1
    return v[np.clip(j, 0, len(v) - 1)].astype(np.float64)


def _moving_mean(v: np.ndarray, width: int) -> np.ndarray:
    if width <= 1 or len(v) < 2:
        return v
    kernel = np.ones(width) / width
    pad = width // 2
    padded = np.pad(v, (pad, width - 1 - pad), mode="edge")
    return np.convolve(padded, kernel, mode="valid")


def _antialiased(t: np.ndarray, v: np.ndarray, ticks: np.ndarray, median_dt: float, max_gap_ns: int,
                 p: ResampleParams) -> np.ndarray:
    """Low-pass on a uniform grid at the stream's own rate, gap-split, then interpolated at the ticks."""
    step = int(round(median_dt))
    fine = np.arange(t[0], t[-1] + 1, step, dtype=np.int64)
    ok = _valid_ticks(t, fine, max_gap_ns, step // 2)
    base = t[0]
    vf = np.interp((fine - base).astype(np.float64), (t - base).astype(np.float64), v)
    fs = NS_PER_S / step
    sos = signal.butter(p.aa_order, min(p.aa_cutoff_hz, 0.45 * fs), btype="low", fs=fs, output="sos")
    padlen = 3 * (2 * len(sos) + 1)
    out = np.full(len(fine), np.nan)
    edges = np.flatnonzero(np.diff(np.r_[0, ok.astype(np.int8), 0]))
    width = max(1, int(round(fs / p.rate_hz)))
    for a, b in zip(edges[::2], edges[1::2]):
        seg = vf[a:b]
        out[a:b] = signal.sosfiltfilt(sos, seg) if len(seg) > padlen else _moving_mean(seg, width)
    good = np.isfinite(out)
    if not good.any():
        return np.full(len(ticks), np.nan)
    return np.interp((ticks - base).astype(np.float64), (fine[good] - base).astype(np.float64), out[good])


def resample_channel(t_ns: np.ndarray, values: dict[str, np.ndarray], ticks: np.ndarray, stream: str,
                     p: ResampleParams) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Resample one channel (session, motor) of a stream: per column values at ticks, and the gap mask
    (True where any column is left NaN because of a gap)."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    out: dict[str, np.ndarray] = {}
    gap = np.zeros(len(ticks), dtype=bool)
    tol = p.period_ns // 2
    for col, v in values.items():
        v = np.asarray(v, dtype=np.float64)
        fin = np.isfinite(v)
        t, vv = t_ns[fin], v[fin]
        if len(t) == 0:
            # A column this channel never fills (e.g. no pressure on a flight's ambient sensor): absent,
            # not a gap.
            out[col] = np.full(len(ticks), np.nan)
            continue
        median_dt = float(np.median(np.diff(t))) if len(t) > 1 else float(p.period_ns)
        limit = p.gap_ns(stream, median_dt)
        valid = _valid_ticks(t, ticks, limit, tol)
        if col in HOLD_COLUMNS:
            res = _hold(t, vv, ticks)
        elif len(t) > 1 and median_dt > SPARSE_PERIODS * p.period_ns:
            # Sparse: the sample at the tick (within half a tick) is the value, never a blend of two plateaus.
            j = np.clip(np.searchsorted(t, ticks), 1, len(t) - 1)
            nearest = np.where(np.abs(t[j - 1] - ticks) <= np.abs(t[j] - ticks), j - 1, j)
            at_tick = np.abs(t[nearest] - ticks) <= tol
            interp = np.interp((ticks - t[0]).astype(np.float64), (t - t[0]).astype(np.float64), vv)
            res = np.where(at_tick, vv[nearest], interp)
        elif len(t) > 1 and median_dt < p.period_ns * 0.999:
            res = _antialiased(t, vv, ticks, median_dt, limit, p)
        elif len(t) > 1:
            res = np.interp((ticks - t[0]).astype(np.float64), (t - t[0]).astype(np.float64), vv)
        else:
            res = np.full(len(ticks), vv[0])
        res = np.where(valid, res, np.nan)
        out[col] = res
        gap |= ~valid
    return out, gap


def resample_stream(df: pd.DataFrame, stream: str, grids: dict[str, np.ndarray], p: ResampleParams,
                    ) -> pd.DataFrame:
    """A stream on the session grids: (session, t_ns, aligned columns..., gap_<stream>)."""
    mapping = {c: a for c, a in STREAM_COLUMNS.get(stream, {}).items() if c in df.columns}
    frames = []
    for sess, ticks in grids.items():
        part = df[df["session"].astype(str) == sess]
        cols: dict[str, np.ndarray]
        if len(part) == 0:
            cols = {a: np.full(len(ticks), np.nan) for a in mapping.values()}
            gap = np.ones(len(ticks), dtype=bool)
        elif "motor" in part.columns:
            per_motor = []
            gap = np.zeros(len(ticks), dtype=bool)
            for _, mpart in part.groupby("motor", sort=True):
                vals, g = resample_channel(mpart["t_ns"].to_numpy(), {c: mpart[c].to_numpy(dtype=float)
                                           for c in mapping}, ticks, stream, p)
                per_motor.append(vals)
                gap |= g
            cols = {}
            for c, a in mapping.items():
                stack = np.vstack([m[c] for m in per_motor])
                # A NaN in any motor makes the tick NaN (no mean over a different set of motors).
                cols[a] = stack.max(axis=0) if MOTOR_REDUCE.get(a) == "max" else stack.mean(axis=0)
        else:
            vals, gap = resample_channel(part["t_ns"].to_numpy(), {c: part[c].to_numpy(dtype=float)
                                         for c in mapping}, ticks, stream, p)
            cols = {mapping[c]: v for c, v in vals.items()}
        frame = pd.DataFrame({"session": sess, "t_ns": ticks, **cols})
        frame[f"gap_{stream}"] = gap
        frames.append(frame)
    if not frames:
        return pd.DataFrame(columns=["session", "t_ns", *mapping.values(), f"gap_{stream}"])
    return pd.concat(frames, ignore_index=True)
