"""The held-out campaigns' scores (issue 15 item 4): per campaign and model, the label errors and the share of rows
outside the model's training support; and in dvc.yaml, only the `holdout` stage reads holdout.parquet."""
from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.learn import holdout
from pipeline.learn.model import TARGET_COLUMNS

ROOT = Path(__file__).resolve().parents[1]


class _Fixed:
    """A stand-in predictor: adds a known offset to the labels (read through the frame's index)."""

    input_columns = ("x0", "x1")

    def __init__(self, frame, offset, support=None):
        self.frame, self.offset, self.support = frame, np.asarray(offset, float), support
        self.normaliser = SimpleNamespace(x_min=np.array([0.0, 0.0]), x_max=np.array([10.0, 10.0]))

    def __call__(self, x):
        rows = self.frame.loc[np.isin(self.frame["x0"].to_numpy(), np.asarray(x)[:, 0])]
        return rows[list(TARGET_COLUMNS)].to_numpy(float) + self.offset


def _frame():
    n = 8
    return pd.DataFrame({"campaign": ["a"] * 3 + ["b"] * 5, "session": ["s0", "s0", "s1", "s0", "s0", "s1", "s1", "s2"],
                         "x0": np.arange(n, dtype=float), "x1": np.zeros(n),
                         "omega_opt_rpm": 3000.0 + np.arange(n), "pitch_opt_deg": 10.0 + 0 * np.arange(n),
                         "current_limit_a": 40.0 + 0 * np.arange(n), "current_safe_a": [45.0] * 4 + [35.0] * 4})


def test_scores_per_campaign_are_the_label_errors_of_each_campaign_s_rows():
    f = _frame()
    out = holdout.score_campaigns(f, {"m": _Fixed(f, [30.0, -0.5, 2.0])})
    assert list(out) == ["a", "b"]
    assert (out["a"]["rows"], out["a"]["sessions"], out["b"]["rows"], out["b"]["sessions"]) == (3, 2, 5, 3)
    for c in "ab":
        m = out[c]["m"]
        assert m["omega_rmse_rpm"] == pytest.approx(30.0) and m["pitch_rmse_deg"] == pytest.approx(0.5)
        assert m["current_limit_rmse_a"] == pytest.approx(2.0) and m["outside_support_share"] is None
    # I_limit 42 A against I_safe 45 A (rows 0-3) and 35 A (rows 4-7): a has none above, b 4 of 5
    assert out["a"]["m"]["thermal_violation_rate"] == 0.0 and out["b"]["m"]["thermal_violation_rate"] == pytest.approx(0.8)
    assert holdout.score_campaigns(f.iloc[:0], {"m": _Fixed(f, [0, 0, 0])}) == {}


def test_outside_support_share_uses_the_saved_points_dims_and_threshold():
    f = _frame()     # x0 = 0..7 normalised by 10: 0.0 .. 0.7; support point at 0 on dim 0 only, threshold 0.25
    support = {"points": np.array([[0.0]]), "threshold": 0.25, "dims": np.array([0.0])}
    share = holdout.outside_support_share(_Fixed(f, [0, 0, 0], support), f)
    assert share == pytest.approx(5 / 8)          # 0.3 .. 0.7 are beyond 0.25
    support_all = {"points": np.array([[0.0, 5.0]]), "threshold": 0.25, "dims": None}
    assert holdout.outside_support_share(_Fixed(f, [0, 0, 0], support_all), f) == 1.0   # x1 = 0 is 0.5 from 5/10


def test_only_the_holdout_stage_reads_the_held_out_rows():
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    readers = sorted(n for n, s in stages.items() if "data/processed/dataset/holdout.parquet" in (s.get("deps") or []))
    assert readers == ["holdout"]
    for name in ("train", "quantize", "evaluate"):
        assert "data/processed/dataset" not in stages[name]["deps"], f"{name} depends on the whole dataset folder"


def test_holdout_scores_are_logged_onto_the_model_s_runs_once(tmp_path):
    from mlflow import MlflowClient

    from pipeline import tracking

    mlflow = tracking.setup(tmp_path)
    with mlflow.start_run(run_name="parent") as parent:
        with mlflow.start_run(run_name="fp32", nested=True) as child:
            pass
    run_file = tmp_path / "haarn_run.json"
    run_file.write_text(json.dumps({"run_id": child.info.run_id, "parent_run_id": parent.info.run_id}))
    metrics = {"rows": 5, "campaigns": {"new": {"rows": 5, "sessions": 1,
                                                "haarn_fp32": {"omega_rmse_rpm": 91.5, "outside_support_share": None}}}}
    assert tracking.log_holdout({"rows": 0, "campaigns": {}}, run_file, tmp_path) == {}
    written = tracking.log_holdout(metrics, run_file, tmp_path)
    assert written == {"fp32": child.info.run_id, "parent": parent.info.run_id}
    client = MlflowClient()
    for run_id in written.values():
        run = client.get_run(run_id)
        assert run.data.metrics == {"holdout.new.haarn_fp32.omega_rmse_rpm": 91.5}
        assert run.data.tags["holdout.campaigns"] == "new"
    assert tracking.log_holdout(metrics, run_file, tmp_path) == {}       # the same scores: nothing written again
    metrics["campaigns"]["new"]["haarn_fp32"]["omega_rmse_rpm"] = 80.0
    assert set(tracking.log_holdout(metrics, run_file, tmp_path)) == {"fp32", "parent"}
    assert client.get_run(child.info.run_id).data.metrics["holdout.new.haarn_fp32.omega_rmse_rpm"] == 80.0
