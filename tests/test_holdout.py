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
    """Every dvc.yaml dependency under data/processed/dataset: train and quantize read the three split files (not the
    folder, whose holdout.parquet and ledger change with every added campaign), holdout reads holdout.parquet."""
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    reads = {n: sorted(d for d in (s.get("deps") or []) if str(d).startswith("data/processed/dataset"))
             for n, s in stages.items()}
    splits = [f"data/processed/dataset/{s}.parquet" for s in ("test", "train", "val")]
    assert {n: d for n, d in reads.items() if d} == {"train": splits, "quantize": splits,
                                                      "holdout": ["data/processed/dataset/holdout.parquet"]}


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
    # the campaign trained on (nothing held out now): the runs say so instead of keeping a stale list
    assert set(tracking.log_holdout({"rows": 0, "campaigns": {}}, run_file, tmp_path)) == {"fp32", "parent"}
    assert client.get_run(child.info.run_id).data.tags["holdout.campaigns"] == ""
    assert tracking.log_holdout({"rows": 0, "campaigns": {}}, run_file, tmp_path) == {}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A small HAARN (both variants) trained and quantized on synthetic data, as the stages write them."""
    from pipeline.deploy import quantize
    from pipeline.learn import train

    root = tmp_path_factory.mktemp("repo")
    (root / "dvc.yaml").write_text("stages: {}\n")
    splits = train.synthetic_dataset(3000, seed=4)
    params = {"seed": 389, "train": {"epochs": 4, "batch_size": 128}, "quantize": {}}
    train.run_stage(root, params, splits=splits, track=False)
    quantize.run_stage(root, params, splits=splits, track=False)
    return root, splits


def test_stage_scores_fp32_and_the_deployed_int8_and_hands_the_scores_to_mlflow(trained, monkeypatch):
    from pipeline import tracking
    from pipeline.deploy.int8_reference import load_int8_reference
    from pipeline.learn.dataset import HOLDOUT
    from pipeline.learn.model import load_haarn, output_errors

    root, splits = trained
    held = splits["test"].assign(campaign=np.where(np.arange(len(splits["test"])) % 3 == 0, "new_a", "new_b"))
    (root / "data" / "processed" / "dataset").mkdir(parents=True, exist_ok=True)
    held.to_parquet(root / "data" / "processed" / "dataset" / f"{HOLDOUT}.parquet")
    calls = []
    monkeypatch.setattr(tracking, "log_holdout", lambda m, run_file, r: calls.append((m, run_file)) or {})
    m = holdout.run_stage(root)
    assert sorted(m["campaigns"]) == ["new_a", "new_b"] and m["rows"] == len(held)
    fp32, int8 = load_haarn(root / "models" / "haarn_fp32.pt"), load_int8_reference(root / "models" / "haarn_int8")
    rows = held[held["campaign"] == "new_a"]
    x = rows[list(fp32.input_columns)].to_numpy(np.float32)
    want_fp32, want_int8 = output_errors(fp32(x), rows), output_errors(int8(x), rows)
    got = m["campaigns"]["new_a"]
    for k, v in want_fp32.items():
        assert got["haarn_fp32"][k] == pytest.approx(v)
    for k, v in want_int8.items():
        assert got["haarn_int8"][k] == pytest.approx(v)
    assert got["haarn_int8"]["omega_rmse_rpm"] != got["haarn_fp32"]["omega_rmse_rpm"]   # two models, not one twice
    assert got["haarn_paper_fp32"]["omega_rmse_rpm"] != got["haarn_fp32"]["omega_rmse_rpm"]
    assert 0.0 <= got["haarn_fp32"]["outside_support_share"] <= 1.0
    assert json.loads((root / "reports" / "metrics" / "holdout.json").read_text()) == json.loads(json.dumps(m))
    assert len(calls) == 1 and calls[0][0] is m and calls[0][1] == root / "models" / "haarn_run.json"
    holdout.run_stage(root, track=False)
    assert len(calls) == 1
