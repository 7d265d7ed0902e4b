"""Autopilot-style density compensation: what a user flies today (ArduPilot's multicopter motor library).

ArduPilot scales its thrust output by the compensation gain (physics.md)

    g_comp = 1/lift_max · 1/clamp(ρ/ρ0, 0.5, 1.25)      (applied when 0.3 < ρ/ρ0 < 1.5)

with ρ/ρ0 from the barometer (pressure and the barometer's own temperature: EAS2TAS⁻²). Here the thrust
demand becomes T_dem · g_comp and ω_sp = ω_SL(T_dem · g_comp), fixed pitch, static current limit.
``lift_max`` compensates battery sag in ArduPilot; in this loop the common speed loop's feed-forward divides by
the measured bus voltage, which plays that role, so lift_max = 1 (documented simplification). The online hover-
throttle learning (MOT_HOVER_LEARN) is played by the shared altitude-hold integrator.
"""
from __future__ import annotations

import numpy as np

from ..physics import atmosphere
from ..physics.params import RHO0_KGM3
from . import Actuation, Observation
from .pid import PidController


class AutopilotController(PidController):
    """The sea-level PID baseline (same map, fixed pitch, static current limit) with ArduPilot's gain."""

    name = "autopilot"

    @staticmethod
    def compensation_gain(pressure_pa: float, baro_temp_c: float) -> float:
        if not (np.isfinite(pressure_pa) and np.isfinite(baro_temp_c)) or pressure_pa <= 0:
            return 1.0
        ratio = float(atmosphere.air_density(pressure_pa, baro_temp_c, 0.0)) / RHO0_KGM3
        if not 0.3 < ratio < 1.5:
            return 1.0
        return 1.0 / float(np.clip(ratio, 0.5, 1.25))

    def actuation(self, obs: Observation, dt_s: float) -> Actuation:
        t = obs.thrust_demand_n * self.compensation_gain(obs.pressure_pa, obs.baro_temp_c)
        return Actuation(float(self.map.omega_rpm(t)), self.pitch_deg, self.current_limit_a)
