"""Calibration report: every vehicle's fit against its datasheet and, where simulated, the simulator's true unit
(a reporting module, allowed to read truth).

Per vehicle (issue 12): ``reports/metrics/calibration.json`` ``vehicles.<name>`` holds ``calibrated`` (false: no
chamber campaign names it, its labels use the datasheet), ``parameters.<part.field>`` -> ``datasheet``,
``fitted``, ``sigma``, ``true`` (simulated vehicles only), ``rel_error`` (fitted vs true, else null),
``datasheet_rel_error``; and ``label_error``: labels on the calibrated plant against the true plant's optimum
on a sample of the simulated campaigns' labels (``ete_pct_p50/p95``: ETE lost when the calibrated label's pitch is
flown on the true unit at the speed that gives the thrust, in % of the true optimum's ETE; ``omega_rpm_p50/p95``,
``pitch_deg_p50/p95``: |calibrated - true| of the labels). The top-level ``parameters``/``residual_rms`` are the
simulated (default) vehicle's, as before.

:mod:`pipeline.calibration.fit` never sees the truth; this module reads ``models/plant_calibrated.json`` and, where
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

import numpy as np
import pandas as pd

from .. import atomicio, truth
from ..calibration.fit import RECOVERY_TOLERANCE, within_tolerance, load_chamber, stand_model, stand_steady_rows
from ..config import Paths, load_params
from ..labels.problem import LabelConfig, LabelInputs
from ..labels.search import label_arrays
from ..labels.table import stage_table
from ..physics import plant as plant_mod
from ..physics.params import PlantParams
from ..sim.sensors import sensor_specs
from ..sim.true_plant import simulated_vehicle
from ..truth import campaigns_with_truth
from ..vehicles import calibrated_path, load_vehicle, registered, campaign_vehicle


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
    specs = sensor_specs((params.get("simulation") or {}).get("sensors"))
    return next((float(s.surface_fraction) for s in specs.values() if hasattr(s, "surface_fraction")), None)


def _datasheet_value(calibrated: dict, part: str, name: str):
    sheet = calibrated.get("datasheet") or {}
    return (sheet.get(part) or {}).get(name)


def build_report(calibrated: dict, true_plant, truth_source: str | None,
                 surface_fraction: float | None = None) -> tuple[dict, str]:
    fit = calibrated["fit"]
    params, rows = {}, []
    if not fit.get("calibrated", True):
        md = [f"Not calibrated: {fit.get('reason', 'no chamber campaign')}. Its labels use the datasheet values "
              f"of {calibrated.get('vehicle_file', 'its vehicle file')}.", ""]
        return {"calibrated": False, "reason": fit.get("reason"), "parameters": {}, "residual_rms": {},
                "truth_source": None, "campaigns": []}, "\n".join(md) + "\n"
    apparent = sensor_side(true_plant, surface_fraction)
    for part, info in fit["parts"].items():
        for name, v in info["parameters"].items():
            key = name if "." in name else f"{part}.{name}"        # the stand fit names its fields part.field
            ppart, pname = key.split(".", 1)
            plant_part = getattr(true_plant, ppart, None) if true_plant is not None else None
            true = getattr(plant_part, pname, None) if plant_part is not None else None
            if key in apparent:        # compare with what the housing sensor can reveal (see sensor_side)
                true = apparent[key]
            sheet = _datasheet_value(calibrated, ppart, pname)
            entry = {"datasheet": sheet, "fitted": v["fitted"], "sigma": v["sigma"], "true": true, "rel_error": None,
                     "datasheet_rel_error": (abs(sheet / true - 1.0) if (true and sheet is not None) else None)}
            status, err_txt = "", ""
            if true is not None:
                entry["rel_error"] = abs(v["fitted"] / true - 1.0) if true else None
            if true is not None and key in RECOVERY_TOLERANCE:
                err, ok = within_tolerance(key, v["fitted"], true)
                status = "pass" if ok else "FAIL"
                err_txt = f"{err:.3g}"
            params[key] = entry
            if true is not None and key not in RECOVERY_TOLERANCE:
                status, err_txt = "", f"{entry['rel_error']:.3g}" if entry["rel_error"] is not None else ""
            tol = RECOVERY_TOLERANCE.get(key)
            tol_txt = (f"±{tol[1]} (abs)" if isinstance(tol, tuple) else f"{tol:.0%}") if tol is not None else ""
            rows.append(f"| {key} | {'' if sheet is None else f'{sheet:.5g}'} | {v['fitted']:.5g} | {v['sigma']:.2g} | "
                        f"{'' if true is None else f'{true:.5g}'} | {err_txt} | {tol_txt} | {status} |")
    residual = {f"{p}.{k}": v for p, info in fit["parts"].items() for k, v in info["residual_rms"].items()
                if p != "sensor"}
    metrics = {"calibrated": True, "parameters": params, "residual_rms": residual, "truth_source": truth_source,
               "campaigns": fit.get("campaigns", []), "method": fit.get("method")}
    md = [f"Chamber campaigns: {', '.join(fit.get('campaigns', []))}; {fit.get('steady_rows', 0)} steady rows "
          f"({fit.get('steady_rows_used', 0)} used), {fit.get('transient_sessions', 0)} thermal-transient sessions; "
          f"loss {fit.get('loss')}. Method: pipeline/calibration/fit.py docstring.", "",
          f"Truth: {truth_source or 'not available (real campaign)'}. Error: relative, or absolute (deg) for angles.",
          "", "| parameter | datasheet | fitted | sigma | true | error | tolerance | pass |",
          "|---|---|---|---|---|---|---|---|",
          *rows, "", "## Residual RMS", "", "| channel | rms |", "|---|---|",
          *[f"| {k} | {v:.4g} |" for k, v in residual.items()], "", "## Fixed (not identifiable from chamber data)", ""]
    for part, info in fit["parts"].items():
        for k, v in info.get("fixed", {}).items():
            md.append(f"- {part}.{k}: {v}")
    md += ["", "The tolerances are those the parameter-recovery test holds on synthetic chamber data generated by "
           "the same one-node equations. On the simulator's campaigns the PT1000 measures the housing surface "
           "(lagged, a fraction f of the winding's rise above ambient), so the thermal fit recovers sensor-side "
           "values: C_th/f and f·R_th (`sensor_side` in pipeline/reports/calibration.py derives them from the "
           f"true winding values with the simulator's f = {surface_fraction}); the 'true' column shows those. "
           "The motor's R20 absorbs the surface-to-winding temperature offset. The labels' 90 °C threshold is "
           "applied to that surface temperature, as in the paper (§5.3.3)."]
    return metrics, "\n".join(md) + "\n"


LABEL_ERROR_SAMPLES = 400      # labels re-solved on the true plant (seeded sample of the simulated campaigns)


def label_error(paths: Paths, params: dict, vehicle: str, calibrated_plant, true_plant,
                n: int = LABEL_ERROR_SAMPLES) -> dict:
    """Labels on the calibrated plant vs the true plant's optimum, on a seeded sample of the simulated campaigns'
    labeled rows of ``vehicle`` (their inputs: required thrust, density, air and motor temperature, bus voltage).

    The calibrated label's pitch is flown on the true unit at the speed that delivers the required thrust; its ETE
    is compared with the true plant's own optimum at the same inputs (thermal caps as each label search sets them).
    """

    sim = set(campaigns_with_truth(paths.root))
    frames = []
    for cid in sorted(params.get("campaigns") or {}):
        path = paths.labeled(cid) / "labeled.parquet"
        if cid in sim and campaign_vehicle(params, cid) == vehicle and path.is_file():
            df = pd.read_parquet(path)
            if len(df):
                frames.append(df.assign(campaign=cid))
    if not frames:
        return {"samples": 0, "note": "no labeled simulated campaign of this vehicle"}
    df = pd.concat(frames, ignore_index=True)
    df = df[df["label_feasible"].astype(bool)].reset_index(drop=True)
    pick = np.sort(np.random.default_rng(int(params.get("seed", 0))).choice(len(df), min(n, len(df)), replace=False))
    df = df.iloc[pick].reset_index(drop=True)
    nan = pd.Series(np.nan, index=df.index)
    batt, esc_v = df.get("battery_voltage_v", nan).astype(float), df.get("voltage_v", nan).astype(float)
    bus = np.where(batt.notna(), batt, esc_v)
    inp = LabelInputs(df["thrust_req_n"].to_numpy(float), df["density_kgm3"].to_numpy(float),
                      df["amb_temp_c"].to_numpy(float), df["motor_temp_c"].to_numpy(float),
                      np.asarray(bus, float), df["omega_rpm"].to_numpy(float))
    config = LabelConfig.from_params(params.get("labels"))
    # the calibrated plant's rotor table is the label_table@<vehicle> stage's file (built here only when it is
    # missing or was built from other values: the same table either way); the true plant's is built here
    cal, _ = label_arrays(inp, calibrated_plant, config, stage_table(paths, vehicle, calibrated_plant, config)[0])
    tru, _ = label_arrays(inp, true_plant, config)
    ok = np.asarray(cal["label_feasible"], bool) & np.asarray(tru["label_feasible"], bool)
    pitch_cal = np.asarray(cal["pitch_opt_deg"], float)
    om = plant_mod.solve_omega_for_thrust(inp.thrust_req_n, pitch_cal, inp.density_kgm3, inp.temp_c, true_plant.rotor)
    op = plant_mod.steady_state(om, pitch_cal, inp.density_kgm3, inp.temp_c, inp.motor_temp_c, inp.bus_voltage_v,
                                true_plant)
    ete_true_opt = np.asarray(tru["ete_opt_g_per_w"], float)
    ok &= np.isfinite(op.ete_g_per_w) & np.isfinite(ete_true_opt) & (ete_true_opt > 0)
    loss = 100.0 * (ete_true_opt - np.asarray(op.ete_g_per_w, float)) / ete_true_opt
    d_om = np.abs(np.asarray(cal["omega_opt_rpm"], float) - np.asarray(tru["omega_opt_rpm"], float))
    d_pi = np.abs(pitch_cal - np.asarray(tru["pitch_opt_deg"], float))
    d_cal_ete = 100.0 * (np.asarray(cal["ete_opt_g_per_w"], float) - ete_true_opt) / ete_true_opt

    def pct(x, q):
        x = x[ok]
        return float(np.percentile(x, q)) if x.size else None

    return {"samples": int(ok.sum()), "sampled": int(len(df)), "campaigns": sorted(df["campaign"].unique().tolist()),
            "ete_pct_p50": pct(loss, 50), "ete_pct_p95": pct(loss, 95), "ete_pct_max": pct(loss, 100),
            "omega_rpm_p50": pct(d_om, 50), "omega_rpm_p95": pct(d_om, 95),
            "pitch_deg_p50": pct(d_pi, 50), "pitch_deg_p95": pct(d_pi, 95),
            "predicted_ete_bias_pct_p50": pct(d_cal_ete, 50),
            "definition": "ete_pct: 100 (ETE_true_opt - ETE_true(calibrated label's pitch, speed for T_req)) / "
                          "ETE_true_opt over feasible labels; omega/pitch: |calibrated label - true label|; "
                          "predicted_ete_bias_pct: (ETE the calibrated model promises - true optimum) / true optimum"}


def _truth_of_vehicle(paths: Paths, params: dict, vehicle: str, calibrated: dict):
    """The true plant of a simulated vehicle (from the truth of its chamber campaigns, else its flights)."""
    have = set(truth.campaigns_with_truth(paths.root))
    cids = [c for c in (calibrated["fit"].get("campaigns") or []) if c in have]
    cids += [c for c in sorted(params.get("campaigns") or {}) if c in have and campaign_vehicle(params, c) == vehicle]
    for cid in cids:
        return truth.load_plant(cid, paths.root), cid
    return None, None


def _unseen_deviations(paths: Paths, params: dict, vehicle: str, calibrated: dict, true_plant, metrics: dict) -> dict:
    sheet = PlantParams.from_dict(calibrated["datasheet"]) if calibrated.get("datasheet") else None
    if sheet is None:
        return {}
    fitted = set(metrics.get("parameters") or {})
    out = {}
    for part, values in sheet.to_dict().items():
        for name, d in values.items():
            key = f"{part}.{name}"
            t = getattr(getattr(true_plant, part), name)
            if key in fitted or not isinstance(d, (int, float)) or isinstance(d, bool) or not d or t == d:
                continue
            if part == "vehicle" and name == "mass_kg":
                continue                     # the simulated campaign's take-off mass, not a unit property
            out[key] = {"datasheet": float(d), "true": float(t), "rel": float(t / d - 1.0)}
    return out


def recovery_figure(paths: Paths, vehicle: str, metrics: dict) -> str | None:
    """Per fitted parameter: |datasheet - true| / true and |fitted - true| / true (log scale)."""
    import matplotlib  # lazy: matplotlib costs ~0.7 s to import; only drawing a figure needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib costs ~0.7 s to import; only drawing a figure needs it

    rows = [(k, v["datasheet_rel_error"], v["rel_error"]) for k, v in sorted((metrics.get("parameters") or {}).items())
            if v.get("rel_error") is not None and v.get("datasheet_rel_error") is not None]
    if not rows:
        return None
    names = [r[0] for r in rows]
    floor = 1e-5
    sheet = np.maximum([r[1] for r in rows], floor)
    fit = np.maximum([r[2] for r in rows], floor)
    y = np.arange(len(rows))
    fig, ax = plt.subplots(figsize=(8, 0.35 * len(rows) + 1.5))
    ax.barh(y + 0.2, sheet, 0.4, label="datasheet (start)")
    ax.barh(y - 0.2, fit, 0.4, label="fitted")
    ax.set_yticks(y, names, fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel(f"relative error against the true unit (floor {floor:g})")
    ax.set_title(f"{vehicle}: calibration error per parameter (thermal: sensor-side truth)", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    out = paths.figures / "calibration" / f"{vehicle}_recovery.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    atomicio.save_figure(out, fig)          # temp file + rename, world-readable, closes the figure
    return str(out.relative_to(paths.root))


def calibration_figure(paths: Paths, params: dict, vehicle: str, calibrated: dict) -> str | None:
    """Thrust and bus power of a torque-less stand's fit against its measured points (issue 12)."""

    fit = calibrated["fit"]
    if "stand" not in (fit.get("parts") or {}):
        return None
    v = load_vehicle(vehicle, params, paths.root)
    fill = {"pitch_deg": v.datasheet.rotor.pitch_min_deg} if v.fixed_pitch else {}
    rows = stand_steady_rows(load_chamber(paths, {c: params["campaigns"][c] for c in fit["campaigns"]}, fill))
    fitted, sheet = PlantParams.from_dict(calibrated["plant"]), v.datasheet
    grid = rows.iloc[[0] * 60].reset_index(drop=True).copy()
    grid["omega_rpm"] = np.linspace(rows["omega_rpm"].min() * 0.9, rows["omega_rpm"].max() * 1.05, 60)
    for c in ("voltage_v", "amb_temp_c", "pressure_pa", "rh_pct", "motor_temp_c", "pitch_deg"):
        grid[c] = float(rows[c].median())
    import matplotlib  # lazy: matplotlib costs ~0.7 s to import; only drawing a figure needs it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib costs ~0.7 s to import; only drawing a figure needs it

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    meas_p = rows["voltage_v"] * rows["esc_input_current_a"]
    for ax, meas, idx, ylabel in ((axes[0], rows["thrust_n"], 0, "thrust (N)"), (axes[1], meas_p, 1, "bus power (W)")):
        ax.scatter(rows["omega_rpm"], meas, s=14, c="k", label="measured (" + ", ".join(fit["campaigns"]) + ")")
        ax.plot(grid["omega_rpm"], stand_model(grid, fitted)[idx], label="fitted")
        ax.plot(grid["omega_rpm"], stand_model(grid, sheet)[idx], "--", label="datasheet (vehicle file)")
        ax.set_xlabel("rotor speed (rpm)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"{vehicle}: fitted thrust and bus power vs measured stand points "
                 f"(curves at the median bus voltage {grid['voltage_v'].iloc[0]:.2f} V)", fontsize=10)
    fig.tight_layout()
    out = paths.figures / "calibration" / f"{vehicle}_stand_fit.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    atomicio.save_figure(out, fig)          # temp file + rename, world-readable, closes the figure
    return str(out.relative_to(paths.root))


def run_stage(root: Path | None = None) -> dict:
    paths = Paths(root)
    params = load_params(paths.root / "params.yaml")
    sim_vehicle = simulated_vehicle(params)
    out: dict = {"vehicles": {}, "simulated_vehicle": sim_vehicle}
    md = ["# Plant calibration", "",
          "One section per vehicle (`params.yaml` `vehicles`): the fit from the chamber campaigns that name it, starting "
          "from and compared with its datasheet (`vehicles/<name>.yaml`); for the simulated vehicle also against the "
          "simulator's true unit (a production unit drawn from the file's `unit_to_unit` spread), with the label "
          "error the remaining model mismatch causes.", ""]
    (paths.figures / "calibration").mkdir(parents=True, exist_ok=True)
    for name in sorted(registered(params)):
        path = calibrated_path(name, paths.root)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: missing; run `dvc repro calibrate@{name}`")
        calibrated = json.loads(path.read_text(encoding="utf-8"))
        true_plant, source = _truth_of_vehicle(paths, params, name, calibrated)
        metrics, body = build_report(calibrated, true_plant, source,
                                     _surface_fraction(params) if true_plant else None)
        metrics["unchecked_fields"] = calibrated.get("unchecked_fields", [])
        md += [f"## Vehicle `{name}`", "", body.strip(), ""]
        skipped = calibrated["fit"].get("skipped_campaigns") or {}
        metrics["skipped_campaigns"] = skipped
        if skipped:
            md += ["Chamber campaigns of this vehicle left out of the fit: "
                   + "; ".join(f"`{c}`: {why}" for c, why in skipped.items()), ""]
        if metrics["unchecked_fields"]:
            md += [f"Unchecked datasheet fields (source still `CHECK`, copied by `haarn vehicle new`): "
                   f"{', '.join(metrics['unchecked_fields'])}.", ""]
        if true_plant is not None and metrics.get("calibrated"):
            err = label_error(paths, params, name, PlantParams.from_dict(calibrated["plant"]), true_plant)
            metrics["label_error"] = err
            if err.get("samples"):
                md += ["### Label error from the remaining model mismatch", "",
                       f"{err['samples']} feasible labels sampled from {', '.join(err['campaigns'])}, re-solved on the "
                       "true unit. Flying the calibrated label's pitch on the true unit (at the speed that delivers the "
                       f"required thrust) loses **{err['ete_pct_p50']:.2g} % ETE at the median, {err['ete_pct_p95']:.2g} "
                       f"% at p95** (max {err['ete_pct_max']:.2g} %) against the true optimum; the labels differ by "
                       f"{err['omega_rpm_p50']:.1f} / {err['omega_rpm_p95']:.1f} rpm and {err['pitch_deg_p50']:.2f} / "
                       f"{err['pitch_deg_p95']:.2f} deg (p50 / p95). The calibrated model promises an ETE "
                       f"{err['predicted_ete_bias_pct_p50']:+.2f} % off the true optimum (median). This is the "
                       "ceiling of any controller learned from these labels.", ""]
        if true_plant is not None:
            unseen = _unseen_deviations(paths, params, name, calibrated, true_plant, metrics)
            metrics["not_fitted_deviations"] = unseen
            if unseen:
                md += ["### What the fit cannot see", "",
                       "Fields of the true unit that differ from the datasheet but are not fitted (not identifiable "
                       "from these chamber data); their deviation stays in the calibrated plant and so in the labels. "
                       "A fitted parameter correlated with one of them absorbs it (e.g. R20 absorbs a K_v error).", "",
                       "| field | datasheet | true unit | deviation |", "|---|---|---|---|",
                       *[f"| {k} | {v['datasheet']:.5g} | {v['true']:.5g} | {v['rel']:+.2%} |" for k, v in unseen.items()],
                       ""]
            fig = recovery_figure(paths, name, metrics)
            if fig:
                md += [f"![{name}: datasheet and fitted error against the true unit]({Path(fig).relative_to('reports')})",
                       ""]
        fig = calibration_figure(paths, params, name, calibrated) if metrics.get("calibrated") else None
        if fig:
            metrics["figure"] = fig
            md += [f"![{name} stand fit]({Path(fig).relative_to('reports')})", ""]
        out["vehicles"][name] = metrics
    default = out["vehicles"].get(sim_vehicle) or {}
    for k in ("parameters", "residual_rms", "truth_source", "campaigns", "label_error"):   # the contract keys
        out[k] = default.get(k)
    out["label_error"] = out["label_error"] or {}
    atomicio.write_json(paths.metrics("calibration"), out)
    atomicio.write_text(paths.reports / "calibration.md", "\n".join(md) + "\n")
    return out
