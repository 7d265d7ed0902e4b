"""The thrust-consistency term of HAARN's training (issue 11, item 2): pipeline/learn/thrust.py and
train.thrust_loss / thrust_coefficients / the λ_T plumbing."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from pipeline.learn import thrust
from pipeline.learn.model import Normaliser
from pipeline.learn.train import (TrainConfig, full_loss, hybrid_loss, predict, synthetic_dataset, thrust_coefficients, thrust_loss,
                                  train_haarn)
from pipeline.physics import plant
from pipeline.physics.params import PlantParams

ROTOR = PlantParams().rotor


def test_thrust_loss_hand_computed():
    pred = torch.tensor([[0.6, 0.45, 0.3]])
    target = torch.tensor([[0.5, 0.50, 0.9]])       # e = (0.1, -0.05); the current column plays no part
    lin = torch.tensor([[2.0, 3.0, 0.0, 0.0, 0.0, 1.0, 1.0]])
    assert thrust_loss(pred, target, lin).item() == pytest.approx((2 * 0.1 - 3 * 0.05) ** 2, rel=1e-6)
    quad = torch.tensor([[2.0, 3.0, 4.0, 1.0, 6.0, 1.0, 1.0]])
    rel = 0.05 + 0.5 * (4 * 0.01 + 2 * 1 * 0.1 * -0.05 + 6 * 0.0025)        # 0.0725
    assert thrust_loss(pred, target, quad).item() == pytest.approx(rel ** 2, rel=1e-6)
    # outside the radius the quadratic part takes the clamped error: e = (0.1, -0.05) -> (0.02, -0.02)
    clamped = torch.tensor([[2.0, 3.0, 4.0, 1.0, 6.0, 0.02, 0.02]])
    rel_c = 0.05 + 0.5 * (4 * 0.02 ** 2 + 2 * 1 * 0.02 * -0.02 + 6 * 0.02 ** 2)
    assert thrust_loss(pred, target, clamped).item() == pytest.approx(rel_c ** 2, rel=1e-6)
    total, mse, heat, thr = full_loss(pred, target, torch.tensor([1.0]), quad, 10.0, 100.0)
    assert thr.item() == pytest.approx(rel ** 2, rel=1e-6)
    assert total.item() == pytest.approx(mse.item() + 10 * heat.item() + 100 * rel ** 2, rel=1e-6)
    assert full_loss(pred, target, torch.tensor([1.0]), quad, 10.0, 0.0)[0].item() == pytest.approx(mse.item())


def _row(omega=2900.0, pitch=14.0, pressure=61640.0, temp=-11.0, rh=40.0):
    df = pd.DataFrame({"omega_opt_rpm": [omega], "pitch_opt_deg": [pitch], "pressure_pa": [pressure],
                       "amb_temp_c": [temp], "rh_pct": [rh]})
    return df, thrust.air(df)


def test_derivative_columns_match_finite_differences_of_the_rotor():
    df, (rho, temp) = _row()
    cols = thrust.thrust_columns(df, ROTOR).iloc[0]
    t = lambda w, d: float(thrust.thrust_n(w, d, rho[0], temp[0], ROTOR))   # noqa: E731
    assert cols["thrust_label_n"] == pytest.approx(t(2900.0, 14.0), rel=1e-12)
    assert cols["dthrust_domega_n_per_rpm"] == pytest.approx((t(2901.0, 14.0) - t(2899.0, 14.0)) / 2.0, rel=2e-3)
    assert cols["dthrust_dpitch_n_per_deg"] == pytest.approx((t(2900.0, 14.01) - t(2900.0, 13.99)) / 0.02, rel=2e-2)
    # the quadratic model predicts a 200 rpm / 1° step far better than the linear one alone
    exact = t(3100.0, 15.0) - t(2900.0, 14.0)
    lin = 200 * cols["dthrust_domega_n_per_rpm"] + cols["dthrust_dpitch_n_per_deg"]
    quad = lin + 0.5 * (200 ** 2 * cols["d2thrust_domega2_n_per_rpm2"] + 2 * 200 * cols[
        "d2thrust_domega_dpitch_n_per_rpm_deg"] + cols["d2thrust_dpitch2_n_per_deg2"])
    assert abs(quad - exact) < 0.1 * abs(lin - exact)
    assert abs(quad - exact) < 2e-3 * t(2900.0, 14.0)


def test_an_error_along_the_iso_thrust_curve_costs_nothing_and_across_it_costs():
    df, (rho, temp) = _row()
    cols = thrust.with_thrust_columns(df, ROTOR)
    norm = Normaliser((0.0,), (1.0,), (1500.0, 5.0), (4500.0, 30.0), 10.0, 80.0, ("pressure_pa",))
    coef = torch.from_numpy(thrust_coefficients(cols, norm, 10.0))
    target = torch.tensor([[(2900.0 - 1500.0) / 3000.0, (14.0 - 5.0) / 25.0, 0.5]])
    # along: 1° more collective and the speed at which the rotor still gives the label's thrust
    t0 = float(cols["thrust_label_n"].iloc[0])
    w_along = float(plant.solve_omega_for_thrust(t0, 15.0, rho[0], temp[0], ROTOR, n_iter=30))
    along = torch.tensor([[(w_along - 1500.0) / 3000.0, (15.0 - 5.0) / 25.0, 0.5]])
    # across: the same distance in normalised units, perpendicular to "along"
    d = (along - target)[0, :2]
    across = target.clone()
    across[0, 0] += d[1]
    across[0, 1] -= d[0]
    cost_along = thrust_loss(along, target, coef).item()
    cost_across = thrust_loss(across, target, coef).item()
    assert cost_along < 1e-6                      # (ΔT/T)² : < 0.1 % of thrust
    assert cost_across > 1e-3                     # > 3 % of thrust
    assert cost_along < 1e-3 * cost_across
    # the gradient near the label is normal to the iso-thrust curve: no component along its tangent there
    w_tan = float(plant.solve_omega_for_thrust(t0, 14.02, rho[0], temp[0], ROTOR, n_iter=30))
    tangent = torch.tensor([(w_tan - 2900.0) / 3000.0, 0.02 / 25.0])
    p = (target + 1e-3 * (across - target)).requires_grad_(True)
    thrust_loss(p, target, coef).backward()
    g = p.grad[0, :2]
    assert float(g.norm()) > 0
    assert abs(float(g @ tangent)) < 1e-2 * float(g.norm() * tangent.norm())


def _scatter_synthetic(n_rows, seed, spread_deg=2.0):
    """The synthetic set with thrust-consistent labels that scatter ALONG the iso-thrust curve: at a given input
    the label's collective is a centre ± ``spread_deg`` (a coin the inputs do not see) and its speed the one at
    which the rotor gives the demand there. The mean-square fit lands between the two points, off the curve."""
    rng = np.random.default_rng(seed + 100)
    out = {}
    for name, df in synthetic_dataset(n_rows, seed=seed).items():
        df = df.drop(columns=["induced_velocity_mps", "air_density_kgm3"]).copy()
        df["thrust_req_n"] = rng.uniform(60.0, 110.0, len(df))
        rho, temp = thrust.air(df)
        pitch = 10.0 + 8.0 * (1.0 - rho / 1.225) + spread_deg * rng.choice([-1.0, 1.0], len(df))
        df["pitch_opt_deg"] = pitch
        df["omega_opt_rpm"] = plant.solve_omega_for_thrust(df["thrust_req_n"].to_numpy(), pitch, rho, temp, ROTOR,
                                                           n_iter=20)
        out[name] = thrust.with_thrust_columns(df, ROTOR)
    return out


def test_training_with_the_term_delivers_the_demanded_thrust_better():
    data = _scatter_synthetic(2000, seed=4)
    rotors = {"haarn-hex-50kg": ROTOR}
    rms = {}
    for lam in (0.0, 30.0):
        cfg = TrainConfig(seed=7, epochs=40, batch_size=64, learning_rate=3e-3, early_stopping_patience=40)
        model = train_haarn(data["train"], data["val"], cfg, progress=False, lambda_thrust=lam).model
        pred = predict(model, data["test"])
        rms[lam] = thrust.consistency(pred[:, 0], pred[:, 1], data["test"], rotors, "haarn-hex-50kg")["rms_pct"]
    assert rms[30.0] < 0.6 * rms[0.0], rms


def test_lambda_thrust_needs_the_thrust_columns():
    data = synthetic_dataset(300, seed=1)
    with pytest.raises(ValueError, match="thrust columns"):
        train_haarn(data["train"], data["val"], TrainConfig(epochs=1), progress=False, lambda_thrust=1.0)


@pytest.mark.parametrize("section, match", [({"lambda_thrust": -1.0}, "lambda_thrust"),
                                            ({"thrust_ref_floor_n": float("nan")}, "thrust_ref_floor_n"),
                                            ({"thrust_variants": ["nope"]}, "thrust_variants"),
                                            ({"lambda_thrst": 1.0}, "unknown keys")])
def test_thrust_params_are_checked(section, match):
    with pytest.raises(ValueError, match=match):
        TrainConfig.from_params({"train": section})


def test_thrust_params_parse():
    cfg = TrainConfig.from_params({"train": {"lambda_thrust": 5, "thrust_variants": ["haarn"]}})
    assert cfg.lambda_thrust == 5.0 and cfg.thrust_variants == ("haarn",)
    assert TrainConfig().lambda_thrust == 0.0        # the paper's loss unless params.yaml asks for the term


def test_dropout_off_phase_runs_after_the_main_phase_without_dropout(monkeypatch):
    import pipeline.learn.train as train_mod
    data = synthetic_dataset(400, seed=2)
    seen = []
    real_epoch = train_mod._epoch

    def spy(model, *args):
        seen.append(model.core.drop2.p)
        return real_epoch(model, *args)

    monkeypatch.setattr(train_mod, "_epoch", spy)
    cfg = TrainConfig(seed=3, epochs=3, batch_size=64, early_stopping_patience=10)
    res = train_haarn(data["train"], data["val"], cfg, progress=False, dropout_off_epochs=2)
    assert seen == [0.2, 0.2, 0.2, 0.0, 0.0]
    assert [h.get("dropout_off", 0.0) for h in res.history] == [0.0] * 3 + [1.0] * 2
    assert res.model.core.drop2.p == 0.2 and res.main_best_epoch is not None
    seen.clear()
    plain = train_haarn(data["train"], data["val"], cfg, progress=False)
    assert seen == [0.2, 0.2, 0.2] and plain.main_best_epoch is None


@pytest.mark.parametrize("value", [-1, 1.5])
def test_dropout_off_epochs_is_checked(value):
    with pytest.raises(ValueError, match="dropout_off_epochs"):
        TrainConfig.from_params({"train": {"dropout_off_epochs": value}})


def test_current_weight_weighs_only_the_current_error_and_one_is_the_papers_loss():
    pred = torch.tensor([[0.6, 0.45, 0.3], [0.2, 0.7, 0.8]])
    target = torch.tensor([[0.5, 0.50, 0.9], [0.25, 0.6, 0.5]])
    safe = torch.tensor([0.2, 0.9])                  # row 0 over its safe current by 0.1
    sq = ((pred - target) ** 2).numpy()
    total, mse, heat = hybrid_loss(pred, target, safe, 10.0, current_weight=4.0)
    assert mse.item() == pytest.approx(float(np.mean(sq[:, 0] + sq[:, 1] + 4.0 * sq[:, 2])), rel=1e-6)
    assert heat.item() == pytest.approx(0.1 ** 2 / 2, rel=1e-5)      # L_Heat is not weighted
    assert total.item() == pytest.approx(mse.item() + 10.0 * heat.item(), rel=1e-6)
    paper = hybrid_loss(pred, target, safe, 10.0)
    assert all(torch.equal(a, b) for a, b in zip(paper, hybrid_loss(pred, target, safe, 10.0, current_weight=1.0)))
    assert full_loss(pred, target, safe, None, 10.0, 0.0, 4.0)[1].item() == pytest.approx(mse.item())


def test_current_weight_reaches_every_epoch_of_both_phases_and_is_checked(monkeypatch):
    import pipeline.learn.train as train_mod
    data = synthetic_dataset(400, seed=2)
    seen = []
    real_epoch = train_mod._epoch

    def spy(model, opt, tensors, gen, cfg, lam_t, noise_sd, w_i=1.0):
        seen.append(w_i)
        return real_epoch(model, opt, tensors, gen, cfg, lam_t, noise_sd, w_i)

    monkeypatch.setattr(train_mod, "_epoch", spy)
    cfg = TrainConfig(seed=3, epochs=2, batch_size=64, early_stopping_patience=10, current_weight=5.0)
    a = train_haarn(data["train"], data["val"], cfg, progress=False, dropout_off_epochs=1)
    assert seen == [5.0, 5.0, 5.0]
    seen.clear()
    b = train_haarn(data["train"], data["val"], cfg, progress=False, current_weight=1.0)
    assert seen == [1.0, 1.0]
    # the weight changes the fit (the same seed and data otherwise)
    assert a.history[1]["train_mse"] != b.history[1]["train_mse"]
    assert TrainConfig.from_params({"train": {"current_weight": 3}}).current_weight == 3.0
    assert TrainConfig().current_weight == 1.0
    with pytest.raises(ValueError, match="current_weight"):
        TrainConfig.from_params({"train": {"current_weight": -1.0}})


def test_the_train_stage_wires_the_thrust_fix_to_haarn_only(monkeypatch, tmp_path):
    """The stage (not only train_haarn) must hand λ_T, the dropout-off epochs and w_I from params to `haarn` and the
    paper's loss to `haarn_paper`: with `lam_t = 0.0` or `dropout_off_epochs=0` hard-wired in run_stage this fails."""
    import pipeline.learn.train as train_mod
    calls = {}
    real = train_mod.train_haarn

    def spy(train_df, val_df, cfg, input_columns=None, lambda_thrust=0.0, dropout_off_epochs=0, current_weight=1.0,
            **kw):
        key = "haarn_paper" if len(input_columns) == 7 else "haarn"
        calls[key] = (lambda_thrust, dropout_off_epochs, current_weight)
        return real(train_df, val_df, cfg, input_columns=input_columns, lambda_thrust=0.0, dropout_off_epochs=0,
                    **kw)     # the fit itself with the paper's loss: cheap, and needs no calibrated rotor

    monkeypatch.setattr(train_mod, "train_haarn", spy)
    monkeypatch.setattr(train_mod, "calibrated_rotors", lambda root, params, splits, required: ({}, None))
    params = {"seed": 389, "train": {"epochs": 1, "batch_size": 256, "lambda_thrust": 7.0, "dropout_off_epochs": 4,
                                     "current_weight": 2.0, "thrust_variants": ["haarn"]}}
    root = tmp_path / "repo"
    root.mkdir()
    train_mod.run_stage(root, params, splits=synthetic_dataset(600, seed=4), track=False)
    assert calls == {"haarn": (7.0, 4, 2.0), "haarn_paper": (0.0, 0, 1.0)}


def test_temperature_copies_redraw_only_the_motor_temperature_over_the_span():
    from pipeline.learn.train import temperature_copies
    df = synthetic_dataset(300, seed=5)["train"]
    c = temperature_copies(df, 2, seed=1, span=(-20.0, 90.0))
    assert len(c) == 2 * len(df) and c["motor_temp_c"].between(-20.0, 90.0).all()
    assert not np.allclose(c["motor_temp_c"].to_numpy()[:len(df)], df["motor_temp_c"].to_numpy())
    rest = [k for k in df.columns if k != "motor_temp_c"]
    pd.testing.assert_frame_equal(c[rest].iloc[len(df):].reset_index(drop=True), df[rest].reset_index(drop=True))
    assert c.equals(temperature_copies(df, 2, seed=1, span=(-20.0, 90.0))) and len(temperature_copies(df, 0, 1)) == 0


def _hot_when_loaded(n_rows, seed):
    """The iso-thrust set of :func:`_scatter_synthetic` (no scatter) with the motor temperature tied to the demand in
    every split (hot when loaded, as in flight): a network may read the demand from the temperature."""
    rng = np.random.default_rng(seed + 7)
    out = {}
    for name, df in _scatter_synthetic(n_rows, seed, spread_deg=0.0).items():
        df = df.copy()
        df["motor_temp_c"] = 100.0 * (df["thrust_req_n"] - 60.0) / 50.0 + rng.normal(0.0, 3.0, len(df))
        out[name] = df
    return out


def test_temperature_copies_keep_the_thrust_when_the_motor_temperature_jumps():
    from pipeline.learn.train import temperature_copies
    data = _hot_when_loaded(2000, seed=6)
    rotors = {"haarn-hex-50kg": ROTOR}
    span = (float(data["train"].motor_temp_c.min()), float(data["train"].motor_temp_c.max()))
    jumped = temperature_copies(data["test"], 1, seed=99, span=span)
    rms = {}
    for copies in (False, True):
        cfg = TrainConfig(seed=7, epochs=40, batch_size=64, learning_rate=3e-3, early_stopping_patience=40,
                          thrust_temp_copies=copies)
        model = train_haarn(data["train"], data["val"], cfg, progress=False, lambda_thrust=30.0).model
        pred = predict(model, jumped)
        rms[copies] = thrust.consistency(pred[:, 0], pred[:, 1], jumped, rotors, "haarn-hex-50kg")["rms_pct"]
    assert rms[True] < 0.6 * rms[False], rms


def test_temperature_copies_do_nothing_without_the_thrust_term():
    data = synthetic_dataset(400, seed=2)
    w = []
    for copies in (False, True):
        cfg = TrainConfig(seed=3, epochs=2, batch_size=64, thrust_temp_copies=copies)
        w.append(train_haarn(data["train"], data["val"], cfg, progress=False, lambda_thrust=0.0).model.state_dict())
    assert all(torch.equal(w[0][k], w[1][k]) for k in w[0])


def test_thrust_temp_copies_is_checked():
    assert TrainConfig.from_params({"train": {"thrust_temp_copies": True}}).thrust_temp_copies is True
    with pytest.raises(ValueError, match="thrust_temp_copies"):
        TrainConfig.from_params({"train": {"thrust_temp_copies": 1}})
