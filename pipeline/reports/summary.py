"""Stage ``summary``: the headline figures DVC shows, and the by-altitude plot tables.

``dvc metrics show`` / ``diff`` and ``dvc exp show`` read ``reports/metrics/headline/<stage>.json``: a few
quality figures per stage (tens in all, no timings; timings are in ``reports/benchmarks.json``). The full
per-stage files ``reports/metrics/<stage>.json`` keep every contract key; they are plain outputs.

``dvc plots show`` / ``diff`` read ``reports/plots/*.csv``: one column per controller (wide), so that each
controller is its own line, with titles and axis labels declared in ``dvc.yaml``.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Callable

import pandas as pd

from .. import atomicio
from ..config import Paths
from ..tracking import altitude_table

ALTITUDE_PLOTS = {"ete_g_per_w": "by_altitude_ete", "thrust_loss_pct": "by_altitude_thrust_loss",
                  "motor_temp_peak_c": "by_altitude_motor_temp"}


def _get(d: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        if not isinstance(d, dict) or part not in d:
            return None
        d = d[part]
    return d


def _num(v: Any) -> Any:
    if isinstance(v, bool):
        return v
    if isinstance(v, (int, float)):
        return v if math.isfinite(v) else None
    return None


def _max(values) -> float | None:
    vals = [float(v) for v in values if isinstance(v, (int, float)) and math.isfinite(v)]
    return max(vals) if vals else None


def _calibration(m: dict) -> dict:
    rel = [abs(v.get("rel_error")) for v in (m.get("parameters") or {}).values()
           if isinstance(v, dict) and isinstance(v.get("rel_error"), (int, float))]
    out = {"parameters": len(m.get("parameters") or {}), "rel_error_max": _max(rel)}
    for k, v in sorted((m.get("residual_rms") or {}).items()):
        out[f"residual_rms.{k}"] = _num(v)
    return out


def _fusion(m: dict) -> dict:
    o = m.get("overall") or {}
    return {"rmse_fused_m": _num(o.get("rmse_fused_m")), "rmse_gps_m": _num(o.get("rmse_gps_m")),
            "rmse_baro_m": _num(o.get("rmse_baro_m")),
            "alignment_p99_ms_worst": _max((o.get("alignment_p99_ms") or {}).values())}


def _evaluate(m: dict) -> dict:
    out: dict[str, Any] = {"crashed_runs": _num(m.get("crashed_runs"))}
    t1 = _get(m, "scenarios.table1") or {}
    for ctrl in sorted(t1):
        for f in ("ete_g_per_w", "thrust_loss_pct"):
            out[f"table1.{ctrl}.{f}"] = _num((t1[ctrl] or {}).get(f))
    t3 = _get(m, "scenarios.table3") or {}
    for ctrl in sorted(t3):
        out[f"table3.{ctrl}.motor_temp_peak_c"] = _num((t3[ctrl] or {}).get("motor_temp_peak_c"))
    return out


#: stage -> dotted keys of its full metrics file (or a function of it); no timings
HEADLINE: dict[str, list[str] | Callable[[dict], dict]] = {
    "simulate": ["campaigns", "files", "messages", "samples_20hz_soc_window"],
    "fusion": _fusion,
    "calibration": _calibration,
    "labels": ["samples", "infeasible", "optimality_gap_max_pct"],
    "dataset": ["rows.train", "rows.val", "rows.test"],
    "train": ["test.omega_rmse_rpm", "test.pitch_rmse_deg", "test.current_limit_rmse_a",
              "test.thermal_violation_rate", "epochs_run", "params", "augment.augmented_rows"],
    "quantize": ["int8.omega_rmse_rpm", "int8.pitch_rmse_deg", "int8.current_limit_rmse_a",
                 "weight_bytes_int8", "flash_bytes", "ram_bytes", "c_vs_numpy_bit_identical"],
    "evaluate": _evaluate,
}


def headline(metrics_dir: Path) -> dict[str, dict[str, Any]]:
    """{stage: {key: value}} from the full ``reports/metrics/<stage>.json`` files that exist."""
    out = {}
    for stage, spec in HEADLINE.items():
        path = Path(metrics_dir) / f"{stage}.json"
        if not path.is_file():
            continue
        full = json.loads(path.read_text())
        if callable(spec):
            vals = spec(full)
        else:
            vals = {k: _num(_get(full, k)) for k in spec}
        out[stage] = {k: v for k, v in vals.items() if v is not None}
    return out


def wide(tidy: pd.DataFrame, x: str, y: str) -> pd.DataFrame:
    """``x`` and one column per controller (the values of ``y``), sorted by ``x``."""
    w = tidy.pivot_table(index=x, columns="controller", values=y, aggfunc="first", sort=True)
    w.columns = [str(c) for c in w.columns]
    return w.reset_index()


def plot_tables(root: Path) -> dict[str, pd.DataFrame]:
    ev = Paths(root).reports / "evaluation"
    out = {}
    by = Paths(root).metrics("evaluate")
    if by.is_file():
        tidy = altitude_table(json.loads(by.read_text()).get("by_altitude") or {})
        for f, name in ALTITUDE_PLOTS.items():
            if f in tidy.columns and len(tidy):
                out[name] = wide(tidy, "alt_m", f)
    for src, y, name in (("fig5ab_step.csv", "thrust_n", "step_thrust"),
                         ("fig5c_thermal.csv", "surface_meas_c", "thermal_surface_temp")):
        if (ev / src).is_file():
            d = pd.read_csv(ev / src)
            if {"controller", "t_s", y} <= set(d.columns):
                d = d.assign(t_s=d["t_s"].round(3))
                out[name] = wide(d, "t_s", y)
    return out


def run_stage(root: Path) -> dict[str, Any]:
    paths = Paths(root)
    heads = headline(paths.metrics_dir)
    for stage, vals in heads.items():
        atomicio.write_json(paths.metrics_dir / "headline" / f"{stage}.json", vals)
    tables = plot_tables(root)
    for name, df in tables.items():
        atomicio.write_text(paths.reports / "plots" / f"{name}.csv", df.to_csv(index=False, float_format="%.6g"))
    return {"headline": heads, "plots": sorted(tables)}
