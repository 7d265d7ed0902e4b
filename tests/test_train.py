"""HAARN training (paper §3.4): hybrid loss, determinism, early stopping, data checks, MLflow run."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pipeline.learn import train
from pipeline.learn.model import INPUT_COLUMNS, load_haarn
from pipeline.learn.train import TrainConfig, hybrid_loss, synthetic_dataset, train_haarn


@pytest.fixture(autouse=True)
def _mlflow_env(tmp_path, monkeypatch):
    monkeypatch.setenv("MLFLOW_DISABLE_TELEMETRY", "true")
    monkeypatch.setenv("HAARN_MLFLOW_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")


@pytest.fixture(scope="module")
def small():
    return synthetic_dataset(1500, seed=5)


def test_hybrid_loss_formula():
    pred = torch.tensor([[0.1, 0.2, 0.9], [0.5, 0.5, 0.3]])
    target = torch.tensor([[0.0, 0.2, 0.8], [0.5, 0.7, 0.3]])
    safe = torch.tensor([0.7, 0.4])
    total, mse, heat = hybrid_loss(pred, target, safe, lambda_heat=10.0)
    exp_mse = ((0.1 ** 2 + 0.1 ** 2) + 0.2 ** 2) / 2
    exp_heat = (0.2 ** 2 + 0.0) / 2            # only the first sample exceeds its safe current
    assert mse.item() == pytest.approx(exp_mse, rel=1e-5)
    assert heat.item() == pytest.approx(exp_heat, rel=1e-5)
    assert total.item() == pytest.approx(exp_mse + 10 * exp_heat, rel=1e-5)
    _, _, none = hybrid_loss(pred, target, torch.tensor([1.0, 1.0]), 10.0)
    assert none.item() == 0.0


def test_same_seed_gives_identical_weights(small):
    cfg = TrainConfig(seed=11, epochs=3, batch_size=128)
    a = train_haarn(small["train"], small["val"], cfg, progress=False).model.state_dict()
    b = train_haarn(small["train"], small["val"], cfg, progress=False).model.state_dict()
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    c = train_haarn(small["train"], small["val"], TrainConfig(seed=12, epochs=3, batch_size=128),
                    progress=False).model.state_dict()
    assert not torch.equal(a["core.fc1.weight"], c["core.fc1.weight"])


def test_training_learns_and_early_stopping_restores_best(small):
    cfg = TrainConfig(seed=1, epochs=12, batch_size=64, early_stopping_patience=3)
    res = train_haarn(small["train"], small["val"], cfg, progress=False)
    h = res.history
    assert res.epochs_run == len(h) <= 12
    assert h[-1]["train_loss"] < h[0]["train_loss"]
    best = min(h, key=lambda r: r["val_loss"])
    assert res.best_epoch == best["epoch"] and res.best_val_loss == pytest.approx(best["val_loss"])
    # the returned weights are those of the best epoch
    x, y, s = train._tensors(small["val"], res.model.normaliser)
    assert train._evaluate_loss(res.model, x, y, s, cfg.lambda_heat)[0] == pytest.approx(best["val_loss"], rel=1e-6)


def test_thermal_penalty_reduces_violations(small):
    """Labels above I_safe: without λ_H the net copies them; a large λ_H pushes I_limit under I_safe."""
    data = {k: v.copy() for k, v in small.items()}
    for df in data.values():
        df["current_safe_a"] = df["current_limit_a"] - 6.0
    rates = {}
    for lam in (0.0, 200.0):
        res = train_haarn(data["train"], data["val"], TrainConfig(seed=3, epochs=8, batch_size=64, lambda_heat=lam),
                          progress=False)
        pred = train.predict(res.model, data["test"])
        rates[lam] = np.mean(pred[:, 2] > data["test"]["current_safe_a"].to_numpy())
    assert rates[0.0] > 0.5
    assert rates[200.0] < 0.5 * rates[0.0]


def test_validation_errors_name_file_column_and_row(small):
    df = small["train"].drop(columns=["current_safe_a"])
    with pytest.raises(ValueError, match=r"train.parquet: missing columns \['current_safe_a'\]"):
        train.validate_split(df, "train.parquet")
    df = small["train"].copy()
    df.loc[7, "pressure_pa"] = np.nan
    with pytest.raises(ValueError, match=r"val.parquet: column 'pressure_pa' .* row 7 \(session"):
        train.validate_split(df, "val.parquet")


def test_missing_split_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="train.parquet"):
        train.load_splits(tmp_path)


def test_params_unknown_key_is_refused():
    with pytest.raises(ValueError, match="unknown keys"):
        TrainConfig.from_params({"seed": 1, "train": {"epochz": 3}})
    cfg = TrainConfig.from_params({"seed": 7, "train": {"epochs": 2}})
    assert cfg.seed == 7 and cfg.epochs == 2


def test_stage_outputs_and_mlflow_run(tmp_path, small):
    import mlflow
    from mlflow import MlflowClient

    root = tmp_path / "repo"
    root.mkdir()
    params = {"seed": 389, "train": {"epochs": 3, "batch_size": 128}}
    metrics = train.run_stage(root, params, splits=small)
    # train.json contract
    saved = json.loads((root / "reports/metrics/train.json").read_text())
    assert saved == json.loads(json.dumps(metrics))
    for key in ("omega_rmse_rpm", "pitch_rmse_deg", "current_limit_rmse_a", "thermal_violation_rate"):
        assert np.isfinite(saved["test"][key])
    # the default `haarn`: 5-128-64-32-3 (5·128+128 + 128·64+64 + 64·32+32 + 32·3+3 = 11,203 + 320 BN γ/β)
    assert saved["params"] == 11_523 and saved["macs"] == 10_976 and saved["epochs_run"] == 3
    # both variants trained, each with its support set; the paper's is a 7-input model file of its own
    assert set(saved["variants"]) == {"haarn", "haarn_paper"}
    assert saved["variants"]["haarn_paper"]["architecture"] == "7-128-64-32-3"
    assert all(v["support_threshold"] > 0 and np.isfinite(v["test"]["omega_rmse_rpm"]) for v in saved["variants"].values())
    paper = load_haarn(root / "models/haarn_paper_fp32.pt")
    assert paper.input_quantities[4] == "esc_input_current_a" and paper.support["points"].shape[1] == 5
    assert (root / "reports/figures/train/loss.png").stat().st_size > 0
    predictor = load_haarn(root / "models/haarn_fp32.pt")
    assert predictor(small["test"][list(INPUT_COLUMNS)].to_numpy()[:4]).shape == (4, 3)
    run_info = json.loads((root / "models/haarn_run.json").read_text())
    # MLflow: params, per-epoch metrics, dataset inputs, tags, test metrics, registered model with alias
    client = MlflowClient()
    run = client.get_run(run_info["run_id"])
    assert run.data.params["train.lambda_heat"] == "10.0" and run.data.params["architecture"] == "5-128-64-32-3"
    assert len(client.get_metric_history(run.info.run_id, "val_loss")) == 3
    assert run.data.metrics["test.omega_rmse_rpm"] == pytest.approx(saved["test"]["omega_rmse_rpm"])
    assert "git_commit" in run.data.tags and "dataset.digest" in run.data.tags
    contexts = {i.tags[0].value for i in run.inputs.dataset_inputs}
    assert contexts == {"training", "validation", "testing"}
    assert all(i.dataset.digest == run.data.tags["dataset.digest"][:36] for i in run.inputs.dataset_inputs)
    version = client.get_model_version_by_alias("haarn", "champion")
    assert version.run_id == run.info.run_id
    loaded = mlflow.pytorch.load_model(f"models:/haarn@champion")
    x = torch.tensor(small["test"][list(INPUT_COLUMNS)].to_numpy(np.float32)[:4])
    np.testing.assert_allclose(loaded(x).detach().numpy(), predictor(x.numpy()), rtol=1e-5, atol=1e-4)
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"train.json", "haarn_fp32.pt", "train"} <= artifacts


def test_stages_say_what_is_missing_instead_of_a_traceback(tmp_path, monkeypatch, capsys):
    """train and quantize on a checkout without their inputs: exit 2 and one sentence naming the file."""
    import shutil

    from pipeline.stages import quantize, train
    from pipeline.config import repo_root

    for name in ("params.yaml", "dvc.yaml"):
        shutil.copy(repo_root() / name, tmp_path / name)
    monkeypatch.setenv("HAARN_ROOT", str(tmp_path))
    assert train.main([]) == 2
    assert "train.parquet" in capsys.readouterr().err
    assert quantize.main([]) == 2
    assert "haarn_fp32.pt" in capsys.readouterr().err


def test_cosine_schedule_and_input_noise_are_seeded_options_and_bad_values_are_refused(small, monkeypatch):
    """lr_schedule "cosine" decays the Adam rate to learning_rate·lr_final_frac at the last epoch; input_noise
    (σ per input, physical units) changes the weights and is as reproducible as the rest; bad values are a sentence."""
    seen = []
    real = torch.optim.Adam.step

    def spy(self, *a, **k):
        seen.append(self.param_groups[0]["lr"])
        return real(self, *a, **k)

    monkeypatch.setattr(torch.optim.Adam, "step", spy)
    cfg = TrainConfig(seed=3, epochs=4, batch_size=256, lr_schedule="cosine", lr_final_frac=0.1,
                      early_stopping_patience=10)
    plain = train_haarn(small["train"], small["val"], cfg, progress=False).model.state_dict()
    assert seen[0] == pytest.approx(1e-3) and seen[-1] == pytest.approx(1e-4) and sorted(seen, reverse=True) == seen
    noisy_cfg = TrainConfig(**{**cfg.__dict__, "input_noise": {"motor_temp_c": 10.0}})
    a = train_haarn(small["train"], small["val"], noisy_cfg, progress=False).model.state_dict()
    b = train_haarn(small["train"], small["val"], noisy_cfg, progress=False).model.state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a) and not torch.equal(a["core.fc1.weight"], plain["core.fc1.weight"])
    with pytest.raises(ValueError, match="lr_schedule"):
        TrainConfig.from_params({"train": {"lr_schedule": "step"}})
    with pytest.raises(ValueError, match="input_noise"):
        TrainConfig.from_params({"train": {"input_noise": {"motor_temperature": 5.0}}})
    with pytest.raises(ValueError, match="input_noise"):
        TrainConfig.from_params({"train": {"input_noise": {"motor_temp_c": -1.0}}})


def test_splits_carry_the_derived_inputs(small):
    """Air density and hover induced velocity are computed from the sensed columns of every split."""
    from pipeline.learn.model import DERIVED_INPUTS
    from pipeline.physics import atmosphere

    for df in small.values():
        assert set(DERIVED_INPUTS) <= set(df.columns)
        np.testing.assert_allclose(df.air_density_kgm3, atmosphere.air_density(df.pressure_pa, df.amb_temp_c,
                                                                               df.rh_pct), rtol=1e-12)
