"""Label-function augmentation of the training split (issue 11, items 2 and 4): copies of the logged rows with
their nuisance inputs decorrelated and their thrust spread, each labelled again by the same exhaustive search.

Why. The labels are a function of the sample's conditions, Y = L(T_req, ρ(P, T_env, RH), T_env, T_m, V, ω), made by
the search of :mod:`pipeline.labels` on the calibrated plant. In the logs those conditions come in a few
combinations per campaign (one humidity, one motor temperature band per flight), so a network fitted to them learns
the campaign, not the physics. Measured on main's model at the 1000 m hover of the sweep (central differences of
the network against the search at the same point, 2026-12-24): dω/dRH 2.8 rpm/% against the search's 0.05,
dω/dT_m −11.5 rpm/K against +0.54, dω/dT_req 23.6 rpm/N against 17.4. Flown with its own speed, the network's pitch
moved 3–4× as much as the oracle's and its ETE fell to 99.2 % of the oracle's (docs/evaluation.md).

What. For each of ``copies`` copies of the training rows, independently (one seeded generator):

- RH_k is the RH of a random other training row (a permutation of the column);
- T_m,k = T_env + (T_m − T_env) of a random other training row (a permutation of the motor's temperature rise, so a
  cold-soaked chamber never gets a motor below its air and a hot flight keeps its air);
- T_req,k = T_req · s, s ~ U(thrust_scale) (the thrust axis filled around every logged air state);
- the pressure, the air temperature, the bus voltage V and the measured speed ω (the thermal limit's iron loss) stay
  those of the row.

The copy's labels (ω_opt, δ_opt, I_limit, I_safe, feasibility) are computed by :func:`pipeline.labels.search.
label_all` with the row's vehicle's calibrated plant and rotor table: the same function, resolution and thermal
bound as the logged rows' labels (a copy with nothing changed gets the logged labels bit for bit; tested). The
logged rows are kept as they are; validation and test stay logged rows only, so their figures still measure the
network on flights. Rows whose copy has no feasible optimum are dropped and counted (``infeasible``).

The copies break no truth boundary: they use the calibrated plant (what the label stage uses), never the simulator's
true parameters. They are an input distribution, like the closed-loop rollouts of issue 11 item 2 would be, not new
measurements; the dataset card and train.json say how many there are.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..config import reject_unknown_keys
from ..labels.problem import LabelConfig, LabelInputs
from ..labels.search import label_all
from ..physics.params import PlantParams

#: the label outputs a copy recomputes (the dataset's targets, I_safe of the loss and the feasibility flag)
RELABELLED = ("omega_opt_rpm", "pitch_opt_deg", "current_limit_a", "current_safe_a", "label_feasible")
#: what the copies vary (``permute``): RH itself, the motor's rise over its air
PERMUTABLE = ("rh_pct", "motor_temp_rise_k")
#: the columns a split needs to be relabelled (beyond the inputs)
NEEDS = ("thrust_req_n", "pressure_pa", "amb_temp_c", "rh_pct", "motor_temp_c", "bus_voltage_v", "omega_rpm",
         "vehicle", "session")


class AugmentError(ValueError):
    pass


@dataclass(frozen=True)
class AugmentConfig:
    """``params.yaml train.augment`` (unknown keys rejected). ``copies`` 0: off."""

    copies: int = 0
    permute: tuple = PERMUTABLE
    thrust_scale: tuple = (1.0, 1.0)        # s ~ U(lo, hi) per copied row; (1, 1): the logged thrust
    variants: tuple = ("haarn",)            # the variants trained on the augmented split (model.VARIANTS)

    @classmethod
    def from_dict(cls, section: dict | None, variants_known, where: str = "params.yaml train.augment"
                  ) -> "AugmentConfig":
        section = dict(section or {})
        reject_unknown_keys(section, cls, where, error=AugmentError)
        copies = section.get("copies", 0)
        if isinstance(copies, bool) or not isinstance(copies, int) or copies < 0:
            raise AugmentError(f"{where}.copies: {copies!r} must be a whole number >= 0")
        permute = tuple(section.get("permute", PERMUTABLE) or ())
        bad = [p for p in permute if p not in PERMUTABLE]
        if bad:
            raise AugmentError(f"{where}.permute: {bad} are not among {list(PERMUTABLE)}")
        scale = section.get("thrust_scale", (1.0, 1.0))
        if not isinstance(scale, (list, tuple)) or len(scale) != 2:
            raise AugmentError(f"{where}.thrust_scale: {scale!r} must be a pair [lo, hi]")
        lo, hi = (float(v) for v in scale)
        if not (0.0 < lo <= hi and np.isfinite(hi)):
            raise AugmentError(f"{where}.thrust_scale: [{lo}, {hi}] must be 0 < lo <= hi")
        variants = tuple(section.get("variants", ("haarn",)) or ())
        bad = [v for v in variants if v not in variants_known]
        if bad:
            raise AugmentError(f"{where}.variants: {bad} are not variants ({sorted(variants_known)})")
        return cls(copies, permute, (lo, hi), variants)


def _check_columns(df: pd.DataFrame, where: str) -> None:
    missing = [c for c in NEEDS if c not in df.columns]
    if missing:
        raise AugmentError(f"{where}: column(s) {missing} missing; the split must come from the dataset stage "
                           f"(`dvc repro dataset`), which carries bus_voltage_v since 2026-12-24")
    bad = ~np.isfinite(df["bus_voltage_v"].to_numpy(float))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise AugmentError(f"{where}: bus_voltage_v is not finite in {int(bad.sum())} row(s), first at row {i} "
                           f"(session {df['session'].iloc[i]!r})")


def perturbed(df: pd.DataFrame, cfg: AugmentConfig, rng: np.random.Generator) -> pd.DataFrame:
    """One copy of ``df`` with the inputs varied as the module docstring says (labels not yet recomputed).
    The draws are made in one fixed order (RH permutation, rise permutation, thrust scale) whatever is enabled."""
    c = df.copy()
    n = len(c)
    p_rh, p_rise, scale = rng.permutation(n), rng.permutation(n), rng.uniform(*cfg.thrust_scale, n)
    if "rh_pct" in cfg.permute:
        c["rh_pct"] = df["rh_pct"].to_numpy(float)[p_rh]
    if "motor_temp_rise_k" in cfg.permute:
        rise = (df["motor_temp_c"] - df["amb_temp_c"]).to_numpy(float)[p_rise]
        c["motor_temp_c"] = df["amb_temp_c"].to_numpy(float) + rise
    if cfg.thrust_scale != (1.0, 1.0):
        c["thrust_req_n"] = df["thrust_req_n"].to_numpy(float) * scale
    return c


def relabel(df: pd.DataFrame, plant: PlantParams, label_config: LabelConfig, table) -> pd.DataFrame:
    """``df`` with :data:`RELABELLED` recomputed by the label search on ``plant`` (one vehicle's rows)."""
    inp = LabelInputs.from_frame(df, df["thrust_req_n"].to_numpy(float), "bus_voltage_v")
    labels, _ = label_all(inp, plant, label_config, progress=False, table=table)
    out = df.copy()
    for col in RELABELLED:
        out[col] = labels[col]
    out["label_feasible"] = out["label_feasible"].astype(bool)
    return out


def augment(df: pd.DataFrame, plants: dict, tables: dict, label_config: LabelConfig, cfg: AugmentConfig,
            seed: int, where: str = "train split") -> tuple[pd.DataFrame, dict]:
    """The logged rows followed by ``cfg.copies`` relabelled copies (sessions suffixed ``~aug<k>``), and the counts.
    ``plants`` / ``tables``: vehicle -> calibrated PlantParams / rotor table (the label_table@ stage's)."""
    if cfg.copies == 0 or len(df) == 0:
        return df, {"copies": 0, "logged_rows": int(len(df)), "augmented_rows": 0, "infeasible": 0}
    _check_columns(df, where)
    rng = np.random.default_rng([int(seed), 11])
    parts, infeasible = [df], 0
    for k in range(cfg.copies):
        c = perturbed(df, cfg, rng)
        done = []
        for vehicle in sorted(c["vehicle"].astype(str).unique()):
            if vehicle not in plants:
                raise AugmentError(f"{where}: rows of vehicle {vehicle!r} but no calibrated plant for it "
                                   f"(models/vehicles/{vehicle}.json)")
            rows = c[c["vehicle"].astype(str) == vehicle]
            done.append(relabel(rows, plants[vehicle], label_config, tables[vehicle]))
        c = pd.concat(done).sort_index(kind="stable")
        ok = c["label_feasible"].to_numpy(bool)
        infeasible += int((~ok).sum())
        c = c[ok].copy()
        c["session"] = c["session"].astype(str) + f"~aug{k}"
        parts.append(c)
    out = pd.concat(parts, ignore_index=True)
    return out, {"copies": int(cfg.copies), "logged_rows": int(len(df)), "augmented_rows": int(len(out) - len(df)),
                 "infeasible": infeasible, "permute": list(cfg.permute), "thrust_scale": list(cfg.thrust_scale)}
