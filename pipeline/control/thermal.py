"""Thermal protection by the operating point (issue 11, 2026-12-24): `haarn`'s rule for a hot motor.

At a fixed thrust demand the vehicle can fly any (ω, δ) on the rotor's iso-thrust curve; the winding heats by the
motor loss P_loss = I²R(T) + P_iron(ω), and the thermal resistance to the air depends on the density and the
downwash, i.e. on the thrust, not on the collective (``physics.thermal``). So at a given demand the only lever on the
winding temperature that costs no thrust is P_loss, and it differs along the curve: at the Table 3 condition (50 kg,
4500 m, 5 °C) on the calibrated plant, each point at its own steady winding temperature, P_loss is 142.3 W at the ETE
optimum (10.5°), 129.0 W at 7° (its least) and 140.3 W at the least-CURRENT point (4.5°, where the speed and so the
iron loss are high): the least current does not cool, the least loss does; the least-loss point costs +3.7 % bus power
against 10° there (docs/evaluation.md, "Thermal protection by the operating point", 2026-12-24).

The rule (:class:`ThermalSteer`), on the controller's OWN knowledge (the calibrated plant, the sensed air, the PT1000
reading, the bus voltage), never the truth:

    reading >= threshold − margin_c   →  engaged   (δ := argmin_δ P_loss(ω_cal(T_dem, δ), δ), feasible points only)
    reading <  threshold − margin_c − release_k  →  released (the network's collective again)

with the speed from the calibrated rotor map at that collective for the exact demand (thrust-consistent, as
``omega_source="rotor_map"``). ``threshold`` is the thermal protection threshold on the PT1000 reading that the
evaluation flies with (``evaluate.table3.threshold_c``, the same in every scenario; the vehicle files hold none); a
NaN reading keeps the state, and the state follows the reading on every tick, the guard's PID fallback ticks
included. :class:`LeastLossRule` is the search: a 0.5° grid over the pitch range, then 0.05° within ±0.5° of its best, ω solved for the demand (``physics.plant.solve_omega_for_thrust``), P_loss from
``physics.plant.steady_state`` at the reading, the static current limit and the voltage; memoised on binned
conditions (demand 0.5 N, density 1e-3 kg/m³, air 1 °C, motor 5 °C, voltage 1 V).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import reject_unknown_keys
from ..physics import plant
from ..physics.params import NOMINAL_BUS_V, PlantParams

TRIGGERS = ("off", "temperature")


@dataclass(frozen=True)
class ThermalSteerConfig:
    """``evaluate.haarn_thermal`` of params.yaml: ``trigger`` "temperature" (the rule) or "off" (the network's
    collective always, the behaviour before 2026-12-24); ``margin_c`` below the protection threshold at which it
    engages, ``release_k`` further below at which it releases (hysteresis: no chattering on the reading's noise)."""
    trigger: str = "temperature"
    margin_c: float = 10.0
    release_k: float = 5.0

    @classmethod
    def from_dict(cls, d: dict | None, where: str = "params.yaml evaluate.haarn_thermal") -> "ThermalSteerConfig":
        d = dict(d or {})
        reject_unknown_keys(d, cls, where)
        cfg = cls(**d)
        if cfg.trigger not in TRIGGERS:
            raise ValueError(f"{where}.trigger: {cfg.trigger!r} is not one of {TRIGGERS}")
        if not (cfg.margin_c >= 0.0 and cfg.release_k >= 0.0):
            raise ValueError(f"{where}: margin_c and release_k must be >= 0, got {cfg.margin_c}, {cfg.release_k}")
        return cfg


_MEMO: dict = {}
_MEMO_MAX = 100_000


class LeastLossRule:
    """The collective of least motor loss for a thrust demand on ``params`` (the module docstring). ω is solved in
    ``N_ITER`` fixed-point steps from 2500 rpm; a point whose thrust misses the demand by ``THRUST_TOL`` or more
    (unconverged, or capped) is not a candidate. Measured on 40 random conditions (40–110 N, ρ 0.6–1.2 kg/m³,
    −20…30 °C, 20–95 °C motor, 40–50 V): the same collective as a 0.25°-grid, 8-step search, 2.3 against 14.0 ms."""

    COARSE_DEG, N_ITER, THRUST_TOL = 0.5, 4, 1e-3

    def __init__(self, params: PlantParams, current_limit_a: float):
        self.params = params
        self.current_limit_a = float(current_limit_a)

    @staticmethod
    def key(thrust_n: float, density_kgm3: float, temp_c: float, motor_temp_c: float, voltage_v: float) -> tuple:
        tm = motor_temp_c if np.isfinite(motor_temp_c) else temp_c
        v = voltage_v if np.isfinite(voltage_v) and voltage_v > 1.0 else NOMINAL_BUS_V
        return (round(float(thrust_n) * 2.0), round(float(density_kgm3), 3), round(float(temp_c)),
                round(float(tm) / 5.0), round(float(v)))

    def pitch_deg(self, thrust_n: float, density_kgm3: float, temp_c: float, motor_temp_c: float,
                  voltage_v: float) -> float:
        """δ of least P_loss delivering ``thrust_n`` per rotor (binned conditions); NaN if unknown or none feasible."""
        if not (np.isfinite(thrust_n) and thrust_n > 0 and np.isfinite(density_kgm3) and density_kgm3 > 0
                and np.isfinite(temp_c)):
            return float("nan")
        k = self.key(thrust_n, density_kgm3, temp_c, motor_temp_c, voltage_v)
        mk = (id(self.params), self.current_limit_a) + k
        hit = _MEMO.get(mk)
        if hit is None:
            hit = (self.search(k[0] / 2.0, float(k[1]), float(k[2]), k[3] * 5.0, float(k[4])), self.params)
            if len(_MEMO) < _MEMO_MAX:
                _MEMO[mk] = hit                                   # the params kept alive with their id
        return hit[0]

    def losses(self, thrust_n: float, pitch_deg, density_kgm3: float, temp_c: float, motor_temp_c: float,
               voltage_v: float) -> tuple[np.ndarray, np.ndarray, plant.OperatingPoint]:
        """(ω, P_loss with NaN where infeasible or unsolved, the operating points) along ``pitch_deg`` at the demand."""
        p = self.params
        d = np.asarray(pitch_deg, float)
        w = plant.solve_omega_for_thrust(thrust_n, d, density_kgm3, temp_c, p.rotor, n_iter=self.N_ITER)
        op = plant.steady_state(np.nan_to_num(w, nan=0.0), d, density_kgm3, temp_c, motor_temp_c, voltage_v, p,
                                current_limit_a=self.current_limit_a)
        ok = (np.isfinite(w) & np.asarray(op.feasible, bool)
              & (np.abs(np.asarray(op.thrust_n) / thrust_n - 1.0) < self.THRUST_TOL))
        return w, np.where(ok, op.p_loss_w, np.nan), op

    def search(self, thrust_n: float, density_kgm3: float, temp_c: float, motor_temp_c: float,
               voltage_v: float) -> float:
        """The unbinned search: a 0.5° grid over the pitch range, then 0.05° steps within ±0.5° of its best."""
        r = self.params.rotor
        best = float("nan")
        grid = np.arange(r.pitch_min_deg, r.pitch_max_deg + 1e-9, self.COARSE_DEG)
        for _ in range(2):
            loss = self.losses(thrust_n, grid, density_kgm3, temp_c, motor_temp_c, voltage_v)[1]
            if not np.isfinite(loss).any():
                return best
            best = float(grid[int(np.nanargmin(loss))])
            grid = np.clip(best + np.arange(-self.COARSE_DEG, self.COARSE_DEG + 1e-9, 0.05), r.pitch_min_deg,
                           r.pitch_max_deg)
        return best


class ThermalSteer:
    """The engage/release state of the rule for one vehicle (the module docstring)."""

    def __init__(self, config: ThermalSteerConfig, threshold_c: float):
        self.config = config
        self.threshold_c = float(threshold_c)
        self.engaged = False

    @property
    def on(self) -> bool:
        return self.config.trigger != "off" and np.isfinite(self.threshold_c)

    def reset(self) -> None:
        self.engaged = False

    def update(self, reading_c: float) -> bool:
        """The state after the PT1000 ``reading_c`` (NaN: unchanged)."""
        if not self.on:
            return False
        if np.isfinite(reading_c):
            engage_at = self.threshold_c - self.config.margin_c
            if reading_c >= engage_at:
                self.engaged = True
            elif reading_c < engage_at - self.config.release_k:
                self.engaged = False
        return self.engaged
