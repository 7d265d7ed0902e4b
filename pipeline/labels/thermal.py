"""The thermal-limit bound of the labels (paper §3.2): I_thermal of every sample from
:mod:`pipeline.labels.thermal_limit` (``current_limit_a`` with the margin, ``current_safe_a`` without), and how the
optimum searched again under I <= min(I_rating, I_thermal) replaces the rating-limited one."""
from __future__ import annotations

import numpy as np

from ..physics.params import PlantParams
from .thermal_limit import current_limits
from .problem import LabelConfig, LabelInputs


def thermal_labels(inp: LabelInputs, params: PlantParams, config: LabelConfig):
    """(I_limit, its state, I_safe) of every sample (:mod:`pipeline.labels.thermal_limit`): one call, inputs and R_th
    prepared once for both margins (the configured one, and 0 for I_safe)."""
    (i_lim, state), (i_safe, _) = current_limits(inp.omega_rpm, inp.motor_temp_c, inp.temp_c, inp.density_kgm3,
                                                 inp.thrust_req_n, params, config.thermal, (None, 0.0))
    return i_lim, state, i_safe


def capped_inputs(inp: LabelInputs, sel, i_cap) -> LabelInputs:
    """The samples ``sel`` of ``inp`` with the per-sample motor-current cap ``i_cap`` (their I_thermal)."""
    sub = inp.take(sel)
    return LabelInputs(*(getattr(sub, f) for f in list(sub.__dataclass_fields__)[:-1]),
                       current_cap_a=np.asarray(i_cap, float))


#: the label columns a capped optimum replaces
BOUND_COLUMNS = ("omega_opt_rpm", "pitch_opt_deg", "ete_opt_g_per_w", "thrust_opt_n", "p_elec_opt_w",
                 "motor_phase_current_opt_a")


def apply_thermal_bound(out: dict, capped: dict, sel) -> tuple[int, int]:
    """Merge the search under the thermal cap of samples ``sel`` (``capped``, one row per sample of ``sel``)
    into the rating-limited labels ``out`` (in place): where a capped optimum exists it is the label
    (``label_reason`` "thermal_bound"); where no feasible pair delivers T_req under I_thermal the rating-limited
    optimum stays, flagged "thermal_conflict". Returns (thermal_bound, thermal_conflict) counts."""
    ok = np.asarray(capped["label_feasible"], bool)
    for k in BOUND_COLUMNS:
        col = np.asarray(out[k], float).copy()
        col[sel[ok]] = np.asarray(capped[k], float)[ok]
        out[k] = col
    reason = np.asarray(out["label_reason"], object).copy()
    reason[sel[ok]] = "thermal_bound"
    reason[sel[~ok]] = "thermal_conflict"
    out["label_reason"] = reason
    return int(ok.sum()), int((~ok).sum())
