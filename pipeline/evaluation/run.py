"""The ``evaluate`` stage's run: load the calibrated and true plants and the models, fly the schedule and the
envelope, measure, write reports/evaluation.md, its tables and figures, and reports/metrics/evaluate.json."""
from __future__ import annotations

import time
from pathlib import Path

from .. import atomicio
from ..config import Paths
from ..control import load_calibrated
from ..physics.params import PlantParams
from ..scenarios import batch_invariant
from ..sim.true_plant import simulated_vehicle, true_plant as _sim_true_plant
from ..vehicles import calibrated_path
from .controllers import Models, build_controller, load_models
from .diagnostics import loop_gain
from .envelope import envelope
from .metrics import json_safe, summarise
from .report import write_outputs
from .runner import run_all
from .schedule import HAARN_CONTROLLERS, stage_config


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
    write_outputs(metrics, specs, results, cfg, out_root, mlflow_log=mlflow_log, run_file=Paths(root).models / "haarn_run.json")
    atomicio.write_json(Paths(out_root).metrics("evaluate"), json_safe(metrics))
    return metrics
