"""``quantize.method: qat``: fake-quant fine-tuning from the FP32 weights, then the PTQ path's convert, integer
reference and C (pipeline/deploy/quantize.py ``qat_core``), on a small stand-in model."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from pipeline.deploy import quantize
from pipeline.deploy.int8_reference import load_int8_reference
from pipeline.learn import train
from pipeline.learn.model import INPUT_COLUMNS, load_haarn_module

PARAMS = {"seed": 389, "train": {"epochs": 6, "batch_size": 128}}


@pytest.fixture(scope="module")
def stages(tmp_path_factory):
    """One stand-in FP32 model, quantized both ways in two roots: (splits, {method: (root, metrics)})."""
    base = tmp_path_factory.mktemp("qat")
    splits = train.synthetic_dataset(4000, seed=9)
    train.run_stage(base / "ptq", {**PARAMS, "quantize": {}}, splits=splits, track=False)
    shutil.copytree(base / "ptq" / "models", base / "qat" / "models")
    out = {}
    for method in ("ptq", "qat"):
        params = {**PARAMS, "quantize": {"method": method}}
        out[method] = (base / method, quantize.run_stage(base / method, params, splits=splits, track=False))
    return splits, out


def test_qat_is_deployed_through_the_integer_reference_and_c(stages):
    """The fine-tuned model takes the PTQ path's convert → extract_int8_model → integer reference → C: the C is
    bit-identical to the numpy reference over the test rows, the reference within the stated code tolerance of
    torch's quantized model, and the saved torch INT8 file loads into the PTQ skeleton."""
    splits, out = stages
    root, m = out["qat"]
    saved = json.loads((root / "reports/metrics/quantize.json").read_text())
    assert saved["method"] == "qat" and saved["qat"]["loss"].startswith("distillation")
    assert "quantization-aware training" in (root / "reports/quantization.md").read_text()
    assert "quantization-aware" not in (out["ptq"][0] / "reports/quantization.md").read_text()
    assert saved["c_vs_numpy_bit_identical"] is True and saved["c_vs_numpy"]["rows"] == len(splits["test"])
    assert saved["int8_vs_torch_within_tolerance"] is True
    assert saved["int8_vs_torch_max_code_diff"] <= quantize.TORCH_CODE_TOLERANCE
    tq = quantize.load_torch_int8(root / "models/haarn_int8")
    names = {n: type(mod).__name__ for n, mod in tq.qcore.named_children()}
    assert names["fc1"] == names["fc2"] == names["fc3"] == "LinearReLU" and names["out"] == "Linear"
    assert names["bn1"] == names["bn3"] == "Identity"           # BN folded before the fine-tuning
    w = tq.qcore.fc2.weight()
    assert w.qscheme() in (torch.per_channel_symmetric, torch.per_channel_affine)      # torch stores either
    assert torch.all(w.q_per_channel_zero_points() == 0)
    ref = load_int8_reference(root / "models/haarn_int8")
    x = splits["test"][list(INPUT_COLUMNS)].to_numpy(np.float32)
    h_diff = np.abs(ref.hidden_codes(x).astype(int) - tq.codes(x, quantize.LINEAR_LAYERS[:-1])[1].astype(int))
    assert h_diff.max() <= quantize.TORCH_CODE_TOLERANCE
    # the deployed artifact is the fine-tuned one, not PTQ's
    ptq = load_int8_reference(out["ptq"][0] / "models/haarn_int8")
    assert any(not np.array_equal(a.weight, b.weight) for a, b in zip(ref.model.layers, ptq.model.layers))


def test_qat_keeps_ptq_observers_and_qparams(stages):
    """The same observers as PTQ, calibrated on the same rows and frozen: every activation scale and zero point and
    every per-channel weight scale of the QAT model is PTQ's (only the weights and biases are fine-tuned)."""
    _, out = stages
    q = quantize.load_torch_int8(out["qat"][0] / "models/haarn_int8").qcore
    p = quantize.load_torch_int8(out["ptq"][0] / "models/haarn_int8").qcore
    assert float(q.quant.scale) == float(p.quant.scale) and int(q.quant.zero_point) == int(p.quant.zero_point)
    for name in quantize.LINEAR_LAYERS:
        a, b = getattr(q, name), getattr(p, name)
        assert float(a.scale) == float(b.scale) and int(a.zero_point) == int(b.zero_point), name
        torch.testing.assert_close(a.weight().q_per_channel_scales(), b.weight().q_per_channel_scales(),
                                   rtol=0, atol=0)


def test_fine_tuning_brings_int8_closer_to_fp32_than_ptq(stages):
    """Fails if the fine-tuning is skipped (epoch 0 is the PTQ model): a later epoch is kept, its validation
    distillation loss is below PTQ's, and on the test rows QAT's INT8 is closer to the FP32 network than PTQ's."""
    _, out = stages
    qat, ptq = out["qat"][1], out["ptq"][1]
    assert "method" not in ptq and "qat" not in ptq            # PTQ's metrics keep their keys
    info = qat["qat"]
    assert info["best_epoch"] >= 1 and info["val_loss_best"] < info["val_loss_ptq"] == info["val_loss_history"][0]
    assert len(info["val_loss_history"]) == info["epochs"] + 1
    d_qat, d_ptq = qat["int8_vs_fp32_rms_diff"], ptq["int8_vs_fp32_rms_diff"]
    assert d_qat["omega_rpm"] < d_ptq["omega_rpm"] and d_qat["pitch_deg"] < d_ptq["pitch_deg"]


def test_qat_is_deterministic(stages):
    splits, out = stages
    model, _ = load_haarn_module(out["ptq"][0] / "models/haarn_fp32.pt")
    cols = list(model.input_columns)
    x, v = splits["train"][cols].to_numpy(np.float32), splits["val"][cols].to_numpy(np.float32)
    cfg = quantize.QatConfig(epochs=2)
    a, b = (quantize.qat_core(model, x, v, cfg, seed=389) for _ in range(2))
    for (k, ta), (_, tb) in zip(a.core.state_dict().items(), b.core.state_dict().items()):
        if isinstance(ta, torch.Tensor):
            assert torch.equal(ta.int_repr() if ta.is_quantized else ta, tb.int_repr() if tb.is_quantized else tb), k
    assert a.info["val_loss_history"] == b.info["val_loss_history"]


@pytest.mark.parametrize("section, match", [
    ({"method": "qta"}, "quantize.method: 'qta' is not one of ptq, qat"),
    ({"metod": "qat"}, "method"),
    ({"method": "qat", "qat": {"epoch": 3}}, "epochs"),
    ({"method": "qat", "qat": {"epochs": 0}}, "qat.epochs"),
    ({"method": "qat", "qat": {"learning_rate": 0}}, "qat.learning_rate"),
])
def test_bad_method_or_qat_keys_are_rejected(section, match):
    with pytest.raises(ValueError, match=match):
        quantize.QuantizeConfig.from_params({"quantize": section})


def test_defaults_are_ptq():
    cfg = quantize.QuantizeConfig.from_params({"seed": 7, "quantize": {}})
    assert cfg.method == "ptq" and cfg.seed == 7 and cfg.qat == quantize.QatConfig()
