"""The label search of a batch (paper §3.2): grid (:mod:`.grid`), exact refinement (:mod:`.refine`), the
max-thrust fallback where T_req is out of reach, and the thermal bound (:mod:`.thermal`); and of many batches
in ``config.workers`` threads (:func:`label_all`)."""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from ..physics.params import PlantParams
from ..progress import progress as _progress
from .grid import grid_guide, max_thrust_pair
from .problem import EXTRA_COLUMNS, LABEL_COLUMNS, LabelConfig, LabelInputs
from .refine import BestPoint, assign_rows, refine
from .table import RotorTable, rotor_table
from .thermal import apply_thermal_bound, capped_inputs, thermal_labels


def label_arrays(inp: LabelInputs, params: PlantParams, config: LabelConfig, table: RotorTable | None = None):
    """Label a batch of samples; returns (dict of label arrays, stats dict).

    The ETE optimum is searched under I ≤ min(I_rating, I_thermal) with I_thermal the sample's own thermal
    limit (``current_limit_a``): first under the rating alone; the samples whose optimum draws more than their
    thermal limit are searched again with the limit as a per-sample cap. Where a capped optimum exists it is the
    label (``label_reason`` "thermal_bound"); where no feasible pair delivers T_req under the thermal limit the
    rating-limited optimum stays the label and the sample is flagged "thermal_conflict" (the thrust the sample
    needs exceeds what the thermal limit allows: the controller reports such a conflict in flight)."""
    table = table or rotor_table(params, config)
    n = len(inp)
    if n and inp.current_cap_a is None:
        thermal = thermal_labels(inp, params, config)
        i_lim0 = thermal[0]
        out, stats = label_arrays_capped(inp, params, config, table, thermal)      # the rating only
        over = np.asarray(out["label_feasible"], bool) & (out["motor_phase_current_opt_a"] > i_lim0)
        stats["thermal_bound"] = 0
        stats["thermal_conflict"] = 0
        if over.any():
            sel = np.flatnonzero(over)
            # fallback=False: a capped search that finds no feasible pair leaves the rating-limited optimum as the
            # label (apply_thermal_bound), so its max-thrust fallback pair would be computed and thrown away
            capped, _ = label_arrays_capped(capped_inputs(inp, sel, i_lim0[sel]), params, config, table,
                                            tuple(x[sel] for x in thermal), fallback=False)
            stats["thermal_bound"], stats["thermal_conflict"] = apply_thermal_bound(out, capped, sel)
        return out, stats
    return label_arrays_capped(inp, params, config, table)


def label_arrays_capped(inp: LabelInputs, params: PlantParams, config: LabelConfig, table: RotorTable,
                        thermal=None, fallback: bool = True):
    """The search under the rating and ``inp.current_cap_a`` (None: the rating only); ``thermal``: the
    samples' (I_limit, state, I_safe) when already computed. ``fallback=False``: samples with no feasible pair get
    no max-thrust pair (their operating-point columns are the refinement's, not a label; ``label_feasible`` is False
    and ``label_reason`` "thrust_unreachable"): for the thermal re-search, whose infeasible rows are not used. On
    motors at the thermal floor the fallback was ~75 % of the search's time (2026-12-24, docs/scaling.md)."""
    n = len(inp)
    if n == 0:
        return {c: np.array([]) for c in LABEL_COLUMNS + EXTRA_COLUMNS}, {"domega_rpm": 0.0, "bracket_deg": 0.0}
    grid = grid_guide(inp, params, table, config)
    best, best_ok, domega, bracket = refine(inp, grid, params, table, config)
    reason = np.where(best_ok, "ok", "thrust_unreachable").astype(object)
    # Samples the grid or the refinement could not serve: the max-thrust feasible pair, flagged.
    bad = ~best_ok
    if fallback and bad.any():
        sel = np.flatnonzero(bad)
        op_max = max_thrust_pair(inp.take(sel), params, table, grid.k_idx[sel], grid.k_w[sel], grid.a[sel], config)
        # A sample whose max thrust exceeds T_req but the search missed would be a bug: say so.
        missed = op_max.feasible & (op_max.thrust_n >= inp.thrust_req_n[sel] * (1 + config.thrust_tol_frac))
        reason[sel[missed]] = "search_missed"
        best = assign_rows(best, sel, BestPoint(*(getattr(op_max, f) for f in BestPoint._fields)))
    i_lim, state, i_safe = thermal if thermal is not None else thermal_labels(inp, params, config)
    out = {
        "thrust_req_n": inp.thrust_req_n,
        "omega_opt_rpm": best.omega_rpm.astype(float),
        "pitch_opt_deg": best.pitch_deg.astype(float),
        "current_limit_a": i_lim,
        "current_safe_a": i_safe,
        "label_feasible": best_ok,
        "ete_opt_g_per_w": best.ete_g_per_w.astype(float),
        "thrust_opt_n": best.thrust_n.astype(float),
        "p_elec_opt_w": best.p_elec_w.astype(float),
        "motor_phase_current_opt_a": best.current_a.astype(float),
        "label_reason": reason,
        "current_limit_state": state,
        "density_kgm3": inp.density_kgm3,
    }
    ok_dom = domega[best_ok]
    stats = {"domega_rpm": float(ok_dom.max()) if ok_dom.size else 0.0,
             "bracket_deg": float(bracket[best_ok].max()) if best_ok.any() else 0.0,
             "grid_unreachable": int((~grid.any_ok).sum())}
    return out, stats


def label_all(inp: LabelInputs, params: PlantParams, config: LabelConfig, progress: bool = True,
              table: RotorTable | None = None):
    """Label all samples in chunks of ``config.chunk``, in ``config.workers`` threads when there is more than
    one chunk (``table``: the rotor table, e.g. loaded from the label_table@ stage; None builds it).

    Threads, not processes: the search's time is in the numba kernels (grid, refinement, thermal limit, the
    BEMT), which release the GIL, so the threads run in parallel; there is no pool to fork (~0.1 s per call
    on this machine, more than the search of a short campaign) and nothing to pickle. A chunk's labels do
    not depend on the other samples of its chunk, so they do not depend on ``chunk`` or ``workers`` either."""
    table = table or rotor_table(params, config)
    n = len(inp)
    bounds = [(s, min(s + config.chunk, n)) for s in range(0, n, max(config.chunk, 1))]
    batches = [inp.take(slice(s, e)) for s, e in bounds]

    def work(batch: LabelInputs):
        return label_arrays(batch, params, config, table)

    every = max(1, len(batches) // 10)
    if config.workers > 1 and len(batches) > 1:
        with ThreadPoolExecutor(min(config.workers, len(batches)), thread_name_prefix="labels") as pool:
            results = list(_progress(pool.map(work, batches), "labels chunk", total=len(batches), every=every,
                                     enabled=progress))
    else:
        results = [work(b) for b in _progress(batches, "labels chunk", every=every, enabled=progress)]
    if not results:
        return label_arrays(inp, params, config, table)
    out = {k: np.concatenate([r[0][k] for r in results]) for k in results[0][0]}
    stats = {"domega_rpm": max(r[1]["domega_rpm"] for r in results),
             "bracket_deg": max(r[1]["bracket_deg"] for r in results),
             "grid_unreachable": sum(r[1]["grid_unreachable"] for r in results)}
    return out, stats
