"""Stage ``evaluate``: closed-loop scenarios of the paper's §5 (Tables 1–4, Fig. 4/5/6) and fault cases.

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
"""
from __future__ import annotations

import multiprocessing as mp
import resource
import time
from collections import Counter
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd
import torch
from scipy import stats

from .. import atomicio, procutil
from ..closedloop import envelope as EV
from ..closedloop.bound import bound_ticks
from ..closedloop.envelope import EnvelopeConfig
from ..config import Paths, dataclass_from_dict
from ..control import Observation, load_calibrated
from ..control.autopilot import AutopilotController
from ..control.haarn import (CURRENT_LIMIT_MODES, DEMAND_CAPS, OMEGA_SOURCES, GuardConfig, HaarnController,
                            TrainingRange)
from ..control.lookup import LookupTableController
from ..control.oracle import OracleController
from ..control.pid import PidController
from .report import write_outputs
from ..int8_reference import load_int8_reference
from ..model import load_haarn
from ..physics import atmosphere, plant
from ..physics.params import G0_MPS2, NOMINAL_BUS_V, PlantParams
from ..progress import progress as _progress
from ..scenarios import Fault, Scenario, _windows, batch_invariant, max_thrust_per_rotor_n, run, run_batch
from ..sim.true_plant import simulated_vehicle, true_plant as _sim_true_plant
from ..vehicles import calibrated_path

# haarn_fp32 / haarn_int8: the default learned controller `haarn` (direct set-point, non-looping inputs) in
# FP32 and through the integer INT8 reference; haarn_paper: the paper's 7-input feed-forward (§3.5), measured.
CONTROLLERS = ("pid", "lookup", "autopilot", "haarn_paper", "haarn_fp32", "haarn_int8", "oracle")
HAARN_CONTROLLERS = ("haarn_paper", "haarn_fp32", "haarn_int8")
BOUND_TABLES = ("table1", "sweep")     # tables whose ETE is stated against the per-tick static bound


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


def steady_metrics(ticks: pd.DataFrame, steady_from_s: float) -> dict:
    d = ticks[(ticks.t_s >= steady_from_s) & ~ticks.leap]
    req, thr = d.thrust_req_n.to_numpy(), d.thrust_n.to_numpy()
    return {
        "thrust_loss_pct": float(100.0 * np.mean((req - thr) / req)),
        "rpi_n": float(np.sqrt(np.mean((req - thr) ** 2))),
        "avg_speed_rpm": float(d.omega_rpm.mean()),
        "avg_current_a": float(d.motor_phase_current_a.mean()),
        "ete_g_per_w": float(np.sum(thr / G0_MPS2 * 1000.0) / np.sum(d.p_elec_w)),
        "pitch_deg": float(d.pitch_deg.mean()),
        "alt_error_rms_m": float(np.sqrt(np.mean((d.alt_m - ticks.alt_m.iloc[0]) ** 2))),
        "climb_rate_mps": _climb_rate(d),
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
    descent inflow — it is not a hover figure."""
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


# ------------------------------------------------------------------------------------------- setup
# The ``evaluate`` section of params.yaml, read like every other section: a dataclass per level, unknown keys
# rejected at every level with the nearest valid one (``config.dataclass_from_dict``). ``DEFAULTS`` is its dict.
@dataclass(frozen=True)
class LeapConfig:
    settle_s: float = 10.0
    leap_s: float = 60.0
    burst_s: float = 1.0


@dataclass(frozen=True)
class Table1Config:
    alt_m: float = 4000.0
    temp_c: float = 10.0
    duration_s: float = 20.0
    steady_from_s: float = 10.0


@dataclass(frozen=True)
class Table2Config:
    alt_m: float = 4000.0
    temp_c: float = 10.0
    hover_s: float = 1.5
    step_s: float = 4.0
    step_fraction: float = 0.8


@dataclass(frozen=True)
class Table3Config:
    alt_m: float = 4500.0
    temp_c: float = 5.0
    duration_s: float = 1800.0
    threshold_c: float = 90.0
    tether_voltage_v: float = NOMINAL_BUS_V
    leap: LeapConfig = field(default_factory=LeapConfig)


@dataclass(frozen=True)
class SweepConfig:
    altitudes_m: tuple = (0, 1000, 2000, 3000, 4000, 4500, 5000, 5500)
    duration_s: float = 600.0
    tether_voltage_v: float = NOMINAL_BUS_V
    # settle_s > steady_from_s: the engagement transient from the neutral trim (up to ~4 s for the PID at
    # 4000 m, plus the altitude recovery) is outside the window over which ETE and thrust loss are averaged.
    leap: LeapConfig = field(default_factory=lambda: LeapConfig(20.0, 120.0, 1.0))
    steady_from_s: float = 10.0


@dataclass(frozen=True)
class FaultsConfig:
    alt_m: float = 4000.0
    temp_c: float = 10.0
    duration_s: float = 12.0
    start_s: float = 4.0
    length_s: float = 4.0
    baro_spike_pa: float = 3000.0
    controllers: tuple = ("haarn_fp32",)


@dataclass(frozen=True)
class EvaluateConfig:
    seeds: int = 5
    static_current_limit_a: float = 80.0
    dt_plant_s: float = 0.01
    gust_sigma_mps: float = 0.3
    workers: int = 2
    # all controllers and seeds of a scenario as one batch of vehicles (bit-identical to the per-run loop)
    batched: bool = True
    table1: Table1Config = field(default_factory=Table1Config)
    table2: Table2Config = field(default_factory=Table2Config)
    table3: Table3Config = field(default_factory=Table3Config)
    sweep: SweepConfig = field(default_factory=SweepConfig)
    faults: FaultsConfig = field(default_factory=FaultsConfig)
    lookup_altitudes_m: tuple = (0, 1000, 2000, 3000, 4000, 5000, 6000)
    guard: dict = field(default_factory=dict)        # pipeline.control.haarn.GuardConfig (checked there)
    # where `haarn` (FP32 and INT8, not haarn_paper) takes its speed set-point: "rotor_map" = the calibrated rotor's
    # speed for the demand at the network's collective (physics-guided head), "network" = the network's ω output
    haarn_omega_source: str = "rotor_map"
    # how `haarn`'s learned I_limit acts (pipeline.control.haarn.CURRENT_LIMIT_MODES): "sustained" = checked against
    # the commanded point's steady need (conflict events), the ESC clamp stays static; "instantaneous" = the ESC clamp
    haarn_current_limit: str = "sustained"
    # what `haarn` is asked for above the vehicle's capacity (pipeline.control.haarn.DEMAND_CAPS): "capacity" =
    # min(T_dem, the calibrated plant's max steady thrust in the sensed air), "none" = T_dem as it is
    haarn_demand_cap: str = "capacity"
    # the flight envelope (pipeline.closedloop.envelope.EnvelopeConfig, checked there): static always, closed loop
    # (capacity at the saturated altitude-hold demand, one pool of batches) unless closed_loop: false
    envelope: dict = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: dict | None, where: str = "params.yaml evaluate") -> "EvaluateConfig":

        cfg = dataclass_from_dict(cls, d, where)
        GuardConfig.from_dict(cfg.guard)                          # same check, same sentence (evaluate.guard)
        EnvelopeConfig.from_dict(cfg.envelope, f"{where}.envelope")
        if cfg.haarn_omega_source not in OMEGA_SOURCES:
            raise ValueError(f"{where}.haarn_omega_source: {cfg.haarn_omega_source!r} is not one of {OMEGA_SOURCES}")
        if cfg.haarn_demand_cap not in DEMAND_CAPS:
            raise ValueError(f"{where}.haarn_demand_cap: {cfg.haarn_demand_cap!r} is not one of {DEMAND_CAPS}")
        if cfg.haarn_current_limit not in CURRENT_LIMIT_MODES:
            raise ValueError(f"{where}.haarn_current_limit: {cfg.haarn_current_limit!r} is not one of "
                             f"{CURRENT_LIMIT_MODES}")
        return cfg

    def to_dict(self) -> dict:
        return asdict(self)


DEFAULTS: dict[str, Any] = EvaluateConfig().to_dict()


def merge(base: dict, over: dict | None) -> dict:
    out = dict(base)
    for k, v in (over or {}).items():
        out[k] = merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


@dataclass
class Models:
    haarn_fp32: Callable | None            # the default `haarn` (FP32)
    haarn_int8: Callable | None            # the same model through the integer INT8 reference
    training_range: Any                    # of haarn_fp32 (and its INT8), with the guard's support set
    haarn_paper: Callable | None = None    # the paper's 7-input variant (FP32)
    paper_training_range: Any = None
    input_quantities: tuple | None = None        # Observation fields of haarn's inputs (default: the model's)
    paper_input_quantities: tuple | None = None


def build_controller(name: str, cfg: dict, calibrated: PlantParams, true_params: PlantParams, models: Models,
                     mass_kg: float):

    ilim = float(cfg["static_current_limit_a"])
    if name == "pid":
        return PidController(calibrated, ilim)
    if name == "lookup":
        return LookupTableController(calibrated, ilim, cfg["lookup_altitudes_m"])
    if name == "autopilot":
        return AutopilotController(calibrated, ilim)
    if name == "oracle":
        return OracleController(true_params, ilim)
    if name in HAARN_CONTROLLERS:
        model = getattr(models, name)
        if model is None:
            raise FileNotFoundError(f"evaluate: no {name} model loaded")
        paper = name == "haarn_paper"
        rng = models.paper_training_range if paper else models.training_range
        q = models.paper_input_quantities if paper else models.input_quantities
        if q is None:
            q = getattr(models.haarn_paper if paper else models.haarn_fp32, "input_quantities", None)
        return HaarnController(name, model, rng, calibrated, ilim, mass_kg * G0_MPS2 / calibrated.vehicle.n_rotors,
                               GuardConfig.from_dict(cfg["guard"]), mode="feedforward" if paper else "direct",
                               input_quantities=q,
                               omega_source="network" if paper else cfg.get("haarn_omega_source", "rotor_map"),
                               current_limit_mode="instantaneous" if paper
                               else cfg.get("haarn_current_limit", "sustained"),
                               demand_cap="none" if paper else cfg.get("haarn_demand_cap", "capacity"))
    raise ValueError(f"evaluate: unknown controller {name!r} (known: {CONTROLLERS})")


def scenarios(cfg: dict, true_params: PlantParams) -> dict[str, list]:
    """Scenario specs by table (each a list of Scenario; the sweep one per altitude)."""

    base = {"dt_plant_s": cfg["dt_plant_s"], "gust_sigma_mps": cfg["gust_sigma_mps"]}
    common = {**base, "table": "table1"}
    m = true_params.vehicle.mtow_kg
    t1, t2, t3, sw, fa = cfg["table1"], cfg["table2"], cfg["table3"], cfg["sweep"], cfg["faults"]
    out = {"table1": [Scenario("table1", t1["alt_m"], t1["temp_c"], t1["duration_s"], mass_kg=m,
                               substeps_from_s=float(t1["steady_from_s"]), **common)]}
    t_max = max_thrust_per_rotor_n(t2["alt_m"], t2["temp_c"], 40.0, true_params, cfg["static_current_limit_a"])
    common = {**base, "table": "table2"}
    out["table2"] = [Scenario("table2", t2["alt_m"], t2["temp_c"], t2["hover_s"] + t2["step_s"], mode="rig", mass_kg=m,
                              step_at_s=t2["hover_s"], step_thrust_n=t2["step_fraction"] * t_max, **common)]
    common = {**base, "table": "table3"}
    out["table3"] = [Scenario("table3", t3["alt_m"], t3["temp_c"], t3["duration_s"], mass_kg=m,
                              tether_voltage_v=t3["tether_voltage_v"], leap=t3["leap"], threshold_c=t3["threshold_c"],
                              stop_on_protection=True, **common)]
    common = {**base, "table": "sweep"}
    out["sweep"] = [Scenario(f"sweep_{int(a)}", float(a), float(atmosphere.isa(float(a)).temp_k) - 273.15,
                             sw["duration_s"], mass_kg=m, tether_voltage_v=sw["tether_voltage_v"], leap=sw["leap"],
                             threshold_c=t3["threshold_c"], substeps_from_s=float(sw["steady_from_s"]), **common)
                    for a in sw["altitudes_m"]]
    kinds = {"gps_outage": 0.0, "baro_spike": fa["baro_spike_pa"], "nan_sensor": 0.0, "stuck_esc": 0.0}
    common = {**base, "table": "faults"}
    out["faults"] = [Scenario(f"fault_{k}", fa["alt_m"], fa["temp_c"], fa["duration_s"], mass_kg=m,
                              faults=[Fault(k, fa["start_s"], fa["length_s"], mag)], **common) for k, mag in kinds.items()]
    out["_t_max_n"] = t_max
    return out


# Shared by every job of one run_all call. Set before the worker pool forks, so the models and plant parameters
# are inherited by the workers instead of being pickled into every job.
_SHARED: dict[str, Any] = {}


def _job(job):
    """One (scenario, controller, seed) run through the per-run loop (``scenarios.run``, the reference)."""

    sc, name, seed = job
    g = _SHARED
    ctrl = build_controller(name, g["cfg"], g["calibrated"], g["true_params"], g["models"], sc.mass_kg)
    r = run(sc, ctrl, g["true_params"], seed, fusion_params=g["fusion"], model_params=g["calibrated"])
    return _with_bound(sc, [r])[0]


def _with_bound(sc, results: list) -> list:
    """Add each run's per-step static bound (``p_bound_w``, and the transient bus power ``p_transient_w``,
    pipeline.closedloop.bound) over its steady window for the tables whose ETE is stated against it (NaN
    elsewhere), from the run's logged plant steps (dropped afterwards: they stay in the worker)."""

    g = _SHARED
    table = getattr(sc, "table", None)
    for r in results:
        r.ticks["p_bound_w"] = np.nan
        r.ticks["p_transient_w"] = np.nan
        if table in BOUND_TABLES and len(r.ticks):
            pb, pt, r.bound = bound_ticks(r.ticks, r.substeps, g["true_params"],
                                          from_s=float(g["cfg"][table]["steady_from_s"]))
            r.ticks["p_bound_w"], r.ticks["p_transient_w"] = pb, pt
        r.substeps = None
    return results


def _unit(unit):
    """One work unit: every (controller, seed) of one scenario as one batch (``scenarios.run_batch``)."""

    sc, pairs = unit
    g = _SHARED
    members = [(build_controller(name, g["cfg"], g["calibrated"], g["true_params"], g["models"], sc.mass_kg), seed)
               for name, seed in pairs]
    return _with_bound(sc, run_batch(sc, members, g["true_params"], fusion_params=g["fusion"],
                                     model_params=g["calibrated"]))


def _die_with_parent_one_thread(parent_pid: int):
    """Pool initializer: the worker exits when the stage dies (procutil), and runs torch on one thread."""
    procutil.die_with_parent(parent_pid)
    torch.set_num_threads(1)     # one intra-op thread per worker: the pool already uses every core


def run_all(cfg: dict, calibrated: PlantParams, true_params: PlantParams, models: Models, base_seed: int,
            fusion: dict | None = None, controllers=CONTROLLERS, tables=("table1", "table2", "table3", "sweep", "faults"),
            workers: int = 1, batched: bool = True):
    """Every (scenario, controller, seed) run; seeds are ``base_seed·1000 + k``, k < ``cfg["seeds"]``, the same
    for every controller (common random numbers: each controller meets the same noise and gusts).

    ``batched`` (default): one work unit per scenario — all its controllers and seeds advance as one batch of
    vehicles (``scenarios.run_batch``, results bit-identical to the per-run loop); otherwise one unit per run
    (``scenarios.run``). Units go to ``workers`` forked processes, longest first (the pool's tail stays short)."""
    specs = scenarios(cfg, true_params)
    jobs = []
    for table in tables:
        names = cfg["faults"]["controllers"] if table == "faults" else controllers
        for sc in specs[table]:
            for name in names:
                if name not in controllers:
                    continue
                for k in range(int(cfg["seeds"])):
                    jobs.append((table, (sc, name, base_seed * 1000 + k)))
    if batched:
        groups: dict[int, list[int]] = {}
        for i, (_, (sc, _, _)) in enumerate(jobs):
            groups.setdefault(id(sc), []).append(i)
        units = [(jobs[ix[0]][1][0], [(jobs[i][1][1], jobs[i][1][2]) for i in ix]) for ix in groups.values()]
        unit_jobs = list(groups.values())
        cost = [sum(_cost(sc, name) for name, _ in pairs) for sc, pairs in units]
        fn = _unit
    else:
        units = [j for _, j in jobs]
        unit_jobs = [[i] for i in range(len(jobs))]
        cost = [_cost(sc, name) for sc, name, _ in units]
        fn = _job
    order = sorted(range(len(units)), key=lambda i: -cost[i])
    _SHARED.clear()
    _SHARED.update(cfg=cfg, calibrated=calibrated, true_params=true_params, models=models, fusion=fusion)
    todo = [units[i] for i in order]
    if workers > 1 and len(units) > 1:
        _warm_up(calibrated, true_params)     # compiled kernels and the thrust map, inherited by the forks
        with mp.get_context("fork").Pool(min(workers, len(units)), initializer=_die_with_parent_one_thread,
                                  initargs=procutil.pool_initargs()) as pool:
            # imap keeps the order of map; a line per ~5 % of the work when not on a terminal
            done = list(_progress(pool.imap(fn, todo, chunksize=1), "evaluate scenario batch", total=len(todo),
                                  every=max(1, len(todo) // 20)))
    else:
        done = [fn(u) for u in _progress(todo, "evaluate scenario batch", every=max(1, len(todo) // 20))]
    outs: list = [None] * len(jobs)
    for i, r in zip(order, done):
        for job_index, res in zip(unit_jobs[i], r if batched else [r]):
            outs[job_index] = res
    results: dict[str, list] = {t: [] for t in tables}
    for (table, _), r in zip(jobs, outs):
        results[table].append(r)
    return specs, results


def envelope(cfg: dict, calibrated: PlantParams, true_params: PlantParams, models: Models, base_seed: int,
             fusion: dict | None, workers: int, controllers=CONTROLLERS) -> dict:
    """``evaluate.json.envelope.<controller>.{closed_loop, static}`` (pipeline.closedloop.envelope), the MTOM
    gain at 4500 m over the best fixed-pitch baseline, the method, the grid's margins and the wall time."""

    t0, c0 = time.perf_counter(), _cpu_s()
    ecfg = EV.EnvelopeConfig.from_dict(cfg.get("envelope"))
    names = [c for c in controllers if c not in HAARN_CONTROLLERS or getattr(models, c) is not None]
    thr = float(cfg["table3"]["threshold_c"])
    ilim = float(cfg["static_current_limit_a"])
    by_policy = {}      # the static figures depend only on the pitch policy: fixed or variable
    for c in names:
        pol = c in EV.FIXED_PITCH
        if pol not in by_policy:
            by_policy[pol] = EV.static_envelope(c, true_params, ecfg, thr, ilim)
    static = {c: dict(by_policy[c in EV.FIXED_PITCH]) for c in names}
    cl = {c: {k: float("nan") for k in EV.KEYS} for c in names}
    detail: dict = {}
    seeds = [base_seed * 1000 + k for k in range(max(1, min(ecfg.seeds, int(cfg["seeds"]))))]
    if ecfg.closed_loop:
        def run_units(units):
            """All test points in one pool, longest first (the thermal hovers), results in the given order."""
            _SHARED.clear()
            _SHARED.update(cfg=cfg, calibrated=calibrated, true_params=true_params, models=models, fusion=fusion)
            cost = [sum(_cost(sc, name) for name, _ in pairs) for sc, pairs in units]
            order = sorted(range(len(units)), key=lambda i: -cost[i])
            todo = [units[i] for i in order]
            if workers > 1 and len(units) > 1:
                _warm_up(calibrated, true_params)
                with mp.get_context("fork").Pool(min(workers, len(units)), initializer=_die_with_parent_one_thread,
                                                 initargs=procutil.pool_initargs()) as pool:
                    done = list(_progress(pool.imap(_unit, todo, chunksize=1), "evaluate envelope batch",
                                          total=len(todo), every=max(1, len(todo) // 10)))
            else:
                done = [_unit(u) for u in todo]
            out = [None] * len(units)
            for i, r in zip(order, done):
                out[i] = r
            return out
        cl, detail = EV.closed_loop_envelope(names, static, run_units, ecfg, cfg, seeds)
    out: dict = {c: {"closed_loop": cl[c], "static": static[c]} for c in names}
    fixed = [c for c in names if c in EV.FIXED_PITCH]
    out["_method"] = (
        "Closed loop: can the controller hold altitude at this mass? At the envelope's edge the altitude hold sits "
        "on its clamp and demands m(g + a_max)/n; the vehicle holds iff the thrust the controller then delivers "
        "covers the weight. Each test point is that situation in the harness's rig mode (vehicle clamped, v_z = 0, "
        "full loop otherwise: sensors, EKF, controller built for m, speed loop, true plant), demand stepped at "
        f"t = 0, mean thrust over {ecfg.rig_steady_from_s:g}-{ecfg.rig_s:g} s, {len(seeds)} common-random-number "
        f"seed(s), gusts σ = {ecfg.gust_sigma_mps:g} m/s (capacity, not gust rejection); the figure is the zero of "
        "the margin n·T/(m g) − 1, interpolated linearly on a grid shared by all controllers "
        f"({ecfg.mass_step_kg:g} kg; {ecfg.alt_step_m:g} m from {ecfg.alt_min_m:g} m to 11 000 m). Thermal mass: "
        f"{ecfg.thermal_duration_s / 60:g}-min free hovers with quasi-static leaps ({ecfg.leap['settle_s']:g} s "
        f"settle, {ecfg.leap['leap_s']:g} s leaps, {ecfg.leap['burst_s']:g} s bursts), "
        f"{max(1, min(ecfg.thermal_seeds, len(seeds)))} seed(s), {ecfg.thermal_mass_step_kg:g} kg grid, the peak "
        f"PT1000 reading interpolated to {thr:g} °C (a run that ends more than {ecfg.thermal_alt_band_m:g} m below "
        "its start cannot hover there and fails). All test points of all controllers run in one pool of batches "
        "(one batch of vehicles per point), no bisection. Static: the steady-state capability of each pitch policy "
        "on the true plant. ISA air, tether 44.4 V (pipeline/closedloop/envelope.py)." if ecfg.closed_loop else
        "Static only (evaluate.envelope.closed_loop: false): the steady-state capability of each pitch policy on "
        "the true plant, ISA air, tether 44.4 V (pipeline/closedloop/envelope.py).")
    out["_grid"] = detail
    if fixed:
        for mode in ("closed_loop", "static"):
            vals = {c: out[c][mode]["mtom_kg_at_4500m"] for c in fixed}
            best = max(vals, key=lambda c: vals[c] if np.isfinite(vals[c]) else -1.0)
            base = vals[best]
            gain = {c: out[c][mode]["mtom_kg_at_4500m"] - base for c in names if c not in fixed}
            og = gain.get("oracle", float("nan"))
            share = {c: (100.0 * g / og if np.isfinite(og) and og > 0 else float("nan")) for c, g in gain.items()}
            out.setdefault("_mtom_gain_4500m", {})[mode] = {
                "best_fixed": best, "best_fixed_mtom_kg": base, "gain_kg": gain, "share_of_oracle_gain_pct": share,
                "haarn_share_of_oracle_gain_pct": share.get("haarn_fp32", float("nan"))}
        out["_mtom_gain_4500m"].update(out["_mtom_gain_4500m"]["closed_loop"])
    out["_wall_s"] = time.perf_counter() - t0
    out["_cpu_s"] = _cpu_s() - c0          # this process and its (reaped) pool workers: load-independent cost
    return out


def _cpu_s() -> float:

    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def _warm_up(calibrated: PlantParams, true_params: PlantParams) -> None:
    """A 0.1 s run in the parent before the pool forks: the numba kernels (plant step, BEMT, EKF) are loaded and
    verified once, and the sea-level thrust map of the calibrated plant is built once, instead of in each worker."""

    run_batch(Scenario("warm_up", 1000.0, 10.0, 0.1), [(PidController(calibrated, 80.0), 0)], true_params,
              model_params=calibrated)


def _cost(sc, name: str) -> float:
    """Rough relative cost of one run (full-rate simulated seconds; the oracle's search costs ~2x)."""
    full = sum(b - a for a, b in _windows(sc))
    return full * (2.0 if name == "oracle" else 1.0)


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
            sr["ss_current_a"] = float(final.motor_phase_current_a.mean())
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
SWEEP_STEADY_2 = ("pitch_deg", "avg_current_a", "climb_rate_mps", "alt_error_rms_m")


def _by_altitude(specs: dict, results: dict, cfg: dict) -> dict:
    """Fig. 6: controller -> altitude (m, as a string) -> figures over the seeds."""
    sw = cfg["sweep"]
    out: dict[str, dict] = {}
    for sc in specs["sweep"]:
        rs_alt = [r for r in results["sweep"] if r.scenario == sc.name]
        for c, rs in _by_controller(rs_alt).items():
            per = []
            for r in rs:
                s = steady_metrics(r.ticks, sw["steady_from_s"])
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
                            "demand_saturated_ticks": 0})
                d["runs"] += 1
                for k, v in r.fallback_events.items():
                    d["trips"][k] = d["trips"].get(k, 0) + int(v)
                # ticks the PID flew (failed checks and the recovery hysteresis), over full-rate ticks
                d["pid_ticks"] += int((~r.ticks.haarn_active[~r.ticks.leap]).sum())
                d["ticks"] += int((~r.ticks.leap).sum())
                d["conflicts"] += int(r.conflicts.get("thermal_thrust_conflict", 0))
                d["conflict_ticks"] += int(r.conflicts.get("thermal_thrust_conflict_ticks", 0))
                d["demand_saturated_ticks"] += int(r.conflicts.get("demand_saturated_ticks", 0))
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

def loop_gain(model, controller, calibrated: PlantParams, cfg: dict, d_omega_rpm: float = 50.0) -> dict:
    """The static loop gain of a learned controller at the Table 1 hover point, measured on the model itself.

    Along the fixed-pitch steady states of the calibrated plant around the hover trim, speed ω and the ESC input
    current I(ω) move together; the controller's commanded speed is read at ω ± Δω with the telemetry those
    steady states produce (everything else held), and

        G = Δω_sp / Δω          (0 if no input sees ω or I; G → 1 means the set-point follows the measured speed)

    A gain near 1 makes the measured-speed loop marginal: the network reads the thrust it is producing and
    answers the speed that produces it (issue 11). Reported with ∂ω_opt/∂ω and ∂ω_opt/∂I separately."""

    t1 = cfg["table1"]
    m = calibrated.vehicle.mtow_kg
    env = plant.Environment.from_pressure(float(atmosphere.isa(t1["alt_m"]).pressure_pa), t1["temp_c"], 40.0)
    t_rotor = m * G0_MPS2 / calibrated.vehicle.n_rotors
    pitch = calibrated.vehicle.fixed_pitch_deg
    w0 = float(plant.solve_omega_for_thrust(t_rotor, pitch, env.density_kgm3, env.temp_c, calibrated.rotor))

    def obs_at(w):
        op = plant.steady_state(w, pitch, env.density_kgm3, env.temp_c, t1["temp_c"], NOMINAL_BUS_V, calibrated)
        return Observation(1.0, t1["alt_m"], 0.0, env.pressure_pa, t1["temp_c"] + 6.0, t1["temp_c"], 40.0, w,
                           float(op.bus_current_a), NOMINAL_BUS_V, t1["temp_c"], t_rotor,
                           motor_phase_current_a=float(op.current_a))

    def y_of(o):
        return np.asarray(model(controller.inputs(o)[None, :]), float)[0]

    o0, op_, om_ = obs_at(w0), obs_at(w0 + d_omega_rpm), obs_at(w0 - d_omega_rpm)
    y0 = y_of(o0)
    gain = float((y_of(op_)[0] - y_of(om_)[0]) / (2 * d_omega_rpm))
    out = {"mode": controller.mode, "inputs": list(controller.input_quantities), "omega_hover_rpm": w0,
           "x_hover": controller.inputs(o0).tolist(), "y_hover": y0.tolist(), "static_loop_gain": gain}
    for field_, key, h in (("omega_rpm", "domega_opt_domega", d_omega_rpm),
                           ("esc_input_current_a", "domega_opt_dcurrent_rpm_per_a", 2.0)):
        a_, b_ = copy_obs(o0, **{field_: getattr(o0, field_) + h}), copy_obs(o0, **{field_: getattr(o0, field_) - h})
        out[key] = float((y_of(a_)[0] - y_of(b_)[0]) / (2 * h))
    return out


def copy_obs(o, **changes):
    return replace(o, **changes)


def load_models(root: Path):
    """The default ``haarn`` (FP32 and its INT8 integer reference: two distinct models, one set of inputs) and
    the paper's variant."""

    fp32 = load_haarn(root / "models" / "haarn_fp32.pt")
    int8 = load_int8_reference(root / "models" / "haarn_int8")
    meta_cols = (getattr(getattr(int8, "model", None), "meta", None) or {}).get("input_columns")
    if meta_cols is not None and tuple(meta_cols) != tuple(fp32.input_columns):
        raise ValueError(f"models/haarn_int8: inputs {meta_cols} differ from models/haarn_fp32.pt's "
                         f"{list(fp32.input_columns)} (run `dvc repro quantize`)")
    paper = load_haarn(root / "models" / "haarn_paper_fp32.pt")
    return Models(fp32, int8, TrainingRange.from_model(fp32), paper, TrainingRange.from_model(paper),
                  tuple(fp32.input_quantities), tuple(paper.input_quantities))


QUICK = {"seeds": 2, "table3": {"duration_s": 300.0}, "sweep": {"duration_s": 120.0}}


def stage_config(params: dict, quick: bool = False, overrides: dict | None = None) -> dict:
    """DEFAULTS ← params.yaml ``evaluate`` ← (``--quick``) ← ``overrides``, read through :class:`EvaluateConfig`
    (a misspelt key at any level fails with the nearest valid key)."""
    EvaluateConfig.from_dict(params.get("evaluate") or {})
    cfg = merge(DEFAULTS, params.get("evaluate") or {})
    if quick:
        cfg = merge(cfg, QUICK)
    cfg = merge(cfg, overrides or {})
    return EvaluateConfig.from_dict(cfg, "evaluate (params.yaml with overrides)").to_dict()


def run_stage(root: Path, params: dict, quick: bool = False, overrides: dict | None = None,
              out_root: Path | None = None, models: Models | None = None, calibrated: PlantParams | None = None,
              true_params: PlantParams | None = None, mlflow_log: bool = True) -> dict:
    """The stage: artifacts from ``root`` (models/), outputs under ``out_root`` (default ``root``): reports/evaluation.md,
    reports/evaluation/*.csv, reports/figures/evaluation/*.png, reports/metrics/evaluate.json; MLflow on the model's run."""

    out_root = Path(out_root or root)
    cfg = stage_config(params, quick, overrides)
    if int(cfg["seeds"]) < 1:
        raise ValueError("params.yaml evaluate.seeds: must be >= 1")

    # The closed loop flies the simulated vehicle's production unit (issue 12), controlled from its calibration.
    calibrated = calibrated or load_calibrated(calibrated_path(simulated_vehicle(params), root))
    if true_params is None:
        true_params = _sim_true_plant(params, root)[0]
    models = models or load_models(root)
    t0 = time.perf_counter()
    specs, results = run_all(cfg, calibrated, true_params or PlantParams(), models, int(params.get("seed", 0)),
                             params.get("fusion") or {}, workers=int(cfg["workers"]),
                             batched=bool(cfg["batched"]))
    metrics = summarise(specs, results, cfg)
    metrics["envelope"] = envelope(cfg, calibrated, true_params or PlantParams(), models,
                                   int(params.get("seed", 0)), params.get("fusion") or {}, int(cfg["workers"]))
    metrics["wall_s"] = time.perf_counter() - t0
    metrics["runs"] = int(sum(len(v) for v in results.values()))
    metrics["seeds"] = int(cfg["seeds"])
    metrics["haarn_diagnostics"] = {c: loop_gain(getattr(models, c), build_controller(
        c, cfg, calibrated, true_params or PlantParams(), models, calibrated.vehicle.mtow_kg), calibrated, cfg)
        for c in HAARN_CONTROLLERS if getattr(models, c) is not None}
    # How Table 4's inference time was measured per model: a batch-invariant model is called once per tick for all
    # vehicles of a work unit, each charged the call's wall time / rows (its amortised per-vehicle cost, lower than
    # a single-row call's latency); the others once per vehicle and tick (single-row latency).
    metrics["inference_timing"] = {
        name: ("batched: one call per tick for all vehicles of a scenario, time / rows"
               if bool(cfg["batched"]) and getattr(models, name) is not None
               and batch_invariant(getattr(models, name), models.training_range) else "one single-row call per tick")
        for name in ("haarn_fp32", "haarn_int8")}
    write_outputs(metrics, specs, results, cfg, out_root, mlflow_log=mlflow_log, run_file=root / "models" / "haarn_run.json")
    atomicio.write_json(Paths(out_root).metrics("evaluate"), json_safe(metrics))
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
