"""INT8 post-training quantization and the integer-only numpy reference (CMSIS-NN arithmetic)."""
from __future__ import annotations

import json
from fractions import Fraction

import numpy as np
import pytest
import torch

from pipeline.learn import train
from pipeline.deploy import quantize
from pipeline.deploy.int8_reference import (load_int8_reference, quantize_multiplier, requantize)
from pipeline.learn.model import INPUT_COLUMNS


@pytest.fixture(autouse=True)
def _mlflow_env(tmp_path, monkeypatch):
    monkeypatch.setenv("MLFLOW_DISABLE_TELEMETRY", "true")
    monkeypatch.setenv("HAARN_MLFLOW_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")


@pytest.fixture(scope="module")
def stage(tmp_path_factory):
    """Train (no tracking) and quantize a small model on synthetic data; return (root, splits, metrics)."""
    root = tmp_path_factory.mktemp("repo")
    splits = train.synthetic_dataset(4000, seed=9)
    params = {"seed": 389, "train": {"epochs": 6, "batch_size": 128}, "quantize": {}}
    train.run_stage(root, params, splits=splits, track=False)
    metrics = quantize.run_stage(root, params, splits=splits, track=False)
    return root, splits, metrics


def _exact_requantize(acc: int, mult: int, shift: int) -> int:
    """Big-integer model of arm_nn_requantize: round-half-up high multiply, then round-half-away shift."""
    left, right = max(shift, 0), max(-shift, 0)
    high = (acc * (1 << left) * mult + (1 << 30)) >> 31
    if right == 0:
        return high
    q = Fraction(high, 1 << right)
    mag = abs(q)
    r = int(mag) + (1 if mag - int(mag) >= Fraction(1, 2) else 0)
    return r if q >= 0 else -r


def test_quantize_multiplier_represents_real_value():
    rng = np.random.default_rng(0)
    real = np.concatenate([rng.uniform(1e-5, 0.999, 500), [0.5, 0.25, 1.0, 1.7]])
    m, s = quantize_multiplier(real)
    assert np.all((m >= 2 ** 30) & (m < 2 ** 31 - 0) | (m == 0))
    np.testing.assert_allclose(m.astype(np.float64) * 2.0 ** (s.astype(np.float64) - 31), real, rtol=2 ** -30)


def test_requantize_matches_big_integer_model():
    rng = np.random.default_rng(1)
    acc = rng.integers(-2_000_000, 2_000_000, 3000).astype(np.int32)
    acc[:6] = [0, 1, -1, 2 ** 20, -(2 ** 20), 12345]
    m, s = quantize_multiplier(rng.uniform(1e-4, 0.9, acc.size))
    got = requantize(acc, m, s)
    exp = np.array([_exact_requantize(int(a), int(mm), int(ss)) for a, mm, ss in zip(acc, m, s)])
    np.testing.assert_array_equal(got, exp)
    # and it is the real product to within one unit: double rounding (high multiply, then shift) can add
    # up to 0.5 + 0.5 (CMSIS-NN's default; CMSIS_NN_USE_SINGLE_ROUNDING would give 0.5)
    real = m.astype(np.float64) * 2.0 ** (s.astype(np.float64) - 31)
    err = np.abs(got - acc * real)
    assert err.max() < 1.0 and np.mean(err <= 0.5 + 1e-9) > 0.7


def test_quantized_model_structure(stage):
    root, _, _ = stage
    tq = quantize.load_torch_int8(root / "models/haarn_int8")
    names = {n: type(m).__name__ for n, m in tq.qcore.named_children()}
    assert names["fc1"] == names["fc2"] == names["fc3"] == "LinearReLU"
    assert names["out"] == "Linear" and names["bn1"] == names["bn3"] == "Identity"
    w = tq.qcore.fc1.weight()
    assert w.qscheme() in (torch.per_channel_symmetric, torch.per_channel_affine)
    assert w.q_per_channel_scales().numel() == 128 and torch.all(w.q_per_channel_zero_points() == 0)


def test_metrics_contract_and_int8_close_to_fp32(stage):
    root, _, m = stage
    saved = json.loads((root / "reports/metrics/quantize.json").read_text())
    assert saved == json.loads(json.dumps(m))
    for key in ("fp32", "int8", "params", "weight_bytes_int8", "flash_bytes", "ram_bytes", "macs",
                "c_vs_numpy_bit_identical", "int8_vs_torch_max_abs_diff"):
        assert key in saved
    assert saved["c_vs_numpy_bit_identical"] is True and m["c_vs_numpy"]["bit_identical"] is True   # the value
    for group in ("fp32", "int8"):
        assert set(saved[group]) >= {"omega_rmse_rpm", "pitch_rmse_deg", "current_limit_rmse_a",
                                     "thermal_violation_rate"}
    # the default `haarn` is 5-128-64-32-3 (issue 11): 5·128 + 128·64 + 64·32 + 32·3 = 10,976 weights
    assert saved["weight_bytes_int8"] == 10_976 and saved["macs"] == 10_976
    assert saved["params"] == 11_523 and saved["params_folded"] == 11_203
    assert saved["flash_bytes"] > saved["weight_bytes_int8"] and 0 < saved["ram_bytes"] < 4096
    # INT8 costs at most ~two output codes of RMSE over FP32 (one code = output_lsb)
    lsb = saved["output_lsb"]
    assert saved["int8"]["omega_rmse_rpm"] <= saved["fp32"]["omega_rmse_rpm"] + 2 * lsb["omega_rpm"]
    assert saved["int8"]["pitch_rmse_deg"] <= saved["fp32"]["pitch_rmse_deg"] + 2 * lsb["pitch_deg"]
    assert saved["int8"]["current_limit_rmse_a"] <= saved["fp32"]["current_limit_rmse_a"] + 2.0
    report = (root / "reports/quantization.md").read_text()
    assert "1.2 MB" in report and "11,203" in report and "cannot be this network" in report


def test_a_c_that_differs_from_the_integer_reference_fails_the_stage(stage, monkeypatch, tmp_path):
    """check_c on (the default) and the C not bit-identical: the stage raises, naming c_vs_numpy; it never just
    records False."""
    import shutil

    src, splits, _ = stage
    root = tmp_path / "repo"                     # a copy: the module's other tests read the stage's outputs
    shutil.copytree(src, root)
    monkeypatch.setattr(quantize, "c_vs_numpy", lambda *a, **k: {"bit_identical": False, "rows": 3, "mismatches": 1})
    params = {"seed": 389, "train": {"epochs": 6, "batch_size": 128}, "quantize": {}}
    with pytest.raises(ValueError, match=r"not bit-identical to the integer reference \(c_vs_numpy: .*'mismatches': 1"):
        quantize.run_stage(root, params, splits=splits, track=False)
    saved = json.loads((root / "reports/metrics/quantize.json").read_text())
    assert saved["c_vs_numpy_bit_identical"] is False


def test_a_c_that_cannot_be_checked_fails_the_stage(stage, monkeypatch, tmp_path):
    """check_c on and the harness failing (no compiler, a crash): ``c_ok`` stays None, and None is not a pass."""
    import shutil

    from pipeline.deploy import codegen

    src, splits, _ = stage
    root = tmp_path / "repo"
    shutil.copytree(src, root)

    def no_compiler(*a, **k):
        raise codegen.HarnessError("cc: command not found\nmore")

    monkeypatch.setattr(quantize, "c_vs_numpy", no_compiler)
    params = {"seed": 389, "train": {"epochs": 6, "batch_size": 128}, "quantize": {}}
    with pytest.raises(ValueError, match=r"not bit-identical to the integer reference \(c_vs_numpy: "
                                         r"\{'error': 'cc: command not found'\}\)"):
        quantize.run_stage(root, params, splits=splits, track=False)
    saved = json.loads((root / "reports/metrics/quantize.json").read_text())
    assert saved["c_vs_numpy_bit_identical"] is None
    assert saved["c_vs_numpy"] == {"error": "cc: command not found"}

def test_integer_reference_against_torch_quantized(stage):
    root, splits, _ = stage
    ref = load_int8_reference(root / "models/haarn_int8")
    tq = quantize.load_torch_int8(root / "models/haarn_int8")
    x = splits["test"][list(INPUT_COLUMNS)].to_numpy(np.float32)
    xq_ref, _ = ref.codes(x)
    xq_t, _ = tq.codes(x)
    in_diff = np.abs(xq_ref.astype(int) - xq_t.astype(int))
    assert in_diff.max() <= 1 and np.mean(in_diff == 0) > 0.99
    # up to the output layer the integer core is torch's arithmetic in fixed point
    h_ref = ref.hidden_codes(x)
    _, h_t = tq.codes(x, quantize.LINEAR_LAYERS[:-1])
    h_diff = np.abs(h_ref.astype(int) - h_t.astype(int))
    assert h_diff.max() <= quantize.TORCH_CODE_TOLERANCE
    assert np.mean(h_diff == 0) > 0.9
    # the output layer: torch has one per-tensor scale, the reference one per channel (finer); both are within
    # torch's own rounding of the same real outputs
    y_ref, y_t = ref(x), tq(x)
    _, yq_t = tq.codes(x)
    lsb_torch = float(tq.qcore.out.scale) * np.asarray(tq.model.normaliser.y_range)
    assert np.all(np.abs(y_ref[:, :2] - y_t[:, :2]) <= (quantize.TORCH_CODE_TOLERANCE + 1) * lsb_torch + 1e-3)
    assert np.all(ref.model.output_gain < lsb_torch)       # per channel is finer than per tensor for ω and δ


def test_per_channel_output_is_the_real_output_rounded_per_channel(stage):
    """The zero point folded into the int32 bias: each output code is round(z/s_out[c]) + z_out[c] of the real
    output z of the same integer core, to one code (the requantisation's double rounding)."""
    from pipeline.deploy.int8_reference import dequantize_outputs, fully_connected

    root, splits, m = stage
    ref = load_int8_reference(root / "models/haarn_int8")
    assert m["output_quantisation"] == "per_channel" and ref.model.meta["output_quantisation"] == "per_channel"
    assert ref.model.layers[-1].output_zero_point == 0 and ref.model.output_zero_points.shape == (3,)
    x = splits["test"][list(INPUT_COLUMNS)].to_numpy(np.float32)
    h = ref.hidden_codes(x)
    last = ref.model.layers[-1]
    s_in_w = last.multiplier.astype(np.float64) * 2.0 ** (last.shift.astype(np.float64) - 31)   # s_in·s_w/s_out
    acc = (h.astype(np.int64) - last.input_zero_point) @ last.weight.astype(np.int64).T + last.bias
    real_codes = acc * s_in_w                         # = z/s_out[c] + z_out[c]
    _, y_q = ref.codes(x)
    inside = (real_codes > -127.5) & (real_codes < 126.5)
    assert np.all(np.abs(y_q[inside] - real_codes[inside]) <= 1.0)
    assert np.array_equal(fully_connected(h, last), y_q)
    # the per-channel outputs are closer to FP32 than the per-tensor ones of the same core (metrics of the stage)
    for key in ("omega_rpm", "pitch_deg"):
        assert m["int8_vs_fp32_rms_diff"][key] < m["int8_per_tensor_output_vs_fp32_rms_diff"][key]
    # and dequantisation uses each channel's zero point
    y = dequantize_outputs(y_q, ref.model)
    zq = (y_q[:, :2].astype(np.float64) - ref.model.output_zero_points[:2]) * ref.model.output_gain + ref.model.output_offset
    np.testing.assert_allclose(y[:, :2], zq, rtol=1e-6, atol=1e-3)


def test_npz_round_trip_keeps_per_channel_output(stage, tmp_path):
    from pipeline.deploy.int8_reference import load_int8_model, save_int8_model

    root, splits, _ = stage
    model = load_int8_reference(root / "models/haarn_int8").model
    save_int8_model(model, tmp_path / "m.npz")
    back = load_int8_model(tmp_path / "m.npz")
    np.testing.assert_array_equal(back.output_zero_points, model.output_zero_points)
    np.testing.assert_array_equal(back.output_scales, model.output_scales)
    assert len(set(model.output_zero_points.tolist())) > 1 or len(set(model.output_scales.tolist())) > 1


def test_int8_reference_outputs(stage):
    root, splits, _ = stage
    ref = load_int8_reference(root / "models/haarn_int8")
    x = splits["test"][list(INPUT_COLUMNS)].to_numpy()
    y = ref(x)
    assert y.shape == (len(x), 3) and y.dtype == np.float64
    assert np.all((y[:, 2] >= 10.0) & (y[:, 2] <= 80.0))
    np.testing.assert_array_equal(ref(x[:1]), y[:1])                  # row-independent
    extreme = np.array([[np.nan, 1e9, -1e9, np.inf, -np.inf, 0.0, 1e30][:len(INPUT_COLUMNS)]])
    assert np.all(np.isfinite(ref(extreme)))                          # saturates, never overflows
    with pytest.raises(FileNotFoundError, match="haarn_int8.npz"):
        load_int8_reference(root / "missing")


def test_quantize_logs_child_run_of_training(tmp_path):
    from mlflow import MlflowClient

    root = tmp_path / "repo"
    root.mkdir()
    splits = train.synthetic_dataset(1200, seed=2)
    params = {"seed": 389, "train": {"epochs": 2, "batch_size": 128}, "quantize": {"check_c": False}}
    train.run_stage(root, params, splits=splits)
    quantize.run_stage(root, params, splits=splits)
    info = json.loads((root / "models/haarn_run.json").read_text())
    parent = info["parent_run_id"]
    client = MlflowClient()
    exp = client.get_run(parent).info.experiment_id
    children = client.search_runs([exp], filter_string=f"tags.mlflow.parentRunId = '{parent}'")
    kinds = {c.data.tags["haarn.kind"]: c for c in children}
    assert sorted(kinds) == ["fp32", "int8"] and kinds["fp32"].info.run_id == info["run_id"]   # siblings
    child = kinds["int8"]
    assert child.info.run_name.startswith("quantize int8 ") and kinds["fp32"].info.run_name.startswith("train fp32 ")
    # INT8 is its own registered model, following its FP32 model's champion alias, and predicts by column name
    import mlflow.pyfunc
    v = client.get_model_version_by_alias("haarn_int8", "champion")
    assert v.run_id == child.info.run_id
    pyf = mlflow.pyfunc.load_model("models:/haarn_int8@champion")
    cols = [c.name for c in pyf.metadata.get_input_schema().inputs]
    assert cols == list(train.INPUT_COLUMNS)
    from pipeline.deploy.int8_reference import load_int8_reference
    x = splits["test"][cols].iloc[:5].astype("float32")
    np.testing.assert_array_equal(pyf.predict(x).to_numpy(), load_int8_reference(root / "models/haarn_int8")(x.to_numpy()))
    assert child.data.tags["stage"] == "quantize"
    assert "int8.omega_rmse_rpm" in child.data.metrics and "fp32.omega_rmse_rpm" in child.data.metrics
    arts = {a.path for a in client.list_artifacts(child.info.run_id, "haarn_int8")}
    assert {"haarn_int8/haarn_int8.c", "haarn_int8/haarn_int8.h", "haarn_int8/haarn_int8.npz"} <= arts
    top = {a.path for a in client.list_artifacts(child.info.run_id)}
    assert {"quantize.json", "quantization.md"} <= top
