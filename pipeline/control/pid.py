"""The paper's baseline: "traditional PID control based on sea-level parameters" (§2.3, §5.1).

Three pieces, all tuned once at sea level and never rescheduled:

* :class:`AltitudeHold` (outer loop, shared by every controller in hover): a PID on the fused altitude,

      a_cmd = K_p (H_ref − H) + K_i ∫(H_ref − H) dt − K_d v_z,   T_dem = m (g + a_cmd) / n_rotors

  with anti-windup (the integrator freezes while a_cmd is clamped). Its gains are in acceleration units, so a
  controller whose thrust map is wrong by a factor k sees its loop gain scaled by k (the paper's G_T(s) → G_T'(s)).
* :class:`SpeedLoop` (inner loop, shared): duty = d_ff + K_p e_ω + K_i ∫e_ω, e_ω = ω_sp − ω_ESC, with the
  motor-model feed-forward d_ff = K_t ω_sp / V_bus (back-EMF at the set-point, calibrated K_t, measured bus
  voltage); the integrator supplies the resistive drop.
* :class:`PidController`: ω_sp = ω_SL(T_dem) from the sea-level thrust curve, fixed pitch, static current limit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from ..physics.params import G0_MPS2, NOMINAL_BUS_V, PlantParams
from . import Actuation, Observation, SeaLevelThrustMap


@dataclass
class AltitudeHoldGains:
    kp_per_s2: float = 0.4
    ki_per_s3: float = 0.15
    kd_per_s: float = 0.9
    a_min_mps2: float = -4.0
    a_max_mps2: float = 6.0


def _clip(x: float, lo: float, hi: float) -> float:
    """``float(np.clip(x, lo, hi))`` for a scalar (same result, NaN passes through), without numpy's overhead."""
    if x != x:
        return x
    return hi if x > hi else (lo if x < lo else x)


def _sign(x: float) -> float:
    """``np.sign`` of a scalar (NaN for NaN)."""
    if x != x:
        return x
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


class AltitudeHold:
    def __init__(self, mass_kg: float, n_rotors: int, alt_ref_m: float, gains: AltitudeHoldGains | None = None):
        self.mass_kg, self.n_rotors, self.alt_ref_m = float(mass_kg), int(n_rotors), float(alt_ref_m)
        self.g = gains or AltitudeHoldGains()
        self.integral = 0.0

    def thrust_demand_n(self, alt_m: float, vz_mps: float, dt_s: float) -> float:
        """Per-rotor thrust demand; holds the last integral while the estimate is NaN."""
        if not (math.isfinite(alt_m) and math.isfinite(vz_mps)):
            alt_m, vz_mps = self.alt_ref_m, 0.0
        e = self.alt_ref_m - alt_m
        a = self.g.kp_per_s2 * e + self.g.ki_per_s3 * self.integral - self.g.kd_per_s * vz_mps
        a_sat = float(_clip(a, self.g.a_min_mps2, self.g.a_max_mps2))
        if a == a_sat or _sign(e) != _sign(a):        # anti-windup: integrate only when not saturated
            self.integral += e * dt_s
        return self.mass_kg * (G0_MPS2 + a_sat) / self.n_rotors


    def thrust_demand_batch(self, alt_m: np.ndarray, vz_mps: np.ndarray, integral: np.ndarray, dt_s: float):
        """:meth:`thrust_demand_n` for several vehicles with this hold's mass, reference and gains, each with its
        own integral (``integral`` is updated in place): the same operations in the same order, elementwise (the
        same bits as one call per vehicle; tested through the closed loop)."""
        g = self.g
        out = np.empty(len(alt_m))
        _hold_kernel(np.ascontiguousarray(alt_m, dtype=float), np.ascontiguousarray(vz_mps, dtype=float), integral,
                     self.alt_ref_m, g.kp_per_s2, g.ki_per_s3, g.kd_per_s, g.a_min_mps2, g.a_max_mps2, float(dt_s),
                     self.mass_kg, self.n_rotors, G0_MPS2, out)
        return out


@numba.njit(cache=True, nogil=True, inline="always")
def _sign_nb(x):
    """``np.sign`` of a float (NaN for NaN)."""
    if x != x:
        return x
    return 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)


@numba.njit(cache=True, nogil=True)
def _hold_kernel(alt_m, vz_mps, integral, alt_ref, kp, ki, kd, a_min, a_max, dt_s, mass, n_rotors, g0, out):
    """:meth:`AltitudeHold.thrust_demand_n` per element (its operations in its order; ``integral`` in place; ``g0``
    an argument, not a global: numba's cache would not see an edit of params.py)."""
    for i in range(alt_m.shape[0]):
        alt, vz = alt_m[i], vz_mps[i]
        if not (np.isfinite(alt) and np.isfinite(vz)):
            alt, vz = alt_ref, 0.0
        e = alt_ref - alt
        a = kp * e + ki * integral[i] - kd * vz
        a_sat = a_max if a > a_max else (a_min if a < a_min else a)
        if a == a_sat or _sign_nb(e) != _sign_nb(a):
            integral[i] += e * dt_s
        out[i] = mass * (g0 + a_sat) / n_rotors


@dataclass
class SpeedLoopGains:
    kp_per_rpm: float = 6e-5
    ki_per_rpm_s: float = 1.2e-3


class SpeedLoop:
    """Inner speed loop at the controller rate (zero-order hold on the duty between ticks)."""

    def __init__(self, params: PlantParams, gains: SpeedLoopGains | None = None):
        self.kt = params.motor.kt_nm_per_a
        self.r = params.motor.r20_ohm
        self.max_duty = params.esc.max_duty
        self.g = gains or SpeedLoopGains()
        self.integral = 0.0

    def duty(self, omega_sp_rpm: float, obs: Observation, dt_s: float) -> float:
        v = obs.voltage_v if math.isfinite(obs.voltage_v) and obs.voltage_v > 1.0 else NOMINAL_BUS_V
        w = obs.omega_rpm if math.isfinite(obs.omega_rpm) else omega_sp_rpm
        # Back-EMF feed-forward only: adding the measured I·R drop would close a unit-gain positive current
        # loop (duty ↑ → I ↑ → duty ↑); the integrator supplies the resistive share instead.
        d_ff = self.kt * omega_sp_rpm * math.pi / 30.0 / v
        e = omega_sp_rpm - w
        d = d_ff + self.g.kp_per_rpm * e + self.g.ki_per_rpm_s * self.integral
        d_sat = float(_clip(d, 0.0, self.max_duty))
        if d == d_sat or _sign(e) != _sign(d - d_sat):
            self.integral += e * dt_s
        return d_sat


def speed_duty_batch(gains: "SpeedLoopGains", kt: np.ndarray, max_duty: np.ndarray, omega_sp_rpm: np.ndarray,
                     voltage_v: np.ndarray, omega_rpm: np.ndarray, integral: np.ndarray, dt_s: float) -> np.ndarray:
    """:meth:`SpeedLoop.duty` for several vehicles (each its own ``kt``, ``max_duty`` and integral, updated in
    place; ``voltage_v``/``omega_rpm`` the telemetry of their Observations): the same operations in the same order,
    elementwise."""
    out = np.empty(len(omega_sp_rpm))
    _speed_kernel(gains.kp_per_rpm, gains.ki_per_rpm_s, np.ascontiguousarray(kt, dtype=float),
                  np.ascontiguousarray(max_duty, dtype=float), np.ascontiguousarray(omega_sp_rpm, dtype=float),
                  np.ascontiguousarray(voltage_v, dtype=float), np.ascontiguousarray(omega_rpm, dtype=float), integral,
                  float(dt_s), NOMINAL_BUS_V, out)
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _duty_one(kp, ki, kt, max_duty, w_sp, voltage_v, omega_rpm, integral, dt_s, v_nominal):
    """:meth:`SpeedLoop.duty` of one vehicle (its operations in its order): (duty, the new integral)."""
    v = voltage_v if (np.isfinite(voltage_v) and voltage_v > 1.0) else v_nominal
    w = omega_rpm if np.isfinite(omega_rpm) else w_sp
    d_ff = kt * w_sp * math.pi / 30.0 / v
    e = w_sp - w
    d = d_ff + kp * e + ki * integral
    d_sat = max_duty if d > max_duty else (0.0 if d < 0.0 else d)
    if d == d_sat or _sign_nb(e) != _sign_nb(d - d_sat):
        integral += e * dt_s
    return d_sat, integral


@numba.njit(cache=True, nogil=True)
def _speed_kernel(kp, ki, kt, max_duty, omega_sp_rpm, voltage_v, omega_rpm, integral, dt_s, v_nominal, out):
    """:meth:`SpeedLoop.duty` per element (``integral`` in place)."""
    for i in range(omega_sp_rpm.shape[0]):
        out[i], integral[i] = _duty_one(kp, ki, kt[i], max_duty[i], omega_sp_rpm[i], voltage_v[i], omega_rpm[i],
                                        integral[i], dt_s, v_nominal)


def speed_duty_rows(gains: "SpeedLoopGains", kt: np.ndarray, max_duty: np.ndarray, cmd: np.ndarray, rows: np.ndarray,
                    voltage_v: np.ndarray, omega_rpm: np.ndarray, integral: np.ndarray, dt_s: float) -> None:
    """:func:`speed_duty_batch` for the vehicles ``rows`` of member arrays (the closed loop's batch): vehicle
    ``rows[q]`` flies ``cmd[0, rows[q]]`` with its ``kt``, ``max_duty`` and ``integral`` (updated in place) and the
    telemetry ``voltage_v[q]``, ``omega_rpm[q]``; its duty is written to ``cmd[3, rows[q]]``. The same bits."""
    _speed_rows_kernel(gains.kp_per_rpm, gains.ki_per_rpm_s, kt, max_duty, cmd, np.ascontiguousarray(rows, dtype=np.int64),
                       np.ascontiguousarray(voltage_v, dtype=float), np.ascontiguousarray(omega_rpm, dtype=float),
                       integral, float(dt_s), NOMINAL_BUS_V)


@numba.njit(cache=True, nogil=True)
def _speed_rows_kernel(kp, ki, kt, max_duty, cmd, rows, voltage_v, omega_rpm, integral, dt_s, v_nominal):
    for q in range(rows.shape[0]):
        j = rows[q]
        cmd[3, j], integral[j] = _duty_one(kp, ki, kt[j], max_duty[j], cmd[0, j], voltage_v[q], omega_rpm[q],
                                           integral[j], dt_s, v_nominal)


class PidController:
    """Sea-level PID baseline: ω_SL(T_dem), fixed pitch, static current limit."""

    name = "pid"

    def __init__(self, params: PlantParams, static_current_limit_a: float):
        self.map = SeaLevelThrustMap(params)
        self.pitch_deg = params.vehicle.fixed_pitch_deg
        self.current_limit_a = float(static_current_limit_a)

    def reset(self) -> None:
        pass

    def actuation(self, obs: Observation, dt_s: float) -> Actuation:
        return Actuation(float(self.map.omega_rpm(obs.thrust_demand_n)), self.pitch_deg, self.current_limit_a)

    def batch_key(self):
        """Controllers with one key act alike: one :meth:`actuation_batch` call serves them all (None: this
        controller is not batched — a subclass that changes :meth:`actuation`)."""
        if type(self) is not PidController:
            return None
        return ("pid", id(self.map._t), id(self.map._w), self.pitch_deg, self.current_limit_a)

    def actuation_batch(self, thrust_demand_n: np.ndarray, alt_m: np.ndarray):
        """:meth:`actuation` for the demands of several vehicles: (ω_sp, δ, I_lim) arrays (the same bits)."""
        w = np.asarray(self.map.omega_rpm(thrust_demand_n), dtype=float)
        return w, np.full(len(w), self.pitch_deg), np.full(len(w), self.current_limit_a)
