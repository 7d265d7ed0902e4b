"""Thermal-limit labels: the largest motor current that keeps the motor at or below T_max,safe.

The model is the calibrated first-order thermal balance of the paper (§3.4), one node whose temperature is
the measured motor surface temperature T_surface (the paper's thermal threshold is on T_surface: 90 °C):

    C_th dT/dt = P_loss(I, T) - (T - T_env)/R_th(rho, v_dw)

with P_loss(I, T) = I^2 R(T) + P_iron(omega) from :func:`pipeline.physics.motor.motor_point`
(R(T) = R20 (1 + alpha_20 (T - 20))), R_th from :func:`pipeline.physics.thermal.thermal_resistance` at the
sample's density and the downwash v_dw = sqrt(T_req/(2 rho A)) of the thrust it needs, starting from the
sample's motor temperature T_0 at its ambient temperature T_env and rotor speed omega.

Over a horizon t_h the temperature at the end, T(t_h; I), rises monotonically with I (copper loss rises
with I at any T, and the solution of the ODE is monotone in its forcing), so

    I_limit = max { I in [I_min, I_max] : T(t_h; I) <= T_max,safe - margin }

is found by a vectorised bisection over all samples at once. Because R depends on T, P_loss is not
constant over the horizon: the horizon is integrated in ``steps`` sub-steps, each an exact exponential
step of :func:`pipeline.physics.thermal.temperature_after` with P_loss evaluated at the sub-step's
mid-point temperature (predictor-corrector, second order), at ``steps`` and twice as many sub-steps,
Richardson-extrapolated; a test checks the result against an adaptive ODE solver to 1e-3 K.

Implementation: :func:`current_limit` runs the bisection per sample in one numba kernel
(:func:`_current_limit_kernel`: each sub-step written as the affine map T <- A T + B it is, the same
sub-steps and bisection); :func:`current_limit_reference` is the
vectorised numpy form of the same search, against which the kernel is tested (tests/test_label_kernels.py:
the same limits to the bisection tolerance ``tol_a``, the same states).

``I_safe`` (the loss's ``current_safe_a``) is the same quantity without the margin: the hard limit the
training penalty L_Heat enforces, while ``I_limit`` (the network's target) keeps the margin as headroom.
Since dT/dt = a - b T is affine in T (b > 0), T(t) is monotone and "stays below over the horizon" is
T_0 <= limit and T(t_h) <= limit. Where even I_min fails (the motor is already too hot) the label is I_min with state
``floor``; where even I_max stays below it, I_max with state ``cap``; otherwise ``interior``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from ..physics import motor, thermal, vehicle
from ..physics.params import PlantParams
from ..config import reject_unknown_keys

STATE_INTERIOR, STATE_FLOOR, STATE_CAP = "interior", "floor", "cap"


@dataclass(frozen=True)
class ThermalLimitConfig:
    t_max_safe_c: float = 90.0       # paper §5.4: the motor-surface thermal threshold
    margin_c: float = 5.0            # headroom of the I_limit label below T_max,safe
    horizon_s: float = 600.0         # how long the limit current must be sustainable
    i_min_a: float = 5.0
    i_max_a: float | None = None     # None: the motor's continuous rating params.motor.i_max_a
    steps: int = 12
    tol_a: float = 0.02              # bisection stops when the bracket is this narrow

    @classmethod
    def from_params(cls, section: dict | None) -> "ThermalLimitConfig":
        section = dict(section or {})
        reject_unknown_keys(section, cls, "params.yaml labels.thermal")
        return cls(**section)


def loss_power_w(current_a, omega_rpm, temp_c, params: PlantParams):
    """Motor loss P_loss (W) while drawing ``current_a`` at ``omega_rpm`` and winding temperature ``temp_c``.

    motor_point takes shaft torque; the torque drawing current I is Q = Kt I - Q_loss(omega) (the inverse
    of I = (Q + Q_loss)/Kt), so this is the motor model itself evaluated at that torque.
    """
    mp = params.motor
    omega_rad = np.asarray(omega_rpm, dtype=float) * (np.pi / 30.0)
    torque = np.asarray(current_a, dtype=float) * mp.kt_nm_per_a - motor.loss_torque_nm(omega_rad, mp)
    return motor.motor_point(omega_rpm, torque, temp_c, mp).p_loss_w


def end_temperature_c(current_a, omega_rpm, temp0_c, t_env_c, r_th, horizon_s, params: PlantParams,
                      steps: int = 12):
    """T(t_h) of the first-order model at constant current: predictor-corrector exponential steps with
    ``steps`` and 2 ``steps`` sub-steps, Richardson-extrapolated (error O(dt^3), < 1e-4 K at 12)."""
    coarse = _integrate(current_a, omega_rpm, temp0_c, t_env_c, r_th, horizon_s, params, steps)
    fine = _integrate(current_a, omega_rpm, temp0_c, t_env_c, r_th, horizon_s, params, 2 * steps)
    return fine + (fine - coarse) / 3.0


def _integrate(current_a, omega_rpm, temp0_c, t_env_c, r_th, horizon_s, params: PlantParams, steps: int):
    dt = float(horizon_s) / steps
    c_th = params.thermal.c_th_j_per_k
    temp = np.asarray(temp0_c, dtype=float) * np.ones(np.broadcast(current_a, temp0_c).shape)
    for _ in range(steps):
        p0 = loss_power_w(current_a, omega_rpm, temp, params)
        t_half = thermal.temperature_after(temp, p0, t_env_c, r_th, c_th, 0.5 * dt)
        p_mid = loss_power_w(current_a, omega_rpm, t_half, params)
        temp = thermal.temperature_after(temp, p_mid, t_env_c, r_th, c_th, dt)
    return temp


def sample_thermal_resistance(density_kgm3, thrust_req_n, params: PlantParams):
    """R_th at the sample's density and the downwash of the thrust it needs."""
    v_dw = vehicle.downwash_mps(thrust_req_n, density_kgm3, params.rotor)
    return thermal.thermal_resistance(density_kgm3, v_dw, params.thermal)


def _limit_and_inputs(omega_rpm, temp0_c, t_env_c, density_kgm3, thrust_req_n, config: ThermalLimitConfig,
                      margin_c: float | None):
    """(temperature the horizon must end below, the five inputs broadcast to one float shape)."""
    arrays = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in
                                   (omega_rpm, temp0_c, t_env_c, density_kgm3, thrust_req_n)))
    return _limit_c(config, margin_c), arrays


def _limit_c(config: ThermalLimitConfig, margin_c: float | None) -> float:
    """The temperature the horizon must end below: T_max_safe minus the margin (None: the configured one)."""
    return config.t_max_safe_c - (config.margin_c if margin_c is None else margin_c)


def current_limit_reference(omega_rpm, temp0_c, t_env_c, density_kgm3, thrust_req_n, params: PlantParams,
                            config: ThermalLimitConfig, margin_c: float | None = None):
    """numpy reference of :func:`current_limit` (vectorised bisection over all samples)."""
    limit_c, (om, t0, tenv, rho, treq) = _limit_and_inputs(omega_rpm, temp0_c, t_env_c, density_kgm3, thrust_req_n,
                                                            config, margin_c)
    r_th = sample_thermal_resistance(rho, treq, params)
    i_max = params.motor.i_max_a if config.i_max_a is None else config.i_max_a
    lo = np.full(om.shape, float(config.i_min_a))
    hi = np.full(om.shape, float(i_max))

    def ok(current):
        return end_temperature_c(current, om, t0, tenv, r_th, config.horizon_s, params, config.steps) <= limit_c

    # The ODE is affine in T (dT/dt = a - b T with b > 0), so T(t) is monotone: the maximum over the horizon
    # is max(T_0, T(t_h)). A motor already above the limit cannot "stay" below it at any current: floor.
    cool_enough = t0 <= limit_c
    ok_lo, ok_hi = ok(lo) & cool_enough, ok(hi) & cool_enough
    state = np.where(ok_hi, STATE_CAP, np.where(ok_lo, STATE_INTERIOR, STATE_FLOOR)).astype(object)
    active = ok_lo & ~ok_hi
    a_lo, a_hi = lo[active], hi[active]
    sub = [x[active] for x in (om, t0, tenv, r_th)]
    n_iter = int(np.ceil(np.log2(max(i_max - config.i_min_a, 1e-9) / config.tol_a))) + 1
    for _ in range(n_iter):
        mid = 0.5 * (a_lo + a_hi)
        good = end_temperature_c(mid, sub[0], sub[1], sub[2], sub[3], config.horizon_s, params,
                                 config.steps) <= limit_c
        a_lo = np.where(good, mid, a_lo)
        a_hi = np.where(good, a_hi, mid)
    out = np.where(ok_hi, hi, lo)
    out[active] = a_lo
    return out, state


_STATES = np.array([STATE_INTERIOR, STATE_FLOOR, STATE_CAP], dtype=object)


@numba.njit(cache=True, nogil=True)
def _end_temp(current, q_loss, omega, t0, tenv, r_th, kt, r20, alpha_cu, decay_half, decay_full, steps):
    """One ``_integrate`` of one sample at constant current.

    Every sub-step of ``_integrate`` is affine in the temperature (R(T) is affine, so are P_loss, T_ss, the
    half step and the full step), with the same coefficients at every sub-step: T <- A T + B, A and B
    written out from loss_power_w and temperature_after (the reference evaluates the same expressions in
    another order: results agree to rounding, ~1e-13 K)."""
    torque = current * kt - q_loss
    cur = (torque + q_loss) / kt
    c2 = cur * cur * r20
    p0 = q_loss * omega + c2 * (1.0 - 20.0 * alpha_cu)      # P_loss(T) = p0 + p1 T
    p1 = c2 * alpha_cu
    s0 = tenv + r_th * p0                                    # T_ss(T) = s0 + s1 T
    s1 = r_th * p1
    h0 = s0 * (1.0 - decay_half)                             # half step: h0 + h1 T
    h1 = s1 * (1.0 - decay_half) + decay_half
    a = (1.0 - decay_full) * s1 * h1 + decay_full
    b = (1.0 - decay_full) * (s0 + s1 * h0)
    temp = t0
    for _ in range(steps):
        temp = a * temp + b
    return temp


@numba.njit(cache=True, nogil=True)
def _end_temperature(current, q_loss, omega, t0, tenv, r_th, kt, r20, alpha_cu, c_th, horizon, steps):
    dt_c = horizon / steps
    dt_f = horizon / (2 * steps)
    tau = r_th * c_th
    coarse = _end_temp(current, q_loss, omega, t0, tenv, r_th, kt, r20, alpha_cu, np.exp(-(0.5 * dt_c) / tau),
                       np.exp(-dt_c / tau), steps)
    fine = _end_temp(current, q_loss, omega, t0, tenv, r_th, kt, r20, alpha_cu, np.exp(-(0.5 * dt_f) / tau),
                     np.exp(-dt_f / tau), 2 * steps)
    return fine + (fine - coarse) / 3.0


@numba.njit(cache=True, nogil=True)
def _current_limit_kernel(omega_rpm, t0, tenv, r_th, kt, r20, alpha_cu, k_h, k_e, omega_s, c_th, horizon, steps,
                          limit_c, i_min, i_max, n_iter, out, state):
    """Per sample: the bisection of :func:`current_limit_reference` (state 0 interior, 1 floor, 2 cap)."""
    for k in range(omega_rpm.shape[0]):
        omega = omega_rpm[k] * (np.pi / 30.0)
        q_loss = k_h * np.tanh(omega / omega_s) + k_e * omega
        cool = t0[k] <= limit_c
        ok_lo = cool and _end_temperature(i_min, q_loss, omega, t0[k], tenv[k], r_th[k], kt, r20, alpha_cu, c_th,
                                          horizon, steps) <= limit_c
        ok_hi = cool and _end_temperature(i_max, q_loss, omega, t0[k], tenv[k], r_th[k], kt, r20, alpha_cu, c_th,
                                          horizon, steps) <= limit_c
        if ok_hi:
            out[k] = i_max
            state[k] = 2
        elif not ok_lo:
            out[k] = i_min
            state[k] = 1
        else:
            lo, hi = i_min, i_max
            for _ in range(n_iter):
                mid = 0.5 * (lo + hi)
                if _end_temperature(mid, q_loss, omega, t0[k], tenv[k], r_th[k], kt, r20, alpha_cu, c_th, horizon,
                                    steps) <= limit_c:
                    lo = mid
                else:
                    hi = mid
            out[k] = lo
            state[k] = 0


def current_limit(omega_rpm, temp0_c, t_env_c, density_kgm3, thrust_req_n, params: PlantParams,
                  config: ThermalLimitConfig, margin_c: float | None = None):
    """(I_limit, state) per sample; ``margin_c`` overrides the configured margin (0 gives I_safe)."""
    return current_limits(omega_rpm, temp0_c, t_env_c, density_kgm3, thrust_req_n, params, config, (margin_c,))[0]


def current_limits(omega_rpm, temp0_c, t_env_c, density_kgm3, thrust_req_n, params: PlantParams,
                   config: ThermalLimitConfig, margins_c=(None,)):
    """[(I_limit, state) per sample for each margin of ``margins_c``] (None: the configured margin; 0 gives
    I_safe): the inputs and R_th are prepared once, the bisection runs once per margin (each is
    :func:`current_limit` of that margin, bit for bit)."""
    _, (om, t0, tenv, rho, treq) = _limit_and_inputs(omega_rpm, temp0_c, t_env_c, density_kgm3, thrust_req_n,
                                                      config, None)
    shape = om.shape
    r_th = sample_thermal_resistance(rho, treq, params)
    i_max = params.motor.i_max_a if config.i_max_a is None else config.i_max_a
    n_iter = int(np.ceil(np.log2(max(i_max - config.i_min_a, 1e-9) / config.tol_a))) + 1
    mp = params.motor
    flat = [np.ascontiguousarray(x, dtype=float).reshape(-1) for x in (om, t0, tenv, np.broadcast_to(r_th, shape))]
    results = []
    for margin_c in margins_c:
        limit_c = _limit_c(config, margin_c)
        out = np.empty(flat[0].shape[0])
        state = np.empty(flat[0].shape[0], dtype=np.int64)
        _current_limit_kernel(*flat, float(mp.kt_nm_per_a), float(mp.r20_ohm), float(mp.alpha_cu_per_k),
                              float(mp.k_h_nm), float(mp.k_e_nms), float(mp.friction_omega_rad_s),
                              float(params.thermal.c_th_j_per_k), float(config.horizon_s), int(config.steps),
                              float(limit_c), float(config.i_min_a), float(i_max), n_iter, out, state)
        results.append((out.reshape(shape), _STATES[state].reshape(shape)))
    return results
