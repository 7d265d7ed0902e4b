"""Benchmark of the clock alignment of one flight hour (issue 14: must stay under 2 s on this machine).

What is timed: ``pipeline.prep.align.align_stream`` on every stream of one simulated hour at the simulator's rates
(six motors, default clocks) plus the cross-checks ``pipeline.prep.align.cross_check``; ``REPEATS`` runs after one
warm-up run that pays the numba compile; every figure is the median over the runs.

Keys: ``align_s_per_flight_hour`` (wall seconds), ``align_cpu_s_per_flight_hour`` (process CPU seconds of the
same runs: what the alignment costs, whatever else the machine runs), ``align_cross_check_s`` /
``align_cross_check_cpu_s`` (the cross-checks' part of both), ``align_messages_per_flight_hour``,
``align_messages_per_s`` (messages per wall second), ``align_loadavg_1min`` (the 1-minute load average at the
start and the end of the runs, and ``align_cpus``: a wall time measured with a load above the core count is
the machine's, not the aligner's), ``align_repeats``, ``align_tick_checks`` (the tick checks that ran: the
hour's current steps at the flight computer's 20 Hz control ticks and its command log is stamped at the tick,
as the simulator writes them, so ``esc~command`` and ``battery~command`` must be listed), ``align_verdicts``
(each stream's verdict on the hour; every stream is at its declared floor, so all must be ``ok``) and
``align_cross_check_flags`` (the cross-checks that found a disagreement: none on this clean hour).
"""
from __future__ import annotations

import os
import statistics
import time

import numpy as np
import pandas as pd

REPEATS = 5
NS = 1_000_000_000
#: stream -> (rate Hz, motors, value columns) as the simulator writes them
STREAMS = {"baro": (50.0, 0, ["pressure_pa", "temp_c"]), "gps": (10.0, 0, ["alt_m", "hdop"]),
           "esc": (50.0, 6, ["omega_rpm", "esc_input_current_a", "voltage_v"]),
           "battery": (10.0, 0, ["voltage_v", "battery_current_a"]),
           "ambient": (5.0, 0, ["temp_c", "rh_pct"]), "motor_temp": (10.0, 6, ["temp_c"]),
           "pitch": (20.0, 6, ["pitch_deg"]), "command": (20.0, 6, ["duty"])}


TICK_S, TAU_S = 0.05, 0.07      # the flight computer's 20 Hz control tick; the motors' response time constant


def tick_current(rng: np.random.Generator, dur_s: float):
    """The bus current as the simulator writes it (and ``tests/test_align_tick.py`` models it): at every control
    tick the duty steps (a target current ``u_j``, a random walk), inside the interval the current follows the
    motors' first-order response toward it (τ 70 ms), plus a smooth wander of the load (slope rms 0.08 A/ms,
    correlation 0.2 s). Returns ``current(t_s)`` (A)."""
    from scipy.signal import lfilter

    n_ticks = int(dur_s / TICK_S) + 2
    u = 160.0 + np.cumsum(rng.normal(0, 0.7, n_ticks)) + rng.normal(0, 2.5, n_ticks)
    a = np.exp(-TICK_S / TAU_S)
    w = np.empty(n_ticks)                  # the response at each tick: w_j = u_{j-1} + (w_{j-1} - u_{j-1})·a
    w[0] = u[0]
    w[1:] = lfilter([1.0 - a], [1.0, -a], u[:-1], zi=[a * u[0]])[0]
    n = int(n_ticks * TICK_S * 1000) + 1
    phi = np.exp(-1e-3 / 0.2)
    slope = lfilter([1.0], [1.0, -phi], rng.normal(0, 0.08 * np.sqrt(1 - phi ** 2), n))
    g = np.cumsum(slope)

    def at(t_s):
        j = np.clip(np.floor(t_s / TICK_S + 1e-12).astype(int), 0, n_ticks - 1)
        s = t_s - j * TICK_S
        return u[j] + (u[j] - w[j]) * np.exp(-s / TAU_S) + np.interp(t_s * 1000.0, np.arange(n), g)
    return at


def flight_hour(seed: int = 0, ticks: bool = True) -> dict[str, pd.DataFrame]:
    """One simulated flight hour. ``ticks``: the current steps at the flight computer's control ticks and the
    command stream is logged at the tick (the simulator since issue 14), so the tick check runs; otherwise the
    earlier benchmark's smooth current (no steps: the tick check finds nothing to check and returns early)."""
    from pipeline.sim.clocks import FC_CLOCK, ClockSpec, sample_instants

    rng = np.random.default_rng(seed)
    spec = ClockSpec(offset_ms=40, drift_ppm=40, jitter_us=200, latency_ms=3, latency_jitter_ms=1.5,
                     spike_prob=0.003, spike_ms=30)
    if ticks:
        current = tick_current(rng, 3600.0)
    else:
        t_sig = np.arange(0, 3600, 0.01)
        smooth = 20 + np.cumsum(rng.normal(0, 0.3, len(t_sig))) * 0.05
        current = lambda t_s: np.interp(t_s, t_sig, smooth)          # noqa: E731
    out = {}
    for name, (rate, motors, cols) in STREAMS.items():
        fc = ticks and name == "command"
        s = sample_instants(0, 3600 * NS, rate, FC_CLOCK if fc else spec.draw(rng), rng,
                            phase_frac=0.0 if fc else None)
        t_s = s.t_true_ns / NS
        cur = current(t_s)
        alt = 1000.0 + 40.0 * np.sin(2 * np.pi * t_s / 300.0)          # climbs and descents of ~1 m/s
        parts = []
        for m in range(max(motors, 1)):
            df = pd.DataFrame({"session": "f", "t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns})
            for c in cols:
                if not ticks:
                    df[c] = cur + rng.normal(0, 0.3, len(df))
                elif c in ("esc_input_current_a", "battery_current_a"):
                    df[c] = cur / max(motors, 1) + rng.normal(0, 0.4 if motors else 0.3, len(df))
                elif c == "pressure_pa":
                    df[c] = 101325.0 * (1.0 - alt / 44330.8) ** (1.0 / 0.190263) + rng.normal(0, 2.0, len(df))
                elif c == "alt_m":
                    df[c] = alt + rng.normal(0, 0.5, len(df))
                else:
                    df[c] = np.interp(t_s, np.arange(0.0, 3601.0), 20 + np.cumsum(rng.normal(0, 0.05, 3601))) \
                        + rng.normal(0, 0.3, len(df))
            if motors:
                df.insert(1, "motor", m)
            parts.append(df)
        out[name] = pd.concat(parts, ignore_index=True)
    return out


def run() -> dict:
    from pipeline.prep.align import AlignParams, align_stream, cross_check

    p = AlignParams(latency_floor_ms={"default": 3.0, "command": 0.05})
    streams = flight_hour()
    n = sum(len(df) for df in streams.values())

    def once():
        t0, c0 = time.perf_counter(), time.process_time()
        aligned, reports = {}, {}
        for name, df in streams.items():
            aligned[name], reports[name] = align_stream(df, name, p)
        t1, c1 = time.perf_counter(), time.process_time()
        checks = cross_check(aligned, reports, p)
        t2, c2 = time.perf_counter(), time.process_time()
        ran.update(k for k in checks if k.endswith("~command"))
        verdicts.update({name: r["verdict"] for name, r in reports.items()})
        flagged.update(k for k, c in checks.items() if c.get("disagreement"))
        return t2 - t0, t2 - t1, c2 - c0, c2 - c1

    ran: set = set()
    verdicts: dict = {}
    flagged: set = set()
    once()
    load0 = os.getloadavg()[0]
    runs = [once() for _ in range(REPEATS)]
    load1 = os.getloadavg()[0]
    med = [statistics.median(r[i] for r in runs) for i in range(4)]
    return {"align_s_per_flight_hour": round(med[0], 3), "align_cpu_s_per_flight_hour": round(med[2], 3),
            "align_cross_check_s": round(med[1], 3), "align_cross_check_cpu_s": round(med[3], 3),
            "align_messages_per_flight_hour": int(n), "align_messages_per_s": round(n / med[0], 1),
            "align_loadavg_1min": [round(load0, 2), round(load1, 2)], "align_cpus": os.cpu_count(),
            "align_repeats": REPEATS, "align_tick_checks": sorted(ran),
            "align_verdicts": dict(sorted(verdicts.items())), "align_cross_check_flags": sorted(flagged)}

if __name__ == "__main__":
    print(run())
