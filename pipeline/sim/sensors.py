"""Sensor error models: what each instrument reports, given the true signal at its sample instants.

Each ``measure_*`` function is pure: true values in, reported values out, drawing only from the ``rng``
it is given. Error processes are built from three pieces:

* white noise ``N(0, σ²)`` and quantisation ``q·round(x/q)`` (the instrument's resolution);
* a first-order Gauss–Markov (Ornstein–Uhlenbeck) bias ``b``, exactly discretised over the (possibly
  uneven) steps Δt:  ``b_k = φ_k b_{k-1} + σ_b sqrt(1 - φ_k²) n_k``,  ``φ_k = exp(-Δt_k / τ)``;
* a constant per-unit calibration error (offset or gain) drawn once per session.

Values come from public datasheets (see ../shared/reference/physics.md, "Sensors"); where a figure is not
sourced it is marked as an assumption.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from ..config import reject_unknown_keys


# ---------------------------------------------------------------------------------------------- primitives
def gauss_markov(t_s: np.ndarray, sigma: float, tau_s: float, rng: np.random.Generator,
                 start: float | None = None) -> np.ndarray:
    """Stationary OU process of standard deviation ``sigma`` and correlation time ``tau_s`` at times ``t_s``."""
    t_s = np.asarray(t_s, dtype=np.float64)
    n = len(t_s)
    if n == 0 or sigma == 0:
        return np.zeros(n)
    dt = np.diff(t_s, prepend=t_s[0])
    phi = np.exp(-np.maximum(dt, 0.0) / tau_s)
    kick = sigma * np.sqrt(1.0 - phi ** 2) * rng.standard_normal(n)
    kick[0] = rng.normal(0.0, sigma) if start is None else start
    return _ou_recursion(phi, kick)


@numba.njit(cache=True, nogil=True)
def _ou_recursion(phi: np.ndarray, kick: np.ndarray) -> np.ndarray:
    """``b_k = φ_k b_{k-1} + kick_k`` from b_{-1} = 0, compiled (a scalar recursion; the same IEEE operations as
    the Python loop it replaces: no fused multiply-add without fastmath; tests/test_closed_loop_batch.py)."""
    out = np.empty(phi.shape[0])
    acc = 0.0
    for i in range(phi.shape[0]):
        acc = phi[i] * acc + kick[i]
        out[i] = acc
    return out


def first_order_lag(x: np.ndarray, dt_s: float, tau_s: float) -> np.ndarray:
    """Response ``y`` of ``τ dy/dt = x - y`` on a uniform grid (exact for piecewise-constant x), y_0 = x_0."""
    x = np.asarray(x, dtype=np.float64)
    if tau_s <= 0 or len(x) == 0:
        return x.copy()
    a = np.exp(-dt_s / tau_s)
    return _lag_recursion(x, float(1.0 - a), float(a), float(a * x[0]))


@numba.njit(cache=True)
def _lag_recursion(x: np.ndarray, b0: float, a: float, z0: float) -> np.ndarray:
    """``scipy.signal.lfilter([b0], [1, -a], x, zi=[z0])``, compiled, with the same IEEE operations in the same
    order as scipy's direct form II transposed loop (``y = z + b0 x``; ``z = x·0 - y·(-a)``, kept literally for
    the signed zeros): the same bytes (tests/test_sim_writers.py), without importing scipy.signal (~1.5 s)."""
    out = np.empty(x.shape[0])
    z = z0
    na = -a
    for k in range(x.shape[0]):
        y = z + b0 * x[k]
        z = x[k] * 0.0 - y * na
        out[k] = y
    return out


def quantise(x: np.ndarray, step: float) -> np.ndarray:
    return np.round(np.asarray(x, dtype=np.float64) / step) * step if step > 0 else np.asarray(x, float)


def poisson_windows(t0_s: float, t1_s: float, rate_per_s: float, dur_range_s: tuple[float, float],
                    rng: np.random.Generator) -> list[tuple[float, float]]:
    """Random event windows ``[start, end)``: Poisson arrivals at ``rate_per_s``, uniform durations."""
    out: list[tuple[float, float]] = []
    if rate_per_s <= 0:
        return out
    t = t0_s + rng.exponential(1.0 / rate_per_s)
    while t < t1_s:
        d = rng.uniform(*dur_range_s)
        out.append((t, t + d))
        t += d + rng.exponential(1.0 / rate_per_s)
    return out


def in_windows(t_s: np.ndarray, windows: list[tuple[float, float]]) -> np.ndarray:
    mask = np.zeros(len(t_s), dtype=bool)
    for a, b in windows:
        mask |= (t_s >= a) & (t_s < b)
    return mask


class _Spec:
    @classmethod
    def from_dict(cls, d: dict | None):
        d = dict(d or {})
        reject_unknown_keys(d, cls, f"simulation sensor spec {cls.__name__}")
        return cls(**{k: float(v) for k, v in d.items()})


# ---------------------------------------------------------------------------------------------- barometer
@dataclass(frozen=True)
class BaroSpec(_Spec):
    """MS5611 at OSR 4096: RMS resolution 0.012 mbar = 1.2 Pa, output resolution 0.01 mbar = 1 Pa,
    absolute accuracy ±1.5 mbar (the unit offset is drawn well inside it). The slow thermal bias drift
    (σ, τ) and the board's self-heating above ambient are assumptions."""

    noise_pa: float = 1.2
    resolution_pa: float = 1.0
    offset_sigma_pa: float = 25.0
    drift_sigma_pa: float = 6.0
    drift_tau_s: float = 300.0
    self_heating_c: float = 6.0
    temp_noise_c: float = 0.05
    temp_resolution_c: float = 0.01


def measure_baro(t_s, pressure_pa, air_temp_c, spec: BaroSpec, rng) -> dict[str, np.ndarray]:
    """``p_meas = p + b_0 + b_GM(t) + N(0, σ²)``, quantised; temperature is the board's (ambient + heating)."""
    n = len(t_s)
    bias = rng.normal(0.0, spec.offset_sigma_pa) + gauss_markov(t_s, spec.drift_sigma_pa, spec.drift_tau_s, rng)
    p = quantise(pressure_pa + bias + rng.normal(0.0, spec.noise_pa, n), spec.resolution_pa)
    temp = quantise(air_temp_c + spec.self_heating_c + rng.normal(0.0, spec.temp_noise_c, n),
                    spec.temp_resolution_c)
    return {"pressure": p, "temperature": temp}


# ---------------------------------------------------------------------------------------------- GPS
@dataclass(frozen=True)
class GpsSpec(_Spec):
    """u-blox NEO-M8N. HDOP: log-normal Gauss–Markov around ``hdop_median`` (typically 1–2, so a few per
    cent of fixes exceed the 2.0 gate). Vertical error: Gauss–Markov of σ_v = ``vert_sigma_m``·HDOP/HDOP_med
    plus white noise scaled by HDOP (u-blox specifies no vertical accuracy: assumption). Jumps
    (multipath, several metres for seconds), dropouts (no message) and fix loss (2-D fix, stale altitude,
    high HDOP) arrive as Poisson events (assumptions)."""

    hdop_median: float = 1.15
    hdop_log_sigma: float = 0.30
    hdop_tau_s: float = 45.0
    vdop_ratio: float = 1.6
    vert_sigma_m: float = 1.4
    vert_tau_s: float = 20.0
    vert_white_m: float = 0.25
    horiz_sigma_m: float = 1.1
    jump_rate_per_s: float = 1 / 90
    jump_min_m: float = 3.0
    jump_max_m: float = 9.0
    jump_min_s: float = 1.5
    jump_max_s: float = 6.0
    dropout_rate_per_s: float = 1 / 120
    dropout_min_s: float = 0.4
    dropout_max_s: float = 2.5
    fixloss_rate_per_s: float = 1 / 300
    fixloss_min_s: float = 2.0
    fixloss_max_s: float = 6.0


def measure_gps(t_s, alt_m, north_m, east_m, lat0_deg, lon0_deg, spec: GpsSpec, rng) -> dict[str, np.ndarray]:
    """Returns fields plus ``keep`` (False inside dropouts: the receiver sends nothing)."""
    t_s = np.asarray(t_s, float)
    n = len(t_s)
    t0, t1 = (float(t_s[0]), float(t_s[-1]) + 1.0) if n else (0.0, 0.0)
    hdop = spec.hdop_median * np.exp(gauss_markov(t_s, spec.hdop_log_sigma, spec.hdop_tau_s, rng))
    err_v = gauss_markov(t_s, 1.0, spec.vert_tau_s, rng) * spec.vert_sigma_m * hdop / spec.hdop_median
    err_v += rng.normal(0.0, 1.0, n) * spec.vert_white_m * hdop
    jumps = np.zeros(n)
    for a, b in poisson_windows(t0, t1, spec.jump_rate_per_s, (spec.jump_min_s, spec.jump_max_s), rng):
        jumps[(t_s >= a) & (t_s < b)] += rng.uniform(spec.jump_min_m, spec.jump_max_m) * rng.choice([-1, 1])
    alt = alt_m + err_v + jumps
    fixloss = in_windows(t_s, poisson_windows(t0, t1, spec.fixloss_rate_per_s,
                                              (spec.fixloss_min_s, spec.fixloss_max_s), rng))
    dropout = in_windows(t_s, poisson_windows(t0, t1, spec.dropout_rate_per_s,
                                              (spec.dropout_min_s, spec.dropout_max_s), rng))
    fix_type = np.where(fixloss, 2, 3).astype(np.int64)
    hdop = np.where(fixloss, hdop * rng.uniform(2.5, 5.0), hdop)
    # A 2-D fix reports the last 3-D altitude (stale), not a fresh one.
    idx = np.arange(n)
    last3d = np.maximum.accumulate(np.where(~fixloss, idx, 0))
    alt = np.where(fixloss, alt[last3d], alt)
    sats = np.clip(np.round(22.0 - 5.0 * hdop + rng.normal(0, 0.7, n)), 3, 24).astype(np.int64)
    sats = np.where(fixloss, np.minimum(sats, 4), sats)
    hdop = np.clip(np.round(hdop, 2), 0.5, 99.0)
    vdop = np.round(hdop * spec.vdop_ratio * (1 + 0.05 * rng.standard_normal(n)), 2)
    north = north_m + rng.normal(0, spec.horiz_sigma_m, n) * hdop / spec.hdop_median
    east = east_m + rng.normal(0, spec.horiz_sigma_m, n) * hdop / spec.hdop_median
    lat = lat0_deg + north / 6_371_000.0 * 180.0 / np.pi
    lon = lon0_deg + east / (6_371_000.0 * np.cos(np.radians(lat0_deg))) * 180.0 / np.pi
    return {"alt": np.round(alt, 3), "lat": np.round(lat, 7), "lon": np.round(lon, 7), "hdop": hdop,
            "vdop": vdop, "fix_type": fix_type, "satellites_used": sats, "keep": ~dropout}


# ---------------------------------------------------------------------------------------------- ESC, battery
@dataclass(frozen=True)
class EscSpec(_Spec):
    """ESC telemetry (assumption: typical heavy-lift ESC): rpm from eRPM (σ 0.2 % + 3 rpm, 1 rpm steps);
    shunt current with ±2 % gain error per unit and 0.4 A noise (0.1 A steps); bus voltage 0.05 V noise."""

    rpm_rel_noise: float = 0.002
    rpm_abs_noise: float = 3.0
    rpm_resolution: float = 1.0
    current_gain_sigma: float = 0.02
    current_noise_a: float = 0.4
    current_resolution_a: float = 0.1
    voltage_noise_v: float = 0.05
    voltage_resolution_v: float = 0.01


def measure_esc(omega_rpm, esc_input_current_a, voltage_v, spec: EscSpec, rng) -> dict[str, np.ndarray]:
    n = len(omega_rpm)
    rpm = omega_rpm * (1 + rng.normal(0, spec.rpm_rel_noise, n)) + rng.normal(0, spec.rpm_abs_noise, n)
    cur = esc_input_current_a * (1 + rng.normal(0, spec.current_gain_sigma)) + rng.normal(0, spec.current_noise_a, n)
    volt = voltage_v + rng.normal(0, spec.voltage_noise_v, n)
    return {"rpm": quantise(np.maximum(rpm, 0), spec.rpm_resolution),
            "current": quantise(cur, spec.current_resolution_a),
            "voltage": quantise(volt, spec.voltage_resolution_v)}


@dataclass(frozen=True)
class BatterySpec(_Spec):
    """Power module / smart battery (assumption): voltage 0.02 V, current 1 % gain + 0.3 A noise;
    ``remaining`` is a coulomb-counted SOC estimate with a per-flight initial error (σ 0.5 %), 0.1 % steps."""

    voltage_noise_v: float = 0.02
    voltage_resolution_v: float = 0.01
    current_gain_sigma: float = 0.01
    current_noise_a: float = 0.3
    current_resolution_a: float = 0.01
    soc_offset_sigma: float = 0.005
    soc_resolution: float = 0.001


def measure_battery(voltage_v, battery_current_a, soc_frac, spec: BatterySpec, rng) -> dict[str, np.ndarray]:
    n = len(voltage_v)
    volt = voltage_v + rng.normal(0, spec.voltage_noise_v, n)
    cur = battery_current_a * (1 + rng.normal(0, spec.current_gain_sigma)) + rng.normal(0, spec.current_noise_a, n)
    soc = np.clip(soc_frac + rng.normal(0, spec.soc_offset_sigma), 0.0, 1.0)
    return {"voltage": quantise(volt, spec.voltage_resolution_v),
            "current": quantise(cur, spec.current_resolution_a),
            "remaining": quantise(soc, spec.soc_resolution)}


# ---------------------------------------------------------------------------------------------- ambient, PT1000, pitch
@dataclass(frozen=True)
class AmbientSpec(_Spec):
    """Digital temperature/humidity sensor (SHT3x-like, assumption): ±0.2 °C and ±2 %RH unit tolerance,
    small noise; the radiation-shield lag is applied to the true signal before sampling."""

    temp_tolerance_c: float = 0.2
    temp_noise_c: float = 0.03
    temp_resolution_c: float = 0.01
    rh_tolerance_pct: float = 2.0
    rh_noise_pct: float = 0.15
    rh_resolution_pct: float = 0.01
    lag_tau_s: float = 8.0


def measure_ambient(temp_c, rh_pct, spec: AmbientSpec, rng) -> dict[str, np.ndarray]:
    n = len(temp_c)
    t = temp_c + rng.uniform(-spec.temp_tolerance_c, spec.temp_tolerance_c) + rng.normal(0, spec.temp_noise_c, n)
    h = rh_pct + rng.uniform(-spec.rh_tolerance_pct, spec.rh_tolerance_pct) + rng.normal(0, spec.rh_noise_pct, n)
    return {"temperature": quantise(t, spec.temp_resolution_c),
            "humidity": quantise(np.clip(h, 0.0, 100.0), spec.rh_resolution_pct)}


@dataclass(frozen=True)
class Pt1000Spec(_Spec):
    """PT1000 class A (IEC 60751): tolerance ±(0.15 + 0.002|t|) °C, drawn once per sensor as a fraction of
    that band; read-out noise 0.03 °C. ``housing_tau_s`` lags the housing surface behind the winding node of
    the one-node thermal model, and ``surface_fraction`` puts the surface between ambient and winding
    (both assumptions)."""

    noise_c: float = 0.03
    resolution_c: float = 0.01
    housing_tau_s: float = 25.0
    surface_fraction: float = 0.92


def measure_pt1000(temp_c, spec: Pt1000Spec, rng) -> dict[str, np.ndarray]:
    n = len(temp_c)
    band = 0.15 + 0.002 * np.abs(temp_c)
    t = temp_c + rng.uniform(-1.0, 1.0) * band + rng.normal(0, spec.noise_c, n)
    return {"temperature": quantise(t, spec.resolution_c)}


@dataclass(frozen=True)
class PitchSpec(_Spec):
    """Pitch actuator feedback (servo potentiometer, assumption): ±0.1° mounting offset, 0.05° noise."""

    offset_sigma_deg: float = 0.1
    noise_deg: float = 0.05
    resolution_deg: float = 0.01


def measure_pitch(pitch_deg, spec: PitchSpec, rng) -> dict[str, np.ndarray]:
    n = len(pitch_deg)
    a = pitch_deg + rng.normal(0, spec.offset_sigma_deg) + rng.normal(0, spec.noise_deg, n)
    return {"angle": quantise(a, spec.resolution_deg)}


@dataclass(frozen=True)
class LoadCellSpec(_Spec):
    """Chamber six-axis load cell: resolution 0.1 N, accuracy ±0.5 % (paper §4.3); torque channel of the
    same class (assumption); bench-supply voltage/current read-back (assumption)."""

    thrust_resolution_n: float = 0.1
    thrust_gain_pct: float = 0.5
    thrust_noise_n: float = 0.15
    torque_resolution_nm: float = 0.001
    torque_gain_pct: float = 0.5
    torque_noise_nm: float = 0.004
    voltage_noise_v: float = 0.02
    current_noise_a: float = 0.15
    rpm_noise: float = 2.0


def measure_stand(thrust_n, torque_nm, voltage_v, esc_input_current_a, omega_rpm, spec: LoadCellSpec, rng):
    """Load-cell gain errors drawn uniformly within ±accuracy once per run; white noise; resolution."""
    n = len(thrust_n)
    g_t = 1 + rng.uniform(-1, 1) * spec.thrust_gain_pct / 100
    g_q = 1 + rng.uniform(-1, 1) * spec.torque_gain_pct / 100
    return {
        "thrust": quantise(thrust_n * g_t + rng.normal(0, spec.thrust_noise_n, n), spec.thrust_resolution_n),
        "torque": quantise(torque_nm * g_q + rng.normal(0, spec.torque_noise_nm, n), spec.torque_resolution_nm),
        "voltage": quantise(voltage_v + rng.normal(0, spec.voltage_noise_v, n), 0.01),
        "current": quantise(esc_input_current_a + rng.normal(0, spec.current_noise_a, n), 0.01),
        "rpm": quantise(np.maximum(omega_rpm + rng.normal(0, spec.rpm_noise, n), 0.0), 1.0),
    }


SPECS = {"baro": BaroSpec, "gps": GpsSpec, "esc": EscSpec, "battery": BatterySpec, "ambient": AmbientSpec,
         "motor_temp": Pt1000Spec, "pitch": PitchSpec, "stand": LoadCellSpec}


def sensor_specs(overrides: dict | None) -> dict[str, _Spec]:
    """Every sensor's spec, with ``params.yaml`` ``simulation.sensors.<name>`` overrides applied."""
    overrides = dict(overrides or {})
    unknown = set(overrides) - set(SPECS)
    if unknown:
        raise ValueError(f"simulation.sensors: unknown sensors {sorted(unknown)}; known: {sorted(SPECS)}")
    return {name: cls.from_dict(overrides.get(name)) for name, cls in SPECS.items()}
