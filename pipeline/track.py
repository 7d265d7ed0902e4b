"""Stage ``track``: the model's MLflow runs own their evaluation, also when DVC skipped ``evaluate``.

A retrained model that is byte-identical leaves ``evaluate`` cached, but it is a new MLflow run. This stage
depends on ``models/haarn_run.json`` (a new training's run id) and on the evaluation outputs, and logs
the cached evaluation onto the runs of the model in ``dvc.lock`` (``tracking.log_evaluation``: idempotent,
so a run ``evaluate`` already logged is left as it is). It checks that the evaluation was made with this
model (the ``dvc.lock`` md5 of ``models/haarn_fp32.pt`` in ``evaluate``'s deps) and says so when not.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import pandas as pd

from .config import Paths
from . import tracking
from .tracking import dvc_lock_hashes

TABLES = ("table1", "table2", "table3", "table4")


def evaluated_model_md5(root: Path) -> str | None:
    paths = Paths(root)
    return dvc_lock_hashes("evaluate", root).get(paths.rel(paths.models / "haarn_fp32.pt"))


def run_stage(root: Path) -> dict[str, str]:
    paths = Paths(root)
    metrics_path = paths.metrics("evaluate")
    run_file = paths.models / "haarn_run.json"
    if not metrics_path.is_file():
        raise FileNotFoundError(f"{metrics_path}: missing (run `dvc repro evaluate`)")
    if not tracking.read_run_file(run_file).get("run_id"):
        print(f"track: {run_file} names no MLflow run (training was not tracked) — nothing to log")
        return {}
    model = paths.models / "haarn_fp32.pt"
    locked = evaluated_model_md5(root)
    actual = tracking.file_md5(model) if model.is_file() else None
    tags = {"evaluation.model_md5": str(locked)}
    if locked and actual and locked != actual:
        print(f"track: reports/metrics/evaluate.json was made with models/haarn_fp32.pt md5 {locked}, the model "
              f"is now {actual}: not logged (run `dvc repro evaluate`)", file=sys.stderr)
        return {}
    ev = paths.reports / "evaluation"
    tables = {t: pd.read_csv(ev / f"{t}.csv") for t in TABLES if (ev / f"{t}.csv").is_file()}
    figures = sorted((paths.figures / "evaluation").glob("*.png"))
    by = json.loads(metrics_path.read_text()).get("by_altitude") or {}
    return tracking.log_evaluation(by, run_file, root, tables=tables, figures=figures, extra_tags=tags,
                                   source="track")
