"""Stage ``holdout``: the current models scored on the held-out campaigns (issue 15 item 4).

A campaign that ``params.yaml: dataset.train_campaigns`` does not name is held out (pipeline/learn/dataset.py):
its labeled rows are in ``data/processed/dataset/holdout.parquet`` and no model is trained on them. This stage
scores the deployed models on them, campaign by campaign, so that a data engineer who adds flights sees how the
model does there before deciding to train on them (``haarn campaign train <id>``), and without a retraining:
``train``, ``quantize`` and ``evaluate`` do not read the file.

Per held-out campaign and model (``haarn`` FP32, ``haarn`` INT8 through the integer-only reference that is
deployed, ``haarn_paper`` FP32): the label errors of :func:`pipeline.learn.model.output_errors` (RMSE of ω_opt,
δ_pitch and I_limit against the campaign's exhaustive-search labels, and the share of rows whose predicted
I_limit exceeds the calibrated thermal model's I_safe), and ``outside_support_share``: the share of rows farther
from the training inputs than the model's support threshold (the guard's ``out_of_support`` test, the same
distance: min-max-normalised inputs of ``SUPPORT_COLUMNS`` to the nearest saved support point), i.e. where the
guard would hand the controller over to the PID. Beside them, the same errors on the model's own test split
(``train.json``), the reference a held-out figure is read against. No truth is read: labels come from the
calibrated plant, as in training.

``python -m pipeline.stages.holdout`` writes ``reports/metrics/holdout.json`` (an empty ``campaigns`` when
nothing is held out) and logs it onto the current model's MLflow runs (parent and FP32: metrics
``holdout.<campaign>.<model>.<figure>``, the file as artifact ``holdout/holdout.json``; ``tracking.log_holdout``).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pandas as pd

from .. import atomicio
from ..config import Paths
from .dataset import HOLDOUT

MODELS = {"haarn_fp32": "haarn_fp32.pt", "haarn_paper_fp32": "haarn_paper_fp32.pt"}


def outside_support_share(predictor, frame: pd.DataFrame) -> float | None:
    """Share of ``frame``'s rows beyond the model's support threshold (None for a model without a support set)."""
    support = getattr(predictor, "support", None)
    if support is None or not len(frame):
        return None
    from scipy.spatial import cKDTree  # lazy: ~0.4 s to import

    norm = predictor.normaliser
    x_min, x_max = np.asarray(norm.x_min, float), np.asarray(norm.x_max, float)
    span = np.where(x_max - x_min > 1e-12, x_max - x_min, 1.0)
    x = (frame[list(predictor.input_columns)].to_numpy(float) - x_min) / span
    dims = [int(d) for d in np.asarray(support["dims"]).ravel()] if support.get("dims") is not None else None
    if dims is not None:
        x = x[:, dims]
    d, _ = cKDTree(np.asarray(support["points"], float)).query(x, k=1)
    return float(np.mean(d > float(support["threshold"])))


def score_campaigns(frame: pd.DataFrame, predictors: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """{campaign: {rows, sessions, <model>: output_errors + outside_support_share}} over ``frame``'s campaigns
    (sorted). ``predictors``: name -> callable on the rows of its ``input_columns`` (FP32 ``HaarnPredictor`` or
    an INT8 reference with ``input_columns`` set)."""
    from .model import output_errors  # lazy: model pulls torch (~2 s); nothing held out needs no network

    out: dict[str, dict[str, Any]] = {}
    if not len(frame):
        return out
    for cid, rows in frame.groupby(frame["campaign"].astype(str), sort=True):
        entry: dict[str, Any] = {"rows": int(len(rows)), "sessions": int(rows["session"].nunique())}
        for name, model in predictors.items():
            pred = model(rows[list(model.input_columns)].to_numpy(np.float32))
            entry[name] = {**output_errors(pred, rows), "outside_support_share": outside_support_share(model, rows)}
        out[str(cid)] = entry
    return out


class _Int8WithColumns:
    """The INT8 integer reference with the FP32 model's input columns and support (the same inputs)."""

    def __init__(self, reference: Callable, fp32):
        self.reference = reference
        self.input_columns = fp32.input_columns
        self.support = fp32.support
        self.normaliser = fp32.normaliser

    def __call__(self, x) -> np.ndarray:
        return self.reference(x)


def load_predictors(models_dir: Path) -> dict[str, Any]:
    from ..deploy.int8_reference import load_int8_reference  # lazy: only the stage loads the deployed INT8
    from .model import load_haarn  # lazy: model pulls torch (~2 s); nothing held out needs no network

    fp32 = load_haarn(models_dir / MODELS["haarn_fp32"])
    return {"haarn_fp32": fp32, "haarn_int8": _Int8WithColumns(load_int8_reference(models_dir / "haarn_int8"), fp32),
            "haarn_paper_fp32": load_haarn(models_dir / MODELS["haarn_paper_fp32"])}


def test_reference(train_metrics: dict[str, Any]) -> dict[str, Any]:
    """The models' own test-split errors from ``train.json`` (the figures a held-out campaign is read against)."""
    variants = train_metrics.get("variants") or {}
    return {"haarn_fp32": train_metrics.get("test"), "haarn_paper_fp32": (variants.get("haarn_paper") or {}).get("test")}


def run_stage(root: Path | None = None, track: bool = True) -> dict[str, Any]:
    """Score, write ``holdout.json`` and (``track``, when something is held out) log it onto the training's
    MLflow runs (``tracking.log_holdout``)."""
    paths = Paths(root)
    path = paths.dataset / f"{HOLDOUT}.parquet"
    if not path.is_file():
        raise FileNotFoundError(f"{paths.rel(path)}: missing; run `dvc repro dataset`")
    frame = pd.read_parquet(path)
    campaigns = {}
    if len(frame):
        from .model import add_derived_inputs  # lazy: model pulls torch (~2 s); nothing held out needs no network

        campaigns = score_campaigns(add_derived_inputs(frame), load_predictors(paths.models))
    train_json = paths.metrics("train")
    reference = test_reference(json.loads(train_json.read_text(encoding="utf-8"))) if train_json.is_file() else {}
    metrics = {"rows": int(len(frame)), "campaigns": campaigns, "test_split_reference": reference}
    atomicio.write_json(paths.metrics("holdout"), metrics)
    if track:
        from .. import tracking  # lazy: tracking pulls mlflow's configuration; only the logging path needs it

        tracking.log_holdout(metrics, paths.models / "haarn_run.json", paths.root)
    return metrics
