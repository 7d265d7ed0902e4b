"""The evaluation's figures (paper §5: Tables 1–4, Fig. 4/5/6, the fault cases) from the runs' tick series.

Metric definitions (pure functions on tick time series; T = true total thrust, T_req = the thrust the
mission demands: m g in hover, the demand profile on the rig):

* thrust loss rate      100 · mean((T_req − T)/T_req) over the steady window (signed: negative = excess)
* feed-forward deficit  100 · (T_req − T_ff)/T_req, T_ff = true steady thrust at the controller's open-loop
                        command for T_req (what the outer loop's integrator must make up)
* RPI                   RMSE(T_req − T) over the steady window (N)
* response time         first time after which |T − T_req| ≤ 5 % T_req holds to the end (from engagement)
* ETE                   Σ(T/g·1000) / Σ P_elec over the steady window (g/W at the bus)
* step response         y = (T − T_0)/(T_ss − T_0), T_0 mean before the step, T_ss mean of the last second:
                        overshoot 100·(max y − 1); rise time t(y ≥ 0.9) − t(y ≥ 0.1); settling time: last
                        time |y − 1| > 2 %, from the step
* thermal               peak PT1000 reading; time to protection (reading ≥ threshold; censored at the
                        duration); average rise rate (T_peak − T_env)/t_end (°C/min)
* confidence interval   mean ± t_{0.975, n−1} s/√n over seeds (half-width reported as ``<figure>_ci95``)

The per-run figures, then Tables 1–4, the sweep by altitude (Fig. 6), the fault cases, the guard and the bound
check aggregated over the seeds (``summarise`` → reports/metrics/evaluate.json).
"""
from __future__ import annotations

from collections import Counter
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

from ..physics.params import G0_MPS2
from .schedule import BOUND_TABLES


# ------------------------------------------------------------------------------------------- metrics
def ci95(values) -> tuple[float, float]:
    """(mean, half-width of the 95 % Student-t interval); half-width 0 for one value, NaN for none."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if len(v) == 0:
        return float("nan"), float("nan")
    if len(v) == 1:
        return float(v[0]), 0.0
    return float(v.mean()), float(stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v)))


def step_response(t_s, y, t_step_s: float, band: float = 0.02, pre_s: float = 0.5, final_s: float = 1.0) -> dict:
    """Overshoot (%), rise time (10–90 %, s) and settling time (±band, s from the step) of ``y``."""
    t, y = np.asarray(t_s, float), np.asarray(y, float)
    pre = y[(t < t_step_s) & (t >= t_step_s - pre_s)]
    y0 = float(pre.mean()) if len(pre) else float(y[0])
    yss = float(y[t >= t[-1] - final_s].mean())
    if abs(yss - y0) < 1e-9:
        return {"overshoot_pct": float("nan"), "rise_time_s": float("nan"), "settling_time_s": float("nan")}
    after = t >= t_step_s
    ta, yn = t[after], (y[after] - y0) / (yss - y0)
    overshoot = max(0.0, float(yn.max()) - 1.0) * 100.0
    i10, i90 = np.argmax(yn >= 0.1), np.argmax(yn >= 0.9)
    rise = float(ta[i90] - ta[i10]) if (yn >= 0.9).any() else float("nan")
    out = np.abs(yn - 1.0) > band
    settling = float(ta[np.nonzero(out)[0][-1] + 1] - t_step_s) if out.any() and out.nonzero()[0][-1] + 1 < len(ta) \
        else (0.0 if not out.any() else float("nan"))
    return {"overshoot_pct": overshoot, "rise_time_s": rise, "settling_time_s": settling}


def settle_time(t_s, y, target, band: float = 0.02, t0_s: float = 0.0) -> float:
    """First time (from ``t0_s``) after which |y − target| ≤ band·|target| holds to the end; NaN if never."""
    t, y = np.asarray(t_s, float), np.asarray(y, float)
    target = np.broadcast_to(np.asarray(target, float), y.shape)
    out = np.abs(y - target) > band * np.abs(target)
    if not out.any():
        return 0.0
    last = np.nonzero(out)[0][-1]
    return float(t[last + 1] - t0_s) if last + 1 < len(t) else float("nan")


def steady_metrics(ticks: pd.DataFrame, steady_from_s: float, climb_until_s: float | None = None) -> dict:
    """The steady figures over the full-rate ticks from ``steady_from_s``. ``climb_until_s`` (the thermal sweep: its
    settle window's end): ``climb_rate_mps`` over [``steady_from_s``, ``climb_until_s``] only, the continuous hold
    before the first leap, and ``climb_rate_bursts_mps`` over the bursts after it (see :func:`_climb_rate`)."""
    d = ticks[(ticks.t_s >= steady_from_s) & ~ticks.leap]
    req, thr = d.thrust_req_n.to_numpy(), d.thrust_n.to_numpy()
    return {
        "thrust_loss_pct": float(100.0 * np.mean((req - thr) / req)),
        "rpi_n": float(np.sqrt(np.mean((req - thr) ** 2))),
        "avg_speed_rpm": float(d.omega_rpm.mean()),
        "avg_current_a": float(d.motor_phase_current_a.mean()),   # the paper's Table 1 key: motor PHASE current
        "ete_g_per_w": float(np.sum(thr / G0_MPS2 * 1000.0) / np.sum(d.p_elec_w)),
        "pitch_deg": float(d.pitch_deg.mean()),
        "alt_error_rms_m": float(np.sqrt(np.mean((d.alt_m - ticks.alt_m.iloc[0]) ** 2))),
        "climb_rate_mps": _climb_rate(d if climb_until_s is None else d[d.t_s <= climb_until_s]),
        **({} if climb_until_s is None else {"climb_rate_bursts_mps": _climb_rate(d[d.t_s > climb_until_s])}),
        # the set-point's spread over the window: a limit cycle shows here (a steady hover: tens of rpm)
        "omega_sp_std_rpm": float(d.omega_sp_rpm.std(ddof=0)),
        **_bound_figures(d),
    }


def _bound_figures(d: pd.DataFrame) -> dict:
    """ETE of the per-tick static bound over the same ticks and the controller's share of it (NaN without it)."""
    if "p_bound_w" not in d or not np.isfinite(d.p_bound_w.to_numpy(float)).all() or not len(d):
        return {"ete_bound_g_per_w": float("nan"), "ete_share_of_bound_pct": float("nan")}
    thr = d.thrust_n.to_numpy(float) / G0_MPS2 * 1000.0
    ete, ete_b = thr.sum() / d.p_elec_w.sum(), thr.sum() / d.p_bound_w.sum()
    return {"ete_bound_g_per_w": float(ete_b), "ete_share_of_bound_pct": float(100.0 * ete / ete_b)}


def _climb_rate(d: pd.DataFrame) -> float:
    """Mean climb rate (m/s) over consecutive full-rate ticks (leaps freeze the altitude, so they are skipped):
    a vehicle that cannot hold altitude shows a steady negative value, and its ETE is then flattered by the
    descent inflow — it is not a hover figure. In the thermal sweep the figure is taken over the settle window
    only (``steady_metrics``' ``climb_until_s``): over 1-s bursts right after a leap (a step of the motor
    temperature the vehicle never sees in flight) the oracle's own 95 % CI over 5 seeds was ±0.20…0.36 m/s
    (docs/evaluation.md, 2026-12-24, second session); the bursts' climb is reported beside it
    (``climb_rate_bursts_mps``)."""
    t, h = d.t_s.to_numpy(), d.alt_m.to_numpy()
    if len(t) < 2:
        return float("nan")
    dt, dh = np.diff(t), np.diff(h)
    ok = dt < 0.075
    return float(dh[ok].sum() / dt[ok].sum()) if ok.any() else float("nan")


def _active_share(ticks: pd.DataFrame) -> float:
    """Share of full-rate ticks on which the HAARN guard let the model act (0 for the other controllers)."""
    d = ticks[~ticks.leap]
    return float(d.haarn_active.mean()) if len(d) else float("nan")


def thermal_metrics(ticks: pd.DataFrame, t_env_c: float, duration_s: float, protection_s: float | None) -> dict:
    t_end = protection_s if protection_s is not None else float(ticks.t_s.max())
    peak = float(np.nanmax(ticks.surface_meas_c))
    return {"motor_temp_peak_c": peak, "winding_temp_peak_c": float(ticks.motor_temp_c.max()),
            "time_to_protection_min": (protection_s if protection_s is not None else duration_s) / 60.0,
            "protection_triggered": float(protection_s is not None),
            "temp_rise_rate_c_per_min": (peak - t_env_c) / max(t_end / 60.0, 1e-9)}


# ------------------------------------------------------------------------------------------- aggregate
def _agg(per_seed: list[dict]) -> dict:
    out = {}
    for key in per_seed[0]:
        mean, half = ci95([d[key] for d in per_seed])
        out[key], out[f"{key}_ci95"] = mean, half
    return out


def _by_controller(rs: list) -> dict[str, list]:
    """Runs grouped by controller, in the order the controllers first appear."""
    return {c: [r for r in rs if r.controller == c] for c in dict.fromkeys(r.controller for r in rs)}


def _table1(results: dict, cfg: dict) -> dict:
    t1 = cfg["table1"]
    return {c: _agg([{**steady_metrics(r.ticks, t1["steady_from_s"]),
                      "response_time_ms": 1e3 * settle_time(r.ticks.t_s, r.ticks.thrust_n, r.ticks.thrust_req_n, band=0.05),
                      "ff_thrust_deficit_pct": r.ff_thrust_deficit_pct,
                      "haarn_active_share": _active_share(r.ticks)} for r in rs])
            for c, rs in _by_controller(results["table1"]).items()}


def _table2(specs: dict, results: dict) -> dict:
    sc = specs["table2"][0]
    rows = {}
    for c, rs in _by_controller(results["table2"]).items():
        per = []
        for r in rs:
            d = r.ticks
            sr = step_response(d.t_s, d.thrust_n, sc.step_at_s)
            final = d[d.t_s >= d.t_s.max() - 1.0]
            sr["thrust_loss_pct"] = float(100 * np.mean((final.thrust_req_n - final.thrust_n) / final.thrust_req_n))
            sr["ss_current_a"] = float(final.motor_phase_current_a.mean())    # Table 2 key: motor PHASE current
            per.append(sr)
        rows[c] = _agg(per)
    return rows


def _table3(specs: dict, results: dict) -> dict:
    sc = specs["table3"][0]
    settle = float((sc.leap or {}).get("settle_s", 0.0))
    return {c: _agg([{**thermal_metrics(r.ticks, sc.temp_c, sc.duration_s, r.protection_s),
                      "climb_rate_mps": _climb_rate(r.ticks[(r.ticks.t_s >= settle / 2) & ~r.ticks.leap])}
                     for r in rs]) for c, rs in _by_controller(results["table3"]).items()}


TABLE4_FROM = (("table1", ("thrust_loss_pct", "ete_share_of_bound_pct", "ete_g_per_w", "response_time_ms")),
               ("table2", ("overshoot_pct",)), ("table3", ("motor_temp_peak_c",)))


def _table4(scenarios: dict, results: dict) -> dict:
    """Table 4: the FP32 and INT8 models' Table 1-3 figures and their median inference time."""
    t4 = {}
    for c in ("haarn_fp32", "haarn_int8"):
        if c not in scenarios["table1"]:
            continue
        t4[c] = {f"{k}{ci}": scenarios[table][c][f"{k}{ci}"] for table, keys in TABLE4_FROM for k in keys
                 for ci in ("", "_ci95")}
        inf = [x for r in results["table1"] if r.controller == c for x in r.inference_ms]
        t4[c]["inference_ms_median"] = float(np.median(inf)) if inf else float("nan")
        t4[c]["inference_ms_median_ci95"] = 0.0
    return t4


SWEEP_STEADY = ("ete_g_per_w", "thrust_loss_pct", "ete_bound_g_per_w", "ete_share_of_bound_pct", "omega_sp_std_rpm")
SWEEP_STEADY_2 = ("pitch_deg", "avg_current_a", "climb_rate_mps", "climb_rate_bursts_mps", "alt_error_rms_m")


def _by_altitude(specs: dict, results: dict, cfg: dict) -> dict:
    """Fig. 6: controller -> altitude (m, as a string) -> figures over the seeds."""
    sw = cfg["sweep"]
    out: dict[str, dict] = {}
    for sc in specs["sweep"]:
        rs_alt = [r for r in results["sweep"] if r.scenario == sc.name]
        for c, rs in _by_controller(rs_alt).items():
            per = []
            for r in rs:
                s = steady_metrics(r.ticks, sw["steady_from_s"], climb_until_s=float(sw["leap"]["settle_s"]))
                th = thermal_metrics(r.ticks, sc.temp_c, sc.duration_s, r.protection_s)
                per.append({**{k: s[k] for k in SWEEP_STEADY}, "motor_temp_peak_c": th["motor_temp_peak_c"],
                            **{k: s[k] for k in SWEEP_STEADY_2}, "haarn_active_share": _active_share(r.ticks)})
            out.setdefault(c, {})[str(int(sc.alt_m))] = _agg(per)
    return out


def _faults(specs: dict, results: dict) -> tuple[dict, dict]:
    """(guard_fallbacks, fault_outcomes) per injected fault kind."""
    fallbacks, outcomes = {}, {}
    for sc in specs["faults"]:
        kind = sc.faults[0].kind
        rs = [r for r in results["faults"] if r.scenario == sc.name]
        fallbacks[kind] = int(sum(sum(r.fallback_events.values()) for r in rs))
        outcomes[kind] = {
            "runs": len(rs), "crashed": int(sum(r.crashed for r in rs)),
            "runs_with_fallback": int(sum(bool(r.fallback_events) for r in rs)),
            "fallback_reasons": dict(sum((Counter(r.fallback_events) for r in rs), Counter())),
            "max_alt_error_m": float(max(np.max(np.abs(r.ticks.alt_m - sc.alt_m)) for r in rs)),
            "fallback_ticks": int(sum(sum(v for k, v in r.fallback_ticks.items() if k != "recovering") for r in rs))}
    return fallbacks, outcomes


def _guard_nominal(results: dict) -> dict:
    """The learned controllers' guard in the nominal scenarios: trips, ticks in pure PID, conflicts."""
    nominal: dict[str, dict] = {}
    for table in ("table1", "table2", "table3", "sweep"):
        for r in results.get(table, []):
            if r.controller.startswith("haarn"):
                d = nominal.setdefault(r.controller, {}).setdefault(
                    table, {"runs": 0, "trips": {}, "pid_ticks": 0, "ticks": 0, "conflicts": 0, "conflict_ticks": 0,
                            "demand_saturated_ticks": 0, "thermal_steer_ticks": 0})
                d["runs"] += 1
                for k, v in r.fallback_events.items():
                    d["trips"][k] = d["trips"].get(k, 0) + int(v)
                # ticks the PID flew (failed checks and the recovery hysteresis), over full-rate ticks
                d["pid_ticks"] += int((~r.ticks.haarn_active[~r.ticks.leap]).sum())
                d["ticks"] += int((~r.ticks.leap).sum())
                d["conflicts"] += int(r.conflicts.get("thermal_thrust_conflict", 0))
                d["conflict_ticks"] += int(r.conflicts.get("thermal_thrust_conflict_ticks", 0))
                d["demand_saturated_ticks"] += int(r.conflicts.get("demand_saturated_ticks", 0))
                d["thermal_steer_ticks"] += int(r.conflicts.get("thermal_steer_ticks", 0))
        for c, tabs in nominal.items():
            if table in tabs:
                tabs[table]["pid_tick_share"] = tabs[table]["pid_ticks"] / max(tabs[table]["ticks"], 1)
    return nominal


def _bound_check(results: dict, cfg: dict) -> dict:
    """The bound by construction: every run's ETE over its steady window against its own per-tick static bound."""
    shares = []
    for table in BOUND_TABLES:
        frm = float(cfg[table]["steady_from_s"])
        for r in results.get(table, []):
            if not r.crashed and "p_bound_w" in r.ticks:
                b = r.bound or {}
                shares.append((steady_metrics(r.ticks, frm)["ete_share_of_bound_pct"], table, r.scenario,
                               r.controller, r.seed, b.get("transient_pct", float("nan")),
                               b.get("delta_ke_j", float("nan"))))
    fin = [x for x in shares if np.isfinite(x[0])]
    worst = max(fin, key=lambda x: x[0]) if fin else None
    most = max(fin, key=lambda x: abs(x[5]) if np.isfinite(x[5]) else -1.0) if fin else None
    return {
        "runs": len(shares), "runs_without_bound": len(shares) - len(fin),
        "max_share_pct": float(worst[0]) if worst else float("nan"),
        "max_share_run": list(worst[1:5]) if worst else None,
        "runs_above_bound": int(sum(x[0] > 100.0 for x in fin)),
        # how far from steady each run was: its transient bus power (the rotor's acceleration through motor and
        # ESC) as a share of its bus power over the window, and its net rotor kinetic-energy change (6 rotors)
        "max_abs_transient_pct": float(abs(most[5])) if most else float("nan"),
        "max_abs_transient_run": list(most[1:5]) if most else None,
        "per_run": [{"table": x[1], "scenario": x[2], "controller": x[3], "seed": int(x[4]),
                     "share_of_bound_pct": float(x[0]), "transient_pct": float(x[5]), "delta_ke_j": float(x[6])}
                    for x in shares]}


def summarise(specs: dict, results: dict, cfg: dict) -> dict:
    """evaluate.json from the runs: Tables 1-4, Fig. 6 by altitude, faults, the guard, the bound check."""
    metrics: dict[str, Any] = {"scenarios": {}, "by_altitude": {}, "guard_fallbacks": {}, "crashed_runs": 0}
    all_runs = [r for rs in results.values() for r in rs]
    metrics["crashed_runs"] = int(sum(r.crashed for r in all_runs))
    metrics["crash_errors"] = sorted({r.error for r in all_runs if r.crashed})[:5]
    sc = metrics["scenarios"]
    if "table1" in results:
        sc["table1"] = _table1(results, cfg)
    if "table2" in results:
        sc["table2"] = _table2(specs, results)
    if "table3" in results:
        sc["table3"] = _table3(specs, results)
    if all(k in sc for k in ("table1", "table2", "table3")):
        sc["table4"] = _table4(sc, results)
    if "sweep" in results:
        metrics["by_altitude"] = _by_altitude(specs, results, cfg)
    if "faults" in results:
        metrics["guard_fallbacks"], outcomes = _faults(specs, results)
        if outcomes:
            metrics["fault_outcomes"] = outcomes
    metrics["guard_nominal"] = _guard_nominal(results)
    metrics["bound_check"] = _bound_check(results, cfg)
    metrics["t_max_per_rotor_n_table2"] = float(specs.get("_t_max_n", float("nan")))
    return metrics


def json_safe(obj):
    """NaN/inf → None (JSON null: a figure that is undefined for this run, e.g. no overshoot without a step);
    numpy scalars → Python numbers."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj
