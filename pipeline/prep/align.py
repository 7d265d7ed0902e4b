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
test checks it against ``scipy.optimize.linprog``). Positive outliers (latency spikes) cannot move a lower
envelope; corrupt stamps are removed first, two-sided: by the sender's sampling grid (:func:`stamp_outliers`,
the stamps' phase on the grid: catches early stamps, which look like latency) and below a running reference of
the block minima (late stamps), beyond ``max(grid_outlier_min_ms, grid_outlier_k·σ_grid)`` on the grid and
``max(outlier_min_ms, outlier_mad_k·σ)`` in the latencies; latencies above ``max_latency_ms`` too. A stamp off
by a whole number of periods lands on the grid but breaks the sampling order a FIFO link keeps
(:func:`order_outliers`). Latencies above ``λ·(ln n + 2) + 3σ``, which the link's jitter does not explain
(:func:`tail_excess`: an early stamp reads as latency), are bounded by their height. A grid outlier whose slot is unique is re-stamped there (:func:`restamp_on_grid`) and is
an inlier again; any other outlier keeps its FC stamp minus the stream's median latency (salvaged).

The floor ``L_0`` is not identifiable from the stamps (it shifts every ``t`` by the same amount): it is
declared per stream (``align.latency_floor_ms``, e.g. from a link bench test or the campaign's notes) and
subtracted: ``t̂ = t_sensor + c' + β x - L_0``. Streams that see one physical event are cross-correlated
afterwards (:func:`cross_check`) to test the declared floors against each other.

Clock steps and resets show as persistent level changes of the block minima of ``y``
(:func:`change_points`: steps down to ``jump_min_ms`` = 0.5 ms, or the reported noise floor); congestion
bursts (wider latency spread) and stamp bursts are told apart from steps (:func:`classify_changes`). Each
segment gets a lower envelope with a drift that may vary (:func:`fit_piecewise`: K equal pieces by BIC).
Gaussian noise on the stamps is estimated from the residual quantiles (:func:`stamp_noise`) and, where
resolved, the envelope is moved from the lowest noise to the noise-free floor. Streams without a sender
clock (``t_sensor == t_log``: test stands, CSV) are taken as they are.

Whether the residuals bound the latency floor at all (:func:`floor_check`): a link that never reached its floor
(congested all session) smooths the residuals' low end, which the normalised spacings show
(:func:`low_end_spacing`), and a channel shorter than the messages that test needs (:func:`floor_resolution`)
says it is too short to bound its floor (verdict at best degraded).

What it knows about its own error: per channel a p99 error *bound* from the residuals, not from truth
(:func:`_quality`): the misfit (how far the block minima of the residuals wander: missed steps, curvature,
pinning) plus 2.576 σ of the stamp noise, more for salvaged outliers, ambiguous plateaus and cross-check
disagreements; and a verdict ok / degraded / failed against ``goal_ms`` (unchecked: nothing to check) (:func:`stream_verdict`). See
``docs/alignment.md`` for the sizes each check resolves and what stays invisible.

Residuals reported per stream are the estimated latencies above the floor, ``ℓ̂ = y - envelope(x)``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
from numba import njit
from scipy import special
from scipy.ndimage import median_filter, minimum_filter1d

from .timebase import NS_PER_S

NS_PER_MS = 1_000_000
_PAIR_TOL = 0.35      # a rise and a fall of the latency level this close (of the larger) pair up as one burst
_BAND_MIN = 10        # stamps off their grid by goal..thr beyond which the grid test runs at the goal
_BAND_K = 10.0        # ... and beyond this many times the count a normal grid would show
_PAIR_MAX_S = 600.0   # ... when the fall follows the rise within this time
GROUP_KEYS = ("session", "motor")


class AlignError(ValueError):
    """A stream that cannot be aligned (missing columns, no samples)."""


@dataclass(frozen=True)
class AlignParams:
    """Clock-fit part of ``params.yaml`` section ``align`` (resample keys live in the same section)."""

    latency_floor_ms: dict = field(default_factory=lambda: {"default": 0.0})
    block_size: int = 25
    min_samples: int = 20
    jump_min_ms: float = 0.5          # smallest clock step searched for; the noise floor raises it (stated)
    jump_mad_k: float = 8.0
    jump_window_blocks: int = 5
    outlier_min_ms: float = 2.0       # latency test: a latency this far below the envelope is a late stamp
    outlier_mad_k: float = 8.0
    grid_outlier_min_ms: float = 1.0  # grid test: a stamp this far off its grid (at least k·σ_grid) is corrupt
    grid_outlier_k: float = 5.0
    stamp_check_max_ms: float = 1.5   # a channel whose stamps cannot be checked to this is at best degraded
    max_latency_ms: float = 500.0
    stamp_window: int = 31            # messages of the running median of the stamp-grid check
    piece_min_s: float = 30.0         # shortest piece of the piecewise-linear drift
    max_pieces: int = 8
    congestion_spread_ratio: float = 1.5
    noise_min_ms: float = 0.05        # stamp noise below this is not resolved: the envelope is not shifted
    floor_z: float = 4.0              # low-end spacing test: the residuals do not pile up at a floor beyond this z
    floor_width_ms: float = 0.5       # the congestion width (U(a, a + w) above the floor) a channel must resolve
    goal_ms: float = 1.0              # verdict: bound <= goal ok, <= failed_ms degraded, above failed
    failed_ms: float = 3.0
    xcorr_max_lag_ms: float = 120.0
    xcorr_chunk_s: float = 20.0       # cross-check chunk length (s): the statistical SE from their spread
    xcorr_min_sigma: float = 3.0      # a latency disagreement counts when |lag| > goal and > this many SE
    label_if_failed: bool = False     # label a campaign whose alignment verdict is `failed` anyway
    tick_search_ms: float = 25.0      # tick check: lags searched (± ms) against the FC's control ticks
    tick_step_ms: float = 0.5
    tick_model_ms: float = 1.0        # tick check: model error of the in-interval line per session (measured)
    tick_guard_ms: float = 0.6        # tick check: samples this close to a tick are not used (3σ sample jitter)
    tick_min_contrast: float = 2.0    # tick check: the ESC's rss must vary this much over the shifts (steps seen)
    tick_check: bool = True           # commands are logged at the tick that applies them (off: no tick check)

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
    quality: dict = field(default_factory=dict)   # bound_p99_ms, stamp noise, steps, congestion, outliers
    restamped: np.ndarray | None = None   # bool per message: a corrupt stamp given its unique grid slot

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


# ------------------------------------------------------------------------------------------- faults
def _grid_period(ts: np.ndarray) -> float | None:
    """The sender's sampling period (ns) from its stamp spacings, or None (too few positive spacings)."""
    d = np.diff(ts).astype(np.float64)
    pos = d[d > 0]
    if len(pos) < len(ts) // 2:
        return None
    t0 = float(np.percentile(pos, 5))
    if t0 <= 0:
        return None
    m = np.rint(d / t0)
    one = (m == 1) & (np.abs(d - t0) < 0.25 * t0)
    return float(np.median(d[one])) if one.sum() > 10 else t0


def _wrap(v: np.ndarray | float, period: float):
    """``v`` wrapped into ``[-period/2, period/2)``."""
    return np.mod(np.asarray(v, dtype=np.float64) + 0.5 * period, period) - 0.5 * period


def _grid_phase(ts: np.ndarray, period: float) -> np.ndarray:
    """Phase of every stamp on the sender's grid, ``(t_sensor - t_sensor,0) mod T`` in ``[0, T)`` (ns)."""
    return np.mod((ts - ts[0]).astype(np.float64), period)


def _circular_median(phase: np.ndarray, period: float, size: int | None = None) -> np.ndarray | float:
    """The median phase (ns in ``[-T/2, T/2)``) of ``phase``: the angle of the component-wise median of the
    unit vectors (robust: a few stamps half a period off do not move it); ``size``: running, over that many
    messages."""
    w = 2.0 * np.pi / period
    c, s = np.cos(w * phase), np.sin(w * phase)
    if size is None:
        return float(np.arctan2(np.median(s), np.median(c)) / w) if len(phase) else 0.0
    cm = median_filter(c, size=size, mode="nearest")
    sm = median_filter(s, size=size, mode="nearest")
    # The first and last h = size // 2 messages take the median of the first (last) full window, [0, size)
    # (resp. [n - size, n)), not one padded with their own value (mode "nearest" repeats the edge message h
    # times: up to h corrupt stamps at a channel's start or end were their own reference and passed, review
    # 14d: a +50 ms step 2 s after the start of a 5 Hz channel). A run of c <= h corrupt stamps at an end is
    # then a minority (c of 2h + 1) of its reference, as it is in the interior; longer runs move the
    # reference there as anywhere (a clock step: the change points' and the edge test's business).
    h = size // 2
    if len(phase) > 2 * h and h > 0:
        cm[:h], sm[:h] = cm[h], sm[h]
        cm[-h:], sm[-h:] = cm[-h - 1], sm[-h - 1]
    return np.arctan2(sm, cm) / w


def _refine_period(ts: np.ndarray, period: float, window: int, force: bool = False,
                   ) -> tuple[float, np.ndarray, np.ndarray]:
    """The period refined so that the grid phase does not rotate, and the stamps' phases and their running
    circular median on it. The running median of the phases, unwrapped, is fitted by a line in the stamps; its
    slope is the relative error of the period (the spacings alone give it to ~σ/√n, which over many periods,
    e.g. with most packets lost, rotates the phase by more than the running median can follow). Refined (and
    the median taken again) only where the rotation over one window exceeds 1 % of the period, or ``force``
    (placing a step compares phase levels hundreds of messages apart: at 10 Hz with 0.3 ms spacing noise the
    spacings give the period to ~6 µs, 2 ms of rotation over 330 periods)."""
    phase = _grid_phase(ts, period)
    med = _circular_median(phase, period, window)
    x = (ts - ts[0]).astype(np.float64)
    if len(x) < 3 or x[-1] <= 0:
        return period, phase, med
    slope = float(np.polyfit(x, np.unwrap(med, period=period), 1)[0])
    if not abs(slope) < 0.1 or (not force and abs(slope) * x[-1] * window / len(x) < 0.01 * period):
        return period, phase, med
    period = period / (1.0 - slope)
    phase = _grid_phase(ts, period)
    return period, phase, _circular_median(phase, period, window)


def stamp_outliers(ts: np.ndarray, p: AlignParams, tl: np.ndarray | None = None) -> tuple[np.ndarray, float | None]:
    """Two-sided check of the publish stamps against the sender's own sampling grid.

    A sensor samples every ``T`` on its own clock, so its stamps sit on a grid ``t_0 + m·T`` (plus its sample
    jitter; dropped packets skip grid points). ``T`` is the smallest common spacing of the stamps. Each stamp's
    phase on that grid, ``(t_sensor - t_0) mod T``, is compared with the circular running median of the phases
    (``stamp_window`` messages; a clock step or a slowly drifting phase moves the median with it): a deviation
    (wrapped into ``±T/2``) beyond ``max(outlier_min_ms, outlier_mad_k·σ)`` (σ the deviations' robust spread)
    is a corrupt stamp, early *or* late, symmetric by construction. An early stamp looks like extra latency to
    the envelope fit and cannot be caught there; here it can. The phase needs no count of grid steps, so an
    outlier cannot make the count slip by a period (the earlier version counted steps by rounding the spacings,
    and an outlier 1.5 periods early could shift every later stamp by a period and hide itself behind the
    running median: 17-45 of 100 early stamps escaped). Streams whose stamps are not on a grid (σ > T/8:
    irregular senders, real logs) are not checked: returns (no outliers, None). Limit: a stamp off by a whole
    number of periods lands on the grid and passes; one off by exactly half a period is caught either way.
    """
    n = len(ts)
    none = np.zeros(n, dtype=bool)
    if n < 4 * p.stamp_window:
        return (none if tl is None else order_outliers(ts, tl, none, 0.0)), None
    period = _grid_period(ts)
    if period is None:
        return (none if tl is None else order_outliers(ts, tl, none, 0.0)), None
    period, phase, med = _refine_period(ts, period, p.stamp_window)
    dev = _wrap(phase - med, period)
    # robust spread; the 95 % quantile keeps it from collapsing on quantised stamps (whole-ms stamps that mostly
    # repeat one spacing: the MAD is 0 while 30 % of them sit 1 ms off, erle 2014 BARO)
    ad = np.abs(dev - np.median(dev))
    sigma = max(1.4826 * float(np.median(ad)), float(np.quantile(ad, 0.95)) / 1.96)
    if not sigma < period / 8.0:
        return (none if tl is None else order_outliers(ts, tl, none, 0.0)), None
    thr = max(p.grid_outlier_min_ms * NS_PER_MS, p.grid_outlier_k * sigma)
    goal = p.goal_ms * NS_PER_MS
    if thr > goal:
        # stamps off their grid by more than the goal but below thr pass the test above; on a clean grid (normal
        # deviations of spread sigma) they are a handful (n·erfc(goal/(√2·sigma)); 2 of 72 000 at sigma 0.24 ms).
        # Many more are corrupt stamps the goal cannot afford (review 14b: 3 % early by 1.0-1.19 ms, ok with true
        # p99 1.12-1.18 ms): then the test runs at the goal itself.
        band = int(((np.abs(dev) > goal) & (np.abs(dev) <= thr)).sum())
        expected = n * math.erfc(goal / (math.sqrt(2.0) * sigma))
        if band > max(_BAND_MIN, _BAND_K * expected):
            thr = goal
    bad = np.abs(dev) > thr
    bad |= returning_runs(phase, period, bad, thr, p.stamp_window, p.block_size, med)
    if tl is not None:
        bad |= order_outliers(ts, tl, bad, 0.5 * period)
    return bad, sigma


def returning_runs(phase: np.ndarray, period: float, bad: np.ndarray, thr: float, window: int,
                   block: int = 25, med: np.ndarray | None = None) -> np.ndarray:
    """Runs of ``h < c ≤ min(h', 1.5·block)`` consecutive stamps off their grid by more than ``thr`` whose neighbours on both
    sides agree with each other (review 14e, class A: the sender clock steps back and forward again 16-35
    messages later). The grid check of :func:`stamp_outliers` compares each stamp with the running circular
    median of ``window = 2h + 1`` phases; a run of ``c > h`` stamps is the majority of its own reference there
    and passes (5 Hz, -30 ms for 20 messages: 80 of 80 runs `ok`, true p99 = the step), and the change points see
    no rise shorter than one block. Here the reference is the running median of ``W = 4·window + 1`` phases
    (``h' = W // 2``), of which a run of ``c ≤ h'`` is a minority: its stamps deviate by their offset ``e``.
    Candidates are the stamps deviating by more than ``thr / 2`` (a run of ``e`` just above ``thr`` has half its
    stamps within ``thr`` by their jitter; 16 consecutive clean stamps beyond ``thr / 2 ≥ 2.5 σ`` have
    probability < 1e-30). A clock step of ``S`` that does not return deviates for up to ``h'`` stamps after it,
    and the stamps after those sit on the new clock: with ``m_b``, ``m_a`` the circular medians of the ``h``
    clean phases before and after the run (their difference is ``S``, or the phase's rotation over the run where
    the period is not refined: 40 ppm is 0.3 ms over 40 stamps at 5 Hz), a run counts only where
    ``|m_a - m_b| ≤ thr`` and its own median lies more than ``thr`` from their midpoint (a step: ``S/2``, which is
    below ``thr`` whenever ``|m_a - m_b| ≤ thr``). Runs touching the channel's
    start or end (fewer than 3 clean phases on a side) are left to the edge tests. The run's stamps are then
    corrupt stamps like a shorter run's (re-stamped on the grid): a clock that steps back and forward again
    within ``h'`` messages is indistinguishable from ``c`` early stamps, and either way their true instants lie
    on the grid. ``med`` (the short running median, if given) gates the test: without a jump of more than
    ``thr / 2`` over 3 messages in it (a run of ``c > h`` stamps flips it) nothing is computed. Gaps of up to 2 stamps inside a run (stamps within ``thr`` by jitter) are bridged, and a run
    begins and ends at its first and last stamp within half its median offset of that offset (the candidates
    beyond ``thr / 2`` next to it may be the phase's slow wander). Longer runs
    (``c > 1.5·block``: from 38 messages at ``block_size`` 25) hold a whole block of the change points' block
    minima and are left to them and to the short-plateau test of :func:`edge_steps`, which fit them as two clock
    steps (three 1.2 ms steps 8 s apart at 5 Hz, 40 messages between them: each step found, as before)."""
    n = len(phase)
    out = np.zeros(n, dtype=bool)
    h, big = window // 2, 4 * window + 1
    if n <= 2 * big:
        return out
    if med is not None and len(med) == n:
        # cheap gate: a run of c > h stamps takes the short running median ``med`` with it, which then jumps by
        # its offset within a few messages (the majority flips); a clean grid's median moves smoothly
        if not (np.abs(_wrap(med[3:] - med[:-3], period)) > 0.5 * thr).any():
            return out
    dev = _wrap(phase - _circular_median(phase, period, big), period)
    cand = (np.abs(dev) > 0.5 * thr) & ~bad
    if cand.sum() <= h:
        return out
    edges = np.flatnonzero(np.diff(np.r_[0, cand.astype(np.int8), 0]))
    runs: list[list[int]] = []
    for a, b in zip(edges[::2], edges[1::2]):
        if runs and a - runs[-1][1] <= 2:
            runs[-1][1] = int(b)
        else:
            runs.append([int(a), int(b)])
    for a, b in runs:
        med_r = float(np.median(dev[a:b]))            # the run's ends: its first and last stamp near its offset
        core = np.flatnonzero(np.abs(dev[a:b] - med_r) <= 0.5 * abs(med_r))
        if not len(core):
            continue
        a, b = a + int(core[0]), a + int(core[-1]) + 1
        if not h < b - a <= min(big // 2, (3 * block) // 2):
            continue
        lo, hi = np.arange(max(0, a - h), a), np.arange(b, min(n, b + h))
        lo, hi = lo[~bad[lo] & ~cand[lo]], hi[~bad[hi] & ~cand[hi]]
        if len(lo) < 3 or len(hi) < 3:
            continue
        mb, ma = _circular_median(phase[lo], period), _circular_median(phase[hi], period)
        gap = float(_wrap(ma - mb, period))
        if abs(gap) <= thr and abs(float(_wrap(_circular_median(phase[a:b], period) - mb - 0.5 * gap, period))) > thr:
            out[a:b] = True
    return out


def order_outliers(ts: np.ndarray, tl: np.ndarray, bad: np.ndarray, min_gap: float, window: int = 31,
                   rounds: int = 6) -> np.ndarray:
    """Stamps out of the sampling order: a FIFO link keeps the order in which the sender sampled, so consecutive
    stamps (``bad`` ones left out) must be at least ``min_gap`` apart (half a period on a grid, > 0 without one).
    A stamp off by a whole number of periods lands on the grid and passes :func:`stamp_outliers`, but it
    collides with its neighbour's slot (or goes behind it) unless a packet was lost there. Of the two stamps of
    a collision the corrupt one is the one whose ``log - publish`` lies farther from the local median (an early
    stamp reads as a latency of a whole period more, a late one as less). Returns the new corrupt stamps."""
    n = len(ts)
    new = np.zeros(n, dtype=bool)
    d = (tl - ts).astype(np.float64)
    for _ in range(rounds):
        good = np.flatnonzero(~(bad | new))
        if len(good) < 3:
            break
        gap = np.diff(ts[good]).astype(np.float64)
        # a stamp equal to its predecessor's is the same sample sent twice (PX4 republishes a topic with its
        # timestamp_sample): not a violation (an early stamp on an exact, jitter-free grid passes: stated)
        viol = np.flatnonzero((gap < min_gap) & (gap != 0))
        if not len(viol):
            break
        last = -2
        for v in viol:
            if v <= last + 1:            # a pair that shares a message with the one just decided: next round
                continue
            i, j = good[v], good[v + 1]
            lo, hi = max(v - window // 2, 0), min(v + window // 2 + 2, len(good))
            ref = float(np.median(d[good[lo:hi]]))
            new[i if abs(d[i] - ref) > abs(d[j] - ref) else j] = True
            last = v
    return new


def restamp_on_grid(ts: np.ndarray, bad: np.ndarray, sigma: float | None) -> tuple[np.ndarray, np.ndarray]:
    """Give a corrupt stamp (off the sender's grid, :func:`stamp_outliers`) the stamp of its grid slot where
    that slot is unique: its good neighbours are exactly as many periods apart as there are messages from one
    to the other (no packet lost in between; a FIFO link keeps the sampling order), so the message was sampled
    at the slot between them, which is interpolated from their stamps. Such an outlier is then an inlier with
    the neighbours' stamp error. Where packets were lost in between, the slot is not known and the message
    stays an outlier (salvaged from its FC stamp, with the salvaged bound). Returns (stamps, re-stamped mask)."""
    ts = np.asarray(ts, dtype=np.int64)
    fixed = ts.copy()
    done = np.zeros(len(ts), dtype=bool)
    if sigma is None or not bad.any():
        return fixed, done
    period = _grid_period(ts[~bad]) if (~bad).sum() > 10 else None
    if period is None:
        return fixed, done
    good = np.flatnonzero(~bad)
    bi = np.flatnonzero(bad)
    k = np.searchsorted(good, bi)
    inside = (k > 0) & (k < len(good))
    bi, k = bi[inside], k[inside]
    i0, i1 = good[k - 1], good[k]
    span = (ts[i1] - ts[i0]).astype(np.float64)
    unique = np.abs(span - (i1 - i0) * period) < 0.25 * period
    bi, i0, i1, span = bi[unique], i0[unique], i1[unique], span[unique]
    fixed[bi] = ts[i0] + np.rint(span * (bi - i0) / (i1 - i0)).astype(np.int64)
    done[bi] = True
    return fixed, done


def locate_step_on_grid(ts: np.ndarray, lo: int, hi: int, bad: np.ndarray, sigma: float | None,
                        p: AlignParams, reach: int = 50, size_ns: float | None = None,
                        info: dict | None = None) -> int | None:
    """The first message of a clock step somewhere in messages ``[lo, hi)`` (e.g. inside a congestion burst,
    where the latencies cannot place it), from the sender's stamp grid alone: the stamps' grid phase moves by
    the step there, whatever the link does. The phase levels before (``reach`` messages before ``lo``) and
    after (from ``hi``) are circular medians; the split minimises the summed distance of the messages in
    between to the level on their side. None when the grid shows no step there (no grid, or a phase change
    below ``max(0.25 ms, 6·σ_level)``, σ_level = 1.25·σ·sqrt(2/reach) the levels' precision, or below half
    the step the latencies show, ``size_ns``): then the step's place is not known."""
    if sigma is None or hi <= lo:
        return None
    period = _grid_period(ts)
    if period is None:
        return None
    period, phase, _ = _refine_period(ts, period, p.stamp_window, force=True)
    good = ~bad
    b_idx = np.flatnonzero(good[max(lo - reach, 0):lo]) + max(lo - reach, 0)
    a_idx = np.flatnonzero(good[hi:hi + reach]) + hi
    if len(b_idx) < 5 or len(a_idx) < 5:
        return None
    if info is not None:         # enough messages on both sides: the grid was looked at
        info["checked"] = True
    before = _circular_median(phase[b_idx], period)
    after = _circular_median(phase[a_idx], period)
    delta = abs(float(_wrap(after - before, period)))
    if delta <= max(0.25 * NS_PER_MS, 6.0 * 1.2533 * sigma * math.sqrt(2.0 / min(len(b_idx), len(a_idx)))):
        return None
    if size_ns is not None and delta < 0.5 * abs(size_ns):
        return None
    mid = np.arange(lo, hi)
    mid = mid[good[lo:hi]]
    if not len(mid):
        return hi
    d_b = np.abs(_wrap(phase[mid] - before, period))
    d_a = np.abs(_wrap(phase[mid] - after, period))
    # cost of splitting before mid[k]: messages before it on the old level, from it on the new
    cost = np.concatenate([[0.0], np.cumsum(d_b)]) + np.concatenate([np.cumsum(d_a[::-1])[::-1], [0.0]])
    k = int(np.argmin(cost))
    return int(mid[k]) if k < len(mid) else hi


def _block_stats(x: np.ndarray, y: np.ndarray, block: int, spread: bool = False):
    """Per block of ``block`` consecutive messages: x and y at the minimum of y, and (``spread``) q75-q25."""
    n = len(y)
    nb = n // block
    if nb == 0:
        return x[:0], y[:0], np.zeros(0), np.zeros(0, dtype=np.int64)
    yb = y[: nb * block].reshape(nb, block)
    arg = yb.argmin(axis=1) + np.arange(nb) * block
    if spread:
        q = np.percentile(yb, [25, 75], axis=1)
        sp = q[1] - q[0]
    else:
        sp = np.zeros(nb)
    return x[arg], y[arg], sp, np.arange(nb) * block


def _running_median(v: np.ndarray, size: int) -> np.ndarray:
    return median_filter(v, size=max(1, min(size, len(v) | 1)), mode="nearest") if len(v) else v


def _block_slope(xb: np.ndarray, yb: np.ndarray) -> float:
    """The drift of the block minima: the median slope of long-baseline pairs (nb/8 blocks apart), little moved
    by steps."""
    nb = len(yb)
    m = max(1, nb // 8)
    dx = xb[m:] - xb[:-m]
    ok = dx > 0
    return float(np.median((yb[m:] - yb[:-m])[ok] / dx[ok])) if ok.any() else 0.0


def change_points(x: np.ndarray, y: np.ndarray, p: AlignParams) -> tuple[list[dict], float]:
    """Persistent level changes of the detrended block minima of ``y`` (messages in arrival order).

    ``D_j = median(e_{j+1..j+k}) - median(e_{j-k+1..j})`` (``k = jump_window_blocks``) is compared with the
    threshold ``max(jump_min_ms, jump_mad_k·σ_D)``, σ_D the robust spread of ``D`` itself: steps of
    ``jump_min_ms`` (0.5 ms) are found when the residuals are clean, and the threshold rises with the noise
    floor, which is reported (``step_threshold_ms``). Returns ([{block, step_ns, index, spread}], threshold).
    """
    k = p.jump_window_blocks
    xb, yb, spread, starts = _block_stats(x, y, p.block_size, spread=True)
    nb = len(yb)
    if nb < 2 * k + 1:
        return [], float("nan")
    slope = _block_slope(xb, yb)
    e = yb - slope * xb
    # D_j for every boundary (vectorised medians over sliding windows, edge windows shorter)
    pad = np.concatenate([np.full(k - 1, np.nan), e, np.full(k, np.nan)])
    win = np.lib.stride_tricks.sliding_window_view(pad, k)
    before = np.nanmedian(win[: nb - 1], axis=1)          # e[j-k+1 .. j]
    after = np.nanmedian(win[k: k + nb - 1], axis=1)      # e[j+1 .. j+k]
    d = after - before
    sigma_d = 1.4826 * float(np.median(np.abs(d - np.median(d))))
    thr = max(p.jump_min_ms * NS_PER_MS, p.jump_mad_k * sigma_d)
    above = np.abs(d) > thr
    found = []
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
        level = float(np.median(e[max(best - k + 1, 0): best + 1]))
        found.append({"block": best, "step_ns": step, "index": _split_index(x, y, lo, hi, slope, level, step)})
        j = run_end + 1
    for f in found:
        f["block_spread"] = spread
        f["levels"] = e
        f["slope"] = slope
    return found, thr


def _split_index(x, y, lo, hi, slope, level_before, step):
    """The first message after a clock step of ``step`` (ns in y) inside messages ``[lo, hi)``.

    With r = y - slope·x and the floor ``level_before`` before the step: after a downward step a message
    with r below the old floor (by a margin ``max(0.15·|step|, 0.1 ms)``) can only come after the step, so
    the split is the first such message; after an upward step a message below the new floor can only come
    before it, so the split follows the last such message. (Messages in between are consistent with both
    clocks; there are ~exp(-|step|/λ)/(1-exp(-|step|/λ)) of them per step, λ the mean jitter.)
    """
    r = y[lo:hi] - slope * x[lo:hi]
    margin = max(0.15 * abs(step), 0.1 * NS_PER_MS)
    if step > 0:
        below = np.flatnonzero(r < level_before + step - margin)
        return lo + (int(below[-1]) + 1 if below.size else 0)
    below = np.flatnonzero(r < level_before - margin)
    return lo + (int(below[0]) if below.size else 0)


@njit(cache=True)
def _segment_dp(r, lam, min_len, penalty):
    """The dynamic programme of :func:`_segment_levels`: per end j, the best start i of the last stretch
    (ties: the smallest i)."""
    m = len(r)
    cs = np.zeros(m + 1)
    for i in range(m):
        cs[i + 1] = cs[i] + r[i]
    best = np.full(m + 1, np.inf)
    best[0] = -penalty
    arg = np.zeros(m + 1, dtype=np.int64)
    for j in range(min_len, m + 1):
        mn = np.inf
        bj = np.inf
        aj = 0
        for i in range(j - 1, -1, -1):
            if r[i] < mn:
                mn = r[i]
            if i <= j - min_len:
                c = best[i] + penalty + (cs[j] - cs[i] - (j - i) * mn) / lam
                if c <= bj:
                    bj = c
                    aj = i
        best[j] = bj
        arg[j] = aj
    return arg


def _segment_levels(r: np.ndarray, lam: float, min_len: int, penalty: float) -> list[int]:
    """Optimal partition of ``r`` (latency residuals, ns, in arrival order) into stretches of constant floor:
    each stretch's messages are its floor plus ``Exp(λ)``, whose maximum-likelihood floor is the stretch's
    minimum, so a stretch costs ``Σ(r - min r)/λ`` nats; every stretch costs ``penalty`` more and holds at least
    ``min_len`` messages (dynamic programme, O(m²)). Returns the first index of each stretch but the first."""
    m = len(r)
    arg = _segment_dp(np.asarray(r, dtype=np.float64), float(lam), int(min_len), float(penalty))
    cuts, j = [], m
    while j > 0:
        j = int(arg[j])
        if j > 0:
            cuts.append(j)
    return sorted(cuts)


def refine_merged_steps(x: np.ndarray, y: np.ndarray, detail: list[dict], found: list[dict], thr: float,
                        cong_g: list, p: AlignParams, grid: tuple | None = None) -> list[dict]:
    """Split change points into the several clock steps they may hold (messages in the grid-clean order).

    The change points compare medians of ``jump_window_blocks`` block minima on each side, so steps closer
    than that window (2 × 5 blocks of 25 messages: 50 s at 5 Hz) merge: three +1.2 ms steps 8 s apart at
    5 Hz were found as one +3.6 ms step (at 10 Hz as one of 2.4 ms, or two misplaced), the 40-80 messages
    between them on the wrong clock by 1.2-2.4 ms and the bound blind to it. Change points between clean
    stretches (no congested run next to them) closer than two windows form one region; around it (two
    windows each side: the change point may sit on any of the steps it merged) the
    latencies, detrended by the local drift (the envelopes of the outer quarters), are cut at message level
    into stretches of constant floor (:func:`_segment_levels`, penalty ``1.5·ln m`` nats per stretch, ≥ 10 messages
    each). A cut counts only where both the floors (minima) and the lower quartiles of its two stretches move
    the same way, by ``thr`` and ``thr/2`` (a single late stamp moves a minimum, not a quartile). Where the
    stamps lie on a grid (``grid`` = (phase of each message, period, σ_grid)), every cut must also move the
    grid phase by its step (within half of it: :func:`_phase_confirms`): a narrow congestion burst, whose
    rise the cuts also split, moves no phase. The cuts replace the region's change points when there are
    more of them and all are confirmed; otherwise the change points stay (and are classified as before).
    """
    if not detail or not found:
        return detail
    n, w = len(y), (p.jump_window_blocks + 2) * p.block_size
    slope = float(found[0].get("slope", 0.0))
    cong = [(a, b) for a, b, _ in cong_g]
    groups: list[list[int]] = []
    for i, d in enumerate(detail):
        clean = d["hi"] <= d["lo"] and not any(c0 < d["split"] + w and c1 > d["split"] - w for c0, c1 in cong)
        if clean and groups and groups[-1][-1] == i - 1 and detail[i - 1]["split"] + 2 * w > d["split"] \
                and groups[-1][0] >= 0:
            groups[-1].append(i)
        else:
            groups.append([i] if clean else [-1 - i])
    out: list[dict] = []
    for g in groups:
        if g[0] < 0:
            out.append(detail[-1 - g[0]])
            continue
        first, last = detail[g[0]], detail[g[-1]]
        # the change point may sit on any of the steps it merged: two windows each side
        a0 = max(detail[g[0] - 1]["split"] + 1 if g[0] else 0, first["split"] - 2 * w)
        b0 = min(detail[g[-1] + 1]["split"] - 1 if g[-1] + 1 < len(detail) else n, last["split"] + 2 * w)
        parts = _region_cuts(x[a0:b0], y[a0:b0] - slope * x[a0:b0], thr) if b0 - a0 >= 40 else []
        total, found_total = sum(j for _, j in parts), sum(detail[i]["jump_ns"] for i in g)
        # the cuts replace a group they outnumber, or match in number when it holds several change points (a
        # plateau's two steps were two coarse change points, the cuts place them to the message: review 14d)
        if len(parts) < len(g) or len(parts) == len(g) == 1 \
                or (abs(found_total) >= thr and np.sign(total) != np.sign(found_total)) \
                or (grid is not None and not _phase_confirms(grid, a0, b0, parts)):
            out.extend(detail[i] for i in g)
            continue
        out.extend({"split": a0 + c, "jump_ns": jump, "lo": a0 + c, "hi": a0 + c, "refined": True}
                   for c, jump in parts)
    return out


def _phase_confirms(grid: tuple, a0: int, b0: int, parts: list[tuple[int, float]]) -> bool:
    """Every cut of ``parts`` (region [a0, b0)) moves the stamps' grid phase by its step: the circular
    medians of the phases of (at most 50) messages on each side, within its stretches, differ by ``-step``
    (a stamp step of +s lowers ``log - publish`` by s) to within half of it and by more than
    ``max(0.25 ms, 6·σ_level)``."""
    phase, period, sigma = grid
    edges = [a0, *[a0 + c for c, _ in parts], b0]
    for k, (c, jump) in enumerate(parts):
        b_lo, mid, a_hi = max(edges[k], edges[k + 1] - 50), edges[k + 1], min(edges[k + 2], edges[k + 1] + 50)
        before = _circular_median(phase[b_lo:mid], period)
        after = _circular_median(phase[mid:a_hi], period)
        delta = float(_wrap(after - before, period))
        level = 6.0 * 1.2533 * sigma * math.sqrt(2.0 / max(min(mid - b_lo, a_hi - mid), 1))
        if abs(delta) <= max(0.25 * NS_PER_MS, level) or abs(float(_wrap(delta + jump, period))) > 0.5 * abs(jump):
            return False
    return True


def _region_cuts(xs: np.ndarray, r: np.ndarray, thr: float) -> list[tuple[int, float]]:
    """Confirmed floor changes [(index, step ns)] of the detrended latencies ``r`` of one region."""
    q = max(10, len(r) // 4)              # local drift: the envelopes of the outer messages on each side
    (_, s1), (_, s2) = envelope_line(xs[:q], r[:q]), envelope_line(xs[-q:], r[-q:])
    r = r - 0.5 * (s1 + s2) * (xs - xs[0])
    floor = minimum_filter1d(r, size=min(25, len(r)), mode="nearest")
    lam = max(float(np.median(r - floor)) / math.log(2.0), 0.05 * NS_PER_MS)
    rc = np.minimum(r, floor + 6.0 * lam)                          # spikes do not move a floor
    cuts = _segment_levels(rc, lam, 10, 1.5 * math.log(len(r)))
    return _confirmed_cuts(rc, cuts, thr)


def _confirmed_cuts(r: np.ndarray, cuts: list[int], thr: float) -> list[tuple[int, float]]:
    """The cuts of :func:`_segment_levels` whose two stretches differ in floor *and* lower quartile by at
    least ``thr``, the same way (cuts that fail are removed and the stretches re-measured): [(cut, step)]."""
    cuts = list(cuts)
    while True:
        edges = [0, *cuts, len(r)]
        seg = [r[a:b] for a, b in zip(edges[:-1], edges[1:])]
        lo = [float(v.min()) for v in seg]
        qu = [float(np.percentile(v, 25)) for v in seg]
        bad = [k for k in range(len(cuts)) if not (abs(lo[k + 1] - lo[k]) >= thr and abs(qu[k + 1] - qu[k]) >= 0.5 * thr
                                                   and np.sign(lo[k + 1] - lo[k]) == np.sign(qu[k + 1] - qu[k]))]
        if not bad:
            return [(c, lo[k + 1] - lo[k]) for k, c in enumerate(cuts)]
        cuts.pop(min(bad, key=lambda k: abs(lo[k + 1] - lo[k])))


def edge_steps(x: np.ndarray, y: np.ndarray, detail: list[dict], found: list[dict], thr: float, cong_g: list,
               p: AlignParams, grid) -> tuple[list[dict], list]:
    """Clock steps in the first and last ``E = (jump_window_blocks + 1)·block_size`` messages (150) of a channel,
    which the change points do not see (messages in the grid-clean order; returns ``detail`` with them added).

    The change points compare medians of up to ``jump_window_blocks`` block minima on each side; at a channel's
    start or end one side holds a block or two, and a block that mixes two clocks shows the lower one: a
    +5 ms step 3-12 s after the start of a 5 Hz channel (15-60 messages on the other clock, higher) left no
    change point (review 14d: 153 of 1,152 edge runs silent at 5-50 Hz x 160 s). Here the latencies of the
    first and last ``2E`` messages, detrended by the block minima's drift (:func:`_block_slope`), are cut at
    message level into stretches of constant floor as in :func:`refine_merged_steps` (each stretch's messages
    its floor plus ``Exp(λ)``: cost ``Σ(r - min r)/λ`` nats, ``1.5·ln m`` per stretch, ≥ 10 messages; a cut
    counts where floor and lower quartile move the same way by ``thr`` and ``thr/2``: :func:`_confirmed_cuts`).
    The same cut runs around the short plateaus of :func:`_short_plateaus` anywhere in the channel; there a cut
    counts only where the grid confirms it (or it is of ``max_latency_ms`` or more). A cut of ``max_latency_ms``
    or more is a clock step or reset whatever the grid says (a step of whole periods
    keeps the phase: +1000 ms at 5 Hz) and ends a congested run around it (the run was that clock's stretch;
    returned: (detail, congestion)). Any other cut within ``E`` of the end that lies clear (two blocks) of
    congestion is a clock step where the stamp grid
    confirms it (its phase moves by ``-step``, :func:`_phase_confirms`) or where there is no grid; it replaces a
    change point within two blocks that measured a step differing by more than ``max(thr, |step|/2)`` (a block
    mixing two clocks shows the lower: a +50 ms step 4 s after the start at 5 Hz was a change point of -0.73 ms)
    and is dropped next to one of its size. A cut the grid does not confirm is the link's (congestion at the end,
    say) and left as it was. ``grid``: (phases, period, σ_grid) as in :func:`refine_merged_steps`, None, or a
    function returning either (called only when a cut needs it)."""
    n = len(y)
    e_len = (p.jump_window_blocks + 1) * p.block_size
    if n < 40:
        return detail, cong_g
    xb, yb, _, _ = _block_stats(x, y, p.block_size)
    slope = float(found[0]["slope"]) if found else (_block_slope(xb, yb) if len(yb) >= 2 else 0.0)
    busy = [(a, b) for a, b, _ in cong_g]
    out = list(detail)
    regions = [(0, min(2 * e_len, n), True)] + ([(max(n - 2 * e_len, 0), n, True)] if n > 2 * e_len else [])
    regions += [(a, b, False) for a, b in _short_plateaus(xb, yb - slope * xb, thr, p, n)]
    for a0, b0, at_end in regions:
        parts = _region_cuts_global(x[a0:b0], y[a0:b0] - slope * x[a0:b0], thr)
        edges = [a0, *[a0 + c for c, _ in parts], b0]
        for q, (c, jump) in enumerate(parts):
            at = a0 + c
            lo_q, hi_q = edges[q], edges[q + 2]        # the phase levels on each side stay within the cut's stretches
            if at_end and not (at < e_len or at >= n - e_len):
                continue
            huge = abs(jump) >= p.max_latency_ms * NS_PER_MS       # no link explains it: a clock's step or reset
            inside = [(lo, hi) for lo, hi in busy if lo - 2 * p.block_size < at < hi + 2 * p.block_size]
            if inside and not huge:
                continue
            near = [d for d in out if abs(at - d["split"]) < 2 * p.block_size and not d.get("edge")]
            # a change point next to it that measured another step (a block mixing two clocks shows the lower):
            # the message-level cut, confirmed by the grid, replaces it; one of the same size stands
            if any(abs(d["jump_ns"] - jump) <= max(thr, 0.5 * abs(jump)) for d in near) or \
                    any(d.get("edge") and abs(at - d["split"]) < 10 for d in out):   # the same cut from two regions
                continue
            g = grid() if callable(grid) else grid
            if g is not None and not huge and not _phase_confirms(g, lo_q, hi_q, [(at - lo_q, jump)]):
                continue
            if g is None and not huge and not at_end:      # inside a channel only the grid tells a step from a burst
                continue
            out = [d for d in out if d not in near]
            out.append({"split": at, "jump_ns": jump, "lo": at, "hi": at, "refined": True, "edge": True})
            cong_g = [cg for cg in cong_g if (cg[0], cg[1]) not in inside]
            busy = [b for b in busy if b not in inside]
    return sorted(out, key=lambda d: d["split"]), cong_g


def _short_plateaus(xb: np.ndarray, eb: np.ndarray, thr: float, p: AlignParams, n: int) -> list[tuple[int, int]]:
    """Message regions around runs of at most ``jump_window_blocks - 1`` block minima (detrended, ``eb``) that lie
    ``thr`` or more off the running median of 2k - 1 blocks, all to one side: a plateau between two opposite
    steps too short for the change points (their medians of k blocks on each side do not move for fewer than
    k/2 blocks: review 14d, 50 messages at 5 Hz 1.5-2.5 ms off, ok with true p99 1.5-2.9 ms). Each region spans
    the run and two blocks on each side (:func:`edge_steps` cuts it at message level)."""
    k, blk = p.jump_window_blocks, p.block_size
    if len(eb) < 2 * k + 1:
        return []
    dev = eb - _running_median(eb, 2 * k - 1)
    side = np.where(dev >= thr, 1, np.where(dev <= -thr, -1, 0))
    out, j = [], 0
    while j < len(side):
        if side[j] == 0:
            j += 1
            continue
        e = j
        while e + 1 < len(side) and side[e + 1] == side[j]:
            e += 1
        if e - j + 1 < k:
            out.append((max((j - 2) * blk, 0), min((e + 3) * blk, n)))
        j = e + 1
    return out


def _region_cuts_global(xs: np.ndarray, r: np.ndarray, thr: float) -> list[tuple[int, float]]:
    """Confirmed floor changes [(index, step ns)] of latencies ``r`` already detrended (:func:`edge_steps`). The
    cuts are placed on ``r`` clipped at its running floor + 6λ (spikes do not pull a cut) and confirmed on ``r``
    itself: minima and lower quartiles are not moved by spikes, while the clipping, whose running floor reaches
    across a step, shrinks a tall step to ~6λ (a 50 ms step measured as 9.8 ms, which its grid phase then did not
    confirm)."""
    floor = minimum_filter1d(r, size=min(25, len(r)), mode="nearest")
    lam = max(float(np.median(r - floor)) / math.log(2.0), 0.05 * NS_PER_MS)
    rc = np.minimum(r, floor + 6.0 * lam)                          # spikes do not move a floor
    cuts = _segment_levels(rc, lam, 10, 1.5 * math.log(len(r)))
    return _confirmed_cuts(r, cuts, thr) if cuts else []


def classify_changes(found: list[dict], thr: float, p: AlignParams, n: int, e: np.ndarray | None = None,
                     detail: list | None = None, phase_check=None,
                     ) -> tuple[list[int], list[tuple[int, int, float]], list[dict]]:
    """Turn change points into clock steps, congestion bursts and stamp bursts.

    The change points cut the block minima into level stretches. A stretch whose latency spread (median
    block q75-q25) exceeds ``congestion_spread_ratio`` times the stream's typical spread is a congestion
    *candidate*; it is congestion (:func:`_congestion_kind`) only where its level can be one: congestion adds
    latency (``ℓ ≥ 0``), so its level ``L`` (median block minimum) lies at least ``thr`` above the lower of
    its neighbours' levels next to it, and below ``max_latency_ms`` above them; a run touching the channel's
    start or end (one neighbour only) must also keep the stamps' grid phase (``phase_check``), and one in the
    interior that lies above both and moves the grid phase by ``-L`` against both is two clock steps. Congestion
    is left out of the fit and its messages take the clock of the stretch before them; a candidate that fails
    is a clean level stretch (its level changes are steps). An end run that cannot be checked on a grid (no
    grid, ``phase_check`` None or returning None) stays congestion and is reported ambiguous (verdict at best
    degraded; its messages' bound grows by ``L``). (Before review 14d the spread alone decided: levels
    -0.3 ... -50 ms and +157 s were taken as congestion at channel ends, their steps and resets unseen.)
    Between the remaining (clean) stretches:

    * levels equal within the threshold: the same clock, no split (a stretch of at most one block between
      them that lies lower is a burst of late stamps, left to the outlier test: one late stamp sets a block's
      minimum; a longer one is two clock steps, which fits a burst of late stamps as well: either way its
      messages get their own clock; one that lies higher without a wider spread is a constant extra latency
      *or* two opposite clock steps: taken as two steps, reported ``ambiguous`` unless the grid phase moved by
      both steps, :func:`_steps_on_grid`);
    * levels differ: a clock step (or reset); the stream is split at the first change point after the
      earlier stretch.

    ``phase_check(start, stop, ref_start, ref_stop, level_ns)`` (message positions): "same" when the grid phase
    of messages ``[start, stop)`` equals that of ``[ref_start, ref_stop)``, "step" when it moved by ``-level``
    (within half of it), "moved" otherwise, None without a grid.
    Returns (split message indices, congestion [(start, stop, level_ns)], ambiguous [{start, stop, level_ms}]).
    ``detail`` (a list, if given) receives per split ``{split, jump_ns, lo, hi}``: the step lies somewhere in
    messages ``[lo, hi)`` (the congested run between the two clean stretches; ``lo == hi`` when they adjoin).
    """
    if not found:
        return [], [], []
    k = p.jump_window_blocks
    stretches = _level_stretches(found, p, n, e)
    ambiguous = []
    kinds = [_congestion_kind(stretches, i, thr, p, n, phase_check) if s["congested"] else "clean"
             for i, s in enumerate(stretches)]
    for s, kind in zip(stretches, kinds):
        s["congested"] = kind in ("congestion", "unverified")
        if kind == "unverified":
            ambiguous.append({"start": s["start"], "stop": s["stop"], "level_ms": s["extra"] / NS_PER_MS,
                              "spread_ratio": s["ratio"], "why": "congestion at the channel's start or end that "
                              "no stamp grid confirms (it may be a clock step)"})
    # a congested run spans at least its blocks: the split indices of its two ends can collapse onto one another
    # (a 20 s burst at 5 Hz was one message wide: its 100 messages entered the fit, the envelope followed them)
    congestion = [(min(s["start"], s["b0"] * p.block_size), max(s["stop"], min(s["b1"] * p.block_size, n)), s["level"])
                  for s in stretches if s["congested"]]
    clean = [s for s in stretches if not s["congested"]]
    for c in congestion:                       # level of a burst relative to the clean stretch before it
        before = [s for s in clean if s["stop"] <= c[0]]
        congestion[congestion.index(c)] = (c[0], c[1], c[2] - (before[-1]["level"] if before else 0.0))
    splits = []
    i = 0
    while i + 1 < len(clean):
        a, b = clean[i], clean[i + 1]
        c = clean[i + 2] if i + 2 < len(clean) else None
        jump = b["head"] - a["tail"]                     # levels compared next to the boundary
        short = (b["b1"] - b["b0"]) <= 2 * k
        same_ac = c is not None and abs(c["head"] - a["tail"]) < thr
        if b["b1"] - b["b0"] <= 1 and same_ac and abs(jump) >= thr and jump < 0:   # late-stamp burst
            clean.pop(i + 1)
            continue
        if abs(jump) >= thr:
            if short and same_ac and jump > 0 and not _steps_on_grid(b, a, c, phase_check):
                ambiguous.append({"start": b["start"], "stop": b["stop"], "level_ms": jump / NS_PER_MS,
                                  "spread_ratio": b["ratio"]})
            # split where the earlier stretch ends (a congested run in between goes with the earlier clock)
            splits.append(b["start"])
            if detail is not None:
                detail.append({"split": b["start"], "jump_ns": jump, "lo": a["stop"], "hi": b["start"]})
        i += 1
    return sorted(set(s for s in splits if 0 < s < n)), congestion, ambiguous


def _level_stretches(found: list[dict], p: AlignParams, n: int, e: np.ndarray | None) -> list[dict]:
    """The level stretches between the change points ``found`` (:func:`classify_changes`): blocks [b0, b1),
    messages [start, stop), level (median block minimum), head and tail (the levels next to each end, over
    ``jump_window_blocks``), spread (median block q75-q25) and its ratio to the channel's typical spread, and
    whether that ratio makes it a congestion candidate."""
    k = p.jump_window_blocks
    spread = found[0]["block_spread"]
    nb = len(spread)
    typical = float(np.median(spread)) if nb else 0.0
    cuts = [0] + [f["block"] + 1 for f in found] + [nb]
    idx = [0] + [int(f["index"]) for f in found] + [n]
    stretches = []
    for i in range(len(cuts) - 1):
        b0, b1 = cuts[i], max(cuts[i + 1], cuts[i] + 1)
        lvl = float(np.median(e[b0:b1])) if e is not None and b1 > b0 else 0.0
        head = float(np.median(e[b0:min(b1, b0 + k)])) if e is not None else 0.0   # level next to each end
        tail = float(np.median(e[max(b0, b1 - k):b1])) if e is not None else 0.0
        wide = float(np.median(spread[b0:b1])) if b1 > b0 else 0.0
        ratio = wide / typical if typical > 0 and b1 > b0 else 0.0
        stretches.append({"b0": b0, "b1": b1, "start": idx[i], "stop": idx[i + 1], "level": lvl, "head": head,
                          "tail": tail, "congested": ratio > p.congestion_spread_ratio, "ratio": ratio,
                          "spread": wide})
    return stretches


def _congestion_kind(stretches: list[dict], i: int, thr: float, p: AlignParams, n: int, phase_check) -> str:
    """What the wide-spread stretch ``i`` is (:func:`classify_changes`): "congestion", "clean" (a clock
    stretch: its level changes are steps) or "unverified" (congestion at a channel end that no grid checks).

    With ``L`` its level and ``N`` its neighbours' levels next to it (the nearest stretch of a normal spread on each
    side: the previous one's tail, the next one's head; wide stretches next to it belong to the same burst):
    congestion adds ``ℓ ≥ 0`` to the latency of the clock it rides on, and a clock step inside the run leaves its
    level between the two clocks' floors, so ``L - min(N) ≥ thr`` is necessary (review 14d: runs at -0.3 ... -50 ms
    were taken as congestion), and ``L - min(N) < max_latency_ms`` (a +157 s "burst" is a reset), and so is its
    spread (the median block q75-q25: a link whose latency stays below max_latency_ms makes no wider one). A run
    with one neighbour (touching the start or end of the channel) cannot show a second floor to compare with: its
    grid phase must equal the neighbour's (``phase_check`` "same"); a moved phase makes it a clock stretch, no grid
    makes it "unverified". An interior run above both neighbours whose phase moved by ``-L`` against both (within
    half of it) is two clock steps, not congestion (the stamps moved; a link does not move the sender's sampling
    grid)."""
    s = stretches[i]
    nbs = []            # the nearest stretch of a normal spread on each side (wide neighbours: the same burst)
    before = [t for t in stretches[:i] if not t["congested"]]
    after = [t for t in stretches[i + 1:] if not t["congested"]]
    if before:
        nbs.append((before[-1]["tail"], before[-1]))
    if after:
        nbs.append((after[0]["head"], after[0]))
    if not nbs:
        return "congestion"
    low = min(v for v, _ in nbs)
    s["extra"] = s["level"] - low
    if not thr <= s["extra"] < p.max_latency_ms * NS_PER_MS or not s.get("spread", 0.0) < p.max_latency_ms * NS_PER_MS:
        return "clean"

    def check(nb, level):
        if phase_check is None:
            return None
        ref = (max(nb["start"], nb["stop"] - 50), nb["stop"]) if nb["stop"] <= s["start"] else \
            (nb["start"], min(nb["stop"], nb["start"] + 50))
        return phase_check(s["start"], s["stop"], ref[0], ref[1], level)

    edge = len(nbs) == 1
    if edge:
        v, nb = nbs[0]
        got = check(nb, s["level"] - v)
        return "unverified" if got is None else ("congestion" if got == "same" else "clean")
    if all(s["level"] - v >= thr for v, _ in nbs) and all(check(nb, s["level"] - v) == "step" for v, nb in nbs):
        return "clean"
    return "congestion"


def _steps_on_grid(b: dict, a: dict, c: dict, phase_check) -> bool:
    """Whether the stamps' grid phase of the raised stretch ``b`` moved against both neighbours ``a`` (before) and
    ``c`` (after) by minus their level differences (:func:`_phase_check` "step"): two clock steps, not a
    constant extra latency of the link, which moves no sampling grid (the plateau is then not ambiguous)."""
    if phase_check is None:
        return False
    ref_a = (max(a["start"], a["stop"] - 50), a["stop"])
    ref_c = (c["start"], min(c["stop"], c["start"] + 50))
    return phase_check(b["start"], b["stop"], *ref_a, b["head"] - a["tail"]) == "step" and \
        phase_check(b["start"], b["stop"], *ref_c, b["tail"] - c["head"]) == "step"


def _phase_check(grid: tuple | None):
    """The ``phase_check`` of :func:`classify_changes` on ``grid`` = (phase of each grid-clean message, period,
    σ_grid), or None without a grid. The phase levels are circular medians; they differ when
    ``|Δ| > max(0.25 ms, 6·σ_level)``, σ_level = 1.25·σ_grid·sqrt(2/m) (m: the fewer messages of the two), as
    in :func:`locate_step_on_grid`; a latency level change ``L`` from a clock step moves the phase by ``-L``
    (mod T)."""
    if grid is None:
        return None
    phase, period, sigma = grid

    def check(a: int, b: int, r0: int, r1: int, level: float) -> str | None:
        if b - a < 5 or r1 - r0 < 5:
            return None
        delta = float(_wrap(_circular_median(phase[a:b], period) - _circular_median(phase[r0:r1], period), period))
        floor = max(0.25 * NS_PER_MS, 6.0 * 1.2533 * sigma * math.sqrt(2.0 / min(b - a, r1 - r0)))
        if abs(delta) <= floor:
            return "same"
        return "step" if abs(float(_wrap(delta + level, period))) <= 0.5 * abs(level) else "moved"
    return check


# ------------------------------------------------------------------------------------------- fits
def _local_outliers(x: np.ndarray, y: np.ndarray, p: AlignParams) -> np.ndarray:
    """Stamps far below (or latencies far above) a running median of the block minima of one segment."""
    n = len(x)
    block = max(2, min(p.block_size, n // 8))
    xb, yb, _, _ = _block_stats(x, y, block)
    if len(xb) < 3:
        return y > np.min(y) + p.max_latency_ms * NS_PER_MS
    ref_b = _running_median(yb, 9)
    res = yb - ref_b
    sigma = 1.4826 * float(np.median(np.abs(res - np.median(res))))
    order = np.argsort(xb, kind="stable")
    ref = np.interp(x, xb[order], ref_b[order])
    r = y - ref
    return (r < -max(p.outlier_min_ms * NS_PER_MS, p.outlier_mad_k * sigma)) | (r > p.max_latency_ms * NS_PER_MS)


@dataclass
class Piecewise:
    """A piecewise-linear clock model in one segment: ``y ≈ a_i + b_i x`` for ``x`` in piece i."""

    edges: np.ndarray               # K+1 piece edges in x (ns since the segment's first stamp)
    a: np.ndarray
    b: np.ndarray

    def __call__(self, x: np.ndarray) -> np.ndarray:
        i = np.clip(np.searchsorted(self.edges, x, side="right") - 1, 0, len(self.a) - 1)
        return self.a[i] + self.b[i] * x


def fit_piecewise(x: np.ndarray, y: np.ndarray, p: AlignParams) -> tuple[Piecewise, dict]:
    """Lower-envelope fit with a drift that may vary: K equal pieces, K in {1, 2, 4, ...}.

    Criterion (stated): BIC on the block minima, ``nb·ln(mean r²) + 2K·ln(nb)`` (r = block minimum minus the
    model, two parameters per piece), pieces at least ``piece_min_s`` long and with ``min_samples``
    messages. A constant drift wins unless the curvature shows above the noise of the block minima.
    """
    lo, hi = float(x.min()), float(x.max())
    span_s = (hi - lo) / 1e9
    kmax = int(max(1, min(p.max_pieces, span_s // max(p.piece_min_s, 1e-9))))
    best = None
    xb, yb, _, _ = _block_stats(x, y, max(2, min(p.block_size, len(x) // 8)))
    k = 1
    while k <= kmax:
        edges = np.linspace(lo, hi, k + 1)
        edges[-1] = np.nextafter(hi, np.inf)
        a, b = np.zeros(k), np.zeros(k)
        ok = True
        which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, k - 1)
        for i in range(k):
            m = which == i
            if m.sum() < p.min_samples:
                ok = False
                break
            a[i], b[i] = envelope_line(x[m], y[m])
        if not ok:
            break
        model = Piecewise(edges, a, b)
        r = yb - model(xb)
        nb = max(len(r), 1)
        bic = nb * np.log(float(np.mean(r * r)) + (1e-3 * NS_PER_MS) ** 2) + 2 * k * np.log(nb)
        if best is None or bic < best[0]:
            best = (bic, model)
        k *= 2
    if best is None:
        a, b = envelope_line(x, y)
        best = (0.0, Piecewise(np.array([lo, np.nextafter(hi, np.inf)]), np.array([a]), np.array([b])))
    model = best[1]
    return model, {"pieces": int(len(model.a)), "criterion": "BIC on block minima"}


#: Quantile levels of the latency residuals used to fit exp-latency + Gaussian stamp noise (EMG).
_EMG_Q = (0.02, 0.10, 0.40)


def _emg_table():
    """Quantiles of the unit-λ EMG ``Exp(1) + N(0, s²)`` at :data:`_EMG_Q` for a grid of s, by inverting its
    closed-form CDF ``F(x) = Φ(x/s) - exp(s²/2 - x)·Φ(x/s - s)`` on a fine grid (log-space for the product)."""
    s = np.r_[0.0, np.geomspace(0.005, 30.0, 160)]
    q = np.empty((len(s), len(_EMG_Q)))
    q[0] = -np.log1p(-np.asarray(_EMG_Q))
    v = s[1:, None]
    u = np.linspace(0.0, 1.0, 6000)[None, :]
    x = -8.0 * v + u * (16.0 * v + 3.0)
    cdf = special.ndtr(x / v) - np.exp(v * v / 2.0 - x + special.log_ndtr(x / v - v))
    cdf = np.maximum.accumulate(np.clip(cdf, 0.0, 1.0), axis=1)
    for i in range(len(s) - 1):
        q[i + 1] = np.interp(_EMG_Q, cdf[i], x[i])
    ratio = (q[:, 2] - q[:, 1]) / (q[:, 1] - q[:, 0])
    ratio = np.minimum.accumulate(ratio)       # monotone (flat below s ≈ 0.01: not resolvable)
    return s, q, ratio


_EMG = None


def stamp_noise(r: np.ndarray) -> dict[str, float]:
    """Fit latency residuals ``r`` (ns) as ``μ + Exp(λ) - N(0, σ²)``: exponential link jitter above the
    floor plus Gaussian noise on the stamps, from three quantiles (2 %, 10 %, 40 %: the spikes above do
    not matter). Returns σ (stamp noise), λ (mean jitter) and μ (where the noise-free floor lies, relative
    to the envelope; the envelope of noisy stamps sits on their lowest noise, below the floor)."""
    global _EMG
    if _EMG is None:
        _EMG = _emg_table()
    s_grid, q_unit, ratio = _EMG
    if len(r) < 50:
        return {"sigma_ns": float("nan"), "lambda_ns": float("nan"), "mu_ns": 0.0}
    q = np.quantile(r, _EMG_Q)
    if q[1] - q[0] <= 0:
        return {"sigma_ns": 0.0, "lambda_ns": float(q[2] - q[0]), "mu_ns": 0.0}
    rho = (q[2] - q[1]) / (q[1] - q[0])
    # ratio decreases with s: find s with ratio(s) = rho
    i = int(np.clip(np.searchsorted(-ratio, -rho), 1, len(s_grid) - 1))
    r0, r1 = ratio[i - 1], ratio[i]
    w = 0.0 if r0 == r1 else float(np.clip((r0 - rho) / (r0 - r1), 0.0, 1.0))
    s = s_grid[i - 1] + w * (s_grid[i] - s_grid[i - 1])
    qu = q_unit[i - 1] + w * (q_unit[i] - q_unit[i - 1])
    lam = float((q[2] - q[0]) / (qu[2] - qu[0]))
    mu = float(q[1] - lam * qu[1])
    return {"sigma_ns": float(s * lam), "lambda_ns": lam, "mu_ns": mu}


def _constant(y: np.ndarray) -> float:
    """Too few messages for a drift: a constant offset at the lowest plausible delay."""
    return float(np.median(np.sort(y)[: max(1, len(y) // 4)]))


def _fit_segments(ts, yf, y0, bounds, bad_stamp, congested, step_of, floor_ns, p: AlignParams, exclude=None):
    """Per segment between clock steps: a local outlier test and the piecewise lower envelope of ``yf``
    (a constant where too few clean messages remain). Returns (envelope, fitted, outlier, constant, segments,
    methods)."""
    n = len(ts)
    env = np.zeros(n)
    fitted = np.zeros(n, dtype=bool)
    outlier = bad_stamp.copy()
    constant_seg = np.zeros(n, dtype=bool)
    segments, methods = [], set()
    for s, e in zip(bounds[:-1], bounds[1:]):
        xs0 = int(ts[s:e].min())
        x = (ts[s:e] - xs0).astype(np.float64)
        y = yf[s:e]
        cand = ~bad_stamp[s:e] & ~congested[s:e]
        if exclude is not None and (cand & ~exclude[s:e]).sum() >= p.min_samples:
            cand &= ~exclude[s:e]         # re-stamped messages: their latency carries the sample jitter
        if cand.sum() < p.min_samples:
            c = _constant(y[cand] if cand.any() else y)
            env[s:e] = c
            constant_seg[s:e] = True
            methods.add("constant")
            segments.append({"start": int(s), "stop": int(e), "n": int(e - s), "method": "constant",
                             "offset_ns": int(-(y0 + round(c) - floor_ns)), "drift_ppm": 0.0, "t_sensor0_ns": xs0,
                             "pieces": 1})
            continue
        ci = np.flatnonzero(cand)
        local = _local_outliers(x[ci], y[ci], p)
        outlier[s + ci[local]] = True
        fi = ci[~local]
        if len(fi) < 2:
            fi = ci
        model, info = fit_piecewise(x[fi], y[fi], p)
        env[s:e] = model(x)
        fitted[s + fi] = True
        methods.add("envelope")
        span = max(float(x[fi].max() - x[fi].min()), 1.0)
        b_mean = float(model(np.array([x[fi].max()]))[0] - model(np.array([x[fi].min()]))[0]) / span
        a0, b0 = float(model.a[0]), float(model.b[0])
        segments.append({"start": int(s), "stop": int(e), "n": int(e - s), "method": "envelope",
                         "offset_ns": int(-(y0 + round(a0) - floor_ns)), "drift_ppm": float(-b_mean / (1.0 + b_mean) * 1e6),
                         "t_sensor0_ns": xs0, "pieces": info["pieces"],
                         "piece_drift_ppm": [round(float(-b / (1.0 + b) * 1e6), 3) for b in model.b]})
        if s > 0 and s in step_of:
            segments[-1]["step_ms"] = round(-step_of[s] / NS_PER_MS, 3)
    return env, fitted, outlier, constant_seg, segments, methods


def _span(gi, a: int, b: int, n: int) -> tuple[int, int]:
    """Message span [lo, hi) of the grid-clean positions [a, b) (``gi``: their message indices); a position past
    the last grid-clean message maps to ``n`` (the end of the stream)."""
    return (int(gi[a]) if a < len(gi) else n), (int(gi[b]) if b < len(gi) else n)


def _fault_spans(tl, gi, cong_g, amb_g, p: AlignParams):
    """Message spans of the congestion bursts and ambiguous plateaus found on the grid-clean messages ``gi``:
    (congested mask, congestion report, ambiguous height per message (ms), ambiguous report)."""
    n = len(tl)
    congested = np.zeros(n, dtype=bool)
    congestion = []
    for a, b, level in cong_g:
        lo, hi = _span(gi, a, b, n)
        if lo >= hi:         # a run that begins past the last grid-clean message holds no message
            continue
        # a burst starts and ends inside a block: the neighbouring block on each side is partly congested
        congested[max(lo - p.block_size, 0):min(hi + p.block_size, n)] = True
        congestion.append({"start_ns": int(tl[lo]), "stop_ns": int(tl[hi - 1]), "messages": hi - lo,
                           "extra_latency_ms": round(level / NS_PER_MS, 3)})
    ambiguous = np.zeros(n)
    amb_report = []
    for a in amb_g:
        lo, hi = _span(gi, a["start"], a["stop"], n)
        if lo >= hi:
            continue
        ambiguous[lo:hi] = abs(a["level_ms"])
        amb_report.append({"start_ns": int(tl[lo]), "stop_ns": int(tl[hi - 1]), "level_ms": round(a["level_ms"], 3),
                           "spread_ratio": round(a["spread_ratio"], 2), **({"why": a["why"]} if "why" in a else {})})
    return congested, congestion, ambiguous, amb_report


def _place_steps(ts, tl, gi, detail, bad_stamp, sigma_grid, ambiguous, p: AlignParams, unplaced: list | None = None):
    """Message indices of the clock steps (splits), their sizes (ns in y) and the steps hidden in congestion.

    The latencies place a step only to within the change-point window (``jump_window_blocks`` blocks each
    side), and not at all inside a congested run between the two clean stretches (the link never reached its
    floor there). Where the sender's stamps lie on a grid, the grid places it (:func:`locate_step_on_grid`:
    the stamps' grid phase moves by the step, whatever the link does) within the window and the congested run,
    kept clear of the neighbouring steps. Where the grid cannot (no grid, or no phase change there: a step of a
    clock that also schedules the sampling keeps the phase), the split stays where the latencies put it (after
    a congested run: at its end). If there was a congested run and no grid to check it against, every message
    of the run may be on the wrong clock by the step: its bound grows by ``|step|`` (``ambiguous``, in ms,
    updated in place). ``steps_in_congestion`` reports each step next to a congested run (``located``:
    ``stamp grid``, ``no grid``, ``no phase change``)."""
    n = len(ts)
    w = p.jump_window_blocks * p.block_size
    raw = []
    for d in detail:
        s = int(gi[d["split"]]) if d["split"] < len(gi) else n
        if 0 < s < n:
            lo = int(gi[d["lo"]]) if d["lo"] < len(gi) else n
            raw.append((s, lo if d["hi"] > d["lo"] else s, d["jump_ns"], bool(d.get("refined"))))
    raw.sort()
    refined = [r[3] for r in raw]
    raw = [r[:3] for r in raw]
    splits, step_of, hidden = set(), {}, []
    # the grid phase tells a step from a latency change only for steps well inside half a period
    period = (_grid_period(ts) or 0.0) if sigma_grid is not None and raw else 0.0
    no_phase = []           # (index in raw, lo, hi) of the steps the grid was checked for and showed no phase change
    for i, (s, run_lo, jump) in enumerate(raw):
        prev = raw[i - 1][0] if i else 0
        nxt = raw[i + 1][1] if i + 1 < len(raw) else n
        gl = int(np.searchsorted(gi, s)) if len(gi) else 0
        # the change-point window on both sides of the split and of a congested run before it: a burst found
        # from block minima may begin a few blocks after the step (or end before it)
        lo = max(min(run_lo, int(gi[max(gl - w, 0)]) if len(gi) else s) - (w if run_lo < s else 0), prev + 1)
        hi = min(int(gi[min(gl + w, len(gi) - 1)]) if len(gi) else s, nxt - 1, n - 1)
        if refined[i]:       # placed by the message-level floors: look near it, the phase levels clear of the others
            h = max(2, min(8, (s - prev) // 3, (nxt - s) // 3))
            lo, hi = max(s - h, prev + 1), min(s + h, nxt - 1, n - 1)
        reach = max(5, min(50, lo - prev - 1, nxt - hi - 1))
        info: dict = {}
        at = locate_step_on_grid(ts, lo, hi, bad_stamp, sigma_grid, p, reach=reach, size_ns=jump, info=info)
        located = at is not None and 0 < at < n
        if run_lo < s:
            how = "stamp grid" if located else ("no grid" if sigma_grid is None else "no phase change")
            if how != "stamp grid":       # the step may lie anywhere in the run: its messages may be off by it
                ambiguous[run_lo:s] = np.maximum(ambiguous[run_lo:s], abs(jump) / NS_PER_MS)
            hidden.append({"start_ns": int(tl[run_lo]), "stop_ns": int(tl[s - 1]),
                           "size_ms": round(-jump / NS_PER_MS, 3), "located": how})
        if not located and info.get("checked") and unplaced is not None and abs(jump) < 0.25 * period:
            # the latencies change level but the stamps' grid phase does not: a change of the link (a long
            # congestion the spread test missed), or a step of a clock that also schedules the sampling.
            # Which one cannot be told: reported as ambiguous (verdict at best degraded).
            unplaced.append({"start_ns": int(tl[max(lo, 0)]), "stop_ns": int(tl[min(max(hi, lo), n - 1)]),
                             "level_ms": round(-jump / NS_PER_MS, 3), "spread_ratio": None,
                             "why": "latency level change without a phase change of the stamp grid"})
        if not located and info.get("checked"):
            no_phase.append((i, lo, hi))
        if located:
            s = at
        splits.add(s)
        step_of[s] = jump
    if unplaced is not None:
        # A rise of the latency level and an equal fall back (within ``pair_tol`` of the larger) soon after
        # (``pair_max_s``), neither with a phase change of the checked stamp grid: a congestion burst, not two
        # opposite clock steps, whatever the steps' size relative to the period (above a quarter period the
        # test above is silent; measured: 200 Hz bursts of 1.3-2.2 ms passed as two steps, true p99 up to 10 ms).
        # Reported as ambiguous (verdict at best degraded); the burst's messages carry its height in the bound.
        for (i, lo_i, _), (j, _, hi_j) in zip(no_phase, no_phase[1:]):
            ji, jj = raw[i][2], raw[j][2]
            if (j != i + 1 or ji <= 0 or jj >= 0 or abs(ji + jj) > _PAIR_TOL * max(abs(ji), abs(jj))
                    or abs(ji) < 0.25 * period or tl[raw[j][0]] - tl[raw[i][0]] > _PAIR_MAX_S * NS_PER_S):
                continue
            a, b = raw[i][0], raw[j][0]
            ambiguous[a:b] = np.maximum(ambiguous[a:b], max(abs(ji), abs(jj)) / NS_PER_MS)
            unplaced.append({"start_ns": int(tl[max(lo_i, 0)]), "stop_ns": int(tl[min(max(hi_j, lo_i), n - 1)]),
                             "level_ms": round(-ji / NS_PER_MS, 3), "spread_ratio": None,
                             "why": "latency level rises and falls back without a phase change of the stamp grid"
                                    " (a congestion burst taken as two clock steps)"})
    return sorted(splits), step_of, hidden


def _lazy_grid(ts: np.ndarray, gi: np.ndarray, sigma_grid: float | None, p: AlignParams):
    """A function returning (phase of the grid-clean messages ``gi`` on the refined period, period, σ_grid), or
    None without a checked grid; computed once, on the first call (most channels never need it)."""
    memo: list = []

    def get():
        if not memo:
            period = _grid_period(ts) if sigma_grid is not None else None
            if period is None:
                memo.append(None)
            else:
                period_r, phase_r, _ = _refine_period(ts, period, p.stamp_window, force=True)
                memo.append((phase_r[gi], period_r, sigma_grid))
        return memo[0]
    return get


def fit_clock(t_sensor_ns: np.ndarray, t_log_ns: np.ndarray, params: AlignParams | None = None,
              floor_ns: int = 0) -> ClockFit:
    """Fit the clock of one channel from its (publish, log) stamp pairs, in arrival order.

    Order: stamp-grid outliers (:func:`stamp_outliers`), change points of the block minima
    (:func:`change_points`, :func:`classify_changes`), per segment a local outlier test and the piecewise
    lower envelope (:func:`fit_piecewise`), then the stamp-noise fit of the pooled residuals
    (:func:`stamp_noise`) shifts the envelope to the noise-free floor, and the p99 error bound follows
    from the residuals (module docstring, "What it knows about its own error").
    """
    p = params or AlignParams()
    ts = np.asarray(t_sensor_ns, dtype=np.int64)
    tl = np.asarray(t_log_ns, dtype=np.int64)
    n = len(ts)
    if n == 0:
        return ClockFit(np.zeros(0, np.int64), np.zeros(0), np.zeros(0, bool), [], "none", _empty_quality())
    if np.array_equal(ts, tl):
        q = _empty_quality()            # no sender clock: nothing fitted, no bound (None, not a verified 0)
        return ClockFit(tl.copy(), np.zeros(n), np.zeros(n, bool), [{"start": 0, "stop": n, "offset_ns": 0,
                        "drift_ppm": 0.0}], "none", q)
    bad_stamp, sigma_grid = stamp_outliers(ts, p, tl)
    ts_raw = ts
    ts, restamped = restamp_on_grid(ts, bad_stamp, sigma_grid)
    bad_stamp = bad_stamp & ~restamped
    y_int = tl - ts
    y0 = int(y_int[0])
    yf = (y_int - y0).astype(np.float64)
    xg = (ts - ts[0]).astype(np.float64)
    gi = np.flatnonzero(~bad_stamp)
    found, thr = change_points(xg[gi], yf[gi], p)
    detail: list[dict] = []
    grid_of = _lazy_grid(ts, gi, sigma_grid, p)
    splits_g, cong_g, amb_g = classify_changes(found, thr, p, len(gi), found[0]["levels"] if found else None,
                                               detail, lambda *a: (_phase_check(grid_of()) or (lambda *_: None))(*a))
    grid = grid_of() if len(detail) else None
    detail = refine_merged_steps(xg[gi], yf[gi], detail, found, thr, cong_g, p, grid)
    detail, cong_g = edge_steps(xg[gi], yf[gi], detail, found, thr if np.isfinite(thr) else p.jump_min_ms * NS_PER_MS,
                                cong_g, p, grid_of)
    congested, congestion, ambiguous, amb_report = _fault_spans(tl, gi, cong_g, amb_g, p)
    unplaced: list[dict] = []
    splits, step_of, hidden = _place_steps(ts, tl, gi, detail, bad_stamp, sigma_grid, ambiguous, p, unplaced)
    bounds = [0, *[s for s in splits if 0 < s < n], n]
    env, fitted, outlier, constant_seg, segments, methods = _fit_segments(ts, yf, y0, bounds, bad_stamp, congested,
                                                                          step_of, floor_ns, p, restamped)
    r = yf - env
    unfloored_segments(r, fitted & ~congested, bounds, tl, ambiguous, unplaced)
    end_congestion_clocks(r, gi, bounds, tl, ambiguous, unplaced, ts, sigma_grid, p)
    noise = stamp_noise(r[fitted])
    # Shift to the noise-free floor only where stamp noise is resolved: σ̂ above noise_min_ms and above the
    # scatter of σ̂ itself on clean stamps (measured: up to ~5·λ/√n); otherwise the shift would only add error.
    n_fit = max(int(fitted.sum()), 1)
    resolved = np.isfinite(noise["sigma_ns"]) and noise["sigma_ns"] > max(
        p.noise_min_ms * NS_PER_MS, 5.0 * noise["lambda_ns"] / np.sqrt(n_fit))
    sharp, fc, unverified = _floor_tests(ts, yf - env, fitted & ~restamped, noise, sigma_grid, resolved, tl,
                                         unplaced, p)
    resolved = resolved and not unverified
    mu = noise["mu_ns"] if resolved else 0.0
    t_hat = ts + y0 + np.rint(env + mu).astype(np.int64) - floor_ns
    lat = np.where(outlier, np.nan, r - mu)
    if outlier.any():
        # Salvage: a message whose stamps disagree keeps its FC stamp minus the typical latency.
        typical = np.nanmedian(lat) if np.isfinite(lat).any() else 0.0
        t_hat[outlier] = tl[outlier] - floor_ns - int(round(typical))
    quality = _quality(yf, env + mu, fitted, outlier, constant_seg, ambiguous, noise, sigma_grid, thr, p, congested, tl,
                       restamped, _grid_period(ts) if sigma_grid is not None else None)
    quality["floor_sharpness"] = sharp
    quality["floor_check"] = fc
    amb_report = amb_report + unplaced
    amb_report = amb_report + _stamp_check_entries(ts_raw, ts, tl, restamped, sigma_grid, quality, p)
    quality.update(congestion=congestion, ambiguous=amb_report, steps_in_congestion=hidden,
                   steps=[{"at_ns": int(tl[sg["start"]]), "size_ms": sg.get("step_ms")} for sg in segments[1:]],
                   outliers_early=int((outlier & (r - mu > 0)).sum() + (restamped & (ts_raw < ts)).sum()),
                   outliers_late=int((outlier & (r - mu <= 0)).sum() + (restamped & (ts_raw > ts)).sum()),
                   outliers_restamped=int(restamped.sum()))
    method = "envelope" if "envelope" in methods else "constant"
    for sg in segments:
        sg["outliers"] = int(outlier[sg["start"]:sg["stop"]].sum())
        sg["mu_ns"] = float(mu)
    return ClockFit(t_hat, lat, outlier, segments, method, quality, restamped)


def unfloored_segments(r: np.ndarray, use: np.ndarray, bounds: list[int], tl: np.ndarray, ambiguous: np.ndarray,
                       entries: list, p_max: float = 1e-4, m_min: int = 12) -> None:
    """Clock segments whose messages never reach the channel's latency floor (review 14e, class B: a clock step or
    reset inside congestion that touches a channel's start or end). The envelope of a segment is its lowest
    messages; where every message of the segment is congested (its stretch's grid phase moved, so it was taken as
    a clock stretch, :func:`_congestion_kind`), that envelope is the congestion's lowest latency, not the link's
    floor, and the segment's offset is off by it with nothing flagged (50 Hz, +3 ms at 155 s inside 150-160 s
    congestion: bound 0.158 ms, true p99 2.81 ms). Test, per segment ``[a, b)`` holding fewer than half of the
    channel's fitted messages ``use``: with ``q`` the median residual ``r`` (ns) of all fitted messages, on a clock
    whose floor is observed each of its ``m`` messages lies at or below ``q`` with probability ~1/2 (its
    residuals are the same link's), so ``k`` such messages out of ``m`` has the binomial tail ``P(K ≤ k)``; below
    ``p_max`` (with ``m ≥ m_min``) the segment's floor is not observed: an ambiguous entry (verdict at best
    degraded) and its messages' bound grows by its median residual above ``q`` (the floor lies at most that far
    below its envelope, if the link's spread there is the channel's). Appends to ``entries``, raises
    ``ambiguous`` (ms per message) in place."""
    fi = np.flatnonzero(use)
    if len(bounds) < 3 or len(fi) < 2 * m_min:
        return
    q = float(np.median(r[fi]))
    for a, b in zip(bounds[:-1], bounds[1:]):
        seg = fi[(fi >= a) & (fi < b)]
        m = len(seg)
        if m < m_min or 2 * m >= len(fi):
            continue
        k = int((r[seg] <= q).sum())
        if special.bdtr(k, m, 0.5) >= p_max:
            continue
        level = float(np.median(r[seg])) - q
        ambiguous[a:b] = np.maximum(ambiguous[a:b], level / NS_PER_MS)
        entries.append({"start_ns": int(tl[a]), "stop_ns": int(tl[b - 1]), "level_ms": round(level / NS_PER_MS, 3),
                        "spread_ratio": None, "why": "a clock segment whose messages never reach the latency floor "
                        "(congestion over a clock step or reset: its offset follows the congestion)"})


def end_congestion_clocks(r: np.ndarray, gi: np.ndarray, bounds: list[int], tl: np.ndarray, ambiguous: np.ndarray,
                          entries: list, ts: np.ndarray, sigma_grid: float | None, p: AlignParams) -> None:
    """Congestion at a channel's start or end over a clock step or reset (review 14e, class B): the clock beyond
    the step is seen only through congested messages, so its floor (and offset) is not observed.

    On the residuals ``r`` of the fit (ns; steps removed where they were placed, so a block mixing two clocks
    whose step was found is as narrow as any), a block of ``block_size`` grid-clean messages ``gi`` is congested
    where its spread (q75-q25) exceeds ``congestion_spread_ratio`` times the median block's, or where its lower
    quartile lies above the median block's median (a clean block of 25 residuals of one link: probability
    ~0.7 %, 19 of 25 above the median; congestion of 1-3 ms on 1.5 ms jitter: most blocks). Blocks are counted
    from each end; the contiguous congested blocks at an end (fewer than a third of the channel's) are its end
    congestion run. A link adds latency and moves no sampling grid, so congestion alone leaves the clock as it
    is; the end holds a second clock seen only through congestion when (i) a segment boundary (a placed step)
    lies inside the run, or a boundary whose outer segment is shorter than a third of the channel has a
    raised block just inside it (lower quartile above the median block's median; the congestion runs through
    the step: the outer segment is fitted on congested messages only; the spread of one block is too noisy
    for this: 25 residuals of one link exceed 1.5 times the median spread in a few % of blocks), or (ii) the circular median grid phase of the run's outer half differs from that
    of the clean messages just inside it on the same clock (up to ``2·block_size`` of them, none across a placed
    step; by more than ``max(0.25 ms, 6·1.2533·σ_grid·√(2/m))``, as in
    :func:`_phase_check`): a step there that no test placed. Either is an ambiguous entry over the run or outer
    segment (verdict at best degraded); its messages' bound grows by their median residual above the channel's.
    (Before: 272 of 732 such runs `ok` with true p99 1.1-5 ms; 50 Hz, +3 ms at 155 s inside 150-160 s
    congestion: bound 0.158 ms, true p99 2.81 ms.) Not seen: congestion too mild to widen or raise its blocks.
    ``ts``: the (re-stamped) sender stamps; ``sigma_grid``: their grid spread (None: no grid, no phase test)."""
    B = p.block_size
    rg = r[gi]
    ng = len(rg)
    nb = ng // B
    if nb < 8:
        return
    cuts = np.searchsorted(gi, np.asarray(bounds[1:-1], dtype=np.int64))
    # the typical block: medians over at most 64 evenly spaced blocks (the channel's, at a fraction of the cost)
    pick = np.unique(np.linspace(0, nb - 1, min(nb, 64)).astype(np.int64))
    q1, q2, q3 = np.quantile(rg[:nb * B].reshape(nb, B)[pick], [0.25, 0.5, 0.75], axis=1)
    typ_spread, typ_med = float(np.median(q3 - q1)), float(np.median(q2))

    def congested(seg: np.ndarray, wide_too: bool = True) -> bool:
        c1, c3 = np.quantile(seg, [0.25, 0.75])
        return bool(c1 > typ_med or (wide_too and c3 - c1 > p.congestion_spread_ratio * typ_spread))

    for side in ("start", "end"):
        w = 0
        for k in range(nb):
            seg = rg[k * B:(k + 1) * B] if side == "start" else rg[ng - (k + 1) * B:ng - k * B]
            if not congested(seg):
                break
            w += 1
        span = None
        if 0 < w and 3 * w <= nb:
            ra, rb = (0, w * B) if side == "start" else (ng - w * B, ng)
            fired = bool(((cuts > ra) & (cuts < rb)).any())
            fired = fired or _end_phase_moved(ts, gi, sigma_grid, cuts, ra, rb, side, B, ng)
            span = (ra, rb) if fired else None
        if span is None:
            for c in (cuts if side == "start" else cuts[::-1]):
                c = int(c)
                outer_n = c if side == "start" else ng - c
                if not 0 < outer_n < ng // 3:
                    continue
                inside = rg[c:c + B] if side == "start" else rg[max(0, c - B):c]
                if len(inside) >= B // 2 and congested(inside, wide_too=False):
                    span = (0, c) if side == "start" else (c, ng)
                    break
        if span is None:
            continue
        a, b = int(gi[span[0]]), int(gi[span[1] - 1]) + 1
        level = max(float(np.median(rg[span[0]:span[1]])) - float(np.median(rg)), 0.0) / NS_PER_MS
        ambiguous[a:b] = np.maximum(ambiguous[a:b], level)
        entries.append({"start_ns": int(tl[a]), "stop_ns": int(tl[b - 1]), "level_ms": round(level, 3),
                        "spread_ratio": None, "why": f"congestion at the channel's {side} over a clock step or reset "
                        "(the clock there is seen only through congested messages: its floor is not observed)"})

def _end_phase_moved(ts: np.ndarray, gi: np.ndarray, sigma: float | None, cuts: np.ndarray, ra: int, rb: int,
                     side: str, B: int, ng: int) -> bool:
    """Rule (ii) of :func:`end_congestion_clocks`: whether the grid phase of the outer half of the end run
    ``[ra, rb)`` (grid-clean positions ``gi`` of the stamps ``ts``) differs from that of up to ``2·B`` clean
    messages just inside it on the same clock (none across a placed step ``cuts``), by more than
    ``max(0.25 ms, 6·1.2533·σ_grid·√(2/m))``. The phase is taken on the period of those stamps alone, fitted on
    the inner ones, not on the channel's refined period (which costs a running median of the whole channel)."""
    if sigma is None:
        return False
    half = max(5, (rb - ra) // 2)
    lim = int(cuts[cuts >= rb].min()) if side == "start" and (cuts >= rb).any() else ng
    low = int(cuts[cuts <= ra].max()) if side == "end" and (cuts <= ra).any() else 0
    lo, hi = (ra, min(lim, rb + 2 * B)) if side == "start" else (max(low, ra - 2 * B), rb)
    t = ts[gi[lo:hi]]
    period = _grid_period(t)
    n_in = (hi - rb) if side == "start" else (ra - lo)
    if period is None or n_in < 5:
        return False
    # the period refined on the inner stamps alone (a line through their grid slots: ~σ/m^1.5, where the
    # spacings' median gives only ~σ/√m, 10·σ of rotation over 50 periods), the outer ones on it
    x = (t - t[0]).astype(np.float64)
    ins = slice(rb - lo, None) if side == "start" else slice(0, ra - lo)
    k = np.rint(x[ins] / period)
    if np.ptp(k) > 0:
        period = float(np.polyfit(k, x[ins], 1)[0])
    phase = np.mod(x, period)
    outer = phase[:half] if side == "start" else phase[-half:]
    inner = phase[ins]
    floor = max(0.25 * NS_PER_MS, 6.0 * 1.2533 * sigma * math.sqrt(2.0 / min(len(outer), len(inner))))
    return abs(float(_wrap(_circular_median(outer, period) - _circular_median(inner, period), period))) > floor

def _floor_tests(ts, r, use, noise, sigma_grid, resolved: bool, tl, entries: list, p: AlignParams):
    """Whether the channel's residuals ``r`` bound its latency floor: the stamp-grid test of a resolved smoothing
    (:func:`floor_not_reached`) where σ is resolved on a grid, else the low-end spacing test and the channel's
    length (:func:`floor_check`). Appends the ambiguous entries; returns (floor_sharpness, floor_check, True when
    the envelope must not be moved to a noise-free floor)."""
    sharp = floor_not_reached(ts, r, use, p) if resolved and sigma_grid is not None else None
    if _link_entry(sharp, tl, entries):
        return sharp, None, True
    if sharp is not None:
        return sharp, None, False
    fl = np.flatnonzero(use)
    fc = floor_check(ts, r, fl, noise, sigma_grid, p)
    fc.update(width_ms=p.floor_width_ms, n_fit=int(len(fl)))
    return None, fc, _floor_entry(fc, tl, entries)


def floor_not_reached(ts: np.ndarray, r: np.ndarray, fitted: np.ndarray, p: AlignParams) -> dict[str, Any] | None:
    """Whose is the smoothing of the residuals' low end, the stamps' or the link's?

    A clean link's latencies pile up at its floor (exponential jitter: the density is highest at the floor);
    where the lowest residuals do not (the fitted ``Exp(λ) + N(0, σ²)`` has σ resolved), either the publish
    stamps carry noise (the envelope is then moved to the noise-free floor, :func:`fit_clock`) or the link never
    reached its floor (a congestion that lasts the whole session: every latency 1-1.5 ms above it). The two
    differ on the stamp grid: stamp noise ``n`` lowers ``log - publish`` by ``n`` *and* moves the stamp off its
    grid by ``+n``, so the lowest residuals (≤ their 10 % quantile) sit late on their grid, by about
    ``E[n | low]``; a link's extra delay leaves the grid alone. ``z`` = the mean grid deviation of the lowest
    residuals minus that of the middle ones (40-90 %), over its standard error; ``z_noise`` = the ``z`` stamp
    noise of the fitted σ would give (Monte Carlo of the fitted model, fixed seed). ``fitted``: the messages to
    use (fitted, not re-stamped: a stamp re-stamped on its grid slot has no grid deviation, its sample jitter is
    in its latency). Returns None when the grid cannot tell (no grid, fewer than 200 messages, σ not resolved on
    them, ``z_noise`` < 6); else ``{z, z_noise, link}``, ``link``
    True when ``z < z_noise / 3``: the smoothing is not on the stamps, the link never reached a floor the
    residuals can show, and the declared floor is not verified by them (how far above it the link ran cannot
    be told from one stream: a floor error)."""
    period = _grid_period(ts)
    fi = np.flatnonzero(fitted)
    if period is None or len(fi) < 200:
        return None
    noise = stamp_noise(r[fi])               # on these messages only (re-stamped ones have no grid deviation)
    if not (np.isfinite(noise["sigma_ns"]) and noise["sigma_ns"] > max(p.noise_min_ms * NS_PER_MS,
                                                                        5.0 * noise["lambda_ns"] / math.sqrt(len(fi)))):
        return None
    g = grid_noise_z(ts, r, fi, noise["sigma_ns"], noise["lambda_ns"], p, period)
    if g is None or g["z_noise"] < 6.0:
        return None
    return {**g, "link": bool(g["z"] < g["z_noise"] / 3.0)}


def grid_noise_z(ts: np.ndarray, r: np.ndarray, fi: np.ndarray, sigma: float, lam: float, p: AlignParams,
                 period: float | None = None) -> dict[str, float] | None:
    """Stamp noise on the stamp grid (:func:`floor_not_reached`): ``z`` = the mean grid deviation of the lowest
    residuals (≤ their 10 % quantile) minus that of the middle ones (40-90 %), over its SE (stamp noise ``n``
    lowers a residual by ``n`` and moves its stamp late on its grid by ``n``); ``z_noise`` = the ``z`` that stamp
    noise of ``sigma`` under ``Exp(lam)`` jitter would give (Monte Carlo, fixed seed; 0 where ``sigma`` is not
    positive). ``fi``: the messages to use. None without a grid or with fewer than 20 messages in either set."""
    period = period if period is not None else _grid_period(ts)
    if period is None or len(fi) < 60:
        return None
    period, phase, med = _refine_period(ts, period, p.stamp_window, force=True)
    dev = _wrap(phase - med, period)[fi]
    rf = r[fi]
    q10, q40, q90 = np.quantile(rf, [0.1, 0.4, 0.9])
    low, mid = rf <= q10, (rf > q40) & (rf <= q90)
    if low.sum() < 20 or mid.sum() < 20:
        return None
    se = math.sqrt(float(np.var(dev[low])) / low.sum() + float(np.var(dev[mid])) / mid.sum())
    if not se > 0:
        return None
    z = (float(np.mean(dev[low])) - float(np.mean(dev[mid]))) / se
    z_noise = 0.0
    if np.isfinite(sigma) and sigma > 0 and np.isfinite(lam) and lam > 0:
        rng = np.random.default_rng(0)
        m = 20000
        nz = rng.normal(0.0, sigma, m)
        sim_r = rng.exponential(lam, m) - nz
        s10, s40, s90 = np.quantile(sim_r, [0.1, 0.4, 0.9])
        z_noise = float(np.mean(nz[sim_r <= s10]) - np.mean(nz[(sim_r > s40) & (sim_r <= s90)])) / se
    return {"z": round(z, 2), "z_noise": round(z_noise, 2)}


_LOW_Q = (0.002, 0.15, 0.60)   # low-end spacing test: the lowest (0.2-15 %) against the middle (15-60 %) residuals
_GRID_Z = 3.0                  # floor_check: the stamp grid shows stamp noise (a link gives z ~ N(0, 1))
_POWER_Z = 0.5                 # floor_resolution: the expected z of the reference congestion, above floor_z
_LOW_CHUNK = 1000              # ... per chunk of at least this many residuals (a slowly wandering floor stays out)
_LOW_SE = math.sqrt(1.0 / (_LOW_Q[1] - _LOW_Q[0]) + 1.0 / (_LOW_Q[2] - _LOW_Q[1]))   # √n × the SE of z's log ratio


def low_end_spacing(r: np.ndarray) -> dict[str, Any] | None:
    """Do the lowest latency residuals pile up at a floor? A test of exponentiality of the low end that needs no
    floor: for ``r = floor + Exp(λ)`` the normalised spacings of the sorted residuals, ``D_i = (n - i + 1)·(r_(i) -
    r_(i-1))``, are independent ``Exp(λ)`` whatever the floor (the hazard of an exponential is constant). A link
    that never reaches its floor (every latency ``U(a, a + w)`` above it, then its jitter) has a hazard that
    starts at 0 and rises over the width ``w``: the lowest spacings are wider. Stamp noise smooths the low end the
    same way (its owner is told by the stamp grid, :func:`grid_noise_z`). ``ratio`` = the mean spacing of the
    lowest residuals (quantiles 0.2-15 %, :data:`_LOW_Q`; the residuals ≤ 0, where the envelope touches its hull
    points, left out) over that of the middle ones (15-60 %: the spikes above are left out); ``z`` = its log over the
    SE ``sqrt(1/m_low + 1/m_mid)`` (a mean of ``m`` exponentials has a log-SE of ``1/√m``): ~N(0, 1) on a clean
    link. Taken per consecutive chunk of ≥ :data:`_LOW_CHUNK` residuals (in time order) and pooled, so that a
    floor that wanders slowly (a drift the envelope pieces do not follow exactly) does not read as smoothing.
    None below 150 residuals."""
    n = len(r)
    if n < 150:
        return None
    low, mid = [], []
    for part in np.array_split(np.asarray(r, dtype=np.float64), max(1, n // _LOW_CHUNK)):
        m = len(part)
        srt = np.sort(part)
        d = (m - np.arange(1, m)) * np.diff(srt)
        a, b, c = (int(q * m) for q in _LOW_Q)
        a = max(a, int(np.searchsorted(srt, 0.0, side="right")))     # the envelope's own touch points left out
        low.append(d[a:b])
        mid.append(d[b:c])
    low, mid = np.concatenate(low), np.concatenate(mid)
    ml, mm = float(low.mean()), float(mid.mean())
    if not (ml > 0 and mm > 0):
        return None
    z = math.log(ml / mm) / math.sqrt(1.0 / len(low) + 1.0 / len(mid))
    # the middle spacings' mean is the jitter λ itself (the hazard is 1/λ above a congestion's width too): one SE
    # above it (1/√m) is the λ the channel's resolution is judged at (floor_resolution), robust to the low end
    return {"z": round(z, 2), "ratio": round(ml / mm, 3), "n": int(n), "lambda_ns": mm,
            "lambda_hi_ns": mm * (1.0 + 1.0 / math.sqrt(len(mid)))}


def congestion_ratio(s: float) -> float:
    """The spacing ratio of :func:`low_end_spacing` expected for ``Exp(1) + U(0, s)`` (a link ``s`` jitter means
    wide above its floor all the time), from the closed-form survival: the mean normalised spacing over the
    quantiles ``(u_a, u_b)`` is ``∫ S(x) dx / (u_b - u_a)`` between their positions (numerical integral; 1 at
    ``s = 0``, 1.40 at ``s = 1/6``, 1.89 at ``s = 1/3``, at most ~3.0 near ``s = 2``, 1.48 as ``s → ∞``: a plain
    uniform)."""
    if not s > 0:
        return 1.0
    x = np.linspace(0.0, s + 40.0, 20001)
    with np.errstate(over="ignore"):
        surv = np.where(x <= s, 1.0 - (x + np.expm1(-x)) / s, (np.expm1(s) / s) * np.exp(-x)) if s < 600 else \
            np.clip(1.0 - x / s, 0.0, 1.0)
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (surv[1:] + surv[:-1]) * np.diff(x))])
    xa, xb, xc = np.interp(_LOW_Q, (1.0 - surv), x)
    integral = lambda u, v: float(np.interp(v, x, cum) - np.interp(u, x, cum))
    return (integral(xa, xb) / (_LOW_Q[1] - _LOW_Q[0])) / (integral(xb, xc) / (_LOW_Q[2] - _LOW_Q[1]))


def floor_resolution(n: int, lam: float, p: AlignParams) -> int | None:
    """Messages a channel needs for :func:`low_end_spacing` to see a link that never reached its floor by the
    reference width ``floor_width_ms`` (``U(a, a + w)`` all session) at jitter ``lam`` (ns): the expected ``z``,
    ``ln R(w/λ)·√n / _LOW_SE``, reaches ``floor_z + _POWER_Z`` (half an SE above the threshold: the reference
    congestion flagged in ~70 % of the channels of that length; measured at λ 1.5 ms: n_min 400-600, 67-75 % caught
    at 500-600 messages, 23-24 of 24 from 800). None when ``lam`` is unknown."""
    if not (np.isfinite(lam) and lam > 0):
        return None
    lr = math.log(congestion_ratio(p.floor_width_ms * NS_PER_MS / lam))
    return int(math.ceil(((p.floor_z + _POWER_Z) * _LOW_SE / lr) ** 2)) if lr > 0 else None


def floor_check(ts: np.ndarray, r: np.ndarray, fi: np.ndarray, noise: dict, sigma_grid, p: AlignParams
                ) -> dict[str, Any]:
    """Is the latency floor bounded by this channel's residuals ``r`` (ns, over the messages ``fi``)? Three cases:

    * too short: fewer messages than :func:`floor_resolution` needs to see a link that never reached its floor by
      ``floor_width_ms`` (its smoothing of the low end), at the fitted jitter: ``short`` True;
    * smoothed: :func:`low_end_spacing` ``z`` > ``floor_z`` and a ratio at least that of half the reference width
      (stamp noise of ≤ ~0.05 ms at λ 1.5 ms smooths less: no flag) — then the stamp grid (:func:`grid_noise_z`,
      σ the fitted one, at least ``noise_min_ms``) tells stamp noise (``z_grid`` ≥ :data:`_GRID_Z` and ≥
      ``z_noise``/3: ``owner`` "stamps") from a link (``z_noise`` ≥ 6 and ``z_grid`` < ``z_noise``/3: ``owner``
      "link"); otherwise the owner cannot be told at this length (``owner`` None, ``needed``: the messages at which
      ``z_noise`` would reach 6);
    * neither: nothing to report.
    Returns ``{low_end, n_min, short, smoothed, owner, z_grid, z_noise, needed}``."""
    rf = r[fi]
    low = low_end_spacing(rf)
    # the jitter from the middle spacings (one SE up), or the Exp + N fit's where the spacing test cannot run
    lam = low["lambda_hi_ns"] if low is not None else noise["lambda_ns"]
    n_min = floor_resolution(len(fi), lam, p)
    width = p.floor_width_ms * NS_PER_MS
    # room for the reference congestion: U(a, a + w) plus any jitter puts at most δ/w of the latencies within δ of
    # its lowest one; where more than twice that (δ = w/10: 20 %) lie within δ of the envelope, the floor is reached
    # whatever the length (a constant or µs-quantised delay, a latency that is often exactly its floor)
    at_floor = float(np.mean(rf <= 0.1 * width)) if len(rf) else 0.0
    room = bool(at_floor <= 0.2)
    out = {"low_end": low, "n_min": n_min, "at_floor": round(at_floor, 4),
           "short": bool(room and (n_min is None or len(fi) < n_min)),
           "smoothed": False, "owner": None, "z_grid": None, "z_noise": None, "needed": None}
    if low is None or out["short"] or not room or not (np.isfinite(lam) and lam > 0):
        return out
    # material smoothing: a ratio at least that of half the reference width (stamp noise of ~0.05 ms at λ 1.5 ms
    # smooths less; the cap: a plain uniform gives 1.48)
    half = congestion_ratio(0.5 * width / lam)
    out["smoothed"] = bool(low["z"] > p.floor_z and low["ratio"] >= min(half, 1.4))
    if not out["smoothed"] or sigma_grid is None:
        return out
    sigma = noise["sigma_ns"] if np.isfinite(noise["sigma_ns"]) and noise["sigma_ns"] > 0 else 0.0
    g = grid_noise_z(ts, r, fi, max(sigma, p.noise_min_ms * NS_PER_MS), lam, p)
    if g is None:
        return out
    out.update(z_grid=g["z"], z_noise=g["z_noise"])
    if g["z"] >= _GRID_Z and g["z"] >= g["z_noise"] / 3.0:
        out["owner"] = "stamps"
    elif g["z_noise"] >= 6.0 and g["z"] < g["z_noise"] / 3.0:
        out["owner"] = "link"
    elif g["z_noise"] > 0:
        out["needed"] = int(math.ceil(len(fi) * (6.0 / g["z_noise"]) ** 2))
    return out


def _floor_entry(fc: dict, tl: np.ndarray, entries: list) -> bool:
    """The floor check's result (:func:`floor_check`) as an ambiguous entry over the channel (verdict at best
    degraded); True when the envelope must not be moved to a noise-free floor (the smoothing is not shown to be
    stamp noise)."""
    low, n = fc["low_end"], (fc["low_end"] or {}).get("n")
    span = {"start_ns": int(tl[0]), "stop_ns": int(tl[-1]), "level_ms": None, "spread_ratio": None}
    if fc["short"]:
        entries.append({**span, "why": f"too short to bound the latency floor: a link that never reached its floor "
                        f"(latencies U(a, a + {fc.get('width_ms', 0.5):g}) ms above it all session) is seen from "
                        f"{fc['n_min'] if fc['n_min'] is not None else '?'} messages at this jitter, the channel has "
                        f"{fc.get('n_fit', n)}"})
        return True
    if not fc["smoothed"] or fc["owner"] == "stamps":
        return False
    if fc["owner"] == "link":
        entries.append({**span, "why": f"latencies do not pile up at a floor (low-end spacing z {low['z']:.1f}) and "
                        f"the stamp grid shows no stamp noise (z {fc['z_grid']:.1f}, stamp noise would give "
                        f"{fc['z_noise']:.1f}): the link never reached its floor, the declared floor is not verified"})
    else:
        entries.append({**span, "why": f"too short to bound the latency floor: latencies do not pile up at a floor "
                        f"(low-end spacing z {low['z']:.1f}) and the stamp grid cannot tell stamp noise from a link "
                        f"that never reached its floor at {n} messages"
                        + (f" (it would at ~{fc['needed']})" if fc["needed"] else " (no grid)"
                           if fc["z_grid"] is None else "")})
    return True


def _link_entry(sharp: dict | None, tl: np.ndarray, entries: list) -> bool:
    """A link that never reached a floor (:func:`floor_not_reached`; not stamp noise): an ambiguous entry over
    the channel (verdict at best degraded: the declared floor is not verified by this stream), and True (the
    envelope, the lowest latency seen, is not moved to a noise-free floor)."""
    if sharp is None or not sharp["link"]:
        return False
    entries.append({"start_ns": int(tl[0]), "stop_ns": int(tl[-1]), "level_ms": None, "spread_ratio": None,
                    "why": f"latencies do not pile up at a floor and the stamp grid shows no stamp noise "
                           f"(z {sharp['z']:.1f}, stamp noise would give {sharp['z_noise']:.1f}): the link never "
                           "reached its floor, the declared floor is not verified"})
    return True


def _stamp_check_entries(ts_raw: np.ndarray, ts: np.ndarray, tl: np.ndarray, restamped: np.ndarray,
                         sigma_grid, quality: dict, p: AlignParams) -> list[dict]:
    """The stamp check's own limits as ``ambiguous`` entries (each makes the verdict at best degraded), and
    ``quality["stamp_check_ms"]``: the smallest corrupt stamp the checks catch for sure."""
    entries: list[dict] = []
    # the smallest corrupt stamp the checks catch for sure: off its grid by max(grid_outlier_min_ms, k·σ_grid);
    # without a grid (irregular sender, too few messages) only the latency tail test sees early stamps
    check = (max(p.grid_outlier_min_ms * NS_PER_MS, p.grid_outlier_k * sigma_grid) if sigma_grid is not None
             else (quality["tail_threshold_ms"] or float("inf")) * NS_PER_MS)
    quality["stamp_check_ms"] = check / NS_PER_MS if np.isfinite(check) else None
    if not check <= p.stamp_check_max_ms * NS_PER_MS:
        entries += [{"start_ns": int(tl[0]), "stop_ns": int(tl[-1]),
                     "level_ms": None if not np.isfinite(check) else round(check / NS_PER_MS, 3),
                     "spread_ratio": None,
                     "why": ("stamps not checked to the goal: no sampling grid" if sigma_grid is None
                             else "stamps not checked to the goal: the sampling grid is too noisy")
                     + f" (a corrupt stamp below {check / NS_PER_MS:.2f} ms would pass)"}]
    if sigma_grid is not None and np.isfinite(check) and check > p.goal_ms * NS_PER_MS:
        # many stamps off their grid by goal..check (stamp_outliers then ran its test at the goal and restamped
        # them): corrupt stamps of that size are a population, and those of them the grid jitter moved under
        # the goal passed unseen (review 14b: 3 % early by 1.0-1.19 ms left true p99 1.0-1.1 ms): at best degraded
        moved = np.abs((ts_raw - ts)[restamped]).astype(np.float64)
        near = int(((moved > p.goal_ms * NS_PER_MS) & (moved <= check)).sum())
        if near > _BAND_MIN:
            entries += [{"start_ns": int(tl[0]), "stop_ns": int(tl[-1]), "level_ms": round(
                check / NS_PER_MS, 3), "spread_ratio": None,
                "why": f"{near} stamps off their grid by {p.goal_ms:g}-{check / NS_PER_MS:.2f} ms (restamped): "
                       f"corrupt stamps just under the {p.goal_ms:g} ms goal pass the grid test"}]
    return entries


def _empty_quality() -> dict[str, Any]:
    return {"bound_p99_ms": None, "stamp_noise_ms": None, "latency_jitter_ms": None, "stamp_grid_sigma_ms": None,
            "step_threshold_ms": None, "misfit_p99_ms": None, "steps": [], "congestion": [], "ambiguous": [],
            "steps_in_congestion": [], "outliers_restamped": 0, "tail_unexplained": 0, "tail_on_grid": 0,
            "tail_threshold_ms": None, "stamp_check_ms": None, "over_goal_ns": None, "over_goal_messages": 0,
            "t_log_first_ns": None,
            "outliers_early": 0, "outliers_late": 0}


def tail_excess(r: np.ndarray, lam: float, sigma: float, extra: float = 2.0) -> tuple[np.ndarray, float]:
    """Messages in the upper tail of the latency residuals ``r`` (ns, relative to the noise-free floor) that the
    link's own jitter does not explain, and the height above which they lie: an early stamp (not caught on a
    grid: a whole number of periods next to a lost packet, or a sender without a grid) reads as extra latency,
    as a latency spike does; one message cannot tell them apart. With the fitted ``Exp(λ) + N(0, σ²)``, fewer
    than ``e^-extra`` of ``n`` residuals are expected above ``x_c = λ·(ln n + extra) + 3σ``; those above it may be
    early by their residual, which :func:`_quality` takes as their bound: spikes (and the queue behind them)
    below 1 % of the messages leave the p99 bound alone (the simulator's 0.3 % spikes: 0.2-0.4 % above ``x_c``),
    corrupt stamps above 1 % raise it to their size. Returns (mask, x_c in ns; inf when not fitted)."""
    n = len(r)
    if n < 50 or not (np.isfinite(lam) and lam > 0):
        return np.zeros(n, dtype=bool), float("inf")
    s = sigma if np.isfinite(sigma) and sigma > 0 else 0.0
    x_c = lam * (math.log(n) + extra) + 3.0 * s
    return r > x_c, float(x_c)


def _grid_vouched(h: np.ndarray, sigma_grid: float | None, period_ns: float | None, p: AlignParams,
                  pos: np.ndarray | None = None, n: int = 0) -> np.ndarray:
    """Which latency-tail residuals ``h`` (ns) the stamp grid vouches for: a stamp early by ``e`` raises its
    residual by ``e`` (``h ≥ e``, the link adds only ``ℓ ≥ 0``), and the grid check (:func:`stamp_outliers`)
    passed it, so ``e`` lies within the check's floor ``c = max(grid_outlier_min_ms, grid_outlier_k·σ_grid)`` of a whole
    number of periods ``k·T``. Where ``h < T - c``, ``k`` is 0: the stamp is as good as any inlier's and the height
    is the link's (a latency spike), not a stamp error. Taller residuals (an early stamp of a whole period next to
    a lost packet reads as ``h ≥ T - c``) and channels without a checked grid keep the tail bound. Before this,
    a short channel's spikes alone could exceed 1 % of its messages (binomial: 8 of 748 ambient messages at 5 Hz,
    0.3 % spikes of 15-45 ms) and the p99 bound took their heights: the 16x flight_4000m campaign `failed`
    (ambient, bound 4.87 ms, true p99 0.008 ms).

    ``pos`` (message indices of ``h`` in a channel of ``n``): nothing is vouched within half a grid-check
    window (``stamp_window // 2`` messages) of either end. The grid check compares a stamp with the circular
    median of its neighbours' phases; at an end the neighbours lie on one side only, and a run of stamps there
    on another clock (a step or reset in the first or last seconds) can be the majority of its own reference
    (review 14d: a +50 ms step 2 s after the start at 5 Hz, its 10 residuals of 50 ms vouched as spikes,
    verdict ok). Their residuals keep the tail bound; a genuine spike there is one message (0.3 % of them),
    which moves no p99 unless 1 % of the channel lies within those 2·15 messages."""
    if sigma_grid is None or not period_ns or not len(h):
        return np.zeros(len(h), dtype=bool)
    check = max(p.grid_outlier_min_ms * NS_PER_MS, p.grid_outlier_k * sigma_grid)
    ok = h < period_ns - check
    if pos is not None:
        half = p.stamp_window // 2
        ok &= (pos >= half) & (pos < n - half)
    return ok


def _quality(y, model, fitted, outlier, constant_seg, ambiguous, noise, sigma_grid, thr, p,
             congested=None, tl=None, restamped=None, period_ns: float | None = None) -> dict[str, Any]:
    """The truth-free p99 error bound of one channel (see the module docstring). ``period_ns``: the sender's
    sampling period where its stamps were checked on their grid (``sigma_grid`` not None): a tail residual below
    one period minus the grid check's floor is a latency, not an early stamp (:func:`_grid_vouched`)."""
    r = y - model
    rf = r[fitted]
    sigma = noise["sigma_ns"] if np.isfinite(noise["sigma_ns"]) else 0.0
    # misfit: how far the block minima of the residuals wander around their median (missed steps, drift
    # curvature, envelope pinning); the noise-free floor should give a level line
    fi = np.flatnonzero(fitted)
    _, bm, spread, _ = _block_stats(fi.astype(np.float64), rf, max(2, min(p.block_size, max(len(rf) // 8, 2))),
                                    spread=True)
    # blocks whose latency spread is wide (the congestion criterion) lie high through latency, not clock error
    calm = spread <= p.congestion_spread_ratio * float(np.median(spread)) if len(spread) else spread
    if calm.sum() >= 5:
        bm = bm[calm]
    if len(bm) >= 5:
        misfit = float(np.percentile(np.abs(bm - np.median(bm)), 99))
    else:
        misfit = float(np.percentile(rf, 50)) if len(rf) else 0.0
    inlier_b = misfit + 2.576 * sigma
    outlier_b = (float(np.percentile(rf, 99)) if len(rf) else 0.0) + misfit
    const_b = float(np.percentile(np.abs(r[constant_seg] - np.median(r[constant_seg])), 99)) \
        if constant_seg.any() else 0.0
    b = np.full(len(y), inlier_b)
    # the latency tail the link does not explain (an early stamp reads as latency): bounded by its height
    open_ = ~outlier & ~constant_seg & (~congested if congested is not None else True)
    oi = np.flatnonzero(open_)
    lam = noise["lambda_ns"]
    t_mask, x_c = tail_excess(r[oi], lam, sigma) if len(oi) else (np.zeros(0, dtype=bool), float("inf"))
    tail = oi[t_mask]
    vouched = _grid_vouched(r[tail], sigma_grid, period_ns, p, tail, len(y))
    tail_grid, tail = tail[vouched], tail[~vouched]
    b[tail] = np.maximum(b[tail], r[tail] + misfit)
    b[outlier] = outlier_b
    if restamped is not None and sigma_grid is not None:
        # a re-stamped message sits on its interpolated grid slot: its sample jitter is not in its stamp, so its
        # aligned instant is off by that jitter (≤ 2.576·σ_grid at p99) besides the envelope's misfit
        b[restamped] = np.maximum(b[restamped], misfit + 2.576 * sigma_grid)
    b[constant_seg] = np.maximum(b[constant_seg], const_b + 2.576 * sigma)
    b += ambiguous * NS_PER_MS
    over = np.flatnonzero(b > p.goal_ms * NS_PER_MS) if tl is not None else np.zeros(0, np.int64)
    return {"bound_p99_ms": float(np.percentile(b, 99)) / NS_PER_MS, "tail_unexplained": int(len(tail)),
            "tail_on_grid": int(len(tail_grid)),
            # where the messages bounded above the goal lie (log time, ns): named in a failed stream's message
            "over_goal_ns": [int(tl[over[0]]), int(tl[over[-1]])] if len(over) else None,
            "over_goal_messages": int(len(over)),
            "t_log_first_ns": int(tl[0]) if tl is not None and len(tl) else None,
            "tail_threshold_ms": x_c / NS_PER_MS if np.isfinite(x_c) else None,
            "stamp_noise_ms": sigma / NS_PER_MS,
            "latency_jitter_ms": noise["lambda_ns"] / NS_PER_MS if np.isfinite(noise["lambda_ns"]) else None,
            "stamp_grid_sigma_ms": None if sigma_grid is None else sigma_grid / NS_PER_MS,
            "step_threshold_ms": None if not np.isfinite(thr) else thr / NS_PER_MS,
            "misfit_p99_ms": misfit / NS_PER_MS}


# ------------------------------------------------------------------------------------------- streams
def _channels(df: pd.DataFrame) -> list[str]:
    return [k for k in GROUP_KEYS if k in df.columns]


def _with_stamps(df: pd.DataFrame) -> pd.DataFrame:
    """A copy of ``df`` with ``t_log_ns`` (the FC reception stamp), an int64 ``t_sensor_ns`` (the sender's stamp;
    rows without one keep their FC stamp: single clock) and ``clock_outlier`` False."""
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
    return out


def _stream_report(stream: str, floor: int, n_rows: int, channels: dict, distinct: list, lat: np.ndarray,
                   p: AlignParams) -> dict[str, Any]:
    """The stream's report from its channel records (``distinct``: each distinct clock fit once) and the residuals
    ``lat`` (ms) of its distinct fits, with the verdict of :func:`stream_verdict`."""
    ch = list(channels.values())
    bounds = [c["bound_p99_ms"] for c in ch if c.get("bound_p99_ms") is not None]
    # counts per stream: each distinct clock fit once (six motors on one bus share one fit and its events)
    report = {"stream": stream, "latency_floor_ms": floor / NS_PER_MS, "channels": channels,
              "n": int(n_rows), "fits": len(distinct), "jumps": int(sum(c["jumps"] for c in distinct)),
              "outliers": int(sum(c["outliers"] for c in distinct)),
              "outliers_early": int(sum(c.get("outliers_early", 0) for c in distinct)),
              "outliers_late": int(sum(c.get("outliers_late", 0) for c in distinct)),
              "outliers_restamped": int(sum(c.get("outliers_restamped", 0) for c in distinct)),
              "congestion_bursts": int(sum(len(c.get("congestion", [])) for c in distinct)),
              "ambiguous": int(sum(len(c.get("ambiguous", [])) for c in distinct)),
              "ambiguous_why": sorted({a.get("why") or "latency plateau: congestion or two clock steps"
                                       for c in distinct for a in c.get("ambiguous", [])}),
              "stamp_noise_ms": max((c["stamp_noise_ms"] for c in ch if c.get("stamp_noise_ms") is not None),
                                    default=None),
              "step_threshold_ms": max((c["step_threshold_ms"] for c in ch if c.get("step_threshold_ms") is not None),
                                       default=None),
              "pieces_max": max((sg.get("pieces", 1) for c in ch for sg in c["segments"]), default=0),
              "method": sorted({c["method"] for c in ch}), **_percentiles(lat),
              "bound_p99_ms": max(bounds) if bounds else None}
    report.update(stream_verdict(report, p))
    return report


def channel_record(fit: ClockFit, n: int, pct: dict[str, float | None]) -> dict[str, Any]:
    """One channel's record in a stream report (:func:`align_stream`, :func:`stream_report`): the fit's method,
    counts, segments, residual percentiles ``pct`` (ms) and its quality (bound, ambiguous findings, ...)."""
    return {"method": fit.method, "n": int(n), "jumps": fit.n_jumps, "outliers": int(fit.outlier.sum()),
            "segments": fit.segments, **pct, **fit.quality}


def stream_report(stream: str, fits: list[ClockFit], p: AlignParams) -> dict[str, Any]:
    """The report and verdict of a stream made of the distinct channel ``fits`` (one channel each), built as
    :func:`align_stream` builds it (tests call this to judge a fit by the pipeline's own verdict path)."""
    channels, lats = {}, []
    for i, fit in enumerate(fits):
        lat = fit.latency_ns[np.isfinite(fit.latency_ns)] / NS_PER_MS
        lats.append(lat)
        channels[str(i)] = channel_record(fit, len(fit.t_hat_ns), _percentiles(lat))
    lat = np.concatenate(lats) if lats else np.zeros(0)
    return _stream_report(stream, p.floor_ns(stream), sum(len(f.t_hat_ns) for f in fits), channels,
                          list(channels.values()), lat, p)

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
    out = _with_stamps(df)
    floor = p.floor_ns(stream)
    keys = _channels(out)
    channels = {}
    all_lat = []
    ts_all, tl_all = out["t_sensor_ns"].to_numpy(), out["t_log_ns"].to_numpy()
    previous = None          # motors of one bus share stamps: one fit serves them all
    distinct = []            # the channel records of distinct fits: the stream's counts take each once
    t_new = out["t_ns"].to_numpy(np.int64).copy()
    out_new = np.zeros(len(out), dtype=bool)
    order = []               # rows sorted by (session, [motor,] aligned t_ns), built from the groups
    for key, idx in out.groupby(keys, sort=True).indices.items():
        idx = np.sort(idx)
        ts_c, tl_c = ts_all[idx], tl_all[idx]
        if previous is not None and np.array_equal(previous[0], ts_c) and np.array_equal(previous[1], tl_c):
            fit, lat_ms, pct = previous[2:]
        else:
            fit = fit_clock(ts_c, tl_c, p, floor if not np.array_equal(ts_c, tl_c) else 0)
            lat_ms = fit.latency_ns[np.isfinite(fit.latency_ns)] / NS_PER_MS
            pct = _percentiles(lat_ms)
            previous = (ts_c, tl_c, fit, lat_ms, pct)
        t_new[idx] = fit.t_hat_ns
        out_new[idx] = fit.outlier
        order.append(idx[np.argsort(fit.t_hat_ns, kind="stable")])
        if previous[2] is fit and previous[0] is ts_c:
            all_lat.append(lat_ms)     # the stream's residuals: each distinct fit once (motors on one bus share it)
        name = "/".join(str(k) for k in (key if isinstance(key, tuple) else (key,)))
        channels[name] = channel_record(fit, len(idx), pct)
        if previous[2] is fit and previous[0] is ts_c:
            distinct.append(channels[name])
    lat = np.concatenate(all_lat) if all_lat else np.zeros(0)
    report = _stream_report(stream, floor, len(out), channels, distinct, lat, p)
    out["t_ns"] = t_new
    out["clock_outlier"] = out_new
    order = np.concatenate(order) if order else np.zeros(0, np.int64)
    if len(order) == len(out):
        out = out.iloc[order].reset_index(drop=True)
    else:                    # rows without a channel key (NaN session or motor): let pandas place them
        sort_keys = ["session", *(["motor"] if "motor" in out.columns else []), "t_ns"]
        out = out.sort_values(sort_keys, kind="stable").reset_index(drop=True)
    return out, report


def _percentiles(lat_ms: np.ndarray) -> dict[str, float | None]:
    if len(lat_ms) == 0:
        return {"residual_p50_ms": None, "residual_p99_ms": None, "residual_max_ms": None}
    p50, p99 = np.percentile(lat_ms, [50, 99])
    return {"residual_p50_ms": float(p50), "residual_p99_ms": float(p99), "residual_max_ms": float(lat_ms.max())}


def stream_verdict(report: dict[str, Any], p: AlignParams) -> dict[str, Any]:
    """``ok`` / ``degraded`` / ``failed`` against the ±``goal_ms`` goal, from the truth-free bound.

    failed: bound > ``failed_ms`` (or no bound: nothing could be fitted); degraded: bound > ``goal_ms``,
    or an up-down plateau that could be congestion or two clock steps, or a latency disagreement found
    by cross-correlation (:func:`cross_check`), or a step threshold above ``goal_ms`` (a step between the
    goal and the threshold is unseen and not in the bound, review 14d); ok otherwise. ``unchecked``: nothing to
    check -- a stream without a separate sender clock (every channel ``method: none``; its one time is taken as it
    is: the logger's reception time, or a PX4 ``timestamp_sample`` on the flight computer's clock) or without messages; no bound (``None``, which is not a verified 0), and the reason says which. The
    label gate treats it as ``ok`` (only ``failed`` stops labels); it is not a claim of ±``goal_ms``.
    """
    reasons = []
    if report.get("method") == ["none"] and report.get("bound_p99_ms") is None:
        return {"alignment_bound_p99_ms": None, "verdict": "unchecked",
                "verdict_reasons": ["no separate sender clock: not fitted, the stream's one time is taken as it is "
                                    "(the logger's reception time; for a PX4 `timestamp_sample` stream the driver's "
                                    "sample stamp on the flight computer's clock), no bound"]}
    if not report.get("n") and report.get("bound_p99_ms") is None and not report.get("xcorr_disagreement_ms"):
        return {"alignment_bound_p99_ms": None, "verdict": "unchecked",
                "verdict_reasons": ["no messages: nothing to align"]}
    bound = report.get("bound_p99_ms")
    extra = float(report.get("xcorr_disagreement_ms") or 0.0)
    if bound is not None:
        bound = float(bound) + extra
    if bound is None:                   # no messages but a partner's disagreement: degraded below, bound unknown
        verdict = "failed" if report.get("n") else "ok"
        if report.get("n"):
            reasons.append("no clock fit")
    elif bound > p.failed_ms:
        verdict = "failed"
        reasons.append(f"p99 error bound {bound:.2f} ms > {p.failed_ms:g} ms")
    elif bound > p.goal_ms:
        verdict = "degraded"
        reasons.append(f"p99 error bound {bound:.2f} ms > {p.goal_ms:g} ms")
    else:
        verdict = "ok"
    if report.get("ambiguous") and verdict == "ok":
        verdict = "degraded"
        why = report.get("ambiguous_why") or ["latency plateau: congestion or two clock steps"]
        reasons.append(f"{report['ambiguous']} ambiguous finding(s): {'; '.join(why)}")
    thr = report.get("step_threshold_ms")
    if thr is not None and float(thr) > p.goal_ms and verdict == "ok":
        # a clock step below the change points' threshold is not seen and puts the messages after it off by its
        # size, which the residuals do not show (they follow the envelope of the wrong clock): with thr > goal a
        # step between goal and thr passes unseen (review 14d: 70 % drops at 2 Hz, thr 1.68 ms, a 1.5 ms step,
        # true p99 1.11 ms, bound 0.79). Not a bound (the step may not be there): the verdict says so.
        verdict = "degraded"
        reasons.append(f"clock steps below {float(thr):.2f} ms are not detectable (step threshold > "
                       f"{p.goal_ms:g} ms goal)")
    if extra > 0 and verdict == "ok":
        verdict = "degraded"
    if extra > 0 and report.get("xcorr_partner") == "command":
        reasons.append(f"tick check: the latency of {report.get('stream', 'this stream')} against the flight "
                       f"computer's command ticks (stream 'command') disagrees with its declared floor by "
                       f"{extra:.2f} ms; if this log's commands are not stamped at the tick that applies them "
                       f"(e.g. at a fixed phase of the loop) the check misreads that as a floor error: turn it off "
                       f"with `{TICK_CHECK_SETTING}`; if the floor itself is wrong, declare it with "
                       f"`align.latency_floor_ms.{report.get('stream', '<stream>')}`")
    elif extra > 0:
        reasons.append(f"relative latency against {report.get('xcorr_partner')} disagrees with the declared "
                       f"floors by {extra:.2f} ms")
    return {"alignment_bound_p99_ms": bound, "verdict": verdict, "verdict_reasons": reasons}


#: Worst last. ``unchecked`` (nothing could be checked: no sender clock, no messages) ranks below ``ok``: a campaign
#: is ``unchecked`` only when none of its streams was checked, and ``ok`` says that every checked one met the goal.
VERDICT_ORDER = ("unchecked", "ok", "degraded", "failed")
#: The setting that turns the tick check off, named in every tick-check disagreement (:func:`stream_verdict`).
TICK_CHECK_SETTING = "align.tick_check: false"


def campaign_verdict(reports: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The campaign's verdict is its worst stream's (the file the label stage and ``haarn campaign list`` read);
    ``unchecked`` when no stream could be checked (none has a sender clock, or there are no streams)."""
    per = {s: r.get("verdict", "ok") for s, r in sorted(reports.items())}
    worst = max(per.values(), key=VERDICT_ORDER.index, default="unchecked")
    if not per:
        return {"verdict": "unchecked", "streams": {}, "bound_p99_ms": {}, "floor_checked_to_ms": {},
                "reasons": {"campaign": ["no streams"]}}
    return {"verdict": worst, "streams": per,
            "bound_p99_ms": {s: r.get("alignment_bound_p99_ms") for s, r in sorted(reports.items())},
            # every bound assumes the declared latency floor: how far a cross-check verified it (None: no partner)
            "floor_checked_to_ms": {s: r.get("floor_checked_to_ms") for s, r in sorted(reports.items())
                                    if r.get("n") and r.get("alignment_bound_p99_ms")},
            "reasons": {s: r.get("verdict_reasons", []) for s, r in sorted(reports.items()) if r.get("verdict_reasons")}}


# ------------------------------------------------------------------------------------------- cross-checks
#: Stream pairs that see one physical event, and how each becomes a comparable series (stream, value).
#: The battery current is the sum of the ESC input currents (plus avionics); the barometric altitude
#: follows the GPS altitude (through climbs and descents).
CROSS_PAIRS = (("esc", "battery"), ("baro", "gps"))


def _pair_series(df: pd.DataFrame, stream: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per session: (t_ns, value) of the quantity a cross-check compares (None if the columns are missing)."""
    col = {"esc": "esc_input_current_a", "battery": "battery_current_a", "baro": "pressure_pa", "gps": "alt_m"}.get(stream)
    if col is None or col not in df.columns or "session" not in df.columns or not len(df):
        return {}
    good = ~df["clock_outlier"].to_numpy(bool) if "clock_outlier" in df.columns else np.ones(len(df), bool)
    t_all = df["t_ns"].to_numpy(np.int64)
    v_all = df[col].to_numpy(float)
    if stream == "baro":
        v_all = 44330.8 * (1.0 - (v_all / 101325.0) ** 0.190263)                            # ISA altitude
    by_motor = stream == "esc" and "motor" in df.columns
    keys = ["session", "motor"] if by_motor else ["session"]
    groups = df.groupby(keys, sort=True).indices
    per_session: dict[str, list[np.ndarray]] = {}
    for key, idx in groups.items():
        sess = key[0] if isinstance(key, tuple) else key
        idx = idx[good[idx]]
        idx = idx[np.argsort(t_all[idx], kind="stable")]
        per_session.setdefault(str(sess), []).append(idx)
    out = {}
    for sess, parts in per_session.items():
        t = t_all[parts[0]]
        if not len(t):
            continue
        if by_motor:      # the battery sees the sum of the ESC input currents
            base = t[0]
            x = (t - base).astype(float)
            v = np.zeros(len(t))
            for idx in parts:
                v += np.interp(x, (t_all[idx] - base).astype(float), v_all[idx]) if len(idx) else np.nan
        else:
            v = v_all[parts[0]]
        ok = np.isfinite(v)
        if ok.sum() > 10:
            out[sess] = (t[ok], v[ok])
    return out


def _lattice_ms(interval_ms: float, period_ms: float) -> float:
    """The period (ms) of a stream's sampling pattern against the tick grid: gcd of its interval and the tick
    period (both to 0.1 ms), e.g. 20 ms samples on a 50 ms tick repeat their phases every 10 ms."""
    g = math.gcd(int(round(interval_ms * 10)), int(round(period_ms * 10)))
    return g / 10.0 if g > 0 else period_ms


def _xcorr_chunks(a: dict, b: dict, p: AlignParams, max_lag_ns: float):
    """Cut the sessions both streams have into chunks of ``xcorr_chunk_s`` (B's samples, kept clear of A's
    ends by the search span). Returns (chunks [(session, xa, va, xb, vb)], sessions, span_s, intervals_ms)."""
    chunks, sessions, span_s, ivals = [], [], {}, {}
    for sess in sorted(set(a) & set(b)):
        ta, va = a[sess]
        tb, vb = b[sess]
        if len(ta) < 2 or len(tb) < 2:
            continue
        base = int(min(ta[0], tb[0]))
        xa, xb = (ta - base).astype(float), (tb - base).astype(float)
        inside = (xb > xa[0] + max_lag_ns + NS_PER_MS) & (xb < xa[-1] - max_lag_ns - NS_PER_MS)
        xb, vb = xb[inside], vb[inside]
        if len(xb) < 20:
            continue
        n_chunks = int(max(2, round((xb[-1] - xb[0]) / 1e9 / max(p.xcorr_chunk_s, 1e-3))))
        edges = np.searchsorted(xb, np.linspace(xb[0], xb[-1], n_chunks + 1)[1:-1])
        mine = 0
        for piece in np.split(np.arange(len(xb)), edges):
            if len(piece) >= 10:
                chunks.append((sess, xa, va, xb[piece], vb[piece]))
                mine += 1
        if mine:
            sessions.append(sess)
            span_s[sess] = (xb[-1] - xb[0]) / 1e9
            ivals[sess] = (float(np.median(np.diff(ta))) / NS_PER_MS, float(np.median(np.diff(tb))) / NS_PER_MS)
    return chunks, sessions, span_s, ivals


def _xcorr_curve(xa, va, xb, vb, grid):
    """Correlation of B's increments with A's increments at B's times shifted by each lag of ``grid``."""
    db = np.diff(vb)
    db = db - db.mean()
    sh = np.diff(np.interp(xb[None, :] + grid[:, None], xa, va), axis=1)
    sh = sh - sh.mean(axis=1, keepdims=True)
    # einsum, not BLAS: on a loaded machine a threaded BLAS dot of 10⁴-10⁵ elements waits for its threads
    den = np.sqrt(np.einsum("ij,ij->i", sh, sh) * float(np.einsum("i,i->", db, db)))
    return np.einsum("ij,j->i", sh, db) / np.maximum(den, 1e-300)


def _xcorr_peak(c, grid):
    """(lag ms, value, at the search edge) of a correlation curve, parabolic refinement."""
    i = int(np.argmax(c))
    off = 0.0
    if 0 < i < len(c) - 1:
        den = c[i - 1] - 2 * c[i] + c[i + 1]
        off = 0.5 * (c[i - 1] - c[i + 1]) / den if den < 0 else 0.0
    return float((grid[i] + off * (grid[1] - grid[0])) / NS_PER_MS), float(c[i]), i in (0, len(c) - 1)


class _ChunkNoise:
    """Noise models of per-chunk values whose slowly varying part (the sampling-phase bias) is not noise;
    ``same[i]``: chunks i and i+1 belong to one session."""

    def __init__(self, owner: list):
        self.k = len(owner)
        self.same = np.array([owner[i] == owner[i + 1] for i in range(self.k - 1)], dtype=bool)

    def white_se(self, v: np.ndarray) -> float:
        """SE of the mean from differences of neighbouring chunks of one session (von Neumann), over √k."""
        k = self.k
        d = np.diff(v)[self.same] if k > 1 else np.zeros(0)
        if len(d) >= 2:
            return float(np.sqrt(np.mean(d * d) / 2.0) / np.sqrt(k))
        return float(np.std(v, ddof=1) / np.sqrt(k)) if k > 1 else float("inf")

    def ar1(self, v: np.ndarray) -> float:
        dv = v - v.mean()
        num = float(np.sum((dv[:-1] * dv[1:])[self.same])) / max(int(self.same.sum()), 1)
        return float(np.clip(num / max(float(dv @ dv) / self.k, 1e-300), 0.0, 0.95))

    def ar1_se(self, v: np.ndarray) -> float:
        """SE of the mean with the chunks' serial correlation (AR(1) within sessions: k·(1-ρ)/(1+ρ) chunks)."""
        if self.k < 3:
            return float("inf")
        r1 = self.ar1(v)
        return float(np.std(v, ddof=1) / np.sqrt(max(1.0, self.k * (1.0 - r1) / (1.0 + r1))))


def _phase_design(chunks, sessions, d_of, ivals, span_s, period):
    """Design of the harmonic phase model (intercept; per session and stream, cos/sin of h = 1, 2 cycles of
    each pattern period) and whether every term sweeps at least one whole cycle."""
    owner = [c[0] for c in chunks]
    t_mid = np.array([c[3].mean() / 1e9 for c in chunks])
    cols, ok = [np.ones(len(chunks))], True
    for s in sessions:
        mine = np.array([o == s for o in owner])
        for d, iv in zip(d_of[s], ivals[s]):
            for q in sorted({_lattice_ms(iv, period), period}):
                ok &= d * 1e-6 * span_s[s] * 1e3 / q >= 1.0
                for h in (1, 2):
                    w = 2.0 * np.pi * h * d * 1e-6 * t_mid * 1e3 / q
                    cols += [np.where(mine, np.cos(w), 0.0), np.where(mine, np.sin(w), 0.0)]
    return np.array(cols).T, bool(ok)


def _phase_lag(taus, design, noise: _ChunkNoise, cover: dict, period: float, tau_pooled: float, harmonic: bool):
    """(lag, se_stat, se_phase, scatter): the harmonic regression's intercept, its AR(1)-inflated OLS SE and
    the robust scatter of the chunks' lags about the model (1.4826·MAD of the residuals, ms), or the pooled
    peak with the white scatter, the uniform bias left after the sweep and ``None`` (module docstring)."""
    if harmonic:
        coef, *_ = np.linalg.lstsq(design, taus, rcond=None)
        resid = taus - design @ coef
        dof = max(len(taus) - design.shape[1], 1)
        r1 = noise.ar1(resid)
        cov = float(resid @ resid) / dof * np.linalg.pinv(design.T @ design)
        scatter = float(1.4826 * np.median(np.abs(resid - np.median(resid))))
        return float(coef[0]), float(np.sqrt(max(cov[0, 0], 0.0) * (1.0 + r1) / (1.0 - r1))), 0.0, scatter
    left = {s: max(1.0 - c, 1.0 / (1.0 + 2.0 * c)) for s, c in cover.items()}   # bias left after the sweep
    se_phase = float(np.sqrt(sum((f * period / (2.0 * np.sqrt(3.0))) ** 2 for f in left.values())) / len(left))
    return tau_pooled, noise.white_se(taus), se_phase, None


def _chunk_peaks(chunks: list, lags: np.ndarray):
    """The chunks' correlation curves on the coarse ``lags``, the mean curve's peak refined on a 0.1 ms grid
    (±2.5 ms): (per-chunk curves, τ* ms, ρ at τ*, peak at the search edge, each chunk's own coarse peak ms)."""
    per_chunk = [_xcorr_curve(*c[1:], lags) for c in chunks]
    tau0, _, at_edge = _xcorr_peak(np.mean(per_chunk, axis=0), lags)
    fine = (tau0 + np.arange(-2.5, 2.5 + 1e-9, 0.1)) * NS_PER_MS                             # fine: 0.1 ms
    tau, rho, _ = _xcorr_peak(np.mean([_xcorr_curve(*c[1:], fine) for c in chunks], axis=0), fine)
    taus = np.array([_xcorr_peak(c, lags)[0] for c in per_chunk])
    return per_chunk, tau, rho, at_edge, taus


def _preference_t(per_chunk: list, lags: np.ndarray, tau: float, noise) -> float:
    """Does the data prefer the lag τ over lag 0 (the declared floors)? The chunks' paired correlation gain
    c(τ) − c(0) over its SE (the larger of the white and the AR(1) estimate: slow noise, GPS, counts); finite."""
    i_pk, i_0 = int(np.argmin(np.abs(lags - tau * NS_PER_MS))), int(np.argmin(np.abs(lags)))
    gain = np.array([c[i_pk] - c[i_0] for c in per_chunk])
    g_se = max(noise.white_se(gain), noise.ar1_se(gain))
    pref_t = float(gain.mean() / g_se) if g_se > 0 else (1e6 if gain.mean() > 0 else 0.0)
    return min(pref_t, 1e6) if np.isfinite(pref_t) else 0.0          # the verdict files are strict JSON


def relative_latency(a: dict, b: dict, p: AlignParams, drift_ppm: dict[str, tuple[float, float]] | None = None,
                     event_period_ms: float | None = None) -> dict[str, Any] | None:
    """Relative latency ``e_B - e_A`` (ms) of two streams that see the same event, from their aligned times.

    Estimate: the increments of B (at its own samples) are correlated with the increments of A interpolated
    at B's times shifted by τ (2 ms grid within ±``xcorr_max_lag_ms``, then 0.1 ms around the peak of the
    mean curve over all chunks, parabolic refinement); the peak gives τ* = e_A - e_B. The data are cut into
    chunks of ``xcorr_chunk_s`` per session, each with its own peak.

    The model of how the two streams sample the event: the content they share changes in steps on the flight
    computer's control tick (period ``P``, ``event_period_ms``: the command stream's period; without one, the
    slower stream's interval). Between two samples the step can be anywhere, so the lag found depends on the
    streams' sampling phases against the tick grid: a bias of up to ``P/2`` that no statistic over chunks of
    the same phases can see. The phases slide by each stream's clock drift (``drift_ppm[session] = (|d_A|,
    |d_B|)``, from the clock fits): the phase of stream X against the grid advances ``d_X·t``, and its pattern
    repeats every ``Q_X = gcd(interval_X, P)`` and every ``P``.

    * **Sessions whose phases sweep whole cycles** (every term ≥ 1 cycle, enough chunks): the chunk peaks are
      regressed on the phase harmonics (``cos, sin(2πh·d_X·t/Q)``, h = 1, 2, per session, common intercept),
      the intercept is the lag and its OLS SE (inflated by the residuals' AR(1) serial correlation) is
      ``se_stat``; ``se_phase = 0`` (the bias is modelled).
    * **Otherwise** the lag is the pooled peak, ``se_stat`` the white part of the chunk peaks' scatter
      (differences of neighbouring chunks, von Neumann) over √chunks, and the bias left after the sweep
      ``c = min_X(d_X)·duration/P`` is taken as uniform within ``±max(1-c, 1/(1+2c))·P/2``, independent between
      sessions (each draws its own phases): ``se_phase = sqrt(Σ_s (f_s·P/(2√3))²) / n_sessions``.

    ``se = sqrt(se_stat² + se_phase²)``; a lag is a *disagreement with the declared floors* when
    ``|lag| > resolution = max(goal_ms, xcorr_min_sigma·se)``, the peak is not at the search edge and the peak
    is significant, by the test of its model:

    * *bounded*: the data prefer the lag over lag 0 (the chunks' correlation gain ``c(τ*) - c(0)``, paired,
      more than ``xcorr_min_sigma`` of its SE, the larger of the von Neumann and the AR(1) estimate: a flat or
      noisy curve, e.g. baro against GPS, does not count);
    * *harmonic*: the chunks carry a peak: the robust scatter of their lags about the harmonic model
      (``lag_scatter_ms`` = 1.4826·MAD of the residuals) is at most ``P/√12`` (``lag_scatter_max_ms``, 14.4 ms
      on the 50 ms tick), the scatter the phase bias alone (uniform on ±P/2) would leave unmodelled. Lags placed
      by noise spread over the whole search window (uniform on ±``xcorr_max_lag_ms``: 2·120/√12 = 69 ms). The
      preference test cannot serve here: over an hour each chunk's peak moves with its phase bias (±P/2), the
      mean curve is flat within it and a real 7 ms floor error has preference t 0.5–1.1 (ESC~battery, one
      synthetic hour, seeds 0–4), while the regression on the phases resolves it (lag 5.97–7.11 ms, se
      0.64–1.29 ms). Measured ``lag_scatter_ms`` on one hour: synthetic ESC~battery 2.1–6.9 ms (correlation
      0.93–0.98; seeds 0–23 at the right floors, none flagged; seeds 0–7 with the 7 ms error, all flagged), a
      synthetic pair without a common event 84–102 ms (seeds 0–7); the benchmark hour (``bench/bench_align.py``, seeds 0, 1): ESC~battery 2.4 and
      4.9 ms, baro~GPS 82 and 100 ms (correlation 0.02 and 0.01: the altitude's increments barely rise above
      the GPS noise; on seed 0 it was flagged at 19.0 ms against a resolution of 18.3 ms before this test and
      failed both clean streams).
    """
    lags = np.arange(-p.xcorr_max_lag_ms, p.xcorr_max_lag_ms + 1e-9, 2.0) * NS_PER_MS     # coarse: 2 ms
    chunks, sessions, span_s, ivals = _xcorr_chunks(a, b, p, lags[-1])
    if len(chunks) < 2:
        return None
    per_chunk, tau, rho, at_edge, taus = _chunk_peaks(chunks, lags)
    k = len(taus)
    noise = _ChunkNoise([c[0] for c in chunks])
    period = float(event_period_ms) if event_period_ms else max(max(iv) for iv in ivals.values())
    drift_ppm = drift_ppm or {}
    d_of = {s: tuple(abs(float(x)) for x in drift_ppm.get(s, (0.0, 0.0))) for s in sessions}
    cover = {s: min(d_of[s]) * 1e-6 * span_s[s] * 1e3 / period for s in sessions}
    design, ok = _phase_design(chunks, sessions, d_of, ivals, span_s, period)
    harmonic = bool(ok and k >= 4 * design.shape[1])
    tau, se_stat, se_phase, scatter = _phase_lag(taus, design, noise, cover, period, tau, harmonic)
    # Harmonic model: do the chunks carry a peak at all? Lags that scatter about the model by more than the
    # phase bias alone would leave (uniform on ±P/2: P/√12) are placed by noise, not by a shared event.
    scatter_max = period / math.sqrt(12.0)
    peaked = bool(scatter is not None and scatter <= scatter_max)
    se = float(np.hypot(se_stat, se_phase))
    resolution = max(p.goal_ms, p.xcorr_min_sigma * se)
    pref_t = _preference_t(per_chunk, lags, tau, noise)
    rel = -tau
    return {"relative_latency_ms": round(rel, 3), "se_ms": round(se, 3), "se_stat_ms": round(se_stat, 3),
            "se_phase_ms": round(se_phase, 3), "event_period_ms": round(period, 3),
            "phase_cover": {s: round(c, 3) for s, c in cover.items()}, "phase_model": "harmonic" if harmonic
            else "bounded", "resolution_ms": round(resolution, 3), "correlation": round(rho, 3), "chunks": k,
            "preference_t": round(pref_t, 2), "peak_at_search_edge": bool(at_edge),
            "lag_scatter_ms": None if scatter is None else round(scatter, 3),
            "lag_scatter_max_ms": round(scatter_max, 3) if harmonic else None,
            "disagreement": bool((not at_edge) and abs(rel) > resolution
                                 and (peaked if harmonic else pref_t > p.xcorr_min_sigma))}


def _session_drift_ppm(report: dict | None, sessions) -> dict[str, float]:
    """Per session: the stream's |clock drift| (ppm, the clock fit's, message-weighted over segments): how fast
    its sampling phase slides against the FC clock."""
    out = {}
    chans = (report or {}).get("channels") or {}
    for sess in sessions:
        segs = next((c["segments"] for name, c in sorted(chans.items()) if name.split("/")[0] == str(sess)), [])
        n = sum(int(sg.get("n", sg["stop"] - sg["start"])) for sg in segs)
        out[str(sess)] = sum(abs(float(sg.get("drift_ppm", 0.0))) * int(sg.get("n", sg["stop"] - sg["start"]))
                             for sg in segs) / n if n else 0.0
    return out


def _event_period_ms(aligned: dict[str, pd.DataFrame]) -> float | None:
    """The flight computer's control tick (ms): the median interval of its command stream, if there is one."""
    cmd = aligned.get("command")
    if cmd is None or not len(cmd) or "t_ns" not in cmd.columns:
        return None
    keys = [k for k in GROUP_KEYS if k in cmd.columns]
    d = cmd.sort_values([*keys, "t_ns"], kind="stable").groupby(keys, sort=False)["t_ns"].diff().dropna()
    d = d[d > 0]
    return float(np.median(d)) / NS_PER_MS if len(d) else None


def cross_check(aligned: dict[str, pd.DataFrame], reports: dict[str, dict], p: AlignParams) -> dict[str, Any]:
    """Cross-correlate the stream pairs of :data:`CROSS_PAIRS` present in ``aligned`` and fold a latency
    disagreement into both streams' reports (their bound grows by it, their verdict is at best degraded:
    which of the two floors is wrong cannot be told), then checks the ESC and the battery against the flight
    computer's ticks (:func:`tick_check`). Returns ``{"A~B": result}``."""
    out = {}
    period = _event_period_ms(aligned)
    series: dict[str, dict] = {}           # each stream's series once (the tick check reuses the ESC's, battery's)
    for sa, sb in CROSS_PAIRS:
        if sa not in aligned or sb not in aligned or not len(aligned[sa]) or not len(aligned[sb]):
            continue
        for x in (sa, sb):
            if x not in series:
                series[x] = _pair_series(aligned[x], x)
        ser_a, ser_b = series[sa], series[sb]
        both = sorted(set(ser_a) & set(ser_b))
        d_a, d_b = _session_drift_ppm(reports.get(sa), both), _session_drift_ppm(reports.get(sb), both)
        res = relative_latency(ser_a, ser_b, p, drift_ppm={s: (d_a[s], d_b[s]) for s in both},
                               event_period_ms=period)
        if res is None:
            continue
        res.update(streams=[sa, sb], declared_floor_ms={sa: p.floor_ns(sa) / NS_PER_MS, sb: p.floor_ns(sb) / NS_PER_MS})
        out[f"{sa}~{sb}"] = res
        for s, other in ((sa, sb), (sb, sa)):
            _fold_check(reports.get(s), other, res, p)
    out.update(tick_check(aligned, reports, p, series))
    return out


# ------------------------------------------------------------------------------------------- tick check
#: Streams checked against the flight computer's control tick: the ESC (the reference of the shape of the
#: current inside a tick interval) and the battery, both seeing the current the loop's duty update steps.
TICK_PAIR = ("esc", "battery")


def tick_grid(cmd: pd.DataFrame | None) -> dict[str, np.ndarray]:
    """Per session: the flight computer's control ticks (ns, sorted, unique), the aligned instants of its
    command log (stamped at the loop iteration that applies each command; motors share one tick)."""
    if cmd is None or not len(cmd) or "t_ns" not in cmd.columns or "session" not in cmd.columns:
        return {}
    out = {}
    for sess, t in cmd.groupby("session", sort=True)["t_ns"]:
        ticks = np.unique(t.to_numpy(np.int64))
        if len(ticks) >= 100:
            out[str(sess)] = ticks
    return out


@njit(cache=True)
def _walk(ticks, x, k):
    """The merge walk of the tick scans: from interval ``k`` to the interval of ``ticks`` holding ``x``
    (``searchsorted(ticks, x, "right") - 1``, clipped to 0), O(1) per sample when the samples are sorted."""
    m = len(ticks)
    while k + 1 < m and ticks[k + 1] <= x:
        k += 1
    while k > 0 and ticks[k] > x:
        k -= 1
    return k


@njit(cache=True)
def _slot(ticks, x, k, guard_ns):
    """(interval, ns since its tick) of ``x`` after :func:`_walk` from ``k``; the ns is −1 when ``x`` lies outside
    the ticks or within ``guard_ns`` of its interval's edges (unusable: a valid offset is ≥ 0)."""
    k = _walk(ticks, x, k)
    if x < ticks[0] or k >= len(ticks) - 1:
        return k, -1
    d = x - ticks[k]
    if d < guard_ns or d > ticks[k + 1] - ticks[k] - guard_ns:
        return k, -1
    return k, d


@njit(cache=True)
def _accumulate(acc, k, si, vi):
    """Add one sample (``si`` ms since its tick, value ``vi``) to interval ``k``'s sums n, Σs, Σv, Σs², Σsv, Σv²."""
    acc[0, k] += 1.0
    acc[1, k] += si
    acc[2, k] += vi
    acc[3, k] += si * si
    acc[4, k] += si * vi
    acc[5, k] += vi * vi


@njit(cache=True)
def _tick_walk(ticks, t_ns, guard_ns):
    """For samples ``t_ns`` (int64; sorted, as the pair series are, or not: then slower), the interval of the
    ``ticks`` each falls in (``searchsorted(ticks, t, "right") - 1``) by a merge walk, O(n + m) instead of a
    binary search per sample; returns (interval, ns since its tick, usable)."""
    n, m = len(t_ns), len(ticks)
    j = np.zeros(n, dtype=np.int64)
    s = np.zeros(n, dtype=np.float64)
    ok = np.zeros(n, dtype=np.bool_)
    k = 0
    for i in range(n):
        x = t_ns[i]
        k = _walk(ticks, x, k)
        if x < ticks[0] or k >= m - 1:
            s[i] = x - ticks[0]
            continue
        j[i] = k
        d = x - ticks[k]
        s[i] = d
        ok[i] = d >= guard_ns and d <= ticks[k + 1] - ticks[k] - guard_ns
    return j, s, ok


@njit(cache=True)
def _interval_sums(ticks, t_ns, v, guard_ns):
    """Per tick interval: count and sums of s, v, s², s·v, v² (s = ms since the interval's tick) of the usable
    samples (:func:`_tick_walk`), accumulated in sample order (as ``np.bincount`` does)."""
    j, s, ok = _tick_walk(ticks, t_ns, guard_ns)
    m = len(ticks)
    out = np.zeros((6, m))
    for i in range(len(t_ns)):
        if ok[i]:
            _accumulate(out, j[i], s[i] / 1e6, v[i])
    return out


def _tick_phase(ticks: np.ndarray, t_ns: np.ndarray, guard_ms: float):
    """(interval index, ms since its tick, usable) per sample; a sample within ``guard_ms`` of a tick is not
    usable: its sampling jitter (the instant moves, not the stamp) may put it on either side of the step."""
    j, s, ok = _tick_walk(np.ascontiguousarray(ticks, dtype=np.int64), np.ascontiguousarray(t_ns, dtype=np.int64),
                          guard_ms * NS_PER_MS)
    return j, s / NS_PER_MS, ok


def _interval_lines(ticks: np.ndarray, t_ns: np.ndarray, v: np.ndarray, guard_ms: float = 0.0):
    """Per tick interval: count, mean time since the tick (ms), mean value, Σ(s-s̄)², Σ(s-s̄)(v-v̄), Σ(v-v̄)²:
    the least-squares line of ``v`` against the time since the interval's tick (samples off the guard)."""
    n, ss, sv1, s2, sv, v2 = _interval_sums(np.ascontiguousarray(ticks, dtype=np.int64),
                                            np.ascontiguousarray(t_ns, dtype=np.int64),
                                            np.ascontiguousarray(v, dtype=np.float64), guard_ms * NS_PER_MS)
    with np.errstate(divide="ignore", invalid="ignore"):
        sbar, vbar = ss / n, sv1 / n
        sss = s2 - n * sbar ** 2
        ssv = sv - n * sbar * vbar
        svv = v2 - n * vbar ** 2
    return n, sbar, vbar, sss, ssv, svv


def _within_tick_rss(ticks: np.ndarray, t_ns: np.ndarray, v: np.ndarray, guard_ms: float = 0.0
                     ) -> tuple[float, float]:
    """(Σ rss, dof) of ``v`` about one line per tick interval, over intervals with >= 3 samples. A sample put
    on the wrong side of a tick brings the tick's step into its interval: the rss jumps."""
    n, _, _, sss, ssv, svv = _interval_lines(ticks, t_ns, v, guard_ms)
    g = (n >= 3) & (sss > 1e-9)
    return float(np.sum((svv - ssv ** 2 / np.where(g, sss, 1.0))[g])), float(np.sum(n[g] - 2))


@njit(cache=True)
def _rss_over_shifts(ticks, t_ns, v, shifts_ns, guard_ns):
    """:func:`_within_tick_rss` of ``t_ns - shift`` for every shift of ``shifts_ns`` in one compiled pass each
    (the same sums and formulas; the ESC's consistency scan evaluates ~110 shifts of ~10⁵ samples)."""
    m = len(ticks)
    rss = np.zeros(len(shifts_ns))
    dof = np.zeros(len(shifts_ns))
    acc = np.zeros((6, m))
    for q in range(len(shifts_ns)):
        acc[:] = 0.0
        k = 0
        for i in range(len(t_ns)):          # the merge walk of _tick_walk, fused
            x = t_ns[i] - shifts_ns[q]
            k, d = _slot(ticks, x, k, guard_ns)
            if d < 0:
                continue
            _accumulate(acc, k, d / 1e6, v[i])
        r, f = 0.0, 0.0
        for jj in range(m):
            n = acc[0, jj]
            if n < 3:
                continue
            sbar, vbar = acc[1, jj] / n, acc[2, jj] / n
            sss = acc[3, jj] - n * sbar ** 2
            if not sss > 1e-9:
                continue
            ssv = acc[4, jj] - n * sbar * vbar
            svv = acc[5, jj] - n * vbar ** 2
            r += svv - ssv ** 2 / sss
            f += n - 2
        rss[q] = r
        dof[q] = f
    return rss, dof


def _tick_prediction_cost(ticks, lines, t_b, v_b, s2_ref: float, guard_ms: float = 0.0
                          ) -> tuple[float, int, float, float]:
    """Mean squared misfit of B against the line of the reference inside B's tick interval, evaluated at B's
    instant (B = α + β·line), minus the part the reference's noise contributes (β²·s2_ref·leverage, which
    depends on where B falls against the reference's samples and would pull B's instant toward them).
    ``lines``: the reference's :func:`_interval_lines`. Returns (cost, samples, residual variance, correction)."""
    n, sbar, vbar, sss, ssv, _ = lines
    jb, s, ok = _tick_phase(ticks, t_b, guard_ms)
    ok &= (n[jb] >= 2) & (sss[jb] > 1e-9)
    if ok.sum() < 20:
        return float("nan"), 0, float("nan"), float("nan")
    jb, s = jb[ok], s[ok]
    slope = ssv[jb] / sss[jb]
    x = vbar[jb] + slope * (s - sbar[jb])
    lev = 1.0 / n[jb] + (s - sbar[jb]) ** 2 / sss[jb]
    vb = v_b[ok]
    xm, vm = float(x.mean()), float(vb.mean())
    dx = x - xm
    sxx = float(np.einsum("i,i->", dx, dx))          # einsum, not BLAS (threads on a loaded machine)
    beta = float(np.einsum("i,i->", dx, vb - vm)) / sxx if sxx > 0 else 0.0
    r = (vb - vm) - beta * dx
    mse = float(np.mean(r * r))
    corr = float(beta ** 2 * s2_ref * np.mean(lev))
    return mse - corr, len(r), mse, corr


def _lag_grid(p: AlignParams) -> np.ndarray:
    return np.arange(-p.tick_search_ms, p.tick_search_ms + 1e-9, p.tick_step_ms)


def _run_around(good: np.ndarray, best: int) -> tuple[int, int]:
    """First and last index of the run of ``good`` that contains ``best``."""
    lo = hi = best
    while lo > 0 and good[lo - 1]:
        lo -= 1
    while hi < len(good) - 1 and good[hi + 1]:
        hi += 1
    return lo, hi


def _refine_min(cf: np.ndarray, fine: np.ndarray) -> tuple[float, float]:
    """(lag at the parabolic minimum, curvature κ of the cost there) on the fine grid."""
    k = int(np.clip(np.argmin(cf), 1, len(fine) - 2))
    h = float(fine[1] - fine[0])
    den = cf[k - 1] - 2.0 * cf[k] + cf[k + 1]
    off = 0.5 * (cf[k - 1] - cf[k + 1]) / den if den > 0 else 0.0
    return float(fine[k] + np.clip(off, -1.0, 1.0) * h), float(den / (2.0 * h * h))


def ref_tick_consistency(ser: dict, ticks: dict, p: AlignParams) -> dict[str, Any] | None:
    """Which shifts ``d`` of the reference stream's (ESC's) aligned times keep every sample on its side of the
    flight computer's ticks: the within-interval rss ``R(d)`` (pooled over sessions, per dof) stays within
    ``xcorr_min_sigma·sqrt(2/dof)`` of its minimum. The consistent set is a lattice gap (the stream's sampling
    phases against the tick, 2-6 ms wide sweeps every 10 ms for 50 Hz on a 50 ms tick); its centre is the lag,
    and the declared floor disagrees when 0 lies outside it. No result where ``R`` varies by less than
    ``tick_min_contrast`` over every tenth shift (no steps at these ticks: a smooth current, or commands not
    logged at the tick)."""
    sessions = sorted(set(ser) & set(ticks))
    if not sessions:
        return None

    def rss_per_dof(grid):
        rss, dof = np.zeros(len(grid)), np.zeros(len(grid))
        shifts = np.array([int(round(d * NS_PER_MS)) for d in grid], dtype=np.int64)
        for sess in sessions:
            t, v = ser[sess]
            r, f = _rss_over_shifts(np.ascontiguousarray(ticks[sess], dtype=np.int64),
                                    np.ascontiguousarray(t, dtype=np.int64), np.ascontiguousarray(v, dtype=np.float64),
                                    shifts, p.tick_guard_ms * NS_PER_MS)
            rss += r
            dof += f
        return rss / np.maximum(dof, 1.0), dof

    grid = _lag_grid(p)
    ratio, dof = rss_per_dof(grid[::10])          # first a sparse look: are there steps at these ticks at all?
    if dof.min() < 50 or ratio.max() < p.tick_min_contrast * ratio.min():
        return None                 # no steps at these ticks (a smooth signal, or commands not stamped at the tick)
    ratio, dof = rss_per_dof(grid)
    best = int(np.argmin(ratio))
    thr = p.xcorr_min_sigma * math.sqrt(2.0 / float(dof[best]))
    good = ratio <= ratio[best] * (1.0 + thr)
    lo, hi = _run_around(good, best)
    at_edge = lo == 0 or hi == len(grid) - 1
    lag = 0.5 * float(grid[lo] + grid[hi])
    i0 = int(np.argmin(np.abs(grid)))
    return {"relative_latency_ms": round(lag, 3), "consistent_ms": [float(grid[lo]), float(grid[hi])],
            "resolution_ms": round(max(p.goal_ms, 0.5 * float(grid[hi] - grid[lo])), 3),
            "excess_at_declared": round(float(ratio[i0] / ratio[best] - 1.0), 4), "excess_threshold": round(thr, 4),
            "sessions": len(sessions), "peak_at_search_edge": bool(at_edge), "method": "tick step positions",
            "disagreement": bool(not at_edge and not good[i0])}


@njit(cache=True)
def _prediction_costs(ticks, n, sbar, vbar, sss, ssv, t_b, v_b, shifts_ns, guard_ns, s2_ref):
    """:func:`_tick_prediction_cost` for every shift of ``shifts_ns`` (B's times ``t_b - shift``), compiled, the
    same two-pass arithmetic. Returns (cost, samples, mse, correction) per shift (samples 0: too few)."""
    m = len(ticks)
    q_n = len(shifts_ns)
    cost, cnt = np.full(q_n, np.nan), np.zeros(q_n, dtype=np.int64)
    mse_o, corr_o = np.full(q_n, np.nan), np.full(q_n, np.nan)
    xs = np.empty(len(t_b))
    vs = np.empty(len(t_b))
    for q in range(q_n):
        k, c = 0, 0
        lev_sum = 0.0
        for i in range(len(t_b)):
            x = t_b[i] - shifts_ns[q]
            k, d = _slot(ticks, x, k, guard_ns)
            if d < 0:
                continue
            if not (n[k] >= 2 and sss[k] > 1e-9):
                continue
            si = d / 1e6
            xs[c] = vbar[k] + ssv[k] / sss[k] * (si - sbar[k])
            vs[c] = v_b[i]
            lev_sum += 1.0 / n[k] + (si - sbar[k]) ** 2 / sss[k]
            c += 1
        if c < 20:
            continue
        xm, vm = 0.0, 0.0
        for i in range(c):
            xm += xs[i]
            vm += vs[i]
        xm /= c
        vm /= c
        sxx, sxv = 0.0, 0.0
        for i in range(c):
            sxx += (xs[i] - xm) ** 2
            sxv += (xs[i] - xm) * (vs[i] - vm)
        beta = sxv / sxx if sxx > 0 else 0.0
        rr = 0.0
        for i in range(c):
            r = (vs[i] - vm) - beta * (xs[i] - xm)
            rr += r * r
        mse = rr / c
        corr = beta ** 2 * s2_ref * lev_sum / c
        cost[q], cnt[q], mse_o[q], corr_o[q] = mse - corr, c, mse, corr
    return cost, cnt, mse_o, corr_o


def _pooled_cost(ser_ref, ser_b, ticks, sessions, shift_ref_ns: int, lags_ms, s2, guard_ms: float):
    """The tick prediction cost of B against the reference over ``lags_ms``, pooled over sessions (weighted by
    samples); returns (cost per lag, noise correction per lag, samples, mean residual variance at the first lag)."""
    tot, cor, n_tot, mse0 = np.zeros(len(lags_ms)), np.zeros(len(lags_ms)), 0, 0.0
    for sess in sessions:
        tr, vr = ser_ref[sess]
        tb, vb = ser_b[sess]
        n_l, sbar, vbar, sss, ssv, _ = _interval_lines(ticks[sess], tr - shift_ref_ns, vr, guard_ms)
        shifts = np.array([int(round(d * NS_PER_MS)) for d in lags_ms], dtype=np.int64)
        c_q, n_q, mse_q, corr_q = _prediction_costs(np.ascontiguousarray(ticks[sess], dtype=np.int64), n_l, sbar,
                                                    vbar, sss, ssv, np.ascontiguousarray(tb, dtype=np.int64),
                                                    np.ascontiguousarray(vb, dtype=np.float64), shifts,
                                                    guard_ms * NS_PER_MS, float(s2[sess]))
        if (n_q == 0).any():
            return np.full(len(lags_ms), np.nan), cor, 0, float("nan")
        tot += c_q * n_q
        cor += corr_q * n_q
        n_tot += int(n_q[0])
        mse0 += float(mse_q[0]) * int(n_q[0])
    return tot / max(n_tot, 1), cor / max(n_tot, 1), n_tot, mse0 / max(n_tot, 1)


def tick_latency(ser_ref: dict, ser_b: dict, ticks: dict, p: AlignParams, ref_shift_ms: float = 0.0,
                 ref_halfwidth_ms: float = 0.0) -> dict[str, Any] | None:
    """Latency of stream B (the battery) against the flight computer's ticks, above its declared floor (ms).

    Inside one tick interval the duty is constant and the current moves continuously (the motors' response to
    the last step), so the reference (ESC) samples of the interval give a line, B's sample must lie on it at
    B's true instant: the lag minimises B's misfit (:func:`_tick_prediction_cost`; a sample moved across a
    tick meets the step). Grid ``±2·tick_search_ms`` by ``2·tick_step_ms`` (the cost is not periodic in the
    tick), then 0.05 of that step. Uncertainty:
    ``se_stat = sqrt(mse / (N·κ))`` (κ the cost's curvature at the minimum) and the model error of the
    line, ``tick_model_ms`` per session (measured on simulated flights, docs/alignment.md), over √sessions.
    The consistent set: the lags whose cost is within ``k²·mse/N`` of the best, plus k SE of the noise
    correction (``s²_ref`` is known to ``sqrt(2/dof)``; k = ``xcorr_min_sigma``; wide where the cost is flat).
    A disagreement when 0 lies more than ``k·sqrt(se_model² + se_ref²)`` outside it (the set holds the
    statistical part), off the search edge; ``resolution`` = that margin + half the set (at least ``goal_ms``).
    A reference moved off its declared floor (``ref_shift_ms``, it disagreed with the ticks) is placed only
    within its consistent shifts: ``se_ref = ref_halfwidth_ms/√3``."""
    sessions = sorted(set(ser_ref) & set(ser_b) & set(ticks))
    if not sessions:
        return None
    shift = int(round(ref_shift_ms * NS_PER_MS))
    s2, dof = {}, 0.0
    for sess in sessions:
        tr, vr = ser_ref[sess]
        r, f = _within_tick_rss(ticks[sess], tr - shift, vr, p.tick_guard_ms)
        s2[sess] = r / f if f > 0 else 0.0
        dof += f
    step = 2.0 * p.tick_step_ms            # not periodic in the tick: twice the ESC's span, at twice its step
    grid = np.arange(-2.0 * p.tick_search_ms, 2.0 * p.tick_search_ms + 1e-9, step)
    coarse, corr, n, _ = _pooled_cost(ser_ref, ser_b, ticks, sessions, shift, grid, s2, p.tick_guard_ms)
    if not n or not np.isfinite(coarse).all():
        return None
    i = int(np.argmin(coarse))
    fine = grid[i] + np.arange(-1.0, 1.0 + 1e-9, 0.05) * step
    cf, _, n, mse = _pooled_cost(ser_ref, ser_b, ticks, sessions, shift, fine, s2, p.tick_guard_ms)
    lag, curv = _refine_min(cf, fine)
    # no curvature (a flat cost): the statistical part is carried by the consistent set alone
    se_stat = float(np.sqrt(mse / (n * curv))) if curv > 0 else 0.0
    se_model = p.tick_model_ms / math.sqrt(len(sessions))
    se_ref = ref_halfwidth_ms / math.sqrt(3.0)
    se = float(np.sqrt(se_stat ** 2 + se_model ** 2 + se_ref ** 2))
    # the lags the data cannot tell from the best: cost within k²·mse/N, plus k SE of the noise correction
    # (s²_ref known to sqrt(2/dof)); a flat cost (no continuous content inside the intervals) gives a wide set
    kk = p.xcorr_min_sigma
    tol = kk ** 2 * mse / n + kk * math.sqrt(2.0 / max(dof, 1.0)) * np.abs(corr - corr[i])
    lo, hi = _run_around(coarse <= coarse[i] + tol, i)
    at_edge = lo == 0 or hi == len(grid) - 1
    margin = p.xcorr_min_sigma * math.hypot(se_model, se_ref)      # the set already holds the statistical part
    resolution = max(p.goal_ms, margin + 0.5 * float(grid[hi] - grid[lo]))
    i0 = int(np.argmin(np.abs(grid)))
    agree = grid[lo] - margin <= 0.0 <= grid[hi] + margin
    return {"relative_latency_ms": round(lag, 3), "se_ms": round(se, 3), "se_stat_ms": round(se_stat, 3),
            "se_model_ms": round(se_model, 3), "se_reference_ms": round(se_ref, 3), "resolution_ms": round(resolution, 3),
            "cost_gain_at_declared": round(float(coarse[i0] - coarse[i]), 4), "samples": int(n),
            "sessions": len(sessions), "reference_shift_ms": ref_shift_ms, "peak_at_search_edge": bool(at_edge),
            "consistent_ms": [float(grid[lo]), float(grid[hi])], "method": "tick-interval prediction",
            "disagreement": bool(not at_edge and not agree)}


def _fold_check(r: dict | None, other: str, res: dict, p: AlignParams) -> None:
    """Put a check's result into a stream's report: its floor is verified to the check's resolution, a
    disagreement adds its size to the bound and makes the verdict at best degraded."""
    if r is None:
        return
    r.setdefault("cross_checks", {})[other] = res
    if not res["peak_at_search_edge"]:
        r["floor_checked_to_ms"] = min(float(r.get("floor_checked_to_ms") or np.inf), res["resolution_ms"])
    if res["disagreement"]:
        r["xcorr_disagreement_ms"] = max(float(r.get("xcorr_disagreement_ms") or 0.0), abs(res["relative_latency_ms"]))
        r["xcorr_partner"] = other
    r.update(stream_verdict(r, p))


def tick_check(aligned: dict[str, pd.DataFrame], reports: dict[str, dict], p: AlignParams,
               series: dict[str, dict] | None = None) -> dict[str, Any]:
    """Check the ESC's and the battery's declared floors against the flight computer's own clock: its command
    log, stamped at the tick where each duty takes effect (:func:`tick_grid`). First the ESC
    (:func:`ref_tick_consistency`: which shifts keep its samples on their side of the ticks), then the battery
    against the ESC's line inside each tick interval, the ESC at its declared floor when that is consistent,
    else at the centre of its consistent shifts (:func:`tick_latency`). Each result names the stream whose
    floor it tests (``streams: [stream, "command"]``) and is folded into that stream's report only: unlike a
    cross-check between two sensors, the tick tells which floor is wrong. Returns ``{"X~command": result}``."""
    sa, sb = TICK_PAIR
    ticks = tick_grid(aligned.get("command")) if p.tick_check else {}
    if not ticks or sa not in aligned or not len(aligned[sa]):
        return {}
    series = series if series is not None else {}
    ser_a = series[sa] if sa in series else _pair_series(aligned[sa], sa)
    out = {}
    ref = ref_tick_consistency(ser_a, ticks, p)
    if ref is None:
        return {}
    ref.update(streams=[sa, "command"])
    out[f"{sa}~command"] = ref
    _fold_check(reports.get(sa), "command", ref, p)
    if sb in aligned and len(aligned[sb]):
        shift, half = (ref["relative_latency_ms"], 0.5 * float(np.diff(ref["consistent_ms"])[0])) \
            if ref["disagreement"] else (0.0, 0.0)
        res = tick_latency(ser_a, series[sb] if sb in series else _pair_series(aligned[sb], sb), ticks, p, shift, half)
        if res is not None:
            res.update(streams=[sb, "command"], reference=sa)
            out[f"{sb}~command"] = res
            _fold_check(reports.get(sb), "command", res, p)
    return out
