"""The paper's lookup-table baseline (§2.3: u_LT(H) = f_LT(H) · u_nominal), "modified by the ISA model" (§5.1).

A 1-D table of discrete altitude entries H_j (``evaluate.lookup.altitudes_m``, default 0, 1000, …, 6000 m)
holding the ISA density correction of speed of the paper's §2.1,

    f_LT(H_j) = sqrt(ρ0 / ρ_ISA(H_j))          (so that ρ ω² — hence thrust at fixed pitch — is restored)

linearly interpolated at the fused altitude H_fusion, clamped at the end entries. The set-point is
ω_sp = f_LT(H) · ω_SL(T_dem), fixed pitch, static current limit. The table knows neither the actual
temperature nor humidity (ρ_ISA assumes the ISA temperature at H) — exactly its limitation in the paper.
"""
from __future__ import annotations

import numpy as np

from ..physics import atmosphere
from ..physics.params import PlantParams, RHO0_KGM3
from . import Actuation, Observation, SeaLevelThrustMap


class LookupTableController:
    name = "lookup"

    def __init__(self, params: PlantParams, static_current_limit_a: float,
                 altitudes_m=(0.0, 1000.0, 2000.0, 3000.0, 4000.0, 5000.0, 6000.0)):
        self.map = SeaLevelThrustMap(params)
        self.pitch_deg = params.vehicle.fixed_pitch_deg
        self.current_limit_a = float(static_current_limit_a)
        self.alt_m = np.asarray(sorted(float(a) for a in altitudes_m))
        self.factor = np.sqrt(RHO0_KGM3 / atmosphere.isa(self.alt_m).density_kgm3)

    def reset(self) -> None:
        pass

    def speed_factor(self, alt_m: float) -> float:
        if not np.isfinite(alt_m):
            return 1.0
        return float(np.interp(alt_m, self.alt_m, self.factor))

    def actuation(self, obs: Observation, dt_s: float) -> Actuation:
        w = self.map.omega_rpm(obs.thrust_demand_n) * self.speed_factor(obs.alt_m)
        return Actuation(float(w), self.pitch_deg, self.current_limit_a)

    def batch_key(self):
        """See ``PidController.batch_key``."""
        if type(self) is not LookupTableController:
            return None
        return ("lookup", id(self.map._t), id(self.map._w), self.pitch_deg, self.current_limit_a,
                self.alt_m.tobytes(), self.factor.tobytes())

    def actuation_batch(self, thrust_demand_n: np.ndarray, alt_m: np.ndarray):
        """:meth:`actuation` for several vehicles: (ω_sp, δ, I_lim) arrays (the same bits)."""
        alt_m = np.asarray(alt_m, dtype=float)
        f = np.ones(len(alt_m))
        fin = np.isfinite(alt_m)
        f[fin] = np.interp(alt_m[fin], self.alt_m, self.factor)
        w = np.asarray(self.map.omega_rpm(thrust_demand_n), dtype=float) * f
        return w, np.full(len(w), self.pitch_deg), np.full(len(w), self.current_limit_a)
