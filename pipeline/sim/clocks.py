"""Sensor clocks: when a sensor samples, what time it stamps, and when the flight computer logs it.

Every time here is int64 nanoseconds. The flight computer's (FC) clock is the reference: the simulator's
true time ``t`` *is* FC time (``log_time`` and the truth files use it). A sensor ``s`` carries its own clock

    c_s(t) = t + offset_s + drift_s · 1e-6 · (t - t_ref)                                  (1)

(``offset_s`` in ns at the session start ``t_ref``, ``drift_s`` in ppm). It samples when its own clock
reaches ``c_0 + k·T_s`` (``T_s`` its nominal period), so the true sample instants are

    t_k = t_ref + (c_0 + k·T_s - t_ref - offset_s) / (1 + drift_s·1e-6) + ε_k,   ε_k ~ N(0, σ_jitter²)

and it stamps each sample with its own clock, ``publish_time_k = c_s(t_k)`` (the jitter ε moves the
instant, not the arithmetic of the stamp). The message reaches the FC after a transport latency

    L_k = L_0 + Exp(mean L_j) (+ a spike L_spike with probability p_spike),     L_k > 0

and the FC logs it at ``log_time_k = max(t_k + L_k, log_time_{k-1})``: a FIFO link cannot overtake, so
``log_time`` never goes backwards within a stream. Hence, per stream,

    publish_time_k - log_time_k = offset_s + drift_s·1e-6·(t_k - t_ref) - L_k,

which is what clock alignment (``pipeline/prep/align.py``) estimates and what ``truth.json`` records.

Clock faults (:class:`ClockFaults`, ``simulation.campaigns.<id>.clock_faults``, off unless configured; the
default campaigns have none, so their files are unchanged). They act on the stamps and the link, not on the
sampling schedule (the sample instants ``t_k`` stay as above), and are drawn from their own RNG:

* ``steps_ms: [[t_s, size_ms], ...]``: the sender clock steps by ``size_ms`` at ``t_s`` after the session start;
* ``resets_s: [t_s, ...]``: the sender clock restarts from its boot value (a step of minus the elapsed time);
* ``stamp_noise_ms``: Gaussian noise on every publish stamp (a stamp taken in software after the sample);
* ``drift_ramp_ppm``, ``drift_ramp_tau_s``: the oscillator warms up, its drift moves by
  ``A·(1 - exp(-t/τ))`` (temperature-driven; the clock offset is its integral);
* ``congestion_bursts``, ``congestion_s``, ``congestion_ms: [lo, hi]``: bursts during which every message
  gets an extra ``U(lo, hi)`` latency (a congested bus: the floor is never reached inside a burst);
* ``early_outliers``, ``late_outliers``, ``outlier_ms``: that many stamps ``outlier_ms`` early / late;
* ``drop_frac``: that fraction of messages is lost (never logged);
* ``latency_floor_ms``: the link's true floor, differing from the declared one (``align.latency_floor_ms``).

With faults, the publish stamp is no longer the clock formula of the true instant, so the simulator records
each faulted message's true instant (``data/truth/<id>/stamps.parquet``, read by validation only).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from ..config import reject_unknown_keys
from ..prep.timebase import NS_PER_S


@dataclass(frozen=True)
class ClockModel:
    """One sensor's clock and link. Offsets, jitter and latencies in ns; drift in ppm."""

    offset_ns: int = 0
    drift_ppm: float = 0.0
    jitter_ns: float = 0.0
    latency_ns: int = 0
    latency_jitter_ns: float = 0.0
    spike_prob: float = 0.0
    spike_ns: int = 0

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class ClockSpec:
    """Ranges from which a session draws each sensor's :class:`ClockModel` (params.yaml ``clocks``)."""

    offset_ms: float = 30.0          # |offset| drawn uniformly in [offset_ms/3, offset_ms], random sign
    drift_ppm: float = 30.0          # |drift| drawn uniformly in [drift_ppm/3, drift_ppm], random sign
    jitter_us: float = 200.0
    latency_ms: float = 2.0
    latency_jitter_ms: float = 1.0
    spike_prob: float = 0.002
    spike_ms: float = 25.0

    @classmethod
    def from_dict(cls, d: dict | None) -> "ClockSpec":
        d = dict(d or {})
        reject_unknown_keys(d, cls, "simulation clock spec")
        return cls(**{k: float(v) for k, v in d.items()})

    def draw(self, rng: np.random.Generator) -> ClockModel:
        """Draw one clock: magnitudes between a third of and the full configured value, random signs."""
        offset = rng.uniform(self.offset_ms / 3, self.offset_ms) * rng.choice([-1.0, 1.0])
        drift = rng.uniform(self.drift_ppm / 3, self.drift_ppm) * rng.choice([-1.0, 1.0])
        return ClockModel(
            offset_ns=int(round(offset * 1e6)),
            drift_ppm=round(float(drift), 3),
            jitter_ns=self.jitter_us * 1e3,
            latency_ns=int(round(self.latency_ms * 1e6)),
            latency_jitter_ns=self.latency_jitter_ms * 1e6,
            spike_prob=self.spike_prob,
            spike_ns=int(round(self.spike_ms * 1e6)),
        )


@dataclass(frozen=True)
class ClockFaults:
    """Faults of one stream's clock and link (see the module docstring). All off by default."""

    steps_ms: tuple = ()
    resets_s: tuple = ()
    stamp_noise_ms: float = 0.0
    drift_ramp_ppm: float = 0.0
    drift_ramp_tau_s: float = 120.0
    congestion_bursts: int = 0
    congestion_s: float = 10.0
    congestion_ms: tuple = (2.0, 10.0)
    early_outliers: int = 0
    late_outliers: int = 0
    outlier_ms: float = 30.0
    drop_frac: float = 0.0
    latency_floor_ms: float | None = None

    @classmethod
    def from_dict(cls, d: dict | None, where: str = "clock_faults") -> "ClockFaults":
        d = dict(d or {})
        reject_unknown_keys(d, cls, where)
        kw = {}
        for k, v in d.items():
            if k == "steps_ms":
                kw[k] = tuple((float(t), float(s)) for t, s in v)
            elif k in ("resets_s", "congestion_ms"):
                kw[k] = tuple(float(x) for x in v)
            elif k in ("congestion_bursts", "early_outliers", "late_outliers"):
                kw[k] = int(v)
            else:
                kw[k] = None if v is None else float(v)
        f = cls(**kw)
        if not 0.0 <= f.drop_frac < 0.95:
            raise ValueError(f"{where}.drop_frac must be within 0..0.95, got {f.drop_frac}")
        if f.stamp_noise_ms < 0:
            raise ValueError(f"{where}.stamp_noise_ms must be >= 0, got {f.stamp_noise_ms}")
        return f

    @property
    def active(self) -> bool:
        return self != ClockFaults()

    def to_dict(self) -> dict:
        return asdict(self)


def faults_by_stream(table: dict | None, streams) -> dict[str, ClockFaults]:
    """``clock_faults`` of a campaign: ``{stream: {...}}`` (``all`` applies to every stream but commands)."""
    table = dict(table or {})
    unknown = sorted(set(table) - set(streams) - {"all"})
    if unknown:
        raise ValueError(f"clock_faults: unknown streams {unknown}; known: {sorted(streams)} or 'all'")
    out = {}
    for s in streams:
        d = {**(table.get("all") or {} if s != "command" else {}), **(table.get(s) or {})}
        if d:
            out[s] = ClockFaults.from_dict(d, f"clock_faults.{s}")
    return out


#: The flight computer's own messages (commands): its clock, no drift, a tiny in-process latency.
FC_CLOCK = ClockModel(offset_ns=0, drift_ppm=0.0, jitter_ns=0.0, latency_ns=50_000,
                      latency_jitter_ns=20_000.0)


@dataclass(frozen=True)
class StampedSamples:
    """True sample instants and the two timestamps of each message (int64 ns)."""

    t_true_ns: np.ndarray
    publish_time_ns: np.ndarray
    log_time_ns: np.ndarray


def sensor_clock_ns(t_ns: np.ndarray, clock: ClockModel, t_ref_ns: int) -> np.ndarray:
    """Equation (1): the reading of ``clock`` at FC times ``t_ns``."""
    dt = np.asarray(t_ns, dtype=np.int64) - np.int64(t_ref_ns)
    drift_ns = np.rint(dt.astype(np.float64) * clock.drift_ppm * 1e-6).astype(np.int64)
    return np.asarray(t_ns, dtype=np.int64) + np.int64(clock.offset_ns) + drift_ns


def sample_instants(t_start_ns: int, t_end_ns: int, rate_hz: float, clock: ClockModel,
                    rng: np.random.Generator, faults: ClockFaults | None = None,
                    fault_rng: np.random.Generator | None = None,
                    phase_frac: float | None = None) -> StampedSamples:
    """Sample a sensor at ``rate_hz`` of *its own* clock over FC times ``[t_start_ns, t_end_ns)``.

    The first tick falls a random fraction of a period after the start (sensors are not phase-locked), or
    ``phase_frac`` of a period (0: on the start; the flight computer's own loop, whose command log is stamped
    at the iteration that applies the command). Returns true instants (for interpolating the true signal),
    publish_time and log_time.
    """
    if rate_hz <= 0:
        raise ValueError(f"sample rate must be positive, got {rate_hz}")
    period_ns = NS_PER_S / float(rate_hz)
    span = t_end_ns - t_start_ns
    n = int(np.floor(span / period_ns * (1.0 + abs(clock.drift_ppm) * 1e-6))) + 2
    phase = (rng.uniform(0.0, 1.0) if phase_frac is None else float(phase_frac)) * period_ns
    # Work relative to t_start: float64 cannot resolve nanoseconds at a Unix epoch (~1e18 ns).
    ticks_rel = clock.offset_ns + phase + np.arange(n, dtype=np.float64) * period_ns   # sensor clock - t_start
    t_rel = (ticks_rel - clock.offset_ns) / (1.0 + clock.drift_ppm * 1e-6)
    if clock.jitter_ns > 0:
        t_rel = t_rel + rng.normal(0.0, clock.jitter_ns, n)
    t_k = np.int64(t_start_ns) + np.sort(np.rint(t_rel).astype(np.int64), kind="stable")
    t_k = t_k[(t_k >= t_start_ns) & (t_k < t_end_ns)]
    publish = sensor_clock_ns(t_k, clock, t_start_ns)
    if faults is not None and faults.active:
        return _faulty(t_k, publish, t_start_ns, clock, rng, faults,
                       fault_rng if fault_rng is not None else np.random.default_rng(0))
    log = t_k + transport_latency_ns(len(t_k), clock, rng)
    log = np.maximum.accumulate(log)                             # FIFO link: no overtaking
    return StampedSamples(t_true_ns=t_k, publish_time_ns=publish, log_time_ns=log)


def _faulty(t_k: np.ndarray, publish: np.ndarray, t_start_ns: int, clock: ClockModel,
            rng: np.random.Generator, f: ClockFaults, frng: np.random.Generator) -> StampedSamples:
    """Apply :class:`ClockFaults` to the stamps and the link of one stream (module docstring)."""
    n = len(t_k)
    t_s = (t_k - np.int64(t_start_ns)).astype(np.float64) / NS_PER_S
    pub = publish.astype(np.int64).copy()
    if f.drift_ramp_ppm:
        tau = max(f.drift_ramp_tau_s, 1e-3)
        integral_s = t_s - tau * (1.0 - np.exp(-t_s / tau))
        pub += np.rint(f.drift_ramp_ppm * 1e-6 * integral_s * NS_PER_S).astype(np.int64)
    for t0, size in f.steps_ms:
        pub[t_s >= t0] += int(round(size * 1e6))
    for t0 in f.resets_s:
        after = t_s >= t0
        if after.any():
            pub[after] -= int(pub[after][0] - t_start_ns) - int(round(frng.uniform(0.0, 1.0) * 1e9))
    if f.stamp_noise_ms > 0:
        pub += np.rint(frng.normal(0.0, f.stamp_noise_ms * 1e6, n)).astype(np.int64)
    for count, sign in ((f.early_outliers, -1), (f.late_outliers, 1)):
        if count > 0 and n:
            idx = frng.choice(n, min(count, n), replace=False)
            pub[idx] += sign * int(round(f.outlier_ms * 1e6))
    link = clock if f.latency_floor_ms is None else ClockModel(**{**clock.to_dict(),
                                                                  "latency_ns": int(round(f.latency_floor_ms * 1e6))})
    lat = transport_latency_ns(n, link, rng)
    if f.congestion_bursts > 0 and n:
        span = float(t_s[-1]) if n else 0.0
        lo, hi = float(f.congestion_ms[0]), float(f.congestion_ms[-1])
        for start in np.sort(frng.uniform(0.0, max(span - f.congestion_s, 0.0), f.congestion_bursts)):
            inside = (t_s >= start) & (t_s < start + f.congestion_s)
            lat[inside] += np.rint(frng.uniform(lo, hi, int(inside.sum())) * 1e6).astype(np.int64)
    log = np.maximum.accumulate(t_k + lat)
    keep = np.ones(n, dtype=bool)
    if f.drop_frac > 0 and n:
        keep = frng.random(n) >= f.drop_frac
    return StampedSamples(t_true_ns=t_k[keep], publish_time_ns=pub[keep], log_time_ns=log[keep])


def transport_latency_ns(n: int, clock: ClockModel, rng: np.random.Generator) -> np.ndarray:
    """``L_k = L_0 + Exp(L_j)`` plus an occasional spike: always at least 1 µs."""
    lat = np.full(n, float(clock.latency_ns))
    if clock.latency_jitter_ns > 0:
        lat += rng.exponential(clock.latency_jitter_ns, n)
    if clock.spike_prob > 0 and clock.spike_ns > 0:
        spikes = rng.random(n) < clock.spike_prob
        lat += spikes * rng.uniform(0.5, 1.5, n) * clock.spike_ns
    return np.maximum(np.rint(lat), 1_000).astype(np.int64)
