"""The runs: every (scenario, controller, seed) of the schedule through the closed loop (``pipeline.closedloop.harness``),
one batch of vehicles per scenario, in a pool of forked workers; each run of Table 1 and the sweep gets its
per-tick static bound (``pipeline.closedloop.bound``)."""
from __future__ import annotations

import multiprocessing as mp
import sys
from typing import Any, Callable

import numpy as np

from .. import procutil
from ..closedloop.bound import bound_ticks
from ..control.capacity import shared_memo
from ..control.pid import PidController
from ..physics.params import PlantParams
from ..progress import progress as _progress
from ..closedloop.harness import Scenario, _windows, run, run_batch
from .controllers import Models, build_controller
from .schedule import BOUND_TABLES, CONTROLLERS, TABLES, jobs as schedule_jobs, scenarios


# Shared by every job of one run_all call. Set before the worker pool forks, so the models and plant parameters
# are inherited by the workers instead of being pickled into every job.
_SHARED: dict[str, Any] = {}


def _job(job):
    """One (scenario, controller, seed) run through the per-run loop (``harness.run``, the reference)."""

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
    """One work unit: every (controller, seed) of one scenario as one batch (``harness.run_batch``)."""

    sc, pairs = unit
    g = _SHARED
    members = [(build_controller(name, g["cfg"], g["calibrated"], g["true_params"], g["models"], sc.mass_kg), seed)
               for name, seed in pairs]
    return _with_bound(sc, run_batch(sc, members, g["true_params"], fusion_params=g["fusion"],
                                     model_params=g["calibrated"]))


def _die_with_parent_one_thread(parent_pid: int):
    """Pool initializer: the worker exits when the stage dies (procutil), and runs torch on one thread.

    torch is not imported here: a network to fly means the parent loaded it (``controllers.load_models``) before
    the fork, so the worker inherits the module; without one (``evaluate_baselines``) nothing runs torch and
    importing it would cost every worker ~2 s of CPU."""
    procutil.die_with_parent(parent_pid)
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)     # one intra-op thread per worker: the pool already uses every core


def share(cfg: dict, calibrated: PlantParams, true_params: PlantParams, models: Models, fusion: dict | None) -> None:
    """What every job of the next pool reads (``_SHARED``), set before the pool forks."""
    _SHARED.clear()
    _SHARED.update(cfg=cfg, calibrated=calibrated, true_params=true_params, models=models, fusion=fusion)


def run_units(fn: Callable, units: list, cost: list[float], label: str, every_share: int, workers: int) -> list:
    """``fn`` over ``units`` (after :func:`share`), longest first (the pool's tail stays short), in ``workers``
    forked processes when more than one; results in the order of ``units``. A progress line per ~1/``every_share``
    of the work when not on a terminal."""
    order = sorted(range(len(units)), key=lambda i: -cost[i])
    todo = [units[i] for i in order]
    every = max(1, len(todo) // every_share)
    if workers > 1 and len(units) > 1:
        g = _SHARED
        _warm_up(g["calibrated"], g["true_params"])     # compiled kernels and the thrust map, inherited by the forks
        # the capacity rule's memo misses shared by the workers (capacity.shared_memo): computed once per pool
        with shared_memo(), mp.get_context("fork").Pool(min(workers, len(units)),
                                                        initializer=_die_with_parent_one_thread,
                                                        initargs=procutil.pool_initargs()) as pool:
            done = list(_progress(pool.imap(fn, todo, chunksize=1), label, total=len(todo), every=every))  # map's order
    else:
        done = [fn(u) for u in _progress(todo, label, every=every)]
    out: list = [None] * len(units)
    for i, r in zip(order, done):
        out[i] = r
    return out


def run_batches(units: list, label: str, every_share: int, workers: int) -> list:
    """:func:`run_units` of ``_unit``: each unit a (scenario, [(controller, seed), …]) batch of vehicles."""
    cost = [sum(_cost(sc, name) for name, _ in pairs) for sc, pairs in units]
    return run_units(_unit, units, cost, label, every_share, workers)


def run_all(cfg: dict, calibrated: PlantParams, true_params: PlantParams, models: Models, base_seed: int,
            fusion: dict | None = None, controllers=CONTROLLERS, tables=TABLES, workers: int = 1, batched: bool = True):
    """Every (scenario, controller, seed) run; seeds are ``base_seed·1000 + k``, k < ``cfg["seeds"]``, the same
    for every controller (common random numbers: each controller meets the same noise and gusts).

    ``batched`` (default): one work unit per scenario — all its controllers and seeds advance as one batch of
    vehicles (``harness.run_batch``, results bit-identical to the per-run loop); otherwise one unit per run
    (``harness.run``). Units go to ``workers`` forked processes, longest first (the pool's tail stays short)."""
    specs = scenarios(cfg, true_params)
    jobs = schedule_jobs(cfg, specs, base_seed, controllers, tables)
    if batched:
        groups: dict[int, list[int]] = {}
        for i, (_, (sc, _, _)) in enumerate(jobs):
            groups.setdefault(id(sc), []).append(i)
        units = [(jobs[ix[0]][1][0], [(jobs[i][1][1], jobs[i][1][2]) for i in ix]) for ix in groups.values()]
        unit_jobs = list(groups.values())
    else:
        units = [j for _, j in jobs]
        unit_jobs = [[i] for i in range(len(jobs))]
    share(cfg, calibrated, true_params, models, fusion)
    label = "evaluate scenario batch"
    done = (run_batches(units, label, 20, workers) if batched else
            run_units(_job, units, [_cost(sc, name) for sc, name, _ in units], label, 20, workers))
    outs: list = [None] * len(jobs)
    for ix, r in zip(unit_jobs, done):
        for job_index, res in zip(ix, r if batched else [r]):
            outs[job_index] = res
    results: dict[str, list] = {t: [] for t in tables}
    for (table, _), r in zip(jobs, outs):
        results[table].append(r)
    return specs, results


def _warm_up(calibrated: PlantParams, true_params: PlantParams) -> None:
    """A 0.1 s run in the parent before the pool forks: the numba kernels (plant step, BEMT, EKF) are loaded and
    verified once, and the sea-level thrust map of the calibrated plant is built once, instead of in each worker."""

    run_batch(Scenario("warm_up", 1000.0, 10.0, 0.1), [(PidController(calibrated, 80.0), 0)], true_params,
              model_params=calibrated)


def _cost(sc, name: str) -> float:
    """Rough relative cost of one run (full-rate simulated seconds; the oracle's search costs ~2x)."""
    full = sum(b - a for a, b in _windows(sc))
    return full * (2.0 if name == "oracle" else 1.0)
