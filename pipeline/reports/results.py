"""``docs/results.md``: the results at a glance and the paper comparison, rendered from the committed metrics.

:func:`render` is pure: it takes the stages' metrics dicts (stage name -> the content of
``reports/metrics/<stage>.json``), ``reports/benchmarks.json`` and the paper's figures
(``pipeline/paper_figures.yaml``) and returns markdown. It reads no file and computes nothing but ratios, ranges
and roundings of the numbers it is given, so a number in the text is the number of the metrics it was rendered
from. A figure that is missing (a stage not run, a benchmark not measured) is printed ``n/a``, never invented.
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path
from typing import Any, Callable

from .. import atomicio, paper
from ..config import Paths

#: The metrics files the document reads (``reports/metrics/<name>.json``); the stage's dvc.yaml deps list them.
METRICS = ("plant_report", "simulate", "fusion", "calibration", "labels", "dataset", "train", "quantize", "mcu", "evaluate")
NA = "n/a"
OUT = Path("docs") / "results.md"


def get(d: Any, *keys: str | int) -> Any:
    """``d[k0][k1]...``, or None where a level is missing."""
    for k in keys:
        if isinstance(d, dict) and k in d:
            d = d[k]
        elif isinstance(d, list) and isinstance(k, int) and -len(d) <= k < len(d):
            d = d[k]
        else:
            return None
    return d


def _ok(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def f(x: Any, nd: int = 2, unit: str = "") -> str:
    """A number with thousands separators and ``nd`` decimals (and a unit), or ``n/a``."""
    return f"{x:,.{nd}f}{unit}" if _ok(x) else NA


def sig(x: Any, digits: int = 2) -> str:
    """``digits`` significant digits (``0.00034``), or ``n/a``."""
    return f"{x:.{digits}g}" if _ok(x) else NA


def g(x: Any) -> str:
    """A paper figure as printed (``15.2``, ``98``)."""
    return f"{x:g}" if _ok(x) else NA


def pct_over(a: Any, b: Any) -> Any:
    """100 (a / b − 1), or None."""
    return 100.0 * (a / b - 1.0) if _ok(a) and _ok(b) and b != 0 else None


def span(values: list, nd: int = 2, unit: str = "") -> str:
    """``lo–hi`` of the finite values (one value when they agree at ``nd`` decimals), or ``n/a``."""
    v = [x for x in values if _ok(x)]
    if not v:
        return NA
    lo, hi = f(min(v), nd), f(max(v), nd)
    return (lo if lo == hi else f"{lo}–{hi}") + unit


def _table(head: tuple[str, ...], rows: list[tuple[str, ...]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "---|" * len(head), *("| " + " | ".join(r) + " |" for r in rows)]


def _mcu_fresh(m: dict) -> bool:
    """mcu.json (written by ``make mcu``) describes the trained architecture."""
    return get(m, "mcu", "architecture") is not None and get(m, "mcu", "architecture") == get(m, "train", "architecture")


def glance_rows(m: dict, paper: dict) -> list[tuple[str, str, str]]:
    """(what, this pipeline, paper / goal) rows of the results-at-a-glance table."""
    sim, fus, lab, ds, tr, q = (m.get(k, {}) for k in ("simulate", "fusion", "labels", "dataset", "train", "quantize"))
    kinds = [c.get("kind") for c in (sim.get("by_campaign") or {}).values()]
    flagged = get(fus, "overall", "campaigns_alignment_flagged") or []
    p99, bound = (get(fus, "overall", k) or {} for k in ("alignment_p99_ms", "alignment_bound_p99_ms"))
    rows = [
        ("raw data", f"{sim.get('campaigns', NA)} campaigns ({kinds.count('chamber')} chamber, {kinds.count('flight')} "
         f"flight), {f(sim.get('files'), 0)} files, {f((sim.get('messages') or math.nan) / 1e6)} M messages; "
         f"{f(sim.get('samples_20hz_soc_window'), 0)} flight ticks at 20 Hz inside the SOC window; vehicle "
         f"`{sim.get('vehicle', NA)}`", f"≥ {paper['dataset']['samples']:,} samples (paper)"),
        ("clock alignment, p99 error against the simulator's true clocks, worst stream",
         f"{f(max(p99.values(), default=None), 3)} ms (truth-free bound ≤ {f(max(bound.values(), default=None))} ms); "
         f"verdict failed: {', '.join(flagged) or 'none'}", "≤ 1 ms (goal)"),
        ("altitude RMSE over the flight campaigns: fused / GPS alone / baro alone",
         " / ".join(f(get(fus, "overall", k)) for k in ("rmse_fused_m", "rmse_gps_m", "rmse_baro_m")) + " m", ""),
        ("labels", f"{f(lab.get('samples'), 0)}, {f(lab.get('infeasible'), 0)} infeasible (flagged), "
         f"{f(lab.get('thermal_bound'), 0)} bound by the thermal limit, max optimality gap "
         f"{f(lab.get('optimality_gap_max_pct'), 4)} % vs scipy on {f(lab.get('optimality_checked'), 0)} audited labels",
         "gap ≤ 0.1 % (goal)"),
        ("data set (train / val / test rows, split by session)",
         " / ".join(f(get(ds, "rows", k), 0) for k in ("train", "val", "test")),
         f"{paper['dataset']['train']:,} : {paper['dataset']['val_test']:,} (paper)"),
        (f"HAARN `{tr.get('variant', NA)}` ({tr.get('architecture', NA)}) FP32, test error",
         f"ω {f(get(tr, 'test', 'omega_rmse_rpm'), 0)} rpm, δ {f(get(tr, 'test', 'pitch_rmse_deg'))}°, I_limit "
         f"{f(get(tr, 'test', 'current_limit_rmse_a'))} A (val {f(get(tr, 'val', 'current_limit_rmse_a'))} A); thermal "
         f"violations {f(100 * (get(tr, 'test', 'thermal_violation_rate') or math.nan), 1)} %", ""),
        ("HAARN INT8 (integer reference = C), test error and size",
         f"ω {f(get(q, 'int8', 'omega_rmse_rpm'), 0)} rpm, δ {f(get(q, 'int8', 'pitch_rmse_deg'))}°, I_limit "
         f"{f(get(q, 'int8', 'current_limit_rmse_a'))} A; {f(q.get('weight_bytes_int8'), 0)} B of weights; "
         + (f"on Cortex-M7 (QEMU, `make mcu`) {f(get(m, 'mcu', 'm7', 'flash_b'), 0)} B flash, "
            f"{f(get(m, 'mcu', 'm7', 'ram_b'), 0)} B RAM, bit-exact on {f(get(m, 'mcu', 'm7', 'bit_exact_rows'), 0)} / "
            f"{f(get(m, 'mcu', 'm7', 'rows'), 0)} rows" if _mcu_fresh(m) else
            "reports/metrics/mcu.json is for another architecture: run `make mcu`"),
         f"{g(paper['model']['size_int8_mb'])} MB, {g(get(paper, 'tables', 'table4', 'haarn_int8', 'inference_ms_median'))} ms "
         "(paper)"),
    ]
    return rows + [_calibration_row(m.get("calibration", {})), _closed_loop_row(m.get("evaluate", {}), paper)]


def _calibration_row(cal: dict) -> tuple[str, str, str]:
    errs = {k: v["rel_error"] for k, v in (cal.get("parameters") or {}).items()
            if isinstance(v, dict) and _ok(v.get("rel_error"))}
    worst = max(errs, key=errs.get) if errs else None
    le = cal.get("label_error") or {}
    return ("calibration of the simulated vehicle (fit vs the simulator's true unit; label error on the true unit)",
            f"{len(errs)} parameters fitted, median error {f(100 * sorted(errs.values())[len(errs) // 2], 1) if errs else NA} %, "
            f"worst `{worst or NA}` {f(100 * errs[worst], 1) if worst else NA} %; ETE lost by the labels p50 / p95 / max "
            f"{sig(le.get('ete_pct_p50'))} / {sig(le.get('ete_pct_p95'))} / {f(le.get('ete_pct_max'), 1)} % "
            f"([vehicles.md](vehicles.md))", "")


def _closed_loop_row(ev: dict, paper: dict) -> tuple[str, str, str]:
    t1 = get(ev, "scenarios", "table1") or {}
    ctrls = [c for c in ("pid", "lookup", "autopilot", "haarn_fp32", "haarn_int8", "haarn_paper", "oracle") if c in t1]
    return (f"closed loop, Table 1 hover, ETE: {' / '.join(f'`{c}`' for c in ctrls)}",
            " / ".join(f(t1[c].get("ete_g_per_w")) for c in ctrls) + " g/W",
            f"HAARN +{g(paper['ete_gain_4000m_pct']['vs_pid'])} % over PID (paper)")


def sweep_rows(ev: dict) -> list[tuple[str, str, str, str]]:
    """Per controller over the 0–5500 m sweep: ETE share of the per-step bound, ETE share of the oracle's (seed means
    at each altitude), mean climb rate, peak motor temp."""
    rows = []
    for c, by in (ev.get("by_altitude") or {}).items():
        alts = sorted(by, key=float)
        o = (ev.get("by_altitude") or {}).get("oracle") or {}
        so = [100.0 * by[a]["ete_g_per_w"] / o[a]["ete_g_per_w"] if _ok(by[a].get("ete_g_per_w"))
              and _ok(get(o, a, "ete_g_per_w")) and o[a]["ete_g_per_w"] else None for a in alts]
        rows.append((f"`{c}`", span([by[a].get("ete_share_of_bound_pct") for a in alts], 2, " %"), span(so, 2, " %"),
                     span([by[a].get("climb_rate_mps") for a in alts], 3, " m/s"),
                     span([by[a].get("motor_temp_peak_c") for a in alts], 1, " °C")))
    return rows


def findings(m: dict, paper: dict) -> list[str]:
    """The sentences of "what the numbers say", each number from the metrics."""
    ev = m.get("evaluate", {})
    t1 = get(ev, "scenarios", "table1") or {}
    ete = {c: t1[c].get("ete_g_per_w") for c in t1}
    env = ev.get("envelope") or {}
    gain = get(env, "_mtom_gain_4500m") or {}
    out = [
        f"- Table 1 hover: `haarn_fp32` flies at {f(pct_over(ete.get('haarn_fp32'), ete.get('pid')), 1)} % ETE against the "
        f"PID, `haarn_paper` (the paper's 7 inputs as feed-forward, static loop gain "
        f"{f(get(ev, 'haarn_diagnostics', 'haarn_paper', 'static_loop_gain'), 3)}) at "
        f"{f(pct_over(ete.get('haarn_paper'), ete.get('pid')), 1)} %, the oracle at {f(pct_over(ete.get('oracle'), ete.get('pid')), 1)} % "
        f"(paper: HAARN +{g(paper['ete_gain_4000m_pct']['vs_pid'])} %). Thrust RMSE: `haarn_fp32` "
        f"{f(get(t1, 'haarn_fp32', 'rpi_n'), 1)} N, PID {f(get(t1, 'pid', 'rpi_n'), 1)} N.",
        f"- Against the per-step bound (the least static bus power for the thrust actually delivered, plus the rotor's "
        f"transient power) no run exceeds 100 %: {f(get(ev, 'bound_check', 'runs_above_bound'), 0)} of "
        f"{f(get(ev, 'bound_check', 'runs'), 0)} runs above it, the highest share "
        f"{f(get(ev, 'bound_check', 'max_share_pct'), 3)} %. Per controller over the sweep: the table below — the bound is "
        "each run's own (the thrust it delivered on its own trajectory), so a controller near 100 % of its bound can "
        "still fly a costlier trajectory than the oracle's: the share of the oracle's ETE sits beside it (above 100 % "
        "only where a vehicle sinks and gains from the descent inflow: see its climb rate).",
        f"- Static envelope at 4500 m: maximum take-off mass {f(get(env, 'oracle', 'static', 'mtom_kg_at_4500m'), 1)} kg with "
        f"variable pitch against {f(get(gain, 'static', 'best_fixed_mtom_kg'), 1)} kg for the best fixed-pitch baseline "
        f"(`{get(gain, 'static', 'best_fixed') or NA}`). In closed loop the oracle lifts "
        f"{f(get(env, 'oracle', 'closed_loop', 'mtom_kg_at_4500m'), 1)} kg against "
        f"{f(get(gain, 'closed_loop', 'best_fixed_mtom_kg'), 1)} kg; `haarn_fp32` gains "
        f"{f(get(gain, 'closed_loop', 'gain_kg', 'haarn_fp32'), 1)} kg of it "
        f"({f(get(gain, 'closed_loop', 'share_of_oracle_gain_pct', 'haarn_fp32'), 0)} % of the oracle's gain)"
        + _capacity_clause(env.get("_haarn_demand_cap")),
    ]
    return out


def _capacity_clause(cap: Any) -> str:
    """Whose set-point `haarn` flies at the envelope's clamped demand (evaluate.json ``envelope._haarn_demand_cap``)."""
    if cap == "max_thrust":
        return (". At that clamped demand `haarn` flies the capacity rule's set-point (`haarn_demand_cap: max_thrust`: "
                "the calibrated plant's max-thrust point in the sensed air, `pipeline/control/capacity.py`), not the "
                "network's: the share is the rule's; the network-only share is measured in "
                "[evaluation.md](evaluation.md) (\"Capacity at the envelope's edge\").")
    if cap == "capacity":
        return ". At that clamped demand `haarn` flies its network's collective (`haarn_demand_cap: capacity`)."
    if cap is None:
        return (". Whose set-point `haarn` flies at that clamped demand is not recorded in this evaluate.json "
                "(`envelope._haarn_demand_cap`; rerun `dvc repro evaluate`): see [evaluation.md](evaluation.md).")
    return f" (`haarn_demand_cap: {cap}`)."


def paper_rows(m: dict, paper: dict) -> list[tuple[str, str, str]]:
    """(figure, paper, this pipeline) for every published figure the metrics can be set beside."""
    ev, P = m.get("evaluate", {}), paper["tables"]
    sc, by = ev.get("scenarios") or {}, ev.get("by_altitude") or {}
    rows = []
    for table, figs in (("table1", ("thrust_loss_pct", "avg_speed_rpm", "avg_current_a", "response_time_ms")),
                        ("table2", ("overshoot_pct", "rise_time_s", "settling_time_s")),
                        ("table3", ("motor_temp_peak_c", "time_to_protection_min", "temp_rise_rate_c_per_min")),
                        ("table4", ("thrust_loss_pct", "ete_g_per_w", "overshoot_pct", "motor_temp_peak_c",
                                    "inference_ms_median"))):
        for ctrl, vals in P[table].items():
            for k in figs:
                if k in vals:
                    nd = 3 if k == "inference_ms_median" else 2
                    rows.append((f"{table.replace('table', 'Table ')} `{ctrl}` `{k}`", g(vals[k]),
                                 f(get(sc, table, ctrl, k), nd)))
    e = {c: get(by, c, "4000", "ete_g_per_w") for c in ("pid", "lookup", "haarn_fp32", "haarn_paper")}
    gain = paper["ete_gain_4000m_pct"]
    both = lambda base: (f"{f(pct_over(e['haarn_paper'], e[base]))} (`haarn_paper`, the paper's inputs); "
                         f"{f(pct_over(e['haarn_fp32'], e[base]))} (`haarn_fp32`, 5-input redesign)")
    rows += [("ETE gain of HAARN at 4000 m over PID, %", f"+{g(gain['vs_pid'])}", both("pid")),
             ("ETE gain of HAARN at 4000 m over lookup, %", f"+{g(gain['vs_lookup'])}", both("lookup"))]
    return rows + _model_rows(m, paper)


def _model_rows(m: dict, paper: dict) -> list[tuple[str, str, str]]:
    q, mc, pm, fus = m.get("quantize", {}), m.get("mcu", {}), paper["model"], m.get("fusion", {})
    alt = paper["fusion_rmse_alt_m"]
    here_alt = get(fus, "campaigns", f"flight_{alt:04d}m", "rmse_reduction_vs_gps_pct")
    us = (f"{f(get(mc, 'm7', 'us_per_inference_at_480mhz_low'), 0)}–{f(get(mc, 'm7', 'us_per_inference_at_480mhz_high'), 0)} µs "
          "(Cortex-M7 at 480 MHz, QEMU instruction count × stated CPI)") if _mcu_fresh(m) else NA
    return [
        ("model size FP32 / INT8", f"{g(pm['size_fp32_mb'])} MB / {g(pm['size_int8_mb'])} MB",
         f"{f(4 * (q.get('params_folded') or math.nan), 0)} B (FP32 weights and biases, BN folded) / "
         f"{f(q.get('weight_bytes_int8'), 0)} B (int8 weights); {f(q.get('params'), 0)} parameters, "
         f"{f(q.get('macs'), 0)} MACs"),
        ("INT8 inference on the flight controller",
         f"{g(get(paper, 'tables', 'table4', 'haarn_int8', 'inference_ms_median'))} ms (Table 4), "
         f"{'–'.join(map(g, pm['mcu_inference_ms']))} ms (§3.5)", us),
        ("RAM / flash", f"{g(pm['ram_kb'])} kB / {g(pm['flash_kb'])} kB",
         f"{f(get(mc, 'm7', 'ram_b'), 0)} B / {f(get(mc, 'm7', 'flash_b'), 0)} B" if _mcu_fresh(m) else NA),
        (f"fused altitude RMSE vs GPS alone at {alt} m, %", g(paper["fusion_rmse_vs_gps_pct"]),
         f"{f(here_alt, 1)} (all flights: {f(get(fus, 'overall', 'rmse_reduction_vs_gps_pct'), 1)})"),
    ]


def dense_counts(arch: str) -> dict[str, int] | None:
    """Parameters of an ``a-b-c-d-e`` HAARN (pipeline/learn/model.py: Linear layers, BatchNorm after hidden layers 1 and
    3): weights+biases (BN folded), trainable parameters (+ BN γ/β) and MACs per inference; None if not 5 sizes."""
    try:
        n = [int(x) for x in arch.split("-")]
    except (AttributeError, ValueError):
        return None
    if len(n) != 5:
        return None
    folded = sum(a * b + b for a, b in zip(n, n[1:]))
    return {"folded": folded, "params": folded + 2 * (n[1] + n[3]), "macs": sum(a * b for a, b in zip(n, n[1:]))}


def _counts_check(m: dict) -> bool:
    """dense_counts agrees with what quantize measured on the trained model (else its figures are not printed)."""
    c, q = dense_counts(get(m, "train", "architecture") or ""), m.get("quantize", {})
    return c is not None and (c["folded"], c["params"], c["macs"]) == (q.get("params_folded"), q.get("params"), q.get("macs"))


def contradictions(m: dict, paper: dict) -> list[str]:
    """Where the paper contradicts itself or physics: the paper's figures beside this plant's (plant_report.json)."""
    pr, P, T, pm = m.get("plant_report", {}), paper["tables"], paper["text"], paper["model"]
    t1 = list(P["table1"].values())
    rng = lambda vals, nd=0: f"{f(min(vals), nd)}–{f(max(vals), nd)}"
    v = pr.get("bus_v")
    arch = get(m, "train", "variants", "haarn_paper", "architecture") or "7-128-64-32-3"
    c = dense_counts(arch) if _counts_check(m) else None
    cn = lambda k, nd=0, scale=1.0: f(c[k] * scale, nd) if c else NA
    gain = paper["ete_gain_4000m_pct"]
    return [
        f"1. **Thrust loss \"exceeds {g(paper['thrust_loss_4000m_pct'])} %\" at 4000 m** (§2.1). Its own Eq. (2), "
        f"η_T = 1 − ρ(H)/ρ0, gives {f(100 * (pr.get('thrust_loss_4000_fixed_speed_pitch') or math.nan), 1)} % at 4000 m "
        "ISA, and only at *fixed speed and pitch*; with speed or pitch free the thrust is recovered (Eq. (3) itself is "
        "the fixed-pitch, constant-thrust speed rule).",
        f"2. **Speeds and currents of Table 1 cannot belong to a {g(pr.get('hover_mass_kg'))} kg hover with 32-inch "
        f"rotors.** It needs {f(pr.get('hover_thrust_per_rotor_n'), 1)} N per rotor; momentum theory alone asks "
        f"{f(pr.get('hover_4000_ideal_induced_w'), 0)} W per rotor at 4000 m (ideal), "
        f"{f((pr.get('hover_4000_p_elec_fixed_w') or math.nan) / 1000)} kW electrical here, i.e. "
        f"{f(pr.get('hover_4000_esc_input_current_a', pr.get('hover_4000_bus_current_a')), 1)} A of bus current per motor at {f(v, 1)} V, at "
        f"{f(pr.get('hover_4000_rpm_fixed'), 0)} rpm (fixed pitch). Table 1's {rng([r['avg_speed_rpm'] for r in t1])} rpm "
        f"would put the tips at Mach {f(pr.get('tip_mach_4000_paper_rpm_min'))}–{f(pr.get('tip_mach_4000_paper_rpm_max'))} "
        f"and far more thrust than the vehicle needs, and {rng([r['avg_current_a'] for r in t1], 1)} A "
        f"(≈ {rng([r['avg_current_a'] * (v or math.nan) / 1000 for r in t1], 2)} kW) is below the ideal induced power. "
        f"The paper also contradicts itself: §5.2.2 quotes steady currents of "
        f"{'–'.join(map(g, T['steady_current_4000m_a']))} A for the same vehicle at 4000 m.",
        f"3. **Response times below one control period.** Table 1 gives regulation response times of "
        f"{rng([r['response_time_ms'] for r in t1])} ms for a controller that runs at {g(T['control_rate_hz'])} Hz "
        f"({g(1000 / T['control_rate_hz'])} ms per cycle, §3.5); a {g(min(r['response_time_ms'] for r in t1))} ms "
        "closed-loop thrust response is not possible at that rate (it is about HAARN's inference latency).",
        f"4. **Model size and latency (Table 4).** {g(pm['size_fp32_mb'])} MB FP32 / {g(pm['size_int8_mb'])} MB INT8 and "
        f"{g(P['table4']['haarn_fp32']['inference_ms_median'])} ms / {g(P['table4']['haarn_int8']['inference_ms_median'])} ms "
        f"per inference cannot be a {arch} network: it has {cn('params')} parameters with BatchNorm ({cn('folded')} after "
        f"folding): {cn('folded', 1, 4e-3)} kB in FP32, {cn('macs', 1, 1e-3)} kB of INT8 weights, {cn('macs')} MACs per "
        f"inference (the default `{get(m, 'train', 'architecture') or NA}`: `reports/quantization.md`). §3.5 itself says "
        f"{'–'.join(map(g, pm['mcu_inference_ms']))} ms, {g(pm['ram_kb'])} kB RAM and {g(pm['flash_kb'])} kB flash.",
        "5. **Dynamic figures disagree between Table 2 and the text.** Settling times "
        + ", ".join(f"{lbl} {g(P['table2'][k]['settling_time_s'])} s (Table 2) vs {g(T['settling_time_s'][k])} s"
                    for k, lbl in (("pid", "PID"), ("lookup", "lookup"), ("haarn_paper", "HAARN")))
        + f" (§5.2.2–5.2.3); lookup rise time {g(P['table2']['lookup']['rise_time_s'])} s vs {g(T['rise_time_s']['lookup'])} s.",
        f"6. **Table 3 and §5.2.4 disagree**: PID hovers {g(P['table3']['pid']['time_to_protection_min'])} min before "
        f"protection (Table 3) vs \"shutting down at {g(T['pid_shutdown_min'])} min\" (§5.2.4); HAARN peaks at "
        f"{g(P['table3']['haarn_paper']['motor_temp_peak_c'])} °C (Table 3) vs \"stabilizes at {g(T['haarn_stable_temp_c'])} °C\".",
        f"7. **A 30-minute maximum-load hover on one pack is impossible**: the 12S 22 Ah pack holds "
        f"~{f(pr.get('pack_energy_wh'), 0)} Wh at {f(v, 1)} V; a {g(pr.get('hover_mass_kg'))} kg hover at 4500 m draws "
        f"~{f((pr.get('hover_4500_vehicle_p_elec_w') or math.nan) / 1000, 1)} kW, i.e. "
        f"{f(pr.get('pack_minutes_hover_4500'), 1)} minutes. Fig. 5d shows a tether; the evaluation's Table 3 uses a "
        "tethered supply.",
        "8. **The ETE gain from pitch in hover is small in honest physics.** At the same thrust a fixed-pitch rotor "
        "keeps its thrust coefficient and blade angles at every density, so only non-similar effects (Reynolds-number "
        "drag rise, tip-Mach drag, iron losses rising with speed) move the optimum: the best pitch saves "
        f"{f(pct_over(pr.get('hover_4000_p_elec_fixed_w'), pr.get('hover_4000_p_elec_best_w')))} % at 4000 m and "
        f"{f(pct_over(pr.get('hover_5500_p_elec_fixed_w'), pr.get('hover_5500_p_elec_best_w')))} % at 5500 m over a "
        f"well-chosen fixed pitch (`reports/plant.md`). The paper's +{g(gain['vs_lookup'])} % (vs lookup) and "
        f"+{g(gain['vs_pid'])} % (vs PID) ETE at 4000 m cannot come from hover aerodynamics; variable pitch does widen "
        f"the thrust envelope ({f(pr.get('max_thrust_0_fixed_n'), 0)} → {f(pr.get('max_thrust_0_variable_n'), 0)} N per "
        "rotor at sea level).",
        f"9. **ETE of {g(P['table4']['haarn_fp32']['ete_g_per_w'])} g/W** (Table 4) needs a figure of merit near 1 with "
        f"lossless motors at maximum load; at 4000 m this plant gives {f(pr.get('light_hover_4000_ete_g_per_w'), 1)} g/W "
        f"at {g(pr.get('light_hover_kg'))} kg (figure of merit {f(pr.get('light_hover_4000_fm'))}) and "
        f"{f(pr.get('hover_4000_ete_g_per_w'), 1)} g/W at {g(pr.get('hover_mass_kg'))} kg.",
        f"10. Smaller inconsistencies: data \"collected synchronously at {g(T['sampling_hz'])} Hz\" (§4.1.3) vs resampled "
        f"to {g(T['resample_hz'])} Hz (§3.2); an octocopter in Fig. 5d vs the hexacopter of §4.1.1; the \"EKF\" of §3.1 "
        "has linear models, so it is a Kalman filter (its Jacobians are F and H themselves).",
    ]


# (keys, what, value formatter, goal) of the benchmark table; the formatter gets reports/benchmarks.json.
BENCH: list[tuple[str, str, Callable[[dict], str], str]] = [
    ("`simulate_default_s`, `simulate_10x_s`", "simulator wall time at the default and 10× scale",
     lambda b: f"{f(b.get('simulate_default_s'), 1)} s, {f(b.get('simulate_10x_s'), 1)} s", ""),
    ("`ingest_vs_bare_mcap_ratio`", "messages/s through ingest over a bare `mcap` + `json.loads` loop, same file",
     lambda b: f(b.get("ingest_vs_bare_mcap_ratio"), 1), "≥ 1.0"),
    ("`ekf_vs_filterpy_ratio`", "EKF steps/s over filterpy's, same inputs",
     lambda b: f"{f(b.get('ekf_vs_filterpy_ratio'), 0)} (wall, load {f(b.get('fusion_load_average'), 1)})", "≥ 20"),
    ("`ekf_online_vs_filterpy_ratio`", "filterpy's process CPU time per step over that of the closed loop's EKF "
     "call per member: `harness._Batch._estimate` itself for a batch of vehicles (one call per tick: every filter's "
     "step and the loop's read-out, the inputs as the loop's sensing gives them, new output arrays), same inputs, "
     "same run; `ekf_online_single_vs_filterpy_ratio`: one `AltitudeEKF.step` call per filter",
     lambda b: f"{f(b.get('ekf_online_vs_filterpy_ratio'), 0)} ({f(b.get('filterpy_cpu_us_per_step'), 1)} µs CPU per "
     f"filterpy step; {f(b.get('ekf_online_batch_call_cpu_us'), 1)} µs per {b.get('ekf_online_batch_size', NA)}-member "
     f"call); single {f(b.get('ekf_online_single_vs_filterpy_ratio'), 0)} "
     f"({f(b.get('ekf_online_single_cpu_ns_per_step'), 0)} ns per step)", "≥ 200"),
    ("`ingest_to_fusion_s_per_flight_hour`", "ingest + prepare + fuse, per flight hour",
     lambda b: f(b.get("ingest_to_fusion_s_per_flight_hour"), 1, " s"), ""),
    ("`align_s_per_flight_hour`, `align_cpu_s_per_flight_hour`", "clock alignment + cross-checks of one flight hour: "
     "wall and process CPU s, medians, with the load average they ran at",
     lambda b: f"{f(b.get('align_cpu_s_per_flight_hour'))} s "
     f"CPU; {f(b.get('align_s_per_flight_hour'))} s wall at a load average of {f(get(b, 'align_loadavg_1min', 0), 1)} on "
     f"{b.get('align_cpus', NA)} cores ({f((b.get('align_messages_per_flight_hour') or math.nan) / 1e6)} M messages, "
     f"{b.get('align_repeats', NA)} repeats)", "< 2 s"),
    ("`labels_per_s`, `labels_per_cpu_s`", "labels per wall second and per CPU second, default grid",
     lambda b: f"{f(b.get('labels_per_s'), 0)} with {b.get('labels_workers', NA)} workers at load "
     f"{f(b.get('labels_load_average'), 1)} ({f(b.get('labels_per_cpu_s'), 0)} per CPU s; "
     f"{f(b.get('labels_bench_samples'), 0)} states, Δδ {g(b.get('grid_ddelta_deg'))}°, ω resolved to "
     f"{f(b.get('grid_domega_rpm'), 3)} rpm)", "≥ 20,000"),
    ("`latency_us`", "per-inference µs, batch 1 / 1024: torch FP32, torch INT8, numpy int reference, C (host)",
     lambda b: ", ".join(f"{f(get(b, 'latency_us', k, 'batch_1'), 2)} / {f(get(b, 'latency_us', k, 'batch_1024'), 2)}"
                         for k in ("torch_fp32", "torch_int8", "numpy_int8_ref", "c_int8_ref_host")), ""),
    ("`closed_loop_sim_s_per_s`, `closed_loop_batched_sim_s_per_s`", "simulated seconds per wall second, one "
     "controller; batched (`closed_loop_batch_size` vehicles); batched per CPU second",
     lambda b: f"{f(b.get('closed_loop_sim_s_per_s'), 0)}; {f(b.get('closed_loop_batched_sim_s_per_s'), 0)} batched "
     f"({b.get('closed_loop_batch_size', NA)} vehicles), {f(b.get('closed_loop_batched_sim_s_per_cpu_s'), 0)} per CPU s, "
     f"at load {f(b.get('closed_loop_load_average'), 1)}", "1,000 batched"),
    ("`repro_full_s`, `repro_incremental_s`", "full `dvc repro` from a clean copy; after adding one flight campaign",
     lambda b: f"{f(b.get('repro_full_s'), 0)} s; {f(b.get('repro_incremental_s'), 0)} s (ratio "
     f"{f(b.get('repro_incremental_ratio'))}; held out, then {f(b.get('repro_train_on_new_s'), 0)} s to train on it)",
     "≤ 150 s; ≤ 20 % (issue 15)"),
    ("`physics_step_us`, `physics_rotor_us_per_point_station`", "plant step (6 identical rotors: one BEMT, copied) and rotor kernel costs",
     lambda b: f"{f(b.get('physics_step_us'), 1)} µs, {f(b.get('physics_rotor_us_per_point_station'))} µs", ""),
    ("`scaling.<stage>.exponent`, `.peak_rss_mb_16x`", "growth k of the instructions executed (cachegrind, every "
     "process of one run) = fixed + c·hours^k of ingest, prepare, fuse, labels through 1×, 4×, 16× the default flight "
     "hours (`exponent_source`; — where the 1× repeats do not pin k to ±0.05); beside it the CPU-time fit of the "
     "stage's warm call through the three largest scales (`cpu_exponent`, — where the machine's scatter leaves it "
     "unresolved; `exponent_warm` its point estimate); peak RSS at 16× and at the largest scale ([scaling.md](scaling.md))",
     lambda b: "k = " + ", ".join(f(get(b, "scaling", s, "exponent")) for s in ("ingest", "prepare", "fuse", "labels"))
     + f" (CPU: {', '.join(f(get(b, 'scaling', s, 'cpu_exponent')) for s in ('ingest', 'prepare', 'fuse', 'labels'))}"
     + f"; warm: {', '.join(f(get(b, 'scaling', s, 'exponent_warm')) for s in ('ingest', 'prepare', 'fuse', 'labels'))})"
     + "; " + ", ".join(f(get(b, "scaling", s, "peak_rss_mb_16x"), 0) for s in ("ingest", "prepare", "fuse", "labels"))
     + " MB at 16×; " + ", ".join(f(get(b, "scaling", s, "peak_rss_mb", -1), 0) for s in ("ingest", "prepare", "fuse", "labels"))
     + f" MB at {f(get(b, 'scaling', 'flight_hours', -1), 1)} h", "k ≤ 1.05"),
]


def render(metrics: dict[str, dict], benchmarks: dict, paper: dict) -> str:
    """The whole document (markdown, ending in a newline)."""
    L = ["# Results", "",
         "<!-- Generated by the DVC stage `results_doc` (`python -m pipeline.stages.results_doc`) from "
         "reports/metrics/*.json, reports/benchmarks.json and pipeline/paper_figures.yaml. Do not edit: "
         "`make repro` rewrites it. -->", "",
         f"Measured on the embedded default (simulated campaigns, seed {get(metrics, 'simulate', 'seed') or NA}) as "
         "committed with this code. Each stage's markdown "
         "report in `reports/` explains its figures.", "", "## At a glance", "",
         *_table(("what", "this pipeline", "paper / goal"), glance_rows(metrics, paper)), "",
         "## What the numbers say", "", *findings(metrics, paper), "",
         *_table(("controller", "ETE share of the per-step bound", "ETE share of the oracle's", "mean climb rate",
                  "peak motor temperature"),
                 sweep_rows(metrics.get("evaluate", {}))), "",
         "## Beside the paper", "",
         "The paper's figures were measured on the authors' hardware; these in closed loop on this project's plant "
         "(`reports/evaluation.md` says how). They are not the same experiment.", "",
         *_table(("figure", "paper", "this pipeline"), paper_rows(metrics, paper)), "",
         "## Where the paper contradicts itself or physics", "",
         "Where an issue and the paper disagree, the issues were followed. Where the paper contradicts itself or "
         "physics, this is what we found (this plant's figures from `reports/metrics/plant_report.json`, computed "
         "by `pipeline/physics` on the datasheet vehicle, ISA, fixed pitch, unless quoted from the paper):", "",
         *contradictions(metrics, paper), "",
         "## Benchmarks", "",
         "`make bench` (`reports/benchmarks.json`; every key in `reports/benchmarks.md`). Timings are medians of "
         "repeats on a shared 2-core machine; never asserted in tests.", "",
         *_table(("key", "what", "measured", "goal"), [(k, w, fn(benchmarks or {}), goal) for k, w, fn, goal in BENCH]),
         ""]
    return "\n".join(L)


def read_inputs(paths: Paths) -> tuple[dict[str, dict], dict]:
    """The metrics dicts (a missing file is an empty dict: its figures print ``n/a``) and the benchmarks."""
    def read(f: Path) -> dict:
        if not f.is_file():
            return {}
        try:
            return json.loads(f.read_text(encoding="utf-8"))
        except json.JSONDecodeError as e:
            raise ValueError(f"{f}: not valid JSON ({e.msg}, line {e.lineno}); rerun the stage that writes it") from e
    return {k: read(paths.metrics(k)) for k in METRICS}, read(paths.reports / "benchmarks.json")


def write(paths: Paths) -> dict[str, Any]:
    """Render docs/results.md from the committed metrics (atomically); return the stage's own metrics."""
    metrics, bench = read_inputs(paths)
    text = render(metrics, bench, paper.FIGURES)
    atomicio.write_text(paths.root / OUT, text)
    summary = {"output": OUT.as_posix(), "bytes": len(text.encode("utf-8")),
               "metrics_missing": [k for k, v in metrics.items() if not v], "benchmarks_missing": not bench,
               "na_cells": len(re.findall(rf"(?<![\w/]){re.escape(NA)}(?![\w/])", text))}
    atomicio.write_json(paths.metrics("results_doc"), summary)
    return summary
