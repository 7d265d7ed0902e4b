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

which is what clock alignment (``pipeline/align.py``) estimates and what ``truth.json`` records.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from ..config import reject_unknown_keys

NS_PER_S = 1_000_000_000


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
                    rng: np.random.Generator) -> StampedSamples:
    """Sample a sensor at ``rate_hz`` of *its own* clock over FC times ``[t_start_ns, t_end_ns)``.

    The first tick falls a random fraction of a period after the start (sensors are not phase-locked).
    Returns true instants (for interpolating the true signal), publish_time and log_time.
    """
    if rate_hz <= 0:
        raise ValueError(f"sample rate must be positive, got {rate_hz}")
    period_ns = NS_PER_S / float(rate_hz)
    span = t_end_ns - t_start_ns
    n = int(np.floor(span / period_ns * (1.0 + abs(clock.drift_ppm) * 1e-6))) + 2
    phase = rng.uniform(0.0, 1.0) * period_ns
    # Work relative to t_start: float64 cannot resolve nanoseconds at a Unix epoch (~1e18 ns).
    ticks_rel = clock.offset_ns + phase + np.arange(n, dtype=np.float64) * period_ns   # sensor clock - t_start
    t_rel = (ticks_rel - clock.offset_ns) / (1.0 + clock.drift_ppm * 1e-6)
    if clock.jitter_ns > 0:
        t_rel = t_rel + rng.normal(0.0, clock.jitter_ns, n)
    t_k = np.int64(t_start_ns) + np.sort(np.rint(t_rel).astype(np.int64), kind="stable")
    t_k = t_k[(t_k >= t_start_ns) & (t_k < t_end_ns)]
    publish = sensor_clock_ns(t_k, clock, t_start_ns)
    log = t_k + transport_latency_ns(len(t_k), clock, rng)
    log = np.maximum.accumulate(log)                             # FIFO link: no overtaking
    return StampedSamples(t_true_ns=t_k, publish_time_ns=publish, log_time_ns=log)


def transport_latency_ns(n: int, clock: ClockModel, rng: np.random.Generator) -> np.ndarray:
    """``L_k = L_0 + Exp(L_j)`` plus an occasional spike: always at least 1 µs."""
    lat = np.full(n, float(clock.latency_ns))
    if clock.latency_jitter_ns > 0:
        lat += rng.exponential(clock.latency_jitter_ns, n)
    if clock.spike_prob > 0 and clock.spike_ns > 0:
        spikes = rng.random(n) < clock.spike_prob
        lat += spikes * rng.uniform(0.5, 1.5, n) * clock.spike_ns
    return np.maximum(np.rint(lat), 1_000).astype(np.int64)
