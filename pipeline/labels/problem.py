"""The labeling problem of paper §3.2: its settings (``params.yaml labels`` -> :class:`LabelConfig`), the
per-sample inputs of the search (:class:`LabelInputs`: T_req, ρ, T_env, T_m, V, ω, the optional current cap)
and the columns a labeled frame carries."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import reject_unknown_keys
from ..physics import atmosphere
from .thermal_limit import ThermalLimitConfig


LABEL_COLUMNS = ["thrust_req_n", "omega_opt_rpm", "pitch_opt_deg", "current_limit_a", "current_safe_a",
                 "label_feasible", "ete_opt_g_per_w"]
EXTRA_COLUMNS = ["thrust_opt_n", "p_elec_opt_w", "motor_phase_current_opt_a", "label_reason", "current_limit_state",
                 "density_kgm3"]


class LabelError(ValueError):
    """Bad input to the labeler (missing column, bad values): the message names file, column and row."""


@dataclass(frozen=True)
class LabelConfig:
    """``params.yaml labels`` (unknown keys rejected): the grid step Δδ and the rotor table's resolution
    (M_tip step, κ nodes, envelope), the iteration counts of the table and exact solves and of the boundary
    bisection, the thrust tolerance of a label, chunking and workers, the audit's sample count, thinning,
    and the thermal limit's settings (``labels.thermal``)."""

    pitch_step_deg: float = 0.1      # exhaustive collective grid (Δδ)
    mach_step: float = 0.002         # table step in tip Mach (~4.5 rpm at 15 °C for the 32-in rotor)
    n_kappa: int = 10                # log-spaced nodes of kappa = rho a c/mu
    density_range_kgm3: tuple = (0.45, 1.45)   # table envelope (samples outside: clipped in the table only)
    temp_range_c: tuple = (-40.0, 50.0)
    mach_min: float = 0.04
    table_iter: int = 4              # fixed-point iterations on the table
    exact_iter: int = 3              # exact thrust iterations at each refined delta
    boundary_iter: int = 7           # halvings of the feasibility-boundary bracket (0.1° -> 0.0008°)
    thrust_tol_frac: float = 0.005   # a label must deliver T_req within this relative tolerance
    chunk: int = 1000
    workers: int = 2
    audit_samples: int = 20          # labels per campaign re-checked by a continuous optimizer (metrics)
    thin_chamber: int = 1            # label every k-th tick of chamber sessions (holds: near-duplicate ticks)
    thin_flight: int = 1             # ... and of flights
    thermal: ThermalLimitConfig = field(default_factory=ThermalLimitConfig)

    @classmethod
    def from_params(cls, section: dict | None) -> "LabelConfig":
        section = dict(section or {})
        thermal_section = section.pop("thermal", None)
        reject_unknown_keys(section, cls, "params.yaml labels", exclude=("thermal",))
        for key in ("density_range_kgm3", "temp_range_c"):
            if key in section:
                section[key] = tuple(float(v) for v in section[key])
        for key in ("thin_chamber", "thin_flight"):
            if key in section and int(section[key]) < 1:
                raise ValueError(f"params.yaml labels.{key}: must be a whole number >= 1, got {section[key]}")
        return cls(**section, thermal=ThermalLimitConfig.from_params(thermal_section))


@dataclass
class LabelInputs:
    """Per-sample arrays (all the same length)."""

    thrust_req_n: np.ndarray
    density_kgm3: np.ndarray
    temp_c: np.ndarray
    motor_temp_c: np.ndarray
    bus_voltage_v: np.ndarray
    omega_rpm: np.ndarray        # measured speed: the thermal limit's iron loss
    current_cap_a: np.ndarray | None = None   # per-sample motor-current cap of the search (the thermal limit)

    @classmethod
    def from_frame(cls, df, thrust_req_n, bus_column: str) -> "LabelInputs":
        """The search's inputs of a frame's rows: ρ from its ``pressure_pa``, ``amb_temp_c`` and ``rh_pct``, V from
        ``bus_column``, the measured ``omega_rpm``; ``thrust_req_n`` one value per row. One mapping for the label
        stage and for ``train.augment``'s relabelled copies."""
        rho = atmosphere.air_density(df["pressure_pa"].to_numpy(float), df["amb_temp_c"].to_numpy(float),
                                     df["rh_pct"].to_numpy(float))
        return cls(np.asarray(thrust_req_n, dtype=float), np.asarray(rho, dtype=float),
                   df["amb_temp_c"].to_numpy(float), df["motor_temp_c"].to_numpy(float),
                   df[bus_column].to_numpy(float), df["omega_rpm"].to_numpy(float))

    def take(self, idx) -> "LabelInputs":
        return LabelInputs(*(None if getattr(self, f) is None else getattr(self, f)[idx]
                             for f in self.__dataclass_fields__))

    def cap(self):
        """The per-sample current cap for ``steady_state(current_limit_a=...)`` (inf: rating only)."""
        return np.inf if self.current_cap_a is None else self.current_cap_a

    def __len__(self):
        return len(self.thrust_req_n)
