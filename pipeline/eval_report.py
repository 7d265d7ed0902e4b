"""Outputs of the evaluate stage: reports/evaluation.md, reports/evaluation/*.csv, PNG figures, MLflow logging.

Every table puts the paper's hardware figures beside this simulation's, clearly labelled; HAARN's ETE is
stated as a share of the oracle's at each altitude.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from . import atomicio

PAPER = {
    "table1": {"pid": {"thrust_loss_pct": 15.0, "avg_speed_rpm": 4800, "avg_current_a": 12.5, "response_time_ms": 150},
               "lookup": {"thrust_loss_pct": 9.8, "avg_speed_rpm": 5100, "avg_current_a": 14.2, "response_time_ms": 100},
               "haarn_fp32": {"thrust_loss_pct": 2.5, "avg_speed_rpm": 5050, "avg_current_a": 13.0, "response_time_ms": 40}},
    "table2": {"pid": {"overshoot_pct": 18.0, "settling_time_s": 1.5, "rise_time_s": 0.6},
               "lookup": {"overshoot_pct": 10.0, "settling_time_s": 1.2, "rise_time_s": 0.5},
               "haarn_fp32": {"overshoot_pct": 3.5, "settling_time_s": 0.6, "rise_time_s": 0.3}},
    "table3": {"pid": {"motor_temp_peak_c": 98, "time_to_protection_min": 15.5, "temp_rise_rate_c_per_min": 5.9},
               "lookup": {"motor_temp_peak_c": 88, "time_to_protection_min": 25.0, "temp_rise_rate_c_per_min": 3.3},
               "haarn_fp32": {"motor_temp_peak_c": 81, "time_to_protection_min": 30.0, "temp_rise_rate_c_per_min": 2.5}},
    "table4": {"haarn_fp32": {"thrust_loss_pct": 2.4, "ete_g_per_w": 9.2, "response_time_ms": 38, "overshoot_pct": 3.4,
                              "motor_temp_peak_c": 80, "inference_ms_median": 35},
               "haarn_int8": {"thrust_loss_pct": 2.5, "ete_g_per_w": 9.1, "response_time_ms": 40, "overshoot_pct": 3.5,
                              "motor_temp_peak_c": 81, "inference_ms_median": 7}},
}
FIGURES = {
    "table1": ["thrust_loss_pct", "ff_thrust_deficit_pct", "avg_speed_rpm", "avg_current_a", "response_time_ms", "rpi_n",
               "ete_g_per_w", "pitch_deg"],
    "table2": ["overshoot_pct", "rise_time_s", "settling_time_s", "thrust_loss_pct", "ss_current_a"],
    "table3": ["motor_temp_peak_c", "time_to_protection_min", "temp_rise_rate_c_per_min", "protection_triggered"],
    "table4": ["thrust_loss_pct", "ete_g_per_w", "response_time_ms", "overshoot_pct", "motor_temp_peak_c",
               "inference_ms_median"],
}


def _fmt(x, nd=2):
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def table_frame(metrics: dict, table: str) -> pd.DataFrame:
    rows = []
    for ctrl, vals in metrics["scenarios"].get(table, {}).items():
        row = {"controller": ctrl}
        for f in FIGURES[table]:
            row[f] = vals.get(f, float("nan"))
            row[f"{f}_ci95"] = vals.get(f"{f}_ci95", float("nan"))
        rows.append(row)
    return pd.DataFrame(rows)


def markdown(metrics: dict, cfg: dict) -> str:
    L = ["# Closed-loop evaluation (paper §5: Tables 1–4, Fig. 4–6)", "",
         "**Read this first.** Columns marked *paper (hardware)* are the numbers printed in the paper (Sensors 2026, "
         "26, 389), measured on the authors' hardware. Columns marked *this simulation* are measured here, in closed "
         "loop on the project's physics-based plant, with sensor noise and gusts, "
         f"over {cfg['seeds']} seeds (mean ± 95 % CI half-width). They are not the same experiment.", "",
         "Definitions: see `pipeline/evaluate.py` (thrust loss = signed mean of (T_req − T)/T_req over the steady window; "
         "feed-forward deficit = the loss of the controller's open-loop command before any feedback; response time = "
         "time from engagement until thrust stays within ±5 % of T_req; ETE = Σ thrust (gf) / Σ bus power (W)).", ""]
    for table, title in (("table1", "Table 1 — steady hover, 4000 m, 10 °C"),
                         ("table2", "Table 2 / Fig. 4, 5a, 5b — step from hover to 80 % of maximum thrust, 4000 m (load-cell rig)"),
                         ("table3", "Table 3 / Fig. 5c — max-load hover, 4500 m, 5 °C, 90 °C threshold"),
                         ("table4", "Table 4 — FP32 vs INT8")):
        vals = metrics["scenarios"].get(table, {})
        if not vals:
            continue
        figs = FIGURES[table]
        L += [f"## {title}", "", "| controller | " + " | ".join(f"{f} (this simulation)" for f in figs) + " | paper (hardware) |",
              "|---|" + "---|" * (len(figs) + 1)]
        for ctrl, v in vals.items():
            paper = PAPER.get(table, {}).get(ctrl)
            ptxt = ", ".join(f"{k} {val}" for k, val in paper.items()) if paper else "—"
            L.append(f"| {ctrl} | " + " | ".join(f"{_fmt(v.get(f))} ± {_fmt(v.get(f + '_ci95'))}" for f in figs)
                     + f" | {ptxt} |")
        L.append("")
    by = metrics.get("by_altitude", {})
    if by:
        alts = sorted({a for c in by.values() for a in c}, key=float)
        L += ["## Fig. 6 — by altitude (max-load hover at ISA temperature)", "",
              "| controller | figure | " + " | ".join(f"{a} m" for a in alts) + " |", "|---|---|" + "---|" * len(alts)]
        for ctrl, per in by.items():
            for f in ("ete_g_per_w", "thrust_loss_pct", "motor_temp_peak_c"):
                L.append(f"| {ctrl} | {f} | " + " | ".join(_fmt(per.get(a, {}).get(f)) for a in alts) + " |")
        if "oracle" in by:
            L += ["", "HAARN's ETE as a share of the oracle's (this simulation):", ""]
            for ctrl in ("haarn_fp32", "haarn_int8", "pid", "lookup", "autopilot"):
                if ctrl in by:
                    shares = [100 * by[ctrl][a]["ete_g_per_w"] / by["oracle"][a]["ete_g_per_w"] for a in alts
                              if a in by[ctrl] and a in by["oracle"]]
                    L.append(f"- {ctrl}: " + ", ".join(f"{a} m {s:.1f} %" for a, s in zip(alts, shares)))
        L.append("")
    if metrics.get("guard_fallbacks"):
        L += ["## Faults — guard behaviour", "", "| fault | fallbacks (trips) | runs | crashed | reasons | max |ΔH| (m) |",
              "|---|---|---|---|---|---|"]
        for k, n in metrics["guard_fallbacks"].items():
            o = metrics.get("fault_outcomes", {}).get(k, {})
            L.append(f"| {k} | {n} | {o.get('runs')} | {o.get('crashed')} | {o.get('fallback_reasons')} | "
                     f"{_fmt(o.get('max_alt_error_m'), 1)} |")
        L.append("")
    L += ["## Where this simulation disagrees with the paper", ""]
    L += honest_notes(metrics)
    L += ["", f"Crashed runs: {metrics.get('crashed_runs', 0)}. Wall time: {_fmt(metrics.get('wall_s'), 1)} s.", ""]
    return "\n".join(L)


def honest_notes(metrics: dict) -> list[str]:
    out = []
    t1 = metrics["scenarios"].get("table1", {})
    if "pid" in t1:
        out.append(f"- Steady hover thrust loss: with an altitude-hold loop that has integral action, every controller "
                   f"delivers the weight in steady state (PID {_fmt(t1['pid']['thrust_loss_pct'])} %, paper 15.0 %). The paper's "
                   f"loss only appears as the open-loop feed-forward deficit here (PID {_fmt(t1['pid']['ff_thrust_deficit_pct'])} %, "
                   f"lookup {_fmt(t1.get('lookup', {}).get('ff_thrust_deficit_pct'))} %), which the integrator makes up.")
    by = metrics.get("by_altitude", {})
    if "oracle" in by and "pid" in by and "4000" in by["oracle"]:
        o, p = by["oracle"]["4000"]["ete_g_per_w"], by["pid"]["4000"]["ete_g_per_w"]
        out.append(f"- ETE headroom at 4000 m: the oracle (true plant, exhaustive pitch search) beats the fixed-pitch PID by "
                   f"{_fmt(100 * (o / p - 1))} % — the paper claims +15.2 % for HAARN over PID. The room to gain ETE by "
                   f"pitch is this small in this plant; fixed-pitch controllers share the same steady ETE.")
    out.append("- Step-response overshoot and settling come from the shared sea-level speed loop; no gain was tuned per "
               "controller, none to favour HAARN.")
    return out


def write_outputs(metrics: dict, specs: dict, results: dict, cfg: dict, root: Path, mlflow_log: bool = True) -> None:
    from .physics.params import G0_MPS2

    out_dir = root / "reports" / "evaluation"
    fig_dir = root / "reports" / "figures" / "evaluation"
    tables = {t: table_frame(metrics, t) for t in FIGURES if metrics["scenarios"].get(t)}
    for t, df in tables.items():
        atomicio.write_text(out_dir / f"{t}.csv", df.to_csv(index=False))
    by_rows = [{"controller": c, "alt_m": float(a), **{k: v for k, v in vals.items()}}
               for c, per in metrics.get("by_altitude", {}).items() for a, vals in per.items()]
    fig6 = pd.DataFrame(by_rows).sort_values(["controller", "alt_m"], kind="stable") if by_rows else pd.DataFrame(
        columns=["controller", "alt_m", "ete_g_per_w"])
    atomicio.write_text(out_dir / "fig6_by_altitude.csv", fig6.to_csv(index=False))
    series = {}
    for t, cols in (("table2", ["t_s", "thrust_n", "thrust_req_n", "current_a", "omega_rpm"]),
                    ("table3", ["t_s", "surface_meas_c", "motor_temp_c"])):
        rs = [r for r in results.get(t, []) if r.seed == min(x.seed for x in results[t])] if results.get(t) else []
        if rs:
            df = pd.concat([r.ticks[cols].assign(controller=r.controller) for r in rs], ignore_index=True)
            series[t] = df
            atomicio.write_text(out_dir / f"{'fig5ab_step' if t == 'table2' else 'fig5c_thermal'}.csv", df.to_csv(index=False))
    figures = _figures(series, fig6, fig_dir)
    atomicio.write_text(root / "reports" / "evaluation.md", markdown(metrics, cfg))
    if mlflow_log:
        log_mlflow(metrics, tables, fig6, figures, root)


def _figures(series: dict, fig6: pd.DataFrame, fig_dir: Path) -> list[Path]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    if "table2" in series:
        fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
        for c, d in series["table2"].groupby("controller", sort=False):
            ax[0].plot(d.t_s, d.thrust_n, label=c)
            ax[1].plot(d.t_s, d.current_a, label=c)
            ax[2].plot(d.t_s, d.omega_rpm, label=c)
        ax[0].plot(d.t_s, d.thrust_req_n, "k--", label="demand")
        ax[0].set_ylabel("thrust (N)"); ax[1].set_ylabel("motor current (A)"); ax[2].set_ylabel("speed (rpm)")
        ax[2].set_xlabel("t (s)"); ax[0].legend(fontsize=7)
        ax[0].set_title("Fig. 4/5a (this simulation): 80 % step at 4000 m")
        paths.append(atomicio.save_figure(fig_dir / "fig5a_step.png", fig))
    if "table3" in series:
        fig, ax = plt.subplots(figsize=(7, 4))
        for c, d in series["table3"].groupby("controller", sort=False):
            ax.plot(d.t_s / 60, d.surface_meas_c, label=c)
        ax.axhline(90, color="r", ls="--", label="threshold")
        ax.set_xlabel("t (min)"); ax.set_ylabel("PT1000 (°C)"); ax.legend(fontsize=7)
        ax.set_title("Fig. 5c (this simulation): max-load hover, 4500 m, 5 °C")
        paths.append(atomicio.save_figure(fig_dir / "fig5c_thermal.png", fig))
    if len(fig6):
        fig, ax = plt.subplots(1, 3, figsize=(13, 4))
        for c, d in fig6.groupby("controller", sort=False):
            for a, f in zip(ax, ("ete_g_per_w", "thrust_loss_pct", "motor_temp_peak_c")):
                a.plot(d.alt_m, d[f], marker="o", label=c)
                a.set_title(f); a.set_xlabel("altitude (m)")
        ax[0].legend(fontsize=7)
        paths.append(atomicio.save_figure(fig_dir / "fig6_by_altitude.png", fig))
    return paths


def log_mlflow(metrics: dict, tables: dict, fig6: pd.DataFrame, figures: list[Path], root: Path) -> str | None:
    """Log tables, figures and per-altitude scalars onto the model's run (models/haarn_run.json)."""
    run_file = root / "models" / "haarn_run.json"
    if not run_file.is_file():
        print(f"evaluate: {run_file} missing — MLflow logging skipped")
        return None
    run_id = json.loads(run_file.read_text()).get("run_id")
    from .tracking import setup
    mlflow = setup(root)
    with mlflow.start_run(run_id=run_id):
        for t, df in tables.items():
            mlflow.log_table(df, artifact_file=f"evaluation/{t}.json")
        if len(fig6):
            mlflow.log_table(fig6, artifact_file="evaluation/fig6_by_altitude.json")
        for p in figures:
            mlflow.log_artifact(str(p), artifact_path="evaluation/figures")
        scalars = {}
        for ctrl, per in metrics.get("by_altitude", {}).items():
            for alt, vals in per.items():
                for f in ("ete_g_per_w", "thrust_loss_pct", "motor_temp_peak_c"):
                    v = vals.get(f)
                    if v is not None and math.isfinite(v):
                        scalars[f"{ctrl}.{f}_{alt}m"] = float(v)
        mlflow.log_metrics(scalars)
    return run_id
