"""HAARN network (paper §3.3): topology, output constraints, normaliser, save/load, error metrics."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch
from torch import nn

from pipeline.learn.model import (INPUT_COLUMNS, PAPER_INPUT_COLUMNS, TARGET_COLUMNS, Normaliser, build_haarn,
                            count_macs, count_parameters, folded_parameter_count, input_quantities, layer_sizes,
                            load_haarn, load_haarn_module, output_errors, save_haarn)
from pipeline.learn.train import synthetic_dataset


@pytest.fixture(scope="module")
def splits():
    return synthetic_dataset(1000, seed=3, current_min_a=10.0, current_max_a=80.0)


@pytest.fixture(scope="module")
def norm(splits):
    """The paper's 7-input variant (the topology tests are the paper's Figure 3)."""
    return Normaliser.fit(splits["train"], 10.0, 80.0, PAPER_INPUT_COLUMNS)


def test_default_variant_has_non_looping_inputs_and_the_paper_hidden_layers(splits):
    """`haarn` (the default): thrust demand, air, motor temperature — no measured current or speed."""
    assert INPUT_COLUMNS == ("thrust_req_n", "pressure_pa", "amb_temp_c", "rh_pct", "motor_temp_c")
    assert not {"current_a", "omega_rpm"} & set(INPUT_COLUMNS)
    model = build_haarn(Normaliser.fit(splits["train"], 10.0, 80.0), seed=0)
    linears = [m for m in model.core.modules() if isinstance(m, nn.Linear)]
    assert [(l.in_features, l.out_features) for l in linears] == [(5, 128), (128, 64), (64, 32), (32, 3)]
    assert layer_sizes() == (5, 128, 64, 32, 3) and model.input_quantities[0] == "thrust_demand_n"
    assert input_quantities(PAPER_INPUT_COLUMNS)[4] == "esc_input_current_a"


def test_topology_matches_paper(norm):
    model = build_haarn(norm, seed=0)
    linears = [m for m in model.core.modules() if isinstance(m, nn.Linear)]
    assert [(l.in_features, l.out_features) for l in linears] == [(7, 128), (128, 64), (64, 32), (32, 3)]
    core = model.core
    assert isinstance(core.bn1, nn.BatchNorm1d) and core.bn1.num_features == 128
    assert isinstance(core.bn3, nn.BatchNorm1d) and core.bn3.num_features == 32
    assert isinstance(core.drop2, nn.Dropout) and core.drop2.p == pytest.approx(0.2)
    assert sum(isinstance(m, nn.BatchNorm1d) for m in core.modules()) == 2
    assert sum(isinstance(m, nn.Dropout) for m in core.modules()) == 1
    # 7*128+128 + 128*64+64 + 64*32+32 + 32*3+3 = 11,459 weights+biases, + 2*(128+32) BN gamma/beta.
    assert folded_parameter_count(layer_sizes(PAPER_INPUT_COLUMNS)) == 11_459
    assert count_parameters(model) == 11_459 + 320
    assert count_macs(layer_sizes(PAPER_INPUT_COLUMNS)) == 11_232


def test_bn_and_dropout_positions_in_forward(norm):
    """BN follows hidden layers 1 and 3, dropout acts on hidden layer 2 (checked by hooks in call order)."""
    model = build_haarn(norm, seed=0).train()
    order = []
    for name in ("fc1", "bn1", "relu1", "fc2", "relu2", "drop2", "fc3", "bn3", "relu3", "out"):
        getattr(model.core, name).register_forward_hook(lambda m, i, o, n=name: order.append(n))
    model(torch.zeros(4, 7))
    assert order == ["fc1", "bn1", "relu1", "fc2", "relu2", "drop2", "fc3", "bn3", "relu3", "out"]


def test_current_limit_is_bounded_by_sigmoid_band(norm):
    model = build_haarn(norm, seed=1).eval()
    with torch.no_grad():
        model.core.out.bias[2] = 1e4          # drive the I_limit logit to +inf and -inf
        hi = model(torch.zeros(3, 7))[:, 2]
        model.core.out.bias[2] = -1e4
        lo = model(torch.zeros(3, 7))[:, 2]
    assert torch.all(hi <= 80.0) and torch.allclose(hi, torch.full_like(hi, 80.0))
    assert torch.all(lo >= 10.0) and torch.allclose(lo, torch.full_like(lo, 10.0))


def test_linear_outputs_denormalised_with_training_range(norm):
    model = build_haarn(norm, seed=1).eval()
    z = torch.tensor([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]])
    y = model.head(z)
    assert y[0, 0].item() == pytest.approx(norm.y_min[0], rel=1e-6)
    assert y[1, 0].item() == pytest.approx(norm.y_max[0], rel=1e-6)
    assert y[1, 1].item() == pytest.approx(norm.y_max[1], rel=1e-6)
    assert y[0, 2].item() == pytest.approx(45.0)       # sigmoid(0) = 1/2 of [10, 80]


def test_normaliser_is_fitted_on_training_split_only(splits, norm):
    train, test = splits["train"], splits["test"]
    assert norm.x_min == tuple(train[list(PAPER_INPUT_COLUMNS)].min())
    assert norm.x_max == tuple(train[list(PAPER_INPUT_COLUMNS)].max())
    xn = norm.normalise_inputs(train[list(PAPER_INPUT_COLUMNS)].to_numpy())
    assert xn.min() == pytest.approx(0.0, abs=1e-6) and xn.max() == pytest.approx(1.0, abs=1e-6)
    # the test split is not part of the fit: its own extremes generally fall outside [0, 1]
    assert norm.x_min != tuple(pd.concat([train, test])[list(PAPER_INPUT_COLUMNS)].min()) or \
        norm.x_max != tuple(pd.concat([train, test])[list(PAPER_INPUT_COLUMNS)].max())


def test_constant_feature_does_not_divide_by_zero(splits):
    df = splits["train"].copy()
    df["rh_pct"] = 50.0
    norm = Normaliser.fit(df, 10.0, 80.0, PAPER_INPUT_COLUMNS)
    assert np.all(np.isfinite(norm.normalise_inputs(df[list(PAPER_INPUT_COLUMNS)].to_numpy())))


def test_bad_current_band_is_refused(splits):
    with pytest.raises(ValueError, match="current_limit_max_a"):
        Normaliser.fit(splits["train"], 80.0, 10.0)


def test_save_load_roundtrip(tmp_path, splits, norm):
    model = build_haarn(norm, seed=2).eval()
    path = save_haarn(model, tmp_path / "haarn_fp32.pt", {"note": "test"})
    predictor = load_haarn(path)
    x = splits["test"][list(PAPER_INPUT_COLUMNS)].to_numpy()
    with torch.no_grad():
        expected = model(torch.tensor(x, dtype=torch.float32)).numpy()
    got = predictor(x)
    assert got.shape == (len(x), 3) and got.dtype == np.float64
    np.testing.assert_array_equal(got, expected.astype(np.float64))
    assert predictor(x[0]).shape == (1, 3)
    module, meta = load_haarn_module(path)
    assert meta == {"note": "test"} and module.normaliser == norm
    with pytest.raises(ValueError, match=r"\(N, 7\)"):
        predictor(np.zeros((2, 6)))
    assert predictor.input_quantities == input_quantities(PAPER_INPUT_COLUMNS)


def test_a_file_declaring_other_input_quantities_is_refused(tmp_path, norm):
    """The saved vocabulary must match the code's: a file saying its current input is the phase current fails."""
    model = build_haarn(norm, seed=2).eval()
    path = save_haarn(model, tmp_path / "m.pt")
    blob = torch.load(path, weights_only=True)
    blob["input_quantities"] = [q.replace("esc_input_current_a", "motor_phase_current_a")
                                for q in blob["input_quantities"]]
    torch.save(blob, path)
    with pytest.raises(ValueError, match="one vocabulary"):
        load_haarn(path)


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_haarn(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    torch.save({"format": "other"}, bad)
    with pytest.raises(ValueError, match="bad.pt"):
        load_haarn(bad)


def test_output_errors_rmse_and_violation_rate():
    df = pd.DataFrame({"omega_opt_rpm": [2000.0, 3000.0], "pitch_opt_deg": [10.0, 20.0],
                       "current_limit_a": [30.0, 40.0], "current_safe_a": [35.0, 40.0]})
    pred = np.array([[2003.0, 10.0, 36.0], [2996.0, 22.0, 40.0]])
    e = output_errors(pred, df)
    assert e["omega_rmse_rpm"] == pytest.approx(np.sqrt((9 + 16) / 2))
    assert e["pitch_rmse_deg"] == pytest.approx(np.sqrt(2.0))
    assert e["current_limit_rmse_a"] == pytest.approx(np.sqrt(18.0))
    assert e["thermal_violation_rate"] == pytest.approx(0.5)     # 36 > 35 violates, 40 == 40 does not
    assert list(TARGET_COLUMNS) == ["omega_opt_rpm", "pitch_opt_deg", "current_limit_a"]


def test_support_dims_of_the_variants_and_of_a_derived_input_set():
    """The support distance is measured on the operating-point inputs: the listed ones for the two variants, and for
    another input set every input but humidity, motor temperature and the (thrust, density)-derived velocity."""
    from pipeline.learn.model import HAARN_INPUT_COLUMNS, SUPPORT_COLUMNS, support_dims

    assert [HAARN_INPUT_COLUMNS[i] for i in support_dims(HAARN_INPUT_COLUMNS)] == list(SUPPORT_COLUMNS["haarn"])
    assert [PAPER_INPUT_COLUMNS[i] for i in support_dims(PAPER_INPUT_COLUMNS)] == list(SUPPORT_COLUMNS["haarn_paper"])
    derived = ("thrust_req_n", "air_density_kgm3", "amb_temp_c", "motor_temp_c", "induced_velocity_mps")
    assert support_dims(derived) == (0, 1, 2)
    assert support_dims(("rh_pct", "motor_temp_c")) == (0, 1)
