"""Outputs of the evaluate stage: reports/evaluation.md, reports/evaluation/*.csv, PNG figures, MLflow logging.

Every table puts the paper's hardware figures (pipeline/paper_figures.yaml) beside this simulation's, clearly
labelled; HAARN's ETE is stated as a share of the per-step bound (pipeline.closedloop.bound) at each altitude.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from .. import atomicio, paper
from ..config import Paths
from ..paper import num
from ..reports.plotting import FIGURE_LABELS, series_style

PAPER = paper.FIGURES["tables"]     # the paper's Tables 1-4 (pipeline/paper_figures.yaml)
FIGURES = {
    "table1": ["thrust_loss_pct", "ff_thrust_deficit_pct", "avg_speed_rpm", "avg_current_a", "response_time_ms", "rpi_n",
               "ete_g_per_w", "ete_share_of_bound_pct", "pitch_deg", "climb_rate_mps", "omega_sp_std_rpm"],
    "table2": ["overshoot_pct", "rise_time_s", "settling_time_s", "thrust_loss_pct", "ss_current_a"],
    "table3": ["motor_temp_peak_c", "time_to_protection_min", "temp_rise_rate_c_per_min", "protection_triggered", "climb_rate_mps"],
    "table4": ["thrust_loss_pct", "ete_g_per_w", "ete_share_of_bound_pct", "response_time_ms", "overshoot_pct",
               "motor_temp_peak_c", "inference_ms_median"],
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


def _haarn_head_text(cfg: dict) -> str:
    """How `haarn`'s outputs become the actuation, in the words of the configuration used."""
    src = cfg.get("haarn_omega_source", "network")
    lim = cfg.get("haarn_current_limit", "sustained")
    cap = cfg.get("haarn_demand_cap", "max_thrust")
    speed = ("The network chooses the collective δ and the current limit; the speed set-point is the speed at which "
             "the CALIBRATED rotor delivers the demand at that collective in the sensed air, capped at the tip-Mach "
             "limit (a physics-guided head: the rotor map is part of the controller)" if src == "rotor_map" else
             "Its ω output is the speed set-point")
    limit = ("the learned I_limit is a sustained (thermal) limit, checked against the steady current the commanded "
             "point needs (a conflict event when it is below), while the ESC clamp stays at the static limit as for "
             "every baseline" if lim == "sustained" else "I_lim = max(I_limit, 1.1·I_need) is the ESC clamp")
    demand = {"capacity": "; above the calibrated plant's capacity in the sensed air the network is asked for that "
                          "capacity and its collective is flown (counted: demand above capacity)",
              "max_thrust": "; above the calibrated plant's capacity in the sensed air the set-point is that plant's "
                            "max-thrust point (the capacity rule of every variable-pitch controller, "
                            "pipeline/control/capacity.py; counted: demand above capacity)"}.get(cap, "")
    th = cfg.get("haarn_thermal") or {}
    thermal = ("" if th.get("trigger", "temperature") == "off" else
               f"; within {_fmt(float(th.get('margin_c', 10.0)), 1)} °C of the protection threshold on the PT1000 "
               "reading the collective is the calibrated plant's least-motor-loss one for the demand in the sensed air "
               "(the thermal rule, pipeline/control/thermal.py; counted: ticks on the thermal rule)")
    return f"{speed}; {limit}{demand}{thermal}."


def ete_share_of_bound(metrics: dict, controller: str = "haarn_fp32") -> dict[str, float]:
    """100 · ETE_controller / ETE_bound at each altitude of the sweep: each run against its own per-tick static
    bound (pipeline.closedloop.bound), averaged over seeds (NaN where missing)."""
    by = metrics.get("by_altitude", {}).get(controller, {})
    return {a: float(v.get("ete_share_of_bound_pct", float("nan")) if v.get("ete_share_of_bound_pct") is not None
                     else float("nan")) for a, v in sorted(by.items(), key=lambda kv: float(kv[0]))}


def ete_share_of_oracle(metrics: dict, controller: str) -> dict[str, float]:
    """100 · ETE_controller / ETE_oracle at each altitude of the sweep (seed means of ``by_altitude``; NaN where
    either is missing): the bound is per run, so a controller can sit near 100 % of its own bound and still fly a
    costlier trajectory than the oracle's."""
    by = metrics.get("by_altitude", {})
    c, o = by.get(controller, {}), by.get("oracle", {})
    out = {}
    for a in sorted(c, key=float):
        x, y = c[a].get("ete_g_per_w"), (o.get(a) or {}).get("ete_g_per_w")
        out[a] = 100.0 * x / y if _finite(x) and _finite(y) and y else float("nan")
    return out


DEFINITIONS = [
    "**T** = true total thrust of the six rotors (plant truth, mean over the 10 ms plant steps of each 50 ms tick); "
    "**T_req** = the thrust the mission needs: m·g in hover (50 kg MTOW), the demand profile on the rig; "
    "**P** = electrical power at the battery bus (V·I, ESC and motor losses included).",
    "**thrust loss rate (closed loop)** `thrust_loss_pct` = 100 · mean((T_req − T)/T_req) over the steady window "
    "(Table 1: t ≥ {t1_from} s of {t1_dur} s; Fig. 6 sweep: t ≥ {sw_from} s, full-rate ticks only; Table 2: the last "
    "second). Signed: negative = more thrust than required.",
    "**feed-forward deficit (open loop)** `ff_thrust_deficit_pct` = 100 · (T_req − T_ff)/T_req, T_ff = the true "
    "plant's steady thrust at the controller's own open-loop command for T_req at the scenario's air, before any "
    "feedback. This is the quantity closest to the paper's 'thrust loss': what the altitude loop's integrator must make up.",
    "**average speed / current** = mean rotor speed (rpm) / mean motor phase current (A) over the steady window (truth).",
    "**bound** `ete_bound_g_per_w` = Σ(T/g·1000) / Σ (P* + P_tr), with P* at each 10 ms plant step the least static "
    "bus power that delivers the thrust actually delivered at that step's true air, inflow, per-rotor motor "
    "temperature and bus voltage (static optimum over the collective, the flown point always a candidate) and P_tr "
    "the step's transient bus power (power drawn − static power of the same rotor state: the rotor's acceleration; "
    "`pipeline/closedloop/bound.py`); `ete_share_of_bound_pct` = 100 · ETE / ETE_bound per run, ≤ 100 by "
    "construction for every run, steady or not. Every share in this report is of the bound. "
    "The `oracle` row is an *in-loop* controller whose set-point search is truth-fed (true air, plant, motor "
    "temperature; its altitude hold is fed the EKF like every controller's), not a bound: it flies its own trajectory.",
    "**ω_sp spread** `omega_sp_std_rpm` = standard deviation of the speed set-point over the steady window (a limit "
    "cycle shows here).",
    "**response time** `response_time_ms` = time from engagement (t = 0, every controller starting from the SAME "
    "neutral trim: the sea-level PID's command ω_SL(T_req) at the fixed pitch, steady on the true plant) until T "
    "stays within ±5 % of T_req to the end of the run.",
    "**RPI** `rpi_n` = RMSE of T_req − T (N) over the steady window.",
    "**ETE** `ete_g_per_w` = Σ(T/g·1000) / Σ P over the steady window: grams-force of thrust per watt at the bus.",
    "**step response** (Table 2, load-cell rig, v_z = 0): y = (T − T_0)/(T_ss − T_0), T_0 = mean of the 0.5 s before "
    "the step, T_ss = mean of the last second; overshoot = 100·(max y − 1) %; rise time = t(y ≥ 0.9) − t(y ≥ 0.1); "
    "settling time = from the step to the last exit from |y − 1| ≤ 2 %.",
    "**thermal** (Table 3 and Fig. 6): `motor_temp_peak_c` = peak PT1000 reading on the motor housing (what the "
    "flight computer sees; `winding_temp_peak_c` is the winding truth); time to protection = first reading ≥ "
    "threshold (censored at the duration when never reached); rise rate = (peak − T_env)/t_end in °C/min.",
    "**95 % CI** = Student-t half-width t_0.975,n−1 · s/√n over the n = {seeds} seeds (sensor noise, clocks, gusts); "
    "every controller meets the same seeds (common random numbers).",
]


def _sim_paper_table(vals: dict, figs: list[str], paper: dict) -> list[str]:
    head = "| controller | " + " | ".join(f"{f} — sim | paper" for f in figs) + " |"
    L = [head, "|---|" + "---|---|" * len(figs)]
    for ctrl, v in vals.items():
        p = paper.get(ctrl, {})
        cells = []
        for f in figs:
            cells.append(f"{_fmt(v.get(f))} ± {_fmt(v.get(f + '_ci95'))}")
            cells.append(str(p[f]) if f in p else "—")
        L.append(f"| {ctrl} | " + " | ".join(cells) + " |")
    return L


def _md_intro(cfg: dict) -> list[str]:
    """Title, the read-this-first paragraph, the definitions and the controllers."""
    t1, sw, t3 = cfg["table1"], cfg["sweep"], cfg["table3"]
    L = ["# Closed-loop evaluation (paper §5: Tables 1–4, Fig. 4–6)", "",
         "**Read this first.** Columns marked *paper* are the numbers printed in the paper (Sensors 2026, 26, 389), "
         "measured on the authors' hardware. Columns marked *sim* are measured here, in closed loop on the project's "
         "physics-based plant (true plant = one production unit of the vehicle file, `pipeline/sim/true_plant.py`; the controllers' maps use "
         "the *calibrated* plant `models/vehicles/<vehicle>.json`), at 20 Hz on sensor readings with noise, clock jitter, latency and gusts "
         "passed through the online EKF — never truth, except for the oracle's set-point search (every controller's "
         "altitude hold, the oracle's included, is fed the EKF). "
         f"{cfg['seeds']} seeds, mean ± 95 % CI half-width. **They are not the same experiment**; the paper's figures "
         "are shown for orientation only.", "",
         "## Definitions", ""]
    L += ["- " + d.format(t1_from=t1["steady_from_s"], t1_dur=t1["duration_s"], sw_from=sw["steady_from_s"],
                          seeds=cfg["seeds"]) for d in DEFINITIONS]
    L += ["", "Controllers: `pid` sea-level map ω_SL(T_dem), fixed pitch, static current limit "
          f"{cfg['static_current_limit_a']:.0f} A; `lookup` ω_SL · sqrt(ρ0/ρ_ISA(H)) from a 1-D table at "
          f"{cfg['lookup_altitudes_m']} m, interpolated; `autopilot` ArduPilot's gain 1/clamp(ρ_baro/ρ0, 0.5, 1.25) "
          "(lift_max = 1, see `pipeline/control/autopilot.py`); `haarn_fp32` / `haarn_int8` the default learned "
          "controller `haarn` (inputs: thrust demand, pressure, ambient temperature, humidity, motor temperature). "
          + _haarn_head_text(cfg) + " INT8 through the integer reference; `haarn_paper` "
          "the paper's 7 inputs (with the ESC input current and speed) as feed-forward over the PID (§3.5); both "
          "guarded on the training support; `oracle` an in-loop exhaustive pitch search on the TRUE plant. "
          "All share the same altitude-hold and speed loops with sea-level gains; no gain is tuned per controller.", ""]
    return L


def _md_tables(metrics: dict, cfg: dict) -> list[str]:
    """Tables 1-4, sim next to paper."""
    t1, t2, t3 = cfg["table1"], cfg["table2"], cfg["table3"]
    L: list[str] = []
    titles = (("table1", f"Table 1 — steady hover, {t1['alt_m']:.0f} m, {t1['temp_c']:.0f} °C, {t1['duration_s']:.0f} s"),
              ("table2", f"Table 2 / Fig. 4, 5a, 5b — step from hover to {t2['step_fraction'] * 100:.0f} % of maximum "
                         f"thrust, {t2['alt_m']:.0f} m (load-cell rig)"),
              ("table3", f"Table 3 / Fig. 5c — maximum-load hover, {t3['alt_m']:.0f} m, {t3['temp_c']:.0f} °C, "
                         f"{t3['duration_s'] / 60:.0f} min, {t3['threshold_c']:.0f} °C threshold"),
              ("table4", "Table 4 — FP32 vs INT8 (Table 1–3 figures of the two models; inference = median wall ms per vehicle "
                         "and tick on this CPU — see the INT8 vs FP32 note for how each was timed)"))
    for table, title in titles:
        vals = metrics["scenarios"].get(table, {})
        if vals:
            L += [f"## {title}", ""] + _sim_paper_table(vals, FIGURES[table], PAPER.get(table, {})) + [""]
            keyed = [c for c in PAPER.get(table, {}) if c.startswith("haarn")]
            if keyed:
                L += [f"The paper's HAARN figures sit beside {', '.join(f'`{c}`' for c in keyed)}: "
                      + ("the paper's 7-input network as printed, our `haarn_paper`; `haarn_fp32`/`haarn_int8` are "
                         "this project's 5-input redesign, with no paper figure." if keyed == ["haarn_paper"] else
                         "the paper's FP32/INT8 pair is of its 7-input network; ours are of the 5-input `haarn` "
                         "redesign (no INT8 of haarn_paper is built), so these paper columns are not like with like."), ""]
    if "table2" in metrics["scenarios"]:
        L += [f"Maximum thrust per rotor at 4000 m, 10 °C (true plant, static current limit): "
              f"{_fmt(metrics.get('t_max_per_rotor_n_table2'), 1)} N; the step goes to 80 % of it. "
              "Figure: `reports/figures/evaluation/fig5a_step.png` (thrust, current, speed; first seed).", ""]
    return L


def _md_by_altitude(metrics: dict, cfg: dict) -> list[str]:
    """Fig. 6: the sweep by altitude, the share of the bound, the climb rates, the guard's share."""
    sw = cfg["sweep"]
    L: list[str] = []
    by = metrics.get("by_altitude", {})
    if by:
        alts = sorted({a for c in by.values() for a in c}, key=float)
        L += [f"## Fig. 6 — by altitude (maximum-load hover, {sw['duration_s'] / 60:.0f} min, ISA temperature at each altitude)", "",
              f"Each altitude is hovered at MTOW for {sw['duration_s']:.0f} s at the ISA temperature of that altitude "
              "(4500 m: −14.3 °C), not at Table 3's 5 °C: the `\"4500\"` entry of `by_altitude` is therefore colder air "
              "than Table 3 and its motor temperatures are lower. Figure: `reports/figures/evaluation/fig6_by_altitude.png`.", "",
              "| controller | figure | " + " | ".join(f"{a} m" for a in alts) + " |", "|---|---|" + "---|" * len(alts)]
        for ctrl, per in by.items():
            for f in SCALAR_FIGURES:
                L.append(f"| {ctrl} | {f} | " + " | ".join(
                    f"{_fmt(per.get(a, {}).get(f))} ± {_fmt(per.get(a, {}).get(f + '_ci95'))}" for a in alts) + " |")
        if any("ete_share_of_bound_pct" in v for per in by.values() for v in per.values()):
            L += ["", "**ETE as a share of the bound** (100 · ETE / ETE_bound, each run against its own per-tick static "
                  "bound; ≤ 100 by construction):", "",
                  "| controller | " + " | ".join(f"{a} m" for a in alts) + " |", "|---|" + "---|" * len(alts)]
            for ctrl in by:
                sh = ete_share_of_bound(metrics, ctrl)
                L.append(f"| {ctrl} | " + " | ".join(
                    f"{_fmt(sh.get(a), 2)} %{' †' if _descends(by, ctrl, a) else ''}" for a in alts) + " |")
            if "oracle" in by:
                L += ["", "**ETE as a share of the oracle's** (100 · ETE / ETE_oracle, seed means at each altitude; the "
                      "bound above is each run's own, so a share of the bound near 100 % does not say the trajectory "
                      "was as cheap as the oracle's):", "",
                      "| controller | " + " | ".join(f"{a} m" for a in alts) + " |", "|---|" + "---|" * len(alts)]
                for ctrl in by:
                    so = ete_share_of_oracle(metrics, ctrl)
                    L.append(f"| {ctrl} | " + " | ".join(f"{_fmt(so.get(a), 2)} %" for a in alts) + " |")
            L += ["", f"† the vehicle does not hold altitude there (mean climb rate below −{SINK_MPS} m/s over the window): "
                  "a descending rotor gains from the descent inflow, so its ETE is not a hover figure and a share above "
                  "100 % is that artefact, not efficiency. Climb rates (m/s; over the continuous hold before the "
                  "first leap, `sweep.steady_from_s` to `sweep.leap.settle_s`; the 1-s bursts after the leaps are "
                  "`climb_rate_bursts_mps` in evaluate.json):", "",
                  "| controller | " + " | ".join(f"{a} m" for a in alts) + " |", "|---|" + "---|" * len(alts)]
            for ctrl, per in by.items():
                L.append(f"| {ctrl} | " + " | ".join(_fmt(per.get(a, {}).get("climb_rate_mps")) for a in alts) + " |")
            for ctrl in ("haarn_paper", "haarn_fp32", "haarn_int8"):
                if ctrl in by:
                    L.append("")
                    L.append(f"Share of ticks on which the guard let {ctrl} act: " + ", ".join(
                        f"{a} m {_fmt(100 * by[ctrl][a].get('haarn_active_share', float('nan')), 0)} %" for a in alts) + ".")
        L.append("")
    return L


def _md_section_table(title: str, intro: list[str], header: list[str], rows: list[list]) -> list[str]:
    """A markdown section: ``## title``, a blank line, the ``intro`` lines, the table (cells as str()), a blank line."""
    return ([f"## {title}", "", *intro, "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
            + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows] + [""])


def _md_guard_and_bound(metrics: dict) -> list[str]:
    """The guard in the nominal scenarios and the bound check."""
    L: list[str] = []
    gn = metrics.get("guard_nominal", {})
    if gn:
        L += _md_section_table(
            "Guard in the nominal scenarios (no injected fault)", [],
            ["model", "scenario", "runs", "trips by reason", "ticks in pure PID (share)",
             "I_limit/thrust conflicts (ticks)", "ticks with the demand above capacity", "ticks on the thermal rule"],
            [[ctrl, table, d["runs"], d["trips"] or "—", f"{d['pid_ticks']} "
              f"({_fmt(100 * d.get('pid_tick_share', float('nan')), 1)} %)",
              f"{d.get('conflicts', 0)} ({d.get('conflict_ticks', 0)})", d.get("demand_saturated_ticks", 0),
              d.get("thermal_steer_ticks", 0)]
             for ctrl, per in gn.items() for table, d in per.items()])
    bc = metrics.get("bound_check")
    if bc:
        L += ["## The bound by construction", "",
              f"{bc['runs']} runs of Table 1 and the sweep, each against its own per-tick static bound: highest share "
              f"{_fmt(bc['max_share_pct'], 4)} % ({bc['max_share_run']}), runs above 100 %: {bc['runs_above_bound']}, "
              f"runs without a bound: {bc['runs_without_bound']}.", ""]
    return L


def _md_diagnostics(metrics: dict, cfg: dict | None = None) -> list[str]:
    """Loop gain of the learned controllers; the envelope."""
    L: list[str] = []
    dg = metrics.get("haarn_diagnostics") or {}
    if dg:
        t1v = metrics["scenarios"].get("table1", {})
        L += _md_section_table(
            "Loop gain of the learned controllers (Table 1 hover point, 4000 m)",
            ["G = Δω_sp/Δω along the fixed-pitch steady states of the calibrated plant (the ESC telemetry a speed "
             "change produces fed back to the model): the network reads the thrust it is producing and answers the "
             "speed that produces it; G < 1 contracts, G > 1 is a statically unstable set-point loop through the plant.",
             ""],
            ["controller", "mode", "inputs", "G", "∂ω_opt/∂ω", "∂ω_opt/∂I (rpm/A)", "ω_sp spread, Table 1 (rpm)"],
            [[c, d.get("mode"), ", ".join(d.get("inputs", [])), _fmt(d.get("static_loop_gain"), 3),
              _fmt(d.get("domega_opt_domega"), 3), _fmt(d.get("domega_opt_dcurrent_rpm_per_a"), 2),
              _fmt(t1v.get(c, {}).get("omega_sp_std_rpm"), 0)] for c, d in dg.items()])
        gl = _loop_gain_lines(dg, t1v)
        L += [*gl, ""] if gl else []
    env = metrics.get("envelope")
    if env:
        L += envelope_markdown(env, cfg)
    return L


def _loop_gain_lines(dg: dict, t1v: dict) -> list[str]:
    """One sentence per learned controller, generated from its measured G (and, for G > 1, its Table 1 current
    against the learned I_limit at the hover point)."""
    out = []
    for c, d in dg.items():
        G = d.get("static_loop_gain")
        if not _finite(G):
            continue
        if G > 1.0 and d.get("mode") != "feedforward":
            out.append(f"- `{c}`: G = {_fmt(G, 3)} > 1 — a statically unstable set-point loop (a speed error comes back amplified).")
        elif G > 1.0:
            y = d.get("y_hover") or []
            ilim = y[2] if len(y) > 2 and _finite(y[2]) else None
            cur = (t1v.get(c) or {}).get("avg_current_a")
            out.append(f"- `{c}`: G = {_fmt(G, 3)} > 1 — a statically unstable set-point loop (a speed error comes "
                       "back amplified). What cuts it is the current clamp: its learned I_limit used as the ESC clamp "
                       "(§3.5 deployment) pins the current"
                       + (f" (Table 1 mean motor current {_fmt(cur, 1)} A; learned I_limit at the hover point "
                          f"{_fmt(ilim, 1)} A)" if _finite(cur) and ilim is not None else "")
                       + ". The trace of one seed, and why Table 1's climb rate is the recovery: docs/evaluation.md.")
        elif G > 0.0:
            out.append(f"- `{c}`: G = {_fmt(G, 3)} < 1 — the loop through the plant contracts.")
        else:
            out.append(f"- `{c}`: G = {_fmt(G, 3)} — no loop through the plant (inputs: {', '.join(d.get('inputs', []))}).")
    return out


def _md_faults(metrics: dict, cfg: dict) -> list[str]:
    """Faults: the guard's behaviour."""
    L: list[str] = []
    if metrics.get("guard_fallbacks"):
        L += ["## Faults — guard behaviour", "",
              f"HAARN FP32 at {cfg['faults']['alt_m']:.0f} m; fault from t = {cfg['faults']['start_s']} s for "
              f"{cfg['faults']['length_s']} s of a {cfg['faults']['duration_s']} s hover. Trips = HAARN → PID transitions "
              "(guard_fallbacks); ticks = 50 ms ticks spent in pure PID.", "",
              "| fault | trips | runs | runs with a trip | crashed | trip reasons | PID ticks | max |ΔH| (m) |",
              "|---|---|---|---|---|---|---|---|"]
        for k, n in metrics["guard_fallbacks"].items():
            o = metrics.get("fault_outcomes", {}).get(k, {})
            L.append(f"| {k} | {n} | {o.get('runs')} | {o.get('runs_with_fallback')} | {o.get('crashed')} | "
                     f"{o.get('fallback_reasons')} | {o.get('fallback_ticks')} | {_fmt(o.get('max_alt_error_m'), 1)} |")
        L.append("")
    return L


def _md_closing(metrics: dict, cfg: dict) -> list[str]:
    """Where the simulation disagrees with the paper; the method notes."""
    sw, t3 = cfg["sweep"], cfg["table3"]
    L: list[str] = []
    L += ["## Where this simulation disagrees with the paper", ""]
    L += honest_notes(metrics, cfg)
    L += ["", "## Method notes", "",
          f"- Thermal runs (Table 3 and the sweep) use quasi-static leaps: after {t3['leap']['settle_s']} s of full-rate "
          f"loop the command is held for {t3['leap']['leap_s']} s (sweep: {sw['leap']['leap_s']} s) while only the slow "
          f"states (winding, ESC, housing temperature, SOC) advance exactly, then {t3['leap']['burst_s']} s of full-rate "
          "closed loop re-equilibrates. The fast loop is at equilibrium during a leap; leap ticks are excluded from "
          "thrust and ETE averages.",
          "- The guard counters of the nominal scenarios are in `reports/metrics/evaluate.json` (`guard_nominal`).",
          "", f"Runs: {metrics.get('runs')}; crashed runs: {metrics.get('crashed_runs', 0)}"
          + (f" ({metrics.get('crash_errors')})" if metrics.get('crashed_runs') else "")
          + f". Simulation wall time: {_fmt(metrics.get('wall_s'), 1)} s.", ""]
    return L


def markdown(metrics: dict, cfg: dict) -> str:
    """reports/evaluation.md from the stage's metrics and its config."""
    parts = (_md_intro(cfg), _md_tables(metrics, cfg), _md_by_altitude(metrics, cfg), _md_guard_and_bound(metrics),
             _md_diagnostics(metrics, cfg), _md_faults(metrics, cfg), _md_closing(metrics, cfg))
    return "\n".join(line for part in parts for line in part)

SINK_MPS = 0.2


def _descends(by: dict, ctrl: str, alt: str) -> bool:
    v = by.get(ctrl, {}).get(alt, {}).get("climb_rate_mps")
    return v is not None and math.isfinite(v) and v < -SINK_MPS


def _get(d: dict, *keys, default=float("nan")):
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return default
        d = d[k]
    return d


def _sim_paper(metrics: dict, table: str) -> tuple[dict, dict]:
    """This simulation's figures of ``table`` by controller, and the paper's (``paper_figures.yaml``)."""
    return metrics["scenarios"].get(table, {}), PAPER[table]


def _notes_table1(metrics: dict) -> list[str]:
    """Table 1: thrust loss, current and speed, the learned controllers in closed loop."""
    out = []
    sc = metrics["scenarios"]
    P1 = PAPER["table1"]
    t1 = sc.get("table1", {})
    if "pid" in t1:
        loss = ", ".join(f"{c} {_fmt(v['thrust_loss_pct'])} %" for c, v in t1.items())
        ff = ", ".join(f"{c} {_fmt(v['ff_thrust_deficit_pct'])} %" for c, v in t1.items())
        out.append(f"- **Thrust loss (Table 1).** The paper reports PID {P1['pid']['thrust_loss_pct']:.1f} %, lookup "
                   f"{P1['lookup']['thrust_loss_pct']:.1f} %, HAARN {P1['haarn_paper']['thrust_loss_pct']:.1f} % (its 7-input network: our `haarn_paper` row). Here, in closed "
                   f"loop with an altitude-hold loop that has integral action, every controller delivers the weight in "
                   f"steady state: {loss}. The paper's loss appears only as the open-loop feed-forward deficit: {ff}. "
                   "The closed-loop ranking of the paper is not reproduced: a held altitude implies T ≈ m g for any controller.")
        if "haarn_paper" in t1 and "pid" in t1:
            hp = t1["haarn_paper"]
            out.append(f"- **Current and speed (Table 1), the paper's 7-input HAARN beside our `haarn_paper` (the same "
                       f"inputs as printed).** haarn_paper {_fmt(hp['avg_current_a'])} A at "
                       f"{_fmt(hp['avg_speed_rpm'], 0)} rpm and pitch {_fmt(hp.get('pitch_deg'), 1)}°, "
                       f"PID {_fmt(t1['pid']['avg_current_a'])} A at {_fmt(t1['pid']['avg_speed_rpm'], 0)} rpm "
                       f"(paper: {P1['haarn_paper']['avg_current_a']:.1f} A at {P1['haarn_paper']['avg_speed_rpm']} rpm vs "
                       f"{P1['pid']['avg_current_a']:.1f} A at {P1['pid']['avg_speed_rpm']} rpm). Response time from the neutral trim: haarn_paper "
                       f"{_fmt(hp['response_time_ms'], 0)} ms, PID {_fmt(t1['pid']['response_time_ms'], 0)} ms "
                       f"(paper {P1['haarn_paper']['response_time_ms']} vs {P1['pid']['response_time_ms']} ms)"
                       + (f"; our 5-input `haarn_fp32` (no paper figure: a redesign) {_fmt(t1['haarn_fp32']['avg_current_a'])} A "
                          f"at {_fmt(t1['haarn_fp32']['avg_speed_rpm'], 0)} rpm, {_fmt(t1['haarn_fp32']['response_time_ms'], 0)} ms"
                          if "haarn_fp32" in t1 else "") + ".")
        for c in ("haarn_paper", "haarn_fp32"):
            h = t1.get(c)
            dg = (metrics.get("haarn_diagnostics") or {}).get(c, {})
            if h is not None:
                out.append(
                    f"- **{c} in closed loop (Table 1).** Thrust RMSE {_fmt(h['rpi_n'], 1)} N (PID "
                    f"{_fmt(t1['pid']['rpi_n'], 1)} N, oracle {_fmt(t1.get('oracle', {}).get('rpi_n'), 1)} N), ETE "
                    f"{_fmt(h.get('ete_share_of_bound_pct'), 2)} % of the bound ("
                    f"{_fmt(100 * h['ete_g_per_w'] / t1['oracle']['ete_g_per_w'] if _finite(h.get('ete_g_per_w')) and _finite(t1.get('oracle', {}).get('ete_g_per_w')) else None, 2)}"
                    f" % of the oracle's ETE), mean climb {_fmt(h['climb_rate_mps'])} m/s, "
                    f"set-point spread {_fmt(h.get('omega_sp_std_rpm'), 0)} rpm, model active on "
                    f"{_fmt(100 * h.get('haarn_active_share', float('nan')), 0)} % of the ticks; static loop gain "
                    f"{_fmt(dg.get('static_loop_gain'), 3)} (inputs: {', '.join(dg.get('inputs', []))}).")
    return out


def _notes_by_altitude(metrics: dict) -> list[str]:
    """Fig. 6: the PID's descent, ETE at 4000 m against the paper's claimed gain."""
    out = []
    gain = paper.FIGURES["ete_gain_4000m_pct"]
    by = metrics.get("by_altitude", {})
    if by.get("pid") and any(_descends(by, "pid", a) for a in by["pid"]):
        sinks = [a for a in sorted(by["pid"], key=float) if _descends(by, "pid", a)]
        out.append(f"- **The sea-level PID cannot hold altitude at {', '.join(sinks)} m** (climb rate "
                   + ", ".join(f"{_fmt(by['pid'][a]['climb_rate_mps'])} m/s" for a in sinks)
                   + "): its altitude loop saturates at the acceleration clamp and ω_SL of the clamped demand is not enough "
                     "thrust in that air. This is the paper's 'insufficient compensation', seen here as a descent, not as "
                     "a thrust-loss percentage.")
    if "oracle" in by and "pid" in by and "4000" in by["oracle"]:
        o, p = by["oracle"]["4000"]["ete_g_per_w"], by["pid"]["4000"]["ete_g_per_w"]
        txt = (f"- **ETE at 4000 m (Fig. 6).** The paper claims HAARN +{num(gain['vs_pid'])} % over PID and "
               f"+{num(gain['vs_lookup'])} % over lookup. Here the "
               f"in-loop oracle (true plant, exhaustive pitch search) is {_fmt(100 * (o / p - 1))} % above PID")
        for c in ("haarn_fp32", "haarn_int8", "lookup", "autopilot"):
            if "4000" in by.get(c, {}):
                txt += f"; {c} {_fmt(100 * (by[c]['4000']['ete_g_per_w'] / p - 1))} %"
        lk = _get(by, "lookup", "4000", "ete_g_per_w")
        h = _get(by, "haarn_fp32", "4000", "ete_g_per_w")
        txt += (f" (HAARN vs lookup {_fmt(100 * (h / lk - 1))} %). The room to gain ETE by pitch at hover thrust is this "
                "large in this plant; fixed-pitch controllers that hold altitude fly the same operating point.")
        out.append(txt)
        sh = ete_share_of_bound(metrics, "haarn_fp32")
        if sh:
            out.append("- **haarn FP32 ETE as a share of the bound:** " + ", ".join(f"{a} m {_fmt(v, 2)} %" for a, v in sh.items()) + ".")
        for c in ("haarn_fp32", "haarn_paper"):
            sb, so = ete_share_of_bound(metrics, c), ete_share_of_oracle(metrics, c)
            fb, fo = [v for v in sb.values() if _finite(v)], [v for v in so.values() if _finite(v)]
            if fb and fo and min(fo) < min(fb) - 1.0:     # only where the two shares tell different stories
                out.append(f"- **{c} over the sweep:** {_fmt(min(fb), 1)}–{_fmt(max(fb), 1)} % of its per-run bound but "
                           f"{_fmt(min(fo), 1)}–{_fmt(max(fo), 1)} % of the oracle's ETE: the bound is of the thrust that "
                           "run delivered on its own trajectory, so a run that flies a costlier trajectory (a limit cycle, a "
                           "climb) can sit near its bound and still fall short of the oracle.")
    return out


def _notes_table3(metrics: dict) -> list[str]:
    """Table 3: peak temperature and time to protection."""
    out = []
    t3, P3 = _sim_paper(metrics, "table3")
    if t3:
        parts = ", ".join(f"{c} {_fmt(v['motor_temp_peak_c'], 1)} °C / {_fmt(v['time_to_protection_min'], 1)} min"
                          f"{' (protection)' if v.get('protection_triggered', 0) > 0.5 else ''}" for c, v in t3.items())
        out.append(f"- **Thermal (Table 3).** Paper: PID {P3['pid']['motor_temp_peak_c']} °C and protection at "
                   f"{num(P3['pid']['time_to_protection_min'])} min, lookup {P3['lookup']['motor_temp_peak_c']} °C, HAARN "
                   f"{P3['haarn_paper']['motor_temp_peak_c']} °C without protection in "
                   f"{num(P3['haarn_paper']['time_to_protection_min'])} min (its 7-input network: our `haarn_paper` row). Here (peak PT1000 / time to protection, censored at the duration): {parts}. "
                   "A controller that sinks (negative climb_rate_mps in the table) draws less power and runs cooler; "
                   "the ranking by temperature is not a ranking of thermal management.")
    return out


def _notes_table2(metrics: dict) -> list[str]:
    """Table 2: overshoot and settling."""
    out = []
    t2, P2 = _sim_paper(metrics, "table2")
    if t2:
        parts = ", ".join(f"{c} {_fmt(v['overshoot_pct'], 1)} % / {_fmt(v['settling_time_s'], 2)} s" for c, v in t2.items())
        out.append(f"- **Step (Table 2).** Paper overshoot / settling: "
                   + ", ".join(f"{lbl} {num(P2[c]['overshoot_pct'])} % / {num(P2[c]['settling_time_s'])} s"
                               for c, lbl in (("pid", "PID"), ("lookup", "lookup"), ("haarn_paper", "HAARN (7 inputs: our haarn_paper)"))) + ". "
                   f"Here: {parts}. The step response is set by the shared sea-level speed loop and the rotor's inertia; "
                   "no gain was tuned per controller, none to favour HAARN.")
    return out


def _notes_table4(metrics: dict) -> list[str]:
    """Table 4: INT8 vs FP32."""
    out = []
    t4, P4 = _sim_paper(metrics, "table4")
    if "haarn_fp32" in t4 and "haarn_int8" in t4:
        a, b = t4["haarn_fp32"], t4["haarn_int8"]
        out.append(f"- **INT8 vs FP32 (Table 4).** ETE {_fmt(a['ete_g_per_w'])} vs {_fmt(b['ete_g_per_w'])} g/W, peak motor "
                   f"temperature {_fmt(a['motor_temp_peak_c'], 1)} vs {_fmt(b['motor_temp_peak_c'], 1)} °C; inference "
                   f"{_fmt(a['inference_ms_median'], 3)} vs {_fmt(b['inference_ms_median'], 3)} ms median on this x86 CPU in Python "
                   f"(paper {P4['haarn_fp32']['inference_ms_median']} vs {P4['haarn_int8']['inference_ms_median']} ms on the flight "
                   "controller — not comparable; and the paper's Table 4 is of its 7-input network, ours of the 5-input "
                   "`haarn` redesign: no INT8 of haarn_paper is built here). Timing: "
                   + "; ".join(f"{k} {v}" for k, v in metrics.get("inference_timing", {}).items())
                   + (" — timed differently, so the two figures are per-vehicle costs, not comparable latencies."
                      if len(set(metrics.get("inference_timing", {}).values())) > 1 else "."))
    return out


def honest_notes(metrics: dict, cfg: dict | None = None) -> list[str]:
    """Where the simulation disagrees with the paper: one bullet per finding, the paper's figures from
    ``paper_figures.yaml``."""
    return [*_notes_table1(metrics), *_notes_by_altitude(metrics), *_notes_table3(metrics), *_notes_table2(metrics),
            *_notes_table4(metrics)]

def _finite(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _env_cell(v, k: str, detail: dict | None) -> str:
    """A closed-loop figure with its grid flag: ``≥`` censored at the grid's top, ``<`` below the grid's start."""
    digits = 0 if k.startswith("ceiling") else 1
    if v is None or not np.isfinite(v):
        first = (detail or {}).get("margin") or [0.0]
        if detail and detail.get("grid") and (first[0] is None or first[0] < 0):
            return f"< {_fmt(detail['grid'][0], digits)}"
        return "—"
    if detail and not detail.get("bracketed"):
        return f"≥ {_fmt(v, digits)}"
    b = (detail or {}).get("bracket")
    return _fmt(v, digits) + (f" ({_fmt(b[0], digits)}–{_fmt(b[1], digits)})" if b else "")


def _envelope_ceiling_note(env: dict, grid: dict) -> list[str]:
    """When a learned controller's closed-loop ceiling at 50 kg is below a fixed-pitch controller's while its static
    bound is not, the margin's jump between two grid points (from the envelope's own grid) is named."""
    k = "ceiling_m_at_50kg"
    cl = lambda c: ((env.get(c) or {}).get("closed_loop") or {}).get(k)
    st = lambda c: ((env.get(c) or {}).get("static") or {}).get(k)
    fixed = [c for c in ("pid", "lookup", "autopilot") if _finite(cl(c))]
    if not fixed:
        return []
    best = max(fixed, key=cl)
    out = []
    for c in ("haarn_fp32",):              # the default learned controller (the review traced its hand-over)
        d = (grid.get(c) or {}).get(k) or {}
        m, gr = d.get("margin") or [], d.get("grid") or []
        if not (_finite(cl(c)) and cl(c) < cl(best) and _finite(st(c)) and st(c) >= cl(best)) or len(m) != len(gr):
            continue
        drops = [(gr[i], gr[i + 1], m[i], m[i + 1]) for i in range(len(m) - 1)
                 if _finite(m[i]) and _finite(m[i + 1]) and m[i] > 0 > m[i + 1]]
        if not drops:
            continue
        a, b, ma, mb = drops[0]
        out.append(f"`{c}`'s closed-loop ceiling at 50 kg ({_fmt(cl(c), 0)} m) is below `{best}`'s "
                   f"({_fmt(cl(best), 0)} m) though its static bound is {'≥ ' if st(c) >= 11000.0 else ''}{_fmt(st(c), 0)} m: "
                   f"its margin (thrust/weight − 1) jumps from {ma:+.2f} at {_fmt(a, 0)} m to {mb:+.2f} at {_fmt(b, 0)} m, "
                   "not a gradual loss of thrust: per the independent review's trace (docs/evaluation.md) above its "
                   "training support the guard says out_of_support and hands over to the PID, whose own ceiling is "
                   f"{_fmt(cl('pid'), 0)} m (this envelope records no guard reasons).")
    return ["", *out] if out else []


def envelope_markdown(env: dict, cfg: dict | None = None) -> list[str]:
    """The envelope section (issue 11): closed loop beside the static bound, per controller, and the method."""
    keys = ("ceiling_m_at_50kg", "mtom_kg_at_4000m", "mtom_kg_at_4500m", "thermal_mass_kg_4500m_5c")
    heads = ("ceiling at 50 kg (m)", "MTOM at 4000 m (kg)", "MTOM at 4500 m (kg)", "thermal mass 30 min, 4500 m / 5 °C (kg)")
    grid = env.get("_grid") or {}
    L = ["## Envelope — where variable pitch pays", "",
         "Each cell: **closed loop** / static bound of the controller's pitch policy (fixed 10° for pid, lookup, "
         "autopilot; the whole collective range for haarn* and oracle). In brackets: the two grid points between "
         "which the margin changes sign (the value is interpolated linearly between them; where the margin jumps, "
         "e.g. at a guard hand-over to the PID, the crossing is only known to lie in the bracket). `≥` the grid's "
         "top passed (censored), `<` the grid's first point failed already, — not evaluated.", "",
         "Method: " + env.get("_method", ""), "",
         "| controller | " + " | ".join(heads) + " |",
         "|---|" + "---|" * len(keys)]
    for c, v in env.items():
        if c.startswith("_"):
            continue
        cl, st = v.get("closed_loop") or {}, v.get("static") or {}
        cells = []
        for k in keys:
            digits = 0 if k.startswith("ceiling") else 1
            s_ = st.get(k)
            s_txt = ("≥ " if k.startswith("ceiling") and s_ is not None and s_ >= 11000.0 else "") + _fmt(s_, digits)
            cells.append(f"**{_env_cell(cl.get(k), k, (grid.get(c) or {}).get(k))}** / {s_txt}")
        L.append(f"| {c} | " + " | ".join(cells) + " |")
    above = [f"{c} {k}" for c, v in env.items() if not c.startswith("_") for k in keys
             if _finite((v.get("closed_loop") or {}).get(k)) and _finite((v.get("static") or {}).get(k))
             and v["closed_loop"][k] > v["static"][k] * 1.002]
    if above:
        L += ["", "Closed loop above the static bound (" + ", ".join(above) + "): the bound counts feasible steady "
              "points only (duty, current and tip Mach within their limits); the plant does not stop a controller "
              "that runs its rotor past the tip-Mach limit (the lookup's speed cap does, in the cold air above "
              "~10 km), and the interpolation between grid points adds up to a few tenths of a kilogram."]
    g = env.get("_mtom_gain_4500m")
    if g:
        L += ["", "MTOM gain at 4500 m over the best fixed-pitch baseline, and each variable-pitch controller's share "
              "of the oracle's gain (`haarn` = haarn_fp32):", "",
              "| | best fixed-pitch (kg) | " + " | ".join(f"{c} gain (kg) / share (%)" for c in
                                                          (g.get("closed_loop") or g).get("gain_kg", {})) + " |",
              "|---|---|" + "---|" * len((g.get("closed_loop") or g).get("gain_kg", {}))]
        for mode in ("closed_loop", "static"):
            m = g.get(mode)
            if not m:
                continue
            share = m.get("share_of_oracle_gain_pct") or {}
            L.append(f"| {mode.replace('_', ' ')} | {m.get('best_fixed')} {_fmt(m.get('best_fixed_mtom_kg'), 1)} | "
                     + " | ".join(f"{_fmt(x, 1)} / {_fmt(share.get(c), 0)}" for c, x in m.get("gain_kg", {}).items())
                     + " |")
        cap = (cfg or {}).get("haarn_demand_cap", env.get("_haarn_demand_cap"))
        if cap == "max_thrust":
            L += ["", "At these test points the altitude hold's demand is clamped above capacity, and `haarn` (FP32 and "
                  f"INT8; `haarn_demand_cap: {cap}`) then flies the capacity rule's set-point — the max-thrust point of "
                  "the calibrated plant in the sensed air (pipeline/control/capacity.py) — not the network's: its gain "
                  "and share above are the rule's. The share the network reaches alone (its own collective at the "
                  "capped demand) is measured in docs/evaluation.md (\"Capacity at the envelope's edge\")."]
        elif cap == "capacity":
            L += ["", f"`haarn_demand_cap: {cap}`: at these test points `haarn` is asked for the calibrated plant's "
                  "capacity and its network's collective is flown: the share above is the network's."]
        cl = g.get("closed_loop") or {}
        beyond = [c for c, x in (cl.get("share_of_oracle_gain_pct") or {}).items()
                  if c != "oracle" and _finite(x) and x > 100.0]
        if beyond:
            L += ["", f"A share above 100 % ({', '.join(beyond)}) is not a learned controller beating the optimum: at the "
                  "altitude hold's clamped demand every variable-pitch controller flies the capacity rule's max-thrust "
                  "set-point (pipeline/control/capacity.py), the oracle on the true plant and air, `haarn` on the "
                  "calibrated plant and the sensed air; two closed loops at their capacity, both below the static "
                  "bound (the variable-pitch row's static column)."]
    L += _envelope_ceiling_note(env, grid)
    if env.get("_wall_s") is not None:
        L += ["", f"Envelope cost in this stage: {_fmt(env.get('_wall_s'), 0)} s wall, {_fmt(env.get('_cpu_s'), 0)} s "
                  "CPU (static figures and every closed-loop test point; the pool's workers included)."]
    return L + [""]


def write_outputs(metrics: dict, specs: dict, results: dict, cfg: dict, root: Path, mlflow_log: bool = True,
                  run_file: Path | None = None) -> None:
    """Write every output under ``root``; log onto the MLflow run named in ``run_file`` (default root/models/haarn_run.json)."""

    out_dir = Paths(root).reports / "evaluation"
    fig_dir = Paths(root).figures / "evaluation"
    tables = {t: table_frame(metrics, t) for t in FIGURES if metrics["scenarios"].get(t)}
    for t, df in tables.items():
        atomicio.write_text(out_dir / f"{t}.csv", df.to_csv(index=False))
    by_rows = [{"controller": c, "alt_m": float(a), **{k: v for k, v in vals.items()}}
               for c, per in metrics.get("by_altitude", {}).items() for a, vals in per.items()]
    fig6 = pd.DataFrame(by_rows).sort_values(["controller", "alt_m"], kind="stable") if by_rows else pd.DataFrame(
        columns=["controller", "alt_m", "ete_g_per_w"])
    atomicio.write_text(out_dir / "fig6_by_altitude.csv", fig6.to_csv(index=False))
    series = {}
    for t, cols in (("table2", ["t_s", "thrust_n", "thrust_req_n", "motor_phase_current_a", "omega_rpm"]),
                    ("table3", ["t_s", "surface_meas_c", "motor_temp_c"])):
        rs = [r for r in results.get(t, []) if r.seed == min(x.seed for x in results[t])] if results.get(t) else []
        if rs:
            df = pd.concat([r.ticks[cols].assign(controller=r.controller) for r in rs], ignore_index=True)
            series[t] = df
            atomicio.write_text(out_dir / f"{'fig5ab_step' if t == 'table2' else 'fig5c_thermal'}.csv", df.to_csv(index=False))
    figures = _figures(series, fig6, fig_dir, cfg)
    atomicio.write_text(Paths(root).reports / "evaluation.md", markdown(metrics, cfg))
    if mlflow_log:
        log_mlflow(metrics, tables, fig6, figures, root, run_file=run_file)


def _figures(series: dict, fig6: pd.DataFrame, fig_dir: Path, cfg: dict) -> list[Path]:
    # matplotlib here, not at module top: the Agg backend is chosen before pyplot loads, and only the stage draws
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib costs ~0.7 s to import; only drawing a figure needs it


    paths = []
    if "table2" in series:
        fig, ax = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
        for i, (c, d) in enumerate(series["table2"].groupby("controller", sort=False)):
            ax[0].plot(d.t_s, d.thrust_n, label=c, **series_style(i, markers=False))
            ax[1].plot(d.t_s, d.motor_phase_current_a, label=c, **series_style(i, markers=False))
            ax[2].plot(d.t_s, d.omega_rpm, label=c, **series_style(i, markers=False))
        ax[0].plot(d.t_s, d.thrust_req_n, "k--", label="demand")
        ax[0].set_ylabel("thrust (N)"); ax[1].set_ylabel("motor current (A)"); ax[2].set_ylabel("speed (rpm)")
        ax[2].set_xlabel("t (s)"); ax[0].legend(fontsize=7)
        t2 = cfg["table2"]
        ax[0].set_title(f"Fig. 4/5a (this simulation): {t2['step_fraction'] * 100:.0f} % step at {t2['alt_m']:.0f} m")
        paths.append(atomicio.save_figure(fig_dir / "fig5a_step.png", fig))
    if "table3" in series:
        fig, ax = plt.subplots(figsize=(7, 4))
        for i, (c, d) in enumerate(series["table3"].groupby("controller", sort=False)):
            ax.plot(d.t_s / 60, d.surface_meas_c, label=c, **series_style(i, markers=False))
        t3 = cfg["table3"]
        ax.axhline(t3["threshold_c"], color="r", ls="--", label="threshold")
        ax.set_ylim(top=max(ax.get_ylim()[1], 95.0))        # the threshold inside the frame, not on its edge
        ax.set_xlabel("t (min)"); ax.set_ylabel("PT1000 (°C)"); ax.legend(fontsize=7)
        ax.set_title(f"Fig. 5c (this simulation): max-load hover, {t3['alt_m']:.0f} m, {t3['temp_c']:.0f} °C")
        paths.append(atomicio.save_figure(fig_dir / "fig5c_thermal.png", fig))
    if len(fig6):
        fig, ax = plt.subplots(1, 3, figsize=(13, 4))
        for i, (c, d) in enumerate(fig6.groupby("controller", sort=False)):
            for a, f in zip(ax, ("ete_g_per_w", "thrust_loss_pct", "motor_temp_peak_c")):
                a.plot(d.alt_m, d[f], label=c, **series_style(i))
                a.set_title(FIGURE_LABELS[f].split(" (")[0] + " vs altitude"); a.set_xlabel("altitude (m)")
                a.set_ylabel(FIGURE_LABELS[f])
        ax[0].legend(fontsize=7)
        paths.append(atomicio.save_figure(fig_dir / "fig6_by_altitude.png", fig))
    return paths


SCALAR_FIGURES = ("ete_g_per_w", "thrust_loss_pct", "motor_temp_peak_c")


def log_mlflow(metrics: dict, tables: dict, fig6: pd.DataFrame, figures: list[Path], root: Path,
               run_file: Path | None = None) -> str | None:
    """Log the evaluation onto the model's runs named in ``models/haarn_run.json`` (``tracking.log_evaluation``:
    tidy by-altitude table, figures, ``by_alt.<figure>`` metrics with step = altitude; idempotent)."""
    from ..tracking import log_evaluation   # lazy: mlflow/torch load only when the stage logs (tracking's docstring)

    written = log_evaluation(metrics.get("by_altitude", {}), Path(run_file or Paths(root).models / "haarn_run.json"),
                             root, tables=tables, figures=figures,
                             extra_tags={"evaluate.seeds": str(metrics.get("seeds", ""))})
    return written.get("fp32")
