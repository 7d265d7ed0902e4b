"""The learned controllers (paper §3.5 and issue 11), with the runtime guard that falls back to pure PID.

Two deployments of a model Y = (ω_opt, δ_pitch, I_limit) = f(X):

* ``mode="feedforward"`` (``haarn_paper``, the paper's §3.5 as printed): X = (H_fusion, T_env, P_abs, RH,
  I_ESC,in, ω_motor, T_surface) and

      ω_sp = ω_opt + [ω_SL(T_dem) − ω_SL(T_mission)],   δ = δ_pitch,   I_lim = I_limit

  Measured current and speed among the inputs close a loop through the plant (the network reads the thrust it
  produces); its static loop gain is measured by ``pipeline.evaluation.diagnostics.loop_gain`` and reported.
* ``mode="direct"`` (``haarn``, the default): X = (T_dem, P_abs, T_env, RH, T_surface) — no input that the
  set-point moves within a tick — and the output is the set-point itself:

      ω_sp = ω_opt,   δ = δ_pitch,   I_lim = max(I_limit, k·I_need)

  (``omega_source="network"``, the default of ``evaluate.haarn_omega_source`` since 2026-12-24), or, with
  ``omega_source="rotor_map"`` (a physics-guided head, the default before),
  the network's speed output is replaced by the speed at which the CALIBRATED rotor delivers the demand at the
  network's collective in the sensed air: ω_sp = ω_cal(T_dem, δ_pitch, ρ_sensed, T_env) (:class:`RotorSpeedMap`).
  The network chooses the collective (where the ETE optimum is) and the current limit; the calibrated rotor map,
  part of the controller, turns the demand into a speed. The network's ω is still computed (and checked by the
  guard), only not flown;

  where I_need is the motor current the commanded (ω_sp, δ) needs at the sensed air on the *calibrated* plant
  (k = ``need_margin``). When the learned thermal limit is below that need the controller does not sink
  silently: it raises the limit to the need and counts a ``thermal_thrust_conflict`` event (``conflicts``);
  the thermal protection (PT1000 threshold) remains the hard stop. With ``current_limit_mode="sustained"`` (the
  default of ``evaluate.haarn_current_limit``) that check is all the learned limit does: it is a sustained
  (thermal) limit, and the ESC's instantaneous clamp stays at the static limit, as for every baseline (see
  CURRENT_LIMIT_MODES). Thermal protection by the operating point (``thermal``, 2026-12-24): within a margin of the
  protection threshold on the PT1000 reading the collective is the calibrated plant's least-motor-loss one for the
  demand, its speed from the calibrated rotor map (pipeline.control.thermal; counted: ``thermal_steer_ticks``); the
  conflict above is then checked on that point.

Which Observation field feeds each model input is the model's own declaration (``input_quantities``, from
``pipeline.learn.model.INPUT_QUANTITIES``): a model trained on the ESC input current reads ``esc_input_current_a``.

Guard (checked before every use; any failure → pure PID for this tick, counted by reason):

* ``nonfinite_input``  — NaN/inf in X;
* ``out_of_support``   — X farther from the training set than the model's support threshold (Euclidean distance,
  min-max-normalised inputs, to the nearest of a seeded subsample of training inputs; threshold = factor × a
  high quantile of the validation rows' distances, saved with the model). A model without a support set
  (test stand-ins) falls back to ``input_range``: X outside [x_min − m·r, x_max + m·r];
* ``stale_input``      — ESC telemetry (I, ω) bit-identical for ``stale_ticks`` ticks (real telemetry is noisy);
* ``fusion_degraded``  — no GPS update for ``gps_timeout_s`` (H_fusion is dead-reckoned on the barometer: checked
  only for a model that reads H_fusion, i.e. ``haarn_paper``; `haarn` reads no fused quantity) or, while GPS
  fixes arrive, |H_baro(P) − H_fusion| > ``baro_consistency_m`` (barometer and fusion disagree: the pressure
  input is suspect, for every model). Without fixes the barometer cannot be cross-checked (the fusion follows
  it), so a barometer fault during a GPS outage goes unseen by `haarn`'s guard;
* ``nonfinite_output`` / ``implausible_output`` — Y not finite, ω_opt or δ outside actuator limits or the
  model's target range ±``range_margin``, I_limit outside [I_min, I_max];
* ``deadline``         — the inference time exceeded ``deadline_ms`` (the late result is discarded). The time
  is read from the controller's ``clock`` (injectable; tests pass a fake clock and never read the wall clock).

Hysteresis: after a trip HAARN stays disabled until ``recover_s`` seconds of consecutive clean checks have
passed (no chattering between HAARN and PID). ``fallback_events`` counts trips (HAARN → PID transitions) by
the reason that caused them; ``fallback_ticks`` counts ticks spent in PID by reason of each failed check.

Batched (issue 15, 2026-12-24): :func:`begin_batch` and :func:`finish_batch` run the two halves of the tick for
several (controller, Observation) pairs — the sensed air in one call, the support distances of one training range
in one KD-tree query, the rotor speed maps (:meth:`RotorSpeedMap.omega_rpm_many`) and the current needs
(:func:`current_need_batch`) vectorised, the guards' bookkeeping member by member — and ``begin``/``finish`` are
those functions on one pair: one code path, and each row the bits it gets alone (the functions are elementwise;
tests/test_closed_loop_haarn_batch.py). :class:`RowwiseFp32` flies the FP32 network in float32 with one fixed
summation order per row, so that one call per tick serves a whole batch.
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable

import numba
import numpy as np

from ..physics import atmosphere, motor, rotor
from ..physics.params import NOMINAL_BUS_V, PlantParams, RHO0_KGM3
from . import Actuation, Observation, SeaLevelThrustMap
from ..config import reject_unknown_keys
from ..physics import plant as _pl, quasistatic
from .capacity import CapacityRule
from .thermal import LeastLossRule, ThermalSteer, ThermalSteerConfig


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
    support_points: np.ndarray | None = None    # (K, len(dims)) min-max-normalised training inputs
    support_threshold: float | None = None      # distance to the nearest support point beyond which: no model
    support_dims: tuple | None = None           # the inputs the distance is measured on (None: all)

    @classmethod
    def from_normaliser(cls, norm, support: dict | None = None) -> "TrainingRange":
        pts = thr = dims = None
        if support is not None:
            pts, thr = np.asarray(support["points"], float), float(support["threshold"])
            if support.get("dims") is not None:
                dims = tuple(int(d) for d in np.asarray(support["dims"]).ravel())
        return cls(np.asarray(norm.x_min, float), np.asarray(norm.x_max, float),
                   (float(norm.y_min[0]), float(norm.y_max[0])), (float(norm.y_min[1]), float(norm.y_max[1])),
                   (float(norm.current_min_a), float(norm.current_max_a)), pts, thr, dims)

    @classmethod
    def from_model(cls, model) -> "TrainingRange":
        """The range (and support set) saved with the model (``HaarnPredictor`` or ``Haarn``)."""
        inner = getattr(model, "model", None)
        norm = getattr(inner, "normaliser", None) or getattr(model, "normaliser", None)
        if norm is None:
            raise ValueError("HAARN callable carries no normaliser: pass the training range explicitly")
        support = getattr(model, "support", None)
        if support is None:
            support = getattr(inner, "support", None)
        return cls.from_normaliser(norm, support)

    def normalise(self, x: np.ndarray) -> np.ndarray:
        r = self.x_max - self.x_min
        return (np.asarray(x, float) - self.x_min) / np.where(r > 1e-12, r, 1.0)


_TREES: dict[int, Any] = {}


def _support_tree(rng: TrainingRange):
    key = id(rng.support_points)
    if key not in _TREES:
        from scipy.spatial import cKDTree  # lazy: scipy.spatial costs ~0.4 s to import; only the support check needs it
        _TREES[key] = (cKDTree(rng.support_points), rng.support_points)   # keep the array alive with its id
    return _TREES[key][0]


def support_distance(rng: TrainingRange, x: np.ndarray) -> np.ndarray:
    """Distance of each row of ``x`` (physical inputs) to the nearest training support point (normalised)."""
    xn = np.atleast_2d(rng.normalise(x))
    if rng.support_dims is not None:
        xn = xn[:, list(rng.support_dims)]
    d, _ = _support_tree(rng).query(xn, k=1)
    return np.asarray(d, float)


class Guard:
    def __init__(self, rng: TrainingRange, params: PlantParams, config: GuardConfig | None = None,
                 reads_fused_altitude: bool = True):
        self.cfg = config or GuardConfig()
        # the GPS-age check guards H_fusion (dead-reckoned on the barometer without fixes): only a model that
        # reads it. The barometer-consistency check guards the pressure too, and stays for every model.
        self.reads_fused_altitude = bool(reads_fused_altitude)
        self.rng = rng
        self.use_support = rng.support_points is not None and rng.support_threshold is not None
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

    def check_inputs(self, x: np.ndarray, obs: Observation, distance: float | None = None) -> list[str]:
        """The input checks' failures; ``distance``: x's support distance when already computed (a batch's rows in
        one query, :func:`begin_batch`), else computed here."""
        bad = []
        if not np.all(np.isfinite(x)):
            bad.append("nonfinite_input")
        elif self.use_support:
            if distance is None:
                distance = float(support_distance(self.rng, x)[0])
            if distance > self.rng.support_threshold:
                bad.append("out_of_support")
        elif np.any(x < self.lo) or np.any(x > self.hi):
            bad.append("input_range")
        esc = (obs.esc_input_current_a, obs.omega_rpm)
        self._same_esc = self._same_esc + 1 if esc == self._last_esc else 0
        self._last_esc = esc
        if self._same_esc >= self.cfg.stale_ticks:
            bad.append("stale_input")
        if self.reads_fused_altitude and obs.gps_age_s > self.cfg.gps_timeout_s:
            bad.append("fusion_degraded")
        elif obs.gps_age_s <= self.cfg.gps_timeout_s and np.isfinite(obs.pressure_pa) and obs.pressure_pa > 0 and np.isfinite(obs.alt_m):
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


def sensed_air_density_kgm3(obs: Observation) -> float:
    """Humid-air density from the SENSORS (barometer pressure, ambient temperature and humidity), by the formula
    the labels use (``model.air_density_kgm3``): a derived model input, never truth. NaN if an input is."""
    from ..learn.model import air_density_kgm3  # lazy: model pulls torch at import; only this path needs it
    p, t, rh = obs.pressure_pa, obs.amb_temp_c, obs.rh_pct
    if not (np.isfinite(p) and np.isfinite(t) and np.isfinite(rh)) or p <= 0:
        return float("nan")
    return float(air_density_kgm3(p, t, rh))


def sensed_induced_velocity_mps(obs: Observation) -> float:
    """v_h = sqrt(T_dem / (2 ρ A)) of the thrust demand at the sensed air density (``model.induced_velocity_mps``)."""
    from ..learn.model import induced_velocity_mps  # lazy: model pulls torch at import; only this path needs it
    return float(induced_velocity_mps(obs.thrust_demand_n, sensed_air_density_kgm3(obs)))


# Model inputs computed from several Observation fields (name -> function of the Observation): the flight-side
# twin of model.add_derived_inputs.
DERIVED_QUANTITIES: dict[str, Callable[[Observation], float]] = {"air_density_kgm3": sensed_air_density_kgm3,
                                                                 "induced_velocity_mps": sensed_induced_velocity_mps}


class RotorSpeedMap:
    """ω(T, δ, ρ, T_air) on the CALIBRATED rotor (never the true one): the speed at which the rotor delivers thrust
    T at collective δ in air of density ρ and temperature T_air.

    A thrust table T_0(ω, δ) at sea-level density ρ0 and 15 °C (ω every 25 rpm, δ every 0.25°), built once per
    rotor-parameter value, gives the start ω_0 = T_0⁻¹(T ρ0/ρ) at δ (linear in δ, monotone envelope in ω); one
    exact fixed-point step ω ← ω √(T / T(ω, δ, ρ, T_air)) of ``physics.plant.solve_omega_for_thrust`` (Reynolds
    and Mach at the true air) follows. Measured on 300 random (T 40–200 N, δ 6–18°, 0–5500 m, −25…30 °C) points:
    thrust within 6.3e-4 relative of the demand (1.4 rpm from a 20-step solve), 0.08 ms per call. The speed is
    capped at the rotor's tip-Mach operating limit (``tip_mach_max``), which the static envelope respects and the
    plant does not enforce."""

    _tables: dict = {}
    D_OMEGA_RPM, D_PITCH_DEG, OMEGA_MAX_RPM = 25.0, 0.25, 7000.0

    def __init__(self, params: PlantParams, n_exact: int = 1):
        self.rotor, self.rho0, self.n_exact = params.rotor, RHO0_KGM3, int(n_exact)
        self._w = np.arange(0.0, self.OMEGA_MAX_RPM + 1e-9, self.D_OMEGA_RPM)
        self._d = np.arange(self.rotor.pitch_min_deg, self.rotor.pitch_max_deg + 1e-9, self.D_PITCH_DEG)
        try:
            hit = self._tables.get(self.rotor)
        except TypeError:
            hit = None
        if hit is None:
            hit = np.asarray(rotor.rotor_loads(self._w[:, None], self._d[None, :], RHO0_KGM3, 15.0,
                                               self.rotor).thrust_n, float)
            try:
                if len(self._tables) < 16:
                    self._tables[self.rotor] = hit
            except TypeError:
                pass
        self._t = hit
        self._mach: dict = {}

    def omega_rpm(self, thrust_n: float, pitch_deg: float, density_kgm3: float, temp_c: float) -> float:
        """Rotor speed for ``thrust_n`` (NaN if an input is not finite or the collective gives no thrust)."""
        return float(self.omega_rpm_many([thrust_n], [pitch_deg], [density_kgm3], [temp_c])[0])

    def omega_rpm_many(self, thrust_n, pitch_deg, density_kgm3, temp_c) -> np.ndarray:
        """:meth:`omega_rpm` of each element (1-D sequences of equal length): the start speeds row by row, the
        exact steps as one BEMT call for all rows — the same operations on the same values per row, so a row gives
        the same bits alone or among others (the BEMT kernel is elementwise; tested)."""
        T, D, R, A = (np.asarray(v, float).reshape(-1) for v in (thrust_n, pitch_deg, density_kgm3, temp_c))
        if len(T) < self.VECTOR_ROWS:
            return np.array([self._omega_one(*v) for v in zip(T.tolist(), D.tolist(), R.tolist(), A.tolist())])
        om, target = np.full(len(T), np.nan), np.empty(len(T))
        ok = np.isfinite(T) & np.isfinite(D) & np.isfinite(R) & np.isfinite(A) & (R > 0)
        d = np.clip(np.where(ok, D, self._d[0]), self._d[0], self._d[-1])
        j = np.minimum((d - self._d[0]) / self.D_PITCH_DEG, len(self._d) - 1.000001)
        j0 = j.astype(np.int64)                  # j >= 0: truncation is int()
        f = j - j0
        cols = self._columns(j0, f)
        for i in np.flatnonzero(ok).tolist():
            col = cols[i]
            keep = np.concatenate([[True], np.diff(col) > 1e-9])
            if keep.sum() < 2:
                continue
            target[i] = max(float(T[i]), 0.0)
            om[i] = float(np.interp(target[i] * self.rho0 / R[i], col[keep], self._w[keep]))
        live = np.flatnonzero(np.isfinite(om))
        for _ in range(self.n_exact):
            if not len(live):
                break
            t = np.asarray(rotor.rotor_loads(om[live], d[live], R[live], A[live], self.rotor).thrust_n, float)
            ok = t > 0.0
            om[live[~ok]] = np.nan
            live, t = live[ok], t[ok]
            om[live] *= np.sqrt(np.clip(target[live] / t, 0.25, 4.0))
        for i in live.tolist():
            om[i] = float(min(float(om[i]), self.OMEGA_MAX_RPM, self.tip_mach_omega_rpm(float(A[i]))))
        return om

    # from this many rows on, the rows are computed as arrays (the columns in one (rows, ω) array, one BEMT call),
    # below one by one with scalar calls (:meth:`_omega_one`, fewer numpy calls for one vehicle): the same
    # elementwise operations either way, so the same bits (tested)
    VECTOR_ROWS = 4

    def _omega_one(self, thrust_n: float, pitch_deg: float, density_kgm3: float, temp_c: float) -> float:
        """:meth:`omega_rpm_many` of one point with scalar calls."""
        if not all(np.isfinite(v) for v in (thrust_n, pitch_deg, density_kgm3, temp_c)) or density_kgm3 <= 0:
            return float("nan")
        d = float(np.clip(pitch_deg, self._d[0], self._d[-1]))
        j = min((d - self._d[0]) / self.D_PITCH_DEG, len(self._d) - 1.000001)
        j0 = int(j)
        f = j - j0
        col = np.maximum.accumulate(np.maximum((1.0 - f) * self._t[:, j0] + f * self._t[:, j0 + 1], 0.0))
        keep = np.concatenate([[True], np.diff(col) > 1e-9])
        if keep.sum() < 2:
            return float("nan")
        target = max(float(thrust_n), 0.0)
        om = float(np.interp(target * self.rho0 / density_kgm3, col[keep], self._w[keep]))
        for _ in range(self.n_exact):
            t = float(rotor.rotor_loads(om, d, density_kgm3, temp_c, self.rotor).thrust_n)
            if not t > 0.0:
                return float("nan")
            om *= float(np.sqrt(np.clip(target / t, 0.25, 4.0)))
        return float(min(om, self.OMEGA_MAX_RPM, self.tip_mach_omega_rpm(temp_c)))

    def _columns(self, j0: np.ndarray, f: np.ndarray) -> np.ndarray:
        """(rows, ω) thrust columns T_0(ω, δ) at each row's collective (linear between the table's two columns,
        clipped at 0, made monotone in ω)."""
        return np.maximum.accumulate(np.maximum((1.0 - f)[:, None] * self._t[:, j0].T
                                                + f[:, None] * self._t[:, j0 + 1].T, 0.0), axis=1)

    def tip_mach_omega_rpm(self, temp_c: float) -> float:
        """The speed at which the tip reaches the rotor's operating limit ``tip_mach_max`` in air at ``temp_c``
        (the tip Mach number is proportional to ω at a given temperature): the map never commands past it."""
        key = round(float(temp_c), 1)
        hit = self._mach.get(key)
        if hit is None:
            m = float(rotor.rotor_loads(1000.0, 10.0, self.rho0, key, self.rotor).tip_mach)
            hit = 1000.0 * float(self.rotor.tip_mach_max) / m if m > 0 else self.OMEGA_MAX_RPM
            if len(self._mach) < 2000:
                self._mach[key] = hit
        return hit


def steady_current_a(omega_rpm: float, pitch_deg: float, density_kgm3: float, temp_c: float, motor_temp_c: float,
                     params: PlantParams) -> float:
    """``float(plant.steady_state(ω, δ, ρ, T, T_motor, V, params).current_a)`` without the rest of the operating
    point: the motor current is the rotor torque (the same BEMT call, hover) plus the loss torque over K_t
    (``motor.motor_point``), independent of the bus voltage — the same functions on the same arguments, so the
    same bits (tested), at a fraction of the cost (no ESC point, masks or figure of merit)."""
    loads = rotor.rotor_loads(omega_rpm, pitch_deg, density_kgm3, temp_c, params.rotor, 0.0)
    return float(motor.motor_point(omega_rpm, loads.torque_nm, motor_temp_c, params.motor).current_a)


def steady_current_many(omega_rpm, pitch_deg, density_kgm3, temp_c, motor_temp_c, params: PlantParams) -> np.ndarray:
    """:func:`steady_current_a` of each element of 1-D arrays (the functions are elementwise: the same bits)."""
    loads = rotor.rotor_loads(omega_rpm, pitch_deg, density_kgm3, temp_c, params.rotor, 0.0)
    return np.asarray(motor.motor_point(omega_rpm, loads.torque_nm, motor_temp_c, params.motor).current_a, float)



# ------------------------------------------------------------------------------------------------ FP32 by rows
@numba.njit(cache=True, nogil=True)
def _fp32_rows(x, x_min, x_inv, sizes, w, b, bn_a, bn_b, has_bn, relu, y_min, y_range, band, out):
    """The FP32 HAARN forward of each row of ``x`` (float32) on its own, in one fixed order: normalise, then per
    layer acc = Σ_k W[c,k]·h[k] (k ascending, float32), + bias, BN (eval, folded: ·α + β), ReLU; the head. No step
    reads another row, so a row's bits do not depend on the batch it is in (a BLAS GEMM's blocking does)."""
    n_layers = len(sizes) - 1
    width = 0
    for s in sizes:
        width = max(width, s)
    h = np.empty(width, np.float32)
    g = np.empty(width, np.float32)
    zero, one = np.float32(0.0), np.float32(1.0)
    for r in range(x.shape[0]):
        for k in range(sizes[0]):
            h[k] = (x[r, k] - x_min[k]) * x_inv[k]
        wo, bo = 0, 0
        for layer in range(n_layers):
            ni, no = sizes[layer], sizes[layer + 1]
            for c in range(no):
                acc = zero
                for k in range(ni):
                    acc += w[wo + c * ni + k] * h[k]
                v = acc + b[bo + c]
                if has_bn[layer]:
                    v = v * bn_a[bo + c] + bn_b[bo + c]
                if relu[layer] and v < zero:
                    v = zero
                g[c] = v
            for c in range(no):
                h[c] = g[c]
            wo += ni * no
            bo += no
        out[r, 0] = y_min[0] + y_range[0] * h[0]
        out[r, 1] = y_min[1] + y_range[1] * h[1]
        out[r, 2] = band[0] + band[1] * (one / (one + np.exp(-h[2])))


def _fp32_layers(core) -> list[list] | None:
    """[W, b, BN α, BN β, ReLU] per dense layer of a torch core whose children run in registration order (Linear,
    BatchNorm1d, ReLU; Dropout and the quantisation stubs are the identity in eval) — None for any other module."""
    layers: list[list] = []
    for mod in core.children():
        kind = type(mod).__name__
        if kind == "Linear":
            layers.append([mod.weight.detach().numpy().astype(np.float32),
                           mod.bias.detach().numpy().astype(np.float32), None, None, False])
        elif kind == "BatchNorm1d" and layers and layers[-1][2] is None and not layers[-1][4]:
            inv = (np.float32(1.0) / np.sqrt(mod.running_var.detach().numpy().astype(np.float32)
                                             + np.float32(mod.eps))).astype(np.float32)
            alpha = (mod.weight.detach().numpy().astype(np.float32) * inv).astype(np.float32)
            layers[-1][2] = alpha
            layers[-1][3] = (mod.bias.detach().numpy().astype(np.float32)
                             - mod.running_mean.detach().numpy().astype(np.float32) * alpha).astype(np.float32)
        elif kind == "ReLU" and layers and not layers[-1][4]:
            layers[-1][4] = True
        elif kind not in ("Dropout", "QuantStub", "DeQuantStub", "Identity"):
            return None
    return layers or None


class RowwiseFp32:
    """The FP32 HAARN (a ``HaarnPredictor``: torch ``Haarn`` inside) computed by :func:`_fp32_rows`: the same
    weights, float32 arithmetic in a fixed summation order, so a row gives the same bits alone or in any batch
    (torch's MKL GEMM does not: a 1-row and an n-row forward differ in the last bits), and the closed loop can
    fly every FP32 member of a batch with one call per tick. Against torch it differs by float32 rounding only
    (``max_abs_diff``: measured at construction on 256 rows spread over the training range; a difference above
    ``TOLERANCE`` of an output's range refuses the model). Attributes other than the call are the predictor's."""

    batch_invariant = True
    TOLERANCE = 1e-4

    def __init__(self, predictor):
        self.predictor = predictor
        inner = predictor.model
        layers = _fp32_layers(inner.core)
        if layers is None:
            raise ValueError("RowwiseFp32: the model's core has a layer other than Linear/BatchNorm1d/ReLU/Dropout")
        f32 = lambda t: t.detach().numpy().astype(np.float32)   # noqa: E731
        self._sizes = np.array([layers[0][0].shape[1]] + [l[0].shape[0] for l in layers], dtype=np.int64)
        if self._sizes[-1] != 3:
            raise ValueError(f"RowwiseFp32: {self._sizes[-1]} outputs, expected 3")
        self._w = np.concatenate([l[0].ravel() for l in layers]).astype(np.float32)
        self._b = np.concatenate([l[1] for l in layers]).astype(np.float32)
        self._bn_a = np.concatenate([l[2] if l[2] is not None else np.ones_like(l[1]) for l in layers])
        self._bn_b = np.concatenate([l[3] if l[3] is not None else np.zeros_like(l[1]) for l in layers])
        self._has_bn = np.array([l[2] is not None for l in layers])
        self._relu = np.array([l[4] for l in layers])
        self._x_min, self._x_inv = f32(inner.x_min), f32(inner.x_inv_range)
        self._y_min, self._y_range, self._band = f32(inner.y_min), f32(inner.y_range), f32(inner.current_band)
        self.max_abs_diff = self._check()

    def __getattr__(self, name):
        if name == "predictor":
            raise AttributeError(name)
        return getattr(self.predictor, name)

    def _check(self) -> np.ndarray:
        lo, hi = np.asarray(self.normaliser.x_min, float), np.asarray(self.normaliser.x_max, float)
        x = lo + (hi - lo) * np.random.default_rng(0).random((256, len(lo)))
        ref, got = np.asarray(self.predictor(x), float), self(x)
        diff = np.max(np.abs(got - ref), axis=0)
        span = np.maximum(np.ptp(ref, axis=0), 1e-9)
        if not np.all(diff <= self.TOLERANCE * span):
            raise ValueError(f"RowwiseFp32: differs from the torch model by {diff.tolist()} (output ranges "
                             f"{span.tolist()})")
        return diff

    def __call__(self, x) -> np.ndarray:
        arr = np.asarray(x, dtype=np.float32)
        if arr.ndim == 1:
            arr = arr[None, :]
        if arr.ndim != 2 or arr.shape[1] != self._sizes[0]:
            raise ValueError(f"HAARN expects an (N, {int(self._sizes[0])}) array, got shape {arr.shape}")
        out = np.empty((arr.shape[0], 3), np.float32)
        _fp32_rows(np.ascontiguousarray(arr), self._x_min, self._x_inv, self._sizes, self._w, self._b, self._bn_a,
                   self._bn_b, self._has_bn, self._relu, self._y_min, self._y_range, self._band, out)
        return out.astype(np.float64)

OMEGA_SOURCES = ("network", "rotor_map")
# How the learned I_limit acts (direct mode):
#   "sustained"     — it is the SUSTAINED (thermal) current limit: the steady current the commanded point needs is
#                     checked against it (a thermal_thrust_conflict event when the need exceeds it), and the ESC's
#                     instantaneous clamp is the hardware/static limit, as for every baseline. A speed change draws
#                     current above the steady need for a second or two, against a winding time constant of minutes.
#   "instantaneous" — the ESC clamp itself is max(I_limit, k·I_need) (issue 11's first design): it leaves the
#                     speed loop no headroom to accelerate, and the altitude hold limit-cycles on it (measured: a
#                     ~4 s thrust cycle of ±130 N in Table 1).
CURRENT_LIMIT_MODES = ("sustained", "instantaneous")
# What `haarn` does when the demand exceeds what the vehicle can deliver (direct mode):
#   "none"       — the demand as it is (at the altitude hold's clamp, ~1.6 × weight: outside the training support,
#                  the guard hands the tick to the PID);
#   "capacity"   — the network and the rotor map are asked min(T_dem, T_cap) and fly the network's collective for
#                  it (the rule before 2026-12-24, kept to measure what the network alone does at the edge);
#   "max_thrust" — (the default) the network is asked min(T_dem, T_cap) (its guard checks stay as they are), and
#                  above T_cap the set-point is the capacity rule's max-thrust point (pipeline.control.capacity:
#                  the one rule of every variable-pitch controller, the oracle's too).
# T_cap: the largest steady thrust of the CALIBRATED plant in the SENSED air at the static current limit, the bus
# voltage and the motor temperature read (CapacityRule, memoised on binned conditions); ``demand_saturated_ticks``
# counts the ticks above it.
DEMAND_CAPS = ("none", "capacity", "max_thrust")
_ROUGH_CAPACITY: dict = {}
# Below this share of the coarse capacity T_cap(ρ) the demand is passed without the exact (binned) capacity: air
# temperature, motor temperature and voltage move the capacity by far less than this (measured on the default
# vehicle at 0 and 4500 m, −25…30 °C air, 15…90 °C motor, 40–50.4 V: 0.925–1.009 of the coarse table).
CAPACITY_SCREEN = 0.8


class HaarnController:
    """A guarded learned controller. ``model``: (N, n_in) -> (N, 3) physical outputs; ``mode``: "direct" (the
    default ``haarn``) or "feedforward" (``haarn_paper``, §3.5). ``input_quantities``: the Observation field of
    each model input (default: the model's own ``input_quantities``). ``clock``: seconds, for the deadline."""

    def __init__(self, name: str, model: Callable[[np.ndarray], np.ndarray], training_range: TrainingRange,
                 params: PlantParams, static_current_limit_a: float, mission_thrust_n: float,
                 guard: GuardConfig | None = None, mode: str = "feedforward",
                 input_quantities: tuple[str, ...] | None = None, clock: Callable[[], float] = time.perf_counter,
                 need_margin: float = 1.1, omega_source: str = "network", current_limit_mode: str = "instantaneous",
                 demand_cap: str = "none", thermal: ThermalSteerConfig | None = None,
                 thermal_threshold_c: float = float("inf")):
        if mode not in ("direct", "feedforward"):
            raise ValueError(f"HaarnController {name}: mode must be 'direct' or 'feedforward', got {mode!r}")
        if omega_source not in OMEGA_SOURCES:
            raise ValueError(f"HaarnController {name}: omega_source must be one of {OMEGA_SOURCES}, "
                             f"got {omega_source!r}")
        if omega_source == "rotor_map" and mode != "direct":
            raise ValueError(f"HaarnController {name}: omega_source 'rotor_map' needs mode 'direct' (the "
                             f"feed-forward deployment adds a bracket to the network's speed)")
        if current_limit_mode not in CURRENT_LIMIT_MODES:
            raise ValueError(f"HaarnController {name}: current_limit_mode must be one of {CURRENT_LIMIT_MODES}, "
                             f"got {current_limit_mode!r}")
        self.current_limit_mode = current_limit_mode
        if demand_cap not in DEMAND_CAPS:
            raise ValueError(f"HaarnController {name}: demand_cap must be one of {DEMAND_CAPS}, got {demand_cap!r}")
        if demand_cap != "none" and mode != "direct":
            raise ValueError(f"HaarnController {name}: demand_cap {demand_cap!r} needs mode 'direct'")
        self.demand_cap = demand_cap
        self.capacity = CapacityRule(params, static_current_limit_a)
        self.omega_source = omega_source
        self.speed_map = RotorSpeedMap(params) if omega_source == "rotor_map" else None
        # thermal protection by the operating point (pipeline.control.thermal): direct mode only; off by default
        thermal = thermal if thermal is not None else ThermalSteerConfig(trigger="off")
        if thermal.trigger != "off" and mode != "direct":
            raise ValueError(f"HaarnController {name}: thermal trigger {thermal.trigger!r} needs mode 'direct'")
        self.thermal = ThermalSteer(thermal, thermal_threshold_c)
        self.least_loss = LeastLossRule(params, static_current_limit_a) if self.thermal.on else None
        self.steer_map = (self.speed_map or RotorSpeedMap(params)) if self.thermal.on else None
        self.name = name
        self.model = model
        self.mode = mode
        self.map = SeaLevelThrustMap(params)
        self.pitch_fixed = params.vehicle.fixed_pitch_deg
        self.current_limit_a = float(static_current_limit_a)
        self.mission_thrust_n = float(mission_thrust_n)
        self.training_range = training_range
        self.params = params
        self.guard_config = guard or GuardConfig()
        q = input_quantities if input_quantities is not None else getattr(model, "input_quantities", None)
        if q is None:
            from ..learn.model import PAPER_INPUT_COLUMNS, input_quantities as _iq  # lazy: model pulls torch at import; only this path needs it
            q = _iq(PAPER_INPUT_COLUMNS)
        known = set(Observation.__dataclass_fields__) | set(DERIVED_QUANTITIES)
        unknown = [f for f in q if f not in known]
        if unknown:
            raise ValueError(f"HaarnController {name}: model inputs {unknown} are not Observation fields "
                             f"({sorted(known)})")
        if len(q) != len(training_range.x_min):
            raise ValueError(f"HaarnController {name}: {len(q)} input quantities but a training range of "
                             f"{len(training_range.x_min)} inputs")
        self.input_quantities = tuple(q)
        self.clock = clock
        self.need_margin = float(need_margin)
        self._need_memo: dict = {}
        self._obs_cache: dict = {}
        self.reset()

    def reset(self) -> None:
        self.guard = Guard(self.training_range, self.params, self.guard_config,
                           reads_fused_altitude="alt_m" in self.input_quantities)
        self.inference_ms: list[float] = []
        self.active_ticks = 0
        self.conflicts: Counter = Counter()
        self._in_conflict = False
        self.thermal.reset()

    def capacity_point(self, obs: Observation) -> tuple[float, float, float]:
        """(T_cap, ω, δ): the capacity rule's max-thrust set-point of the calibrated plant in the sensed air (the
        static current limit, the bus voltage and the motor temperature read). NaNs if unknown."""
        rho, t_air = self.air(obs)
        return self.capacity.point(rho, t_air, obs.motor_temp_c, obs.voltage_v)

    def thrust_capacity_n(self, obs: Observation) -> float:
        """T_cap: the calibrated plant's largest steady thrust per rotor in the sensed air (:meth:`capacity_point`)."""
        return self.capacity_point(obs)[0]

    def rough_capacity_n(self, density_kgm3: float) -> float:
        """A coarse T_cap(ρ) (15 °C air and motor, 44.4 V; 13 densities, interpolated), built once per plant: the
        exact binned capacity is computed only when the demand comes within ``CAPACITY_SCREEN`` of it."""
        key = id(self.params)
        hit = _ROUGH_CAPACITY.get(key)
        if hit is None:
            rho = np.linspace(0.3, 1.5, 13)
            t = [quasistatic.max_thrust_per_rotor_n(_pl.Environment(float(r), 15.0, 101325.0 * r / 1.225, 0.0, 0.0),
                                                    self.params, self.current_limit_a, NOMINAL_BUS_V, motor_temp_c=15.0,
                                                    refine=False) for r in rho]
            hit = _ROUGH_CAPACITY[key] = (rho, np.asarray(t, float), self.params)
        return float(np.interp(density_kgm3, hit[0], hit[1]))

    def demand_n(self, obs: Observation) -> float:
        """The thrust `haarn` is asked for: T_dem, or min(T_dem, T_cap) with ``demand_cap`` "capacity" or "max_thrust". A tick asks
        twice (the model input in :meth:`begin`, the rotor map's target in :meth:`finish`) for the same Observation:
        the second answer is the first one, reused (:meth:`_per_obs`)."""
        return self._per_obs("demand", obs, self._demand_n)

    def _per_obs(self, what: str, obs: Observation, fn):
        """``fn(obs)``, computed once per Observation: reused while the same object with the same fields that
        ``sensed_air``/``demand_n`` read is asked again (the harness builds one Observation per tick)."""
        key = self._obs_key(obs)
        hit = self._obs_cache.get(what)
        if hit is not None and hit[0] is obs and hit[1] == key:
            return hit[2]
        val = fn(obs)
        self._obs_cache[what] = (obs, key, val)
        return val

    @staticmethod
    def _obs_key(obs: Observation) -> tuple:
        """The Observation fields that :meth:`sensed_air` and :meth:`demand_n` read (:meth:`_per_obs`'s check)."""
        return (obs.pressure_pa, obs.amb_temp_c, obs.baro_temp_c, obs.rh_pct, obs.thrust_demand_n, obs.voltage_v,
                obs.motor_temp_c)

    def _demand_n(self, obs: Observation) -> float:
        t = obs.thrust_demand_n
        if self.demand_cap != "none" and np.isfinite(t):
            rho, _ = self.air(obs)
            if np.isfinite(rho) and t < CAPACITY_SCREEN * self.rough_capacity_n(rho):
                return t
            cap = self.thrust_capacity_n(obs)
            if np.isfinite(cap) and t > cap:
                return cap
        return t

    def inputs(self, obs: Observation) -> np.ndarray:
        capped = self.demand_cap != "none"
        return np.array([DERIVED_QUANTITIES[f](obs) if f in DERIVED_QUANTITIES
                         else (self.demand_n(obs) if capped and f == "thrust_demand_n" else getattr(obs, f))
                         for f in self.input_quantities], dtype=float)

    def actuation(self, obs: Observation, dt_s: float) -> Actuation:
        pid_omega, x, reasons = self.begin(obs)
        y, elapsed = None, 0.0
        if not reasons:
            t0 = self.clock()
            try:
                y = np.asarray(self.model(x[None, :]), dtype=float).reshape(-1)[:3]
            except Exception:          # a crashing model is a fallback, never a crashed loop
                y = np.full(3, np.nan)
            elapsed = (self.clock() - t0) * 1e3
        return self.finish(obs, pid_omega, y, elapsed, reasons)

    # The tick in two halves, so that a batched harness (pipeline.closedloop.harness.run_batch) can run one model call
    # for the inputs of several vehicles between them: begin → model(X) → finish is exactly actuation(). Both are
    # the batch functions (begin_batch, finish_batch) on one member: one code path for a member alone or in a batch.
    def begin(self, obs: Observation) -> tuple[float, np.ndarray, list[str]]:
        """PID speed for the demand, the model input X and the input checks' failures (empty: run the model)."""
        pid, xs, reasons = begin_batch([self], [obs])
        return pid[0], xs[0], reasons[0]

    def air(self, obs: Observation) -> tuple[float, float]:
        """:meth:`sensed_air`, computed once per Observation (a tick reads it up to three times)."""
        return self._per_obs("air", obs, self.sensed_air)

    @staticmethod
    def sensed_air(obs: Observation) -> tuple[float, float]:
        """(density kg/m³, temperature °C) of the air from the sensors (ambient, else the barometer's sensor)."""
        t_air = obs.amb_temp_c if np.isfinite(obs.amb_temp_c) else obs.baro_temp_c
        rho = float(atmosphere.air_density(obs.pressure_pa, t_air, obs.rh_pct if np.isfinite(obs.rh_pct) else 0.0))
        return rho, float(t_air)

    def current_need_a(self, obs: Observation, omega_rpm: float, pitch_deg: float) -> float:
        """Motor current the steady operating point (ω, δ) needs at the sensed air, on the calibrated plant."""
        return float(current_need_batch([self], [obs], [omega_rpm], [pitch_deg])[0])

    def _need_key(self, obs: Observation, omega_rpm: float, pitch_deg: float) -> tuple:
        """The memo key of :meth:`current_need_a` (the point rounded: 1 rpm, 0.01°, 1e-4 kg/m³, 1 °C, 1 °C, 1 V)."""
        rho, t_air = self.air(obs)
        v = obs.voltage_v if np.isfinite(obs.voltage_v) and obs.voltage_v > 1.0 else NOMINAL_BUS_V
        return (round(omega_rpm), round(pitch_deg, 2), round(rho, 4), round(t_air), round(obs.motor_temp_c), round(v))

    def finish(self, obs: Observation, pid_omega: float, y: np.ndarray | None, elapsed_ms: float,
               reasons: list[str]) -> Actuation:
        """Output checks on the model's result ``y`` (None: the model was not run) that took ``elapsed_ms`` of
        inference time (in a batch: the batch's time divided by its size), the guard's decision, the actuation."""
        a = finish_batch([self], [obs], [pid_omega], [y], [elapsed_ms], [reasons])[0]
        if isinstance(a, Exception):
            raise a
        return a

    def _decide(self, obs: Observation, pid_omega: float, y, elapsed_ms: float, reasons: list[str]):
        """The first half of :meth:`finish`: the output checks and the guard's decision. Returns the Actuation when
        the tick is decided here (PID, feed-forward), else [ω, δ, I_lim, speed-map query (T, δ, ρ, T_air) or None]."""
        if y is not None:
            self.inference_ms.append(elapsed_ms)
            reasons = self.guard.check_outputs(y, elapsed_ms)
        # the thermal rule's engage/release state follows the PT1000 reading on every tick, the PID's included: a
        # motor that cooled below the release point during a fallback is not steered when HAARN takes over again
        hot = self.thermal.update(obs.motor_temp_c)
        if not self.guard.decide(reasons, obs.t_s) or y is None:
            self._in_conflict = False
            return Actuation(pid_omega, self.pitch_fixed, self.current_limit_a)
        self.active_ticks += 1
        if self.mode == "feedforward":
            correction = pid_omega - float(self.map.omega_rpm(self.mission_thrust_n))
            return Actuation(float(y[0]) + correction, float(y[1]), float(y[2]))
        omega, pitch, i_lim = float(y[0]), float(y[1]), float(y[2])
        t_ask = self.demand_n(obs)
        saturated = t_ask < obs.thrust_demand_n
        if saturated:
            self.conflicts["demand_saturated_ticks"] += 1
        query, smap = None, self.speed_map
        if saturated and self.demand_cap == "max_thrust":
            rho, t_air = self.air(obs)                           # the capacity rule (pipeline.control.capacity)
            omega, pitch = self.capacity.setpoint(rho, t_air, obs.motor_temp_c, obs.voltage_v)
        elif hot and np.isfinite(d_cool := self._least_loss_pitch(obs, t_ask)):
            rho, t_air = self.air(obs)                           # the thermal rule (pipeline.control.thermal)
            self.conflicts["thermal_steer_ticks"] += 1
            pitch, smap = d_cool, self.steer_map
            query = (t_ask, pitch, rho, t_air)
        elif self.speed_map is not None:
            rho, t_air = self.air(obs)
            query = (t_ask, pitch, rho, t_air)
        return [omega, pitch, i_lim, query, smap]

    def _least_loss_pitch(self, obs: Observation, thrust_n: float) -> float:
        """The calibrated plant's least-motor-loss collective for ``thrust_n`` in the sensed air, at the PT1000
        reading and the bus voltage (:class:`pipeline.control.thermal.LeastLossRule`)."""
        rho, t_air = self.air(obs)
        return self.least_loss.pitch_deg(thrust_n, rho, t_air, obs.motor_temp_c, obs.voltage_v)

    def _limit(self, omega: float, pitch: float, i_lim: float, need_a: float) -> Actuation:
        """The last step of :meth:`finish` in direct mode: the current limit against the need (a conflict counted)."""
        need = self.need_margin * need_a
        if np.isfinite(need) and need > i_lim:
            self.conflicts["thermal_thrust_conflict_ticks"] += 1
            if not self._in_conflict:
                self.conflicts["thermal_thrust_conflict"] += 1
            self._in_conflict = True
            i_lim = min(need, self.current_limit_a)
        else:
            self._in_conflict = False
        if self.current_limit_mode == "sustained":
            i_lim = self.current_limit_a
        return Actuation(omega, pitch, i_lim)


def begin_batch(ctrls: list, observations: list) -> tuple[list[float], list[np.ndarray], list[list[str]]]:
    """:meth:`HaarnController.begin` of each (controller, Observation) pair, the support distances of all rows with
    one training range in one KD-tree query (a row's distance does not depend on the others: tested)."""
    pid = [float(c.map.omega_rpm(o.thrust_demand_n)) for c, o in zip(ctrls, observations)]
    _sensed_air_batch(ctrls, observations)
    xs = [c.inputs(o) for c, o in zip(ctrls, observations)]
    dist: list = [None] * len(xs)
    groups: dict[int, list[int]] = {}
    for i, (c, x) in enumerate(zip(ctrls, xs)):
        if c.guard.use_support and np.all(np.isfinite(x)):
            groups.setdefault(id(c.guard.rng), []).append(i)
    for idx in groups.values():
        d = support_distance(ctrls[idx[0]].guard.rng, np.stack([xs[i] for i in idx])).tolist()
        for i, v in zip(idx, d):
            dist[i] = v
    reasons = [c.guard.check_inputs(x, o, v) for c, x, o, v in zip(ctrls, xs, observations, dist)]
    return pid, xs, reasons


def _sensed_air_batch(ctrls: list, observations: list) -> None:
    """:meth:`HaarnController.air` of every row with a finite positive pressure and finite air temperature in one
    call of the (elementwise) humid-air density, stored in each controller's per-Observation cache; the other rows
    are left to the controller (its own call, and its error if the pressure is not positive)."""
    rows, p, t, rh = [], [], [], []
    for i, o in enumerate(observations):
        t_air = o.amb_temp_c if np.isfinite(o.amb_temp_c) else o.baro_temp_c
        if np.isfinite(o.pressure_pa) and o.pressure_pa > 0 and np.isfinite(t_air):
            rows.append(i)
            p.append(o.pressure_pa)
            t.append(t_air)
            rh.append(o.rh_pct if np.isfinite(o.rh_pct) else 0.0)
    if len(rows) < 2:
        return
    rho = atmosphere.air_density(np.array(p), np.array(t), np.array(rh)).tolist()
    for i, r, t_air in zip(rows, rho, t):
        c, o = ctrls[i], observations[i]
        c._obs_cache["air"] = (o, c._obs_key(o), (float(r), float(t_air)))


def current_need_batch(ctrls: list, observations: list, omega_rpm: list, pitch_deg: list) -> np.ndarray:
    """:meth:`HaarnController.current_need_a` of each row: the controllers' memos first, the misses of one plant in
    one call of the elementwise BEMT and motor point (the same bits as one at a time: tested)."""
    keys = [c._need_key(o, w, d) for c, o, w, d in zip(ctrls, observations, omega_rpm, pitch_deg)]
    out = np.full(len(keys), np.nan)
    miss: dict[int, list[int]] = {}
    for i, (c, k) in enumerate(zip(ctrls, keys)):
        hit = c._need_memo.get(k)
        if hit is None:
            miss.setdefault(id(c.params), []).append(i)
        else:
            out[i] = hit
    for idx in miss.values():
        ks = np.array([keys[i] for i in idx], dtype=float)
        need = steady_current_many(ks[:, 0], ks[:, 1], ks[:, 2], ks[:, 3], ks[:, 4], ctrls[idx[0]].params)
        for i, v in zip(idx, need.tolist()):
            out[i] = v
            if len(ctrls[i]._need_memo) < 100_000:
                ctrls[i]._need_memo[keys[i]] = v
    return out


def finish_batch(ctrls: list, observations: list, pid: list, ys: list, elapsed_ms: list, reasons: list) -> list:
    """:meth:`HaarnController.finish` of each row: the guard's decisions one by one, then the speed maps of all rows
    that fly one in one call per map (:meth:`RotorSpeedMap.omega_rpm_many`) and the current needs in one
    (:func:`current_need_batch`), then each row's limit. A row whose step raised gets the exception instead of an
    Actuation (a vectorised call that raises: every row of that call)."""
    out: list = [None] * len(ctrls)
    todo = []
    for i, c in enumerate(ctrls):
        try:
            r = c._decide(observations[i], pid[i], ys[i], elapsed_ms[i], reasons[i])
        except Exception as exc:
            out[i] = exc
            continue
        if isinstance(r, Actuation):
            out[i] = r
        else:
            todo.append([i, *r])
    try:
        _speed_maps(ctrls, todo)
        need = current_need_batch([ctrls[it[0]] for it in todo], [observations[it[0]] for it in todo],
                                  [it[1] for it in todo], [it[2] for it in todo])
    except Exception as exc:
        for it in todo:
            out[it[0]] = exc
        return out
    for it, n_a in zip(todo, need.tolist()):
        out[it[0]] = ctrls[it[0]]._limit(it[1], it[2], it[3], n_a)
    return out


def _speed_maps(ctrls: list, todo: list) -> None:
    """The speed-map queries of ``todo`` ([row, ω, δ, I_lim, query, map]) in one call per map; ω := the map's speed."""
    maps: dict[tuple, list] = {}
    for item in todo:
        if item[4] is not None:
            sm = item[5]
            maps.setdefault((id(sm._t), sm.n_exact, id(sm.rotor)), []).append(item)
    for items in maps.values():
        w = items[0][5].omega_rpm_many(*zip(*(it[4] for it in items)))
        for it, w_map in zip(items, w.tolist()):
            if np.isfinite(w_map):
                it[1] = w_map
            else:
                ctrls[it[0]].conflicts["rotor_map_unsolved_ticks"] += 1
