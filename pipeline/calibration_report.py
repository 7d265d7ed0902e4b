"""Calibration report: the fitted plant against the simulator's truth (a reporting module, allowed to read it).

:mod:`pipeline.calibrate` never sees the truth; this module reads ``models/plant_calibrated.json`` and, where
the chamber campaigns are simulated, the true ``PlantParams`` through :mod:`pipeline.truth`, and writes
``reports/calibration.md`` (parameter, fitted, sigma, true, error, tolerance, pass) and
``reports/metrics/calibration.json`` (``parameters``: {name: {fitted, sigma, true, rel_error}},
``residual_rms``). Real campaigns have no truth: the table then shows fitted values and sigmas only.

Note on simulated campaigns: the chamber's PT1000 reads the housing surface (a fraction f of the winding's
rise, lagged), and the fit models that surface temperature, so the thermal parameters are compared with their
sensor-side equivalents (:func:`sensor_side`), not with the winding-node truth.
"""
from __future__ import annotations

import json
from pathlib import Path

from . import atomicio
from .calibrate import RECOVERY_TOLERANCE, within_tolerance
from .config import Paths, load_params


def _truth_plant(paths: Paths, campaigns: dict):
    from . import truth

    for cid, entry in sorted(campaigns.items()):
        if (entry or {}).get("kind") == "chamber" and cid in truth.campaigns_with_truth(paths.root):
            return truth.load_plant(cid, paths.root), cid
    return None, None


def sensor_side(true_plant, surface_fraction: float | None) -> dict[str, float]:
    """The thermal parameters the housing PT1000 can reveal, from the true winding-node ones.

    The simulator's sensor reads T_s = T_env + f (T_w - T_env) (lagged), with f = ``surface_fraction``. With
    y = T_s - T_env the one-node model C dT_w/dt = P - (T_w - T_env)/R becomes (C/f) dy/dt = P - y/(f R):
    a fit on the sensor recovers C/f and f R, not C and R. Those are the values to compare with.
    """
    if true_plant is None or not surface_fraction:
        return {}
    th, f = true_plant.thermal, float(surface_fraction)
    return {"thermal.c_th_j_per_k": th.c_th_j_per_k / f, "thermal.r_nat_k_per_w": th.r_nat_k_per_w * f,
            "thermal.r_forced_k_per_w": th.r_forced_k_per_w * f}


def _surface_fraction(params: dict) -> float | None:
    """The simulated PT1000's surface fraction (the simulator's sensor spec, with params overrides)."""
    from .sim.sensors import sensor_specs

    specs = sensor_specs((params.get("simulation") or {}).get("sensors"))
    return next((float(s.surface_fraction) for s in specs.values() if hasattr(s, "surface_fraction")), None)


def build_report(calibrated: dict, true_plant, truth_source: str | None,
                 surface_fraction: float | None = None) -> tuple[dict, str]:
    fit = calibrated["fit"]
    params, rows = {}, []
    apparent = sensor_side(true_plant, surface_fraction)
    for part, info in fit["parts"].items():
        for name, v in info["parameters"].items():
            key = f"{part}.{name}"
            plant_part = getattr(true_plant, part, None) if true_plant is not None else None
            true = getattr(plant_part, name, None) if plant_part is not None else None
            if key in apparent:        # compare with what the housing sensor can reveal (see sensor_side)
                true = apparent[key]
            entry = {"fitted": v["fitted"], "sigma": v["sigma"], "true": true, "rel_error": None}
            status, err_txt = "", ""
            if true is not None:
                entry["rel_error"] = abs(v["fitted"] / true - 1.0) if true else None
                err, ok = within_tolerance(key, v["fitted"], true)
                status = "pass" if ok else "FAIL"
                err_txt = f"{err:.3g}"
            params[key] = entry
            tol = RECOVERY_TOLERANCE.get(key)
            tol_txt = (f"±{tol[1]} (abs)" if isinstance(tol, tuple) else f"{tol:.0%}") if tol is not None else ""
            rows.append(f"| {key} | {v['fitted']:.5g} | {v['sigma']:.2g} | "
                        f"{'' if true is None else f'{true:.5g}'} | {err_txt} | {tol_txt} | {status} |")
    residual = {f"{p}.{k}": v for p, info in fit["parts"].items() for k, v in info["residual_rms"].items()
                if p != "sensor"}
    metrics = {"parameters": params, "residual_rms": residual, "truth_source": truth_source,
               "campaigns": fit.get("campaigns", [])}
    md = ["# Plant calibration", "",
          f"Chamber campaigns: {', '.join(fit.get('campaigns', []))}; {fit.get('steady_rows', 0)} steady rows "
          f"({fit.get('steady_rows_used', 0)} used), {fit.get('transient_sessions', 0)} thermal-transient sessions; "
          f"loss {fit.get('loss')}. Method: pipeline/calibrate.py docstring.", "",
          f"Truth: {truth_source or 'not available (real campaign)'}. Error: relative, or absolute (deg) for angles.",
          "", "| parameter | fitted | sigma | true | error | tolerance | pass |", "|---|---|---|---|---|---|---|",
          *rows, "", "## Residual RMS", "", "| channel | rms |", "|---|---|",
          *[f"| {k} | {v:.4g} |" for k, v in residual.items()], "", "## Fixed (not identifiable from chamber data)", ""]
    for part, info in fit["parts"].items():
        for k, v in info.get("fixed", {}).items():
            md.append(f"- {part}.{k}: {v}")
    md += ["", "The tolerances are those the parameter-recovery test holds on synthetic chamber data generated by "
           "the same one-node equations. On the simulator's campaigns the PT1000 measures the housing surface "
           "(lagged, a fraction f of the winding's rise above ambient), so the thermal fit recovers sensor-side "
           "values: C_th/f and f·R_th (`sensor_side` in pipeline/calibration_report.py derives them from the "
           f"true winding values with the simulator's f = {surface_fraction}); the 'true' column shows those. "
           "The motor's R20 absorbs the surface-to-winding temperature offset. The labels' 90 °C threshold is "
           "applied to that surface temperature, as in the paper (§5.3.3)."]
    return metrics, "\n".join(md) + "\n"


def run_stage(root: Path | None = None) -> dict:
    paths = Paths(root)
    params = load_params(paths.root / "params.yaml")
    calibrated = json.loads((paths.models / "plant_calibrated.json").read_text(encoding="utf-8"))
    true_plant, source = _truth_plant(paths, params.get("campaigns") or {})
    metrics, md = build_report(calibrated, true_plant, source, _surface_fraction(params) if true_plant else None)
    atomicio.write_json(paths.metrics("calibration"), metrics)
    atomicio.write_text(paths.reports / "calibration.md", md)
    return metrics


if __name__ == "__main__":
    run_stage()
