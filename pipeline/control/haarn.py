"""HAARN as feed-forward over the PID (paper §3.5), with the runtime guard that falls back to pure PID.

Each 20 Hz tick the model maps X = (H_fusion, T_env, P_abs, RH, I_motor, ω_motor, T_surface) to
Y = (ω_opt, δ_pitch, I_limit). The commands are

    ω_sp = ω_opt + [ω_SL(T_dem) − ω_SL(T_mission)]      (HAARN feed-forward + the PID's correction)
    δ    = δ_pitch,    I_lim = I_limit                   (sent to the ESC as a dynamic upper bound)

The bracket is the part of the baseline PID's speed command caused by the altitude loop (zero when the
thrust demand equals the mission's nominal thrust), so the PID remains the primary loop.

Guard (checked before every use; any failure → pure PID for this tick, counted by reason):

* ``nonfinite_input``  — NaN/inf in X;
* ``input_range``      — X outside the training range [x_min − m·r, x_max + m·r] (the model's normaliser,
  r = x_max − x_min, m = ``range_margin``);
* ``stale_input``      — ESC telemetry (I, ω) bit-identical for ``stale_ticks`` ticks (real telemetry is noisy);
* ``fusion_degraded``  — no GPS update for ``gps_timeout_s`` (H_fusion is dead-reckoned on the barometer) or
  |H_baro(P) − H_fusion| > ``baro_consistency_m`` (barometer and fusion disagree);
* ``nonfinite_output`` / ``implausible_output`` — Y not finite, ω_opt or δ outside actuator limits or the
  model's target range ±``range_margin``, I_limit outside [I_min, I_max];
* ``deadline``         — the inference wall time exceeded ``deadline_ms`` (the late result is discarded).

Hysteresis: after a trip HAARN stays disabled until ``recover_s`` seconds of consecutive clean checks have
passed (no chattering between HAARN and PID). ``fallback_events`` counts trips (HAARN → PID transitions) by
the reason that caused them; ``fallback_ticks`` counts ticks spent in PID by reason of each failed check.
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..physics import atmosphere
from ..physics.params import PlantParams
from . import Actuation, Observation, SeaLevelThrustMap
from ..config import reject_unknown_keys


@dataclass
class GuardConfig:
    deadline_ms: float = 50.0
    range_margin: float = 0.05
    stale_ticks: int = 10
    gps_timeout_s: float = 3.0
    baro_consistency_m: float = 40.0
    recover_s: float = 2.0

    @classmethod
    def from_dict(cls, d: dict | None) -> "GuardConfig":
        d = dict(d or {})
        reject_unknown_keys(d, cls, "params.yaml evaluate.guard")
        return cls(**d)


@dataclass
class TrainingRange:
    x_min: np.ndarray
    x_max: np.ndarray
    omega_range_rpm: tuple[float, float]
    pitch_range_deg: tuple[float, float]
    current_range_a: tuple[float, float]

    @classmethod
    def from_normaliser(cls, norm) -> "TrainingRange":
        return cls(np.asarray(norm.x_min, float), np.asarray(norm.x_max, float),
                   (float(norm.y_min[0]), float(norm.y_max[0])), (float(norm.y_min[1]), float(norm.y_max[1])),
                   (float(norm.current_min_a), float(norm.current_max_a)))

    @classmethod
    def from_model(cls, model) -> "TrainingRange":
        """The range saved with the model's normaliser (``HaarnPredictor.model.normaliser``)."""
        norm = getattr(getattr(model, "model", None), "normaliser", None) or getattr(model, "normaliser", None)
        if norm is None:
            raise ValueError("HAARN callable carries no normaliser: pass the training range explicitly")
        return cls.from_normaliser(norm)


class Guard:
    def __init__(self, rng: TrainingRange, params: PlantParams, config: GuardConfig | None = None):
        self.cfg = config or GuardConfig()
        span = rng.x_max - rng.x_min
        m = self.cfg.range_margin
        self.lo, self.hi = rng.x_min - m * span, rng.x_max + m * span
        w0, w1 = rng.omega_range_rpm
        p0, p1 = rng.pitch_range_deg
        self.omega_lo, self.omega_hi = max(0.0, w0 - m * (w1 - w0)), w1 + m * (w1 - w0)
        self.pitch_lo = max(params.rotor.pitch_min_deg, p0 - m * (p1 - p0))
        self.pitch_hi = min(params.rotor.pitch_max_deg, p1 + m * (p1 - p0))
        self.i_lo, self.i_hi = rng.current_range_a
        self.events: Counter = Counter()
        self.ticks: Counter = Counter()
        self.enabled = True
        self._clean_since: float | None = None
        self._last_esc: tuple | None = None
        self._same_esc = 0

    def check_inputs(self, x: np.ndarray, obs: Observation) -> list[str]:
        bad = []
        if not np.all(np.isfinite(x)):
            bad.append("nonfinite_input")
        elif np.any(x < self.lo) or np.any(x > self.hi):
            bad.append("input_range")
        esc = (obs.current_a, obs.omega_rpm)
        self._same_esc = self._same_esc + 1 if esc == self._last_esc else 0
        self._last_esc = esc
        if self._same_esc >= self.cfg.stale_ticks:
            bad.append("stale_input")
        if obs.gps_age_s > self.cfg.gps_timeout_s:
            bad.append("fusion_degraded")
        elif np.isfinite(obs.pressure_pa) and obs.pressure_pa > 0 and np.isfinite(obs.alt_m):
            if abs(float(atmosphere.pressure_altitude(obs.pressure_pa)) - obs.alt_m) > self.cfg.baro_consistency_m:
                bad.append("fusion_degraded")
        return bad

    def check_outputs(self, y: np.ndarray, elapsed_ms: float) -> list[str]:
        bad = []
        if elapsed_ms > self.cfg.deadline_ms:
            bad.append("deadline")
        if not np.all(np.isfinite(y)):
            bad.append("nonfinite_output")
        elif not (self.omega_lo <= y[0] <= self.omega_hi and self.pitch_lo <= y[1] <= self.pitch_hi
                  and self.i_lo - 1e-6 <= y[2] <= self.i_hi + 1e-6):
            bad.append("implausible_output")
        return bad

    def decide(self, reasons: list[str], t_s: float) -> bool:
        """Record this tick's failed checks; return True when HAARN may be used."""
        if reasons:
            if self.enabled:
                self.events[reasons[0]] += 1
            for r in reasons:
                self.ticks[r] += 1
            self.enabled = False
            self._clean_since = None
            return False
        if not self.enabled:
            if self._clean_since is None:
                self._clean_since = t_s
            if t_s - self._clean_since >= self.cfg.recover_s:
                self.enabled = True
            else:
                self.ticks["recovering"] += 1
        return self.enabled


class HaarnController:
    """HAARN feed-forward over the sea-level PID map, guarded. ``model``: (N,7) -> (N,3) physical outputs."""

    def __init__(self, name: str, model: Callable[[np.ndarray], np.ndarray], training_range: TrainingRange,
                 params: PlantParams, static_current_limit_a: float, mission_thrust_n: float,
                 guard: GuardConfig | None = None):
        self.name = name
        self.model = model
        self.map = SeaLevelThrustMap(params)
        self.pitch_fixed = params.vehicle.fixed_pitch_deg
        self.current_limit_a = float(static_current_limit_a)
        self.mission_thrust_n = float(mission_thrust_n)
        self.training_range = training_range
        self.params = params
        self.guard_config = guard or GuardConfig()
        self.reset()

    def reset(self) -> None:
        self.guard = Guard(self.training_range, self.params, self.guard_config)
        self.inference_ms: list[float] = []
        self.active_ticks = 0

    @staticmethod
    def inputs(obs: Observation) -> np.ndarray:
        return np.array([obs.alt_m, obs.amb_temp_c, obs.pressure_pa, obs.rh_pct, obs.current_a, obs.omega_rpm,
                         obs.motor_temp_c], dtype=float)

    def actuation(self, obs: Observation, dt_s: float) -> Actuation:
        pid_omega, x, reasons = self.begin(obs)
        y, elapsed = None, 0.0
        if not reasons:
            t0 = time.perf_counter()
            try:
                y = np.asarray(self.model(x[None, :]), dtype=float).reshape(-1)[:3]
            except Exception:          # a crashing model is a fallback, never a crashed loop
                y = np.full(3, np.nan)
            elapsed = (time.perf_counter() - t0) * 1e3
        return self.finish(obs, pid_omega, y, elapsed, reasons)

    # The tick in two halves, so that a batched harness (pipeline.scenarios.run_batch) can run one model call
    # for the inputs of several vehicles between them: begin → model(X) → finish is exactly actuation().
    def begin(self, obs: Observation) -> tuple[float, np.ndarray, list[str]]:
        """PID speed for the demand, the model input X and the input checks' failures (empty: run the model)."""
        pid_omega = float(self.map.omega_rpm(obs.thrust_demand_n))
        x = self.inputs(obs)
        return pid_omega, x, self.guard.check_inputs(x, obs)

    def finish(self, obs: Observation, pid_omega: float, y: np.ndarray | None, elapsed_ms: float,
               reasons: list[str]) -> Actuation:
        """Output checks on the model's result ``y`` (None: the model was not run) that took ``elapsed_ms`` of
        wall time (in a batch: the batch's time divided by its size), the guard's decision, the actuation."""
        if y is not None:
            self.inference_ms.append(elapsed_ms)
            reasons = self.guard.check_outputs(y, elapsed_ms)
        if not self.guard.decide(reasons, obs.t_s) or y is None:
            return Actuation(pid_omega, self.pitch_fixed, self.current_limit_a)
        self.active_ticks += 1
        correction = pid_omega - float(self.map.omega_rpm(self.mission_thrust_n))
        return Actuation(float(y[0]) + correction, float(y[1]), float(y[2]))
