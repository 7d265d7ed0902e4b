"""Fused frame in, labeled frame out: the required thrust T_req of each sample (chamber: the load cell; flight:
(m (g + a_z) + D(v_z))/n at tilt 0), thinning of near-duplicate ticks, unusable rows removed and counted in the
ledger, the search (:func:`pipeline.labels.search.label_all`), the audit, and the label metrics."""
from __future__ import annotations

import time

import numpy as np
import pandas as pd

from ..ledger import Ledger
from ..physics import atmosphere, vehicle
from ..physics.params import PlantParams
from ..prep.timebase import is_sparse
from .audit import optimality_gaps
from .bus import bus_voltage_column
from .problem import LabelConfig, LabelError, LabelInputs
from .search import label_all
from .table import RotorTable, rotor_table


def require_columns(df: pd.DataFrame, cols, where: str):
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise LabelError(f"{where}: column(s) {missing} missing (have {sorted(df.columns)})")


def thrust_required(df: pd.DataFrame, kind: str, mass_kg: float | None, params: PlantParams, where: str):
    """T_req per rotor (N): chamber, the load cell; flight, from mass, EKF vertical acceleration and drag."""
    if kind == "chamber":
        require_columns(df, ["thrust_n"], where)
        return df["thrust_n"].to_numpy(float)
    require_columns(df, ["az_mps2", "pressure_pa", "amb_temp_c", "rh_pct"], where)
    if mass_kg is None or not np.isfinite(mass_kg) or mass_kg <= 0:
        raise LabelError(f"{where}: flight labels need the manifest's vehicle.mass_kg (got {mass_kg!r})")
    rho = atmosphere.air_density(df["pressure_pa"].to_numpy(float), df["amb_temp_c"].to_numpy(float),
                                 df["rh_pct"].fillna(0.0).to_numpy(float))
    vz = df["vz_mps"].to_numpy(float) if "vz_mps" in df.columns else np.zeros(len(df))
    drag = vehicle.vertical_drag_n(vz, 0.0, rho, params.vehicle)
    accel = df["az_mps2"].to_numpy(float) + drag / mass_kg
    return vehicle.thrust_required_per_rotor_n(mass_kg, accel, 0.0, params.vehicle)


def thin_ticks(df: pd.DataFrame, every: int, ledger: Ledger, grid_period_ns: float) -> pd.DataFrame:
    """Keep every ``every``-th tick of each session (counted in the ledger as ``thinned``); ``grid_period_ns``:
    the prepare stage's grid period (``NS_PER_S / align.rate_hz``), against which a session is sparse.

    A chamber holds each static point for seconds, so its neighbouring 20 Hz ticks are near-duplicates: labelling
    one in ten keeps every operating point and transient at 2 Hz for a tenth of the cost (``labels.thin_chamber``).
    Flights are not thinned by default.
    """
    if every <= 1 or df.empty:
        ledger.remove("thinned", 0)
        return df
    position = df.groupby("session", sort=False).cumcount().to_numpy() if "session" in df.columns \
        else np.arange(len(df))
    keep = position % every == 0
    if "session" in df.columns and "t_ns" in df.columns:
        # A sparse session (a 0.5 Hz step export: each tick is its own operating point) is not thinned.
        for _s, idx in df.groupby("session", sort=False).indices.items():
            t = df["t_ns"].to_numpy()[idx]
            if is_sparse(t, grid_period_ns):
                keep[idx] = True
    ledger.remove("thinned", int((~keep).sum()))
    return df.loc[keep].reset_index(drop=True)


def label_frame(df: pd.DataFrame, params: PlantParams, config: LabelConfig, kind: str,
                mass_kg: float | None = None, ledger: Ledger | None = None, where: str = "frame",
                progress: bool = False, table: RotorTable | None = None, *, grid_period_ns: float):
    """Fused (or aligned) frame in, labeled frame out (rows with unusable inputs removed and counted);
    ``table``: the rotor table (None: built here, once per process); ``grid_period_ns``: the frame's tick
    period (the prepare stage's ``align.rate_hz``).

    Returns (labeled frame, stats).
    """
    ledger = ledger or Ledger(where, "label")
    ledger.start(len(df))
    df = thin_ticks(df, config.thin_chamber if kind == "chamber" else config.thin_flight, ledger, grid_period_ns)
    require_columns(df, ["pressure_pa", "amb_temp_c", "rh_pct", "motor_temp_c", "omega_rpm"], where)
    bus = bus_voltage_column(df.columns, kind)
    require_columns(df, [bus], where)
    df = df.reset_index(drop=True)
    treq = thrust_required(df, kind, mass_kg, params, where)
    needed = {"pressure_pa": df["pressure_pa"], "amb_temp_c": df["amb_temp_c"], "rh_pct": df["rh_pct"],
              "motor_temp_c": df["motor_temp_c"], "omega_rpm": df["omega_rpm"], bus: df[bus],
              "thrust_req": pd.Series(treq)}
    keep = np.ones(len(df), dtype=bool)
    for name, col in needed.items():
        bad = keep & ~np.isfinite(col.to_numpy(float))
        ledger.remove(f"missing_{name}", int(bad.sum()))
        keep &= ~bad
    bad = keep & ~(treq > 0)
    ledger.remove("nonpositive_thrust_req", int(bad.sum()))
    keep &= ~bad
    bad = keep & ~(df["pressure_pa"].to_numpy(float) > 0) | keep & ~(df[bus].to_numpy(float) > 0)
    ledger.remove("nonpositive_pressure_or_voltage", int(bad.sum()))
    keep &= ~bad
    sub = df.loc[keep].reset_index(drop=True)
    inp = LabelInputs.from_frame(sub, treq[keep], bus)
    t0 = time.perf_counter()
    table = table or rotor_table(params, config)   # built once per process (cached); timed apart from the search
    t1 = time.perf_counter()
    labels, stats = label_all(inp, params, config, progress=progress, table=table)
    stats["table_seconds"] = t1 - t0
    stats["label_seconds"] = time.perf_counter() - t1
    for k, v in labels.items():
        sub[k] = v
    sub["label_feasible"] = sub["label_feasible"].astype(bool)
    for k in ("label_reason", "current_limit_state"):
        sub[k] = sub[k].astype(str)
    ledger.finish(len(sub))
    stats["bus_voltage_column"] = bus
    if config.audit_samples and len(sub):
        pick = np.sort(np.random.default_rng(0).choice(len(sub), min(config.audit_samples, len(sub)), replace=False))
        stats["audit"] = optimality_gaps(inp, labels, params, pick)
        stats["audit"].pop("gaps_pct")
    return sub, stats


def label_metrics(labeled: pd.DataFrame, stats: dict, config: LabelConfig, seconds: float, kind: str) -> dict:
    n = len(labeled)
    audit = stats.get("audit") or {}
    return {
        "optimality_gap_max_pct": audit.get("max_pct"),
        "optimality_checked": audit.get("checked", 0),
        "optimality_infeasible_disagreements": audit.get("infeasible_disagreements", 0),
        "samples": n,
        "infeasible": int((~labeled["label_feasible"]).sum()) if n else 0,
        "search_missed": int((labeled["label_reason"] == "search_missed").sum()) if n else 0,
        # labels whose optimum the thermal limit bound (searched under I <= min(I_rating, I_thermal)), and
        # those where no pair delivers T_req under the thermal limit (the rating-limited optimum kept, flagged)
        "thermal_bound": int((labeled["label_reason"] == "thermal_bound").sum()) if n else 0,
        "thermal_conflict": int((labeled["label_reason"] == "thermal_conflict").sum()) if n else 0,
        "grid_ddelta_deg": config.pitch_step_deg,
        "grid_domega_rpm": stats.get("domega_rpm", 0.0),
        "boundary_bracket_deg": stats.get("bracket_deg", 0.0),
        "table_mach_step": config.mach_step,
        "thrust_tol_frac": config.thrust_tol_frac,
        # throughput of the search itself (table built once per stage and the audit are timed apart)
        "labels_per_s": n / stats["label_seconds"] if n and stats.get("label_seconds") else 0.0,
        "label_seconds": stats.get("label_seconds", 0.0),
        "table_seconds": stats.get("table_seconds", 0.0),
        "table_source": stats.get("table_source"),     # "file" (label_table@<vehicle>) or why it was built here
        "seconds": seconds,
        "current_limit_states": ({s: int(c) for s, c in labeled["current_limit_state"].value_counts().items()}
                                 if n else {}),
        "kind": kind,
        "tilt_assumption": "tilt = 0 (no attitude stream)" if kind == "flight" else "n/a (load cell)",
    }
