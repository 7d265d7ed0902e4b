"""The ``evaluate`` stage's run: load the calibrated and true plants and the models, fly the schedule and the
envelope, measure, write reports/evaluation.md, its tables and figures, and reports/metrics/evaluate.json.

With ``reuse`` (the stage passes ``data/evaluation/baselines.pkl``, made by ``evaluate_baselines``), the baseline
controllers' runs are taken from that store instead of being flown again (``pipeline.evaluation.baselines``)."""
from __future__ import annotations

import contextlib
import time
from pathlib import Path

from .. import atomicio
from ..config import Paths
from ..physics.params import PlantParams
from ..closedloop.harness import batch_invariant
from .baselines import fingerprint, load_store, plants, reusing
from .controllers import Models, build_controller, load_models
from .diagnostics import loop_gain
from .envelope import envelope
from .metrics import json_safe, summarise
from .report import write_outputs
from .runner import run_all
from .schedule import HAARN_CONTROLLERS, stage_config


def _named(path: Path, root: Path) -> str:
    """``path`` as the metrics name it: relative to the repository when inside it (no machine paths in git)."""
    p, r = Path(path).resolve(), Path(root).resolve()
    return Paths(r).rel(p) if p.is_relative_to(r) else str(p)


def run_stage(root: Path, params: dict, quick: bool = False, overrides: dict | None = None,
              out_root: Path | None = None, models: Models | None = None, calibrated: PlantParams | None = None,
              true_params: PlantParams | None = None, mlflow_log: bool = True, reuse: Path | None = None) -> dict:
    """The stage: artifacts from ``root`` (models/), outputs under ``out_root`` (default ``root``): reports/evaluation.md,
    reports/evaluation/*.csv, reports/figures/evaluation/*.png, reports/metrics/evaluate.json; MLflow on the model's run.
    ``reuse``: a baselines store (``baselines.run_baselines``) whose runs are taken instead of flown."""

    out_root = Path(out_root or root)
    cfg = stage_config(params, quick, overrides)
    if int(cfg["seeds"]) < 1:
        raise ValueError("params.yaml evaluate.seeds: must be >= 1")

    # The closed loop flies the simulated vehicle's production unit (issue 12), controlled from its calibration.
    calibrated, true_params = plants(root, params, calibrated, true_params)
    models = models or load_models(root)
    store, why = None, None
    if reuse is not None:
        store, why = load_store(reuse, fingerprint(cfg, calibrated, true_params, int(params.get("seed", 0)),
                                                   params.get("fusion") or {}))
        if why:
            print(f"evaluate: {why}", flush=True)
    t0 = time.perf_counter()
    with reusing(store) if store is not None else contextlib.nullcontext():
        specs, results = run_all(cfg, calibrated, true_params, models, int(params.get("seed", 0)),
                                 params.get("fusion") or {}, workers=int(cfg["workers"]),
                                 batched=bool(cfg["batched"]))
        metrics = summarise(specs, results, cfg)
        metrics["envelope"] = envelope(cfg, calibrated, true_params, models,
                                       int(params.get("seed", 0)), params.get("fusion") or {}, int(cfg["workers"]))
    metrics["wall_s"] = time.perf_counter() - t0
    if store is not None:
        metrics["reuse"] = {**store.counts(), "store": _named(reuse, root), "used": why is None,
                            "baselines_wall_s": store.meta.get("wall_s")}
    metrics["runs"] = int(sum(len(v) for v in results.values()))
    metrics["seeds"] = int(cfg["seeds"])
    metrics["haarn_diagnostics"] = {c: loop_gain(getattr(models, c), build_controller(
        c, cfg, calibrated, true_params, models, calibrated.vehicle.mtow_kg), calibrated, cfg)
        for c in HAARN_CONTROLLERS if getattr(models, c) is not None}
    # How Table 4's inference time was measured per model: a batch-invariant model is called once per tick for all
    # vehicles of a work unit, each charged the call's wall time / rows (its amortised per-vehicle cost, lower than
    # a single-row call's latency); the others once per vehicle and tick (single-row latency).
    metrics["inference_timing"] = {
        name: ("batched: one call per tick for all vehicles of a scenario, time / rows"
               if bool(cfg["batched"]) and getattr(models, name) is not None
               and batch_invariant(getattr(models, name), models.training_range) else "one single-row call per tick")
        for name in ("haarn_fp32", "haarn_int8")}
    write_outputs(metrics, specs, results, cfg, out_root, mlflow_log=mlflow_log, run_file=Paths(root).models / "haarn_run.json")
    atomicio.write_json(Paths(out_root).metrics("evaluate"), json_safe(metrics))
    return metrics

