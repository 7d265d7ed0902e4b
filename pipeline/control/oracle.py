"""The in-loop oracle: an exhaustive-search controller whose SET-POINT search is truth-fed (not flyable, and not a
bound: it flies its own trajectory and can be beaten; the bound is ``pipeline.closedloop.bound``).

At every 20 Hz tick it is told the TRUE environment (density, temperature), the true motor temperature and the true
axial inflow (climb speed minus gust) and the ESC telemetry's bus voltage, and the thrust demand T_dem; it searches
the TRUE plant exhaustively over the pitch grid (``plant.best_pitch_for_thrust``: ω solved for T_dem at each pitch,
infeasible points excluded) for

    (ω*, δ*) = argmin_{δ ∈ grid} P_elec(ω(δ), δ)   s.t. T(ω, δ) = T_dem, feasible     (= argmax ETE)

Results are memoised on the rounded conditions (T_dem to ``thrust_step_n``, air temperature to 0.5 °C, motor
temperature to 1 °C, voltage to 0.5 V, climb to 0.1 m/s; pitch grid ``pitch_step_deg``), which changes the answer by less than the grid does and keeps 30-min hovers cheap.

Its altitude hold is NOT truth-fed: T_dem comes from the harness's altitude hold on the vehicle's own EKF estimate
(altitude and climb), exactly as for every other controller (``pipeline.closedloop.harness._Batch._demand``; tested in
tests/test_hold_on_ekf.py). Product-owner decision (issue 11): the tables compare set-point policies under common
random numbers and equal navigation; the oracle's truth is where it is the ETE reference — true air, plant, motor
temperature — not in its navigation. (Fed the truth, its hold reached 6.0 N thrust RMSE in Table 1 against 15-17 N
for the EKF-fed controllers that hold altitude; fed the EKF it is at 19.7 N: a navigation gap, not a set-point one;
docs/evaluation.md.) ``uses_truth`` therefore
means, in the harness: call :meth:`actuation_truth` (true environment and plant state) instead of ``actuation``
(an Observation), and the speed loop's back-EMF feed-forward uses the true plant's motor constant instead of the
calibrated one (the true plant, not navigation: the loop still runs on the ESC's measured speed and voltage).
"""
from __future__ import annotations

import numpy as np

from ..physics import plant
from ..physics.params import PlantParams
from . import Actuation
from .capacity import CapacityRule


class _Point:
    """The (ω, δ) of a set-point, shaped like the search's answer."""

    def __init__(self, omega_rpm: float, pitch_deg: float):
        self.omega_rpm, self.pitch_deg = omega_rpm, pitch_deg


class OracleController:
    name = "oracle"
    uses_truth = True

    def __init__(self, true_params: PlantParams, static_current_limit_a: float, pitch_step_deg: float = 0.5,
                 thrust_step_n: float = 0.25):
        self.params = true_params
        self.current_limit_a = float(static_current_limit_a)
        r = true_params.rotor
        self.grid = np.arange(r.pitch_min_deg, r.pitch_max_deg + 1e-9, pitch_step_deg)
        self.thrust_step_n = float(thrust_step_n)
        self._memo: dict[tuple, tuple[float, float]] = {}
        self.capacity = CapacityRule(true_params, self.current_limit_a)

    def reset(self) -> None:
        pass

    def best(self, thrust_n, density_kgm3, temp_c, motor_temp_c, bus_voltage_v, climb_mps=0.0):
        key = (round(thrust_n / self.thrust_step_n), round(density_kgm3, 4), round(temp_c * 2),
               round(motor_temp_c), round(bus_voltage_v * 2), round(climb_mps * 10))
        hit = self._memo.get(key)
        if hit is None:
            t_n, rho, t_air, t_mot, v_bus, climb = (key[0] * self.thrust_step_n, density_kgm3, key[2] / 2,
                                                     float(key[3]), key[4] / 2, key[5] / 10)
            op = plant.best_pitch_for_thrust(t_n, rho, t_air, t_mot, v_bus, self.params, pitch_grid_deg=self.grid,
                                             climb_mps=climb)
            if not bool(np.all(op.feasible)):
                op = self._at_capacity(op, t_n, rho, t_air, t_mot, v_bus, climb)
            hit = (float(op.omega_rpm), float(op.pitch_deg))
            self._memo[key] = hit
        return hit

    def _at_capacity(self, op, t_n, rho, t_air, t_mot, v_bus, climb):
        """A demand beyond the true plant (the envelope's edge): the search has no feasible point and its answer is
        the least-power one, which delivers less than the plant can. The oracle then flies the capacity rule of
        every variable-pitch controller (:class:`pipeline.control.capacity.CapacityRule`): the max-thrust set-point
        of its plant (the TRUE one) in its air, motor temperature and voltage (the true ones), under the static
        current limit, when the demand exceeds that capacity; otherwise the search's answer stands."""
        hit = self.capacity.at_capacity(t_n, rho, t_air, t_mot, v_bus)
        if hit is None:
            return op
        return _Point(*hit)

    def actuation_truth(self, thrust_demand_n, env: plant.Environment, state: plant.PlantState,
                        bus_voltage_v: float) -> Actuation:
        w, d = self.best(thrust_demand_n, env.density_kgm3, env.temp_c, float(np.max(state.motor_temp_c)),
                         bus_voltage_v, state.vz_mps - env.gust_mps)
        return Actuation(w, d, self.current_limit_a)
