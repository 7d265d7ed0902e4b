"""Label-function augmentation (pipeline.learn.augment): copies relabelled by the same search as the logged rows,
nuisance inputs decorrelated, wired into the train stage for the variants it names only."""
import numpy as np
import pandas as pd
import pytest

from pipeline.labels.frame import label_frame
from pipeline.labels.problem import LabelConfig, LabelInputs
from pipeline.labels.search import label_all
from pipeline.labels.table import rotor_table
from pipeline.learn.augment import AugmentConfig, AugmentError, augment
from pipeline.learn.dataset import SPLITS, DatasetConfig, build_dataset
from pipeline.learn.model import VARIANTS
from pipeline.physics import atmosphere
from pipeline.physics.params import PlantParams

CALIBRATED = PlantParams().replace(rotor={"cd0": 0.0118, "lift_slope_per_rad": 5.55},
                                   motor={"r20_ohm": 0.032, "k_e_nms": 2.2e-4})
CONFIG = LabelConfig()
VEHICLE = "haarn-hex-50kg"


def _flight(n=240, seed=3):
    """A fused flight: two sessions whose humidity and motor temperature differ by session (confounded), a
    battery voltage that differs from the ESC's bus reading (so the wrong column gives other labels)."""
    rng = np.random.default_rng(seed)
    isa = atmosphere.isa(np.full(n, 3000.0))
    half = n // 2
    return pd.DataFrame({
        "session": ["a"] * half + ["b"] * (n - half), "t_ns": np.arange(n, dtype=np.int64) * 50_000_000,
        "pressure_pa": isa.pressure_pa + rng.normal(0, 10, n), "amb_temp_c": rng.normal(0.0, 1.0, n),
        "rh_pct": np.r_[np.full(half, 25.0), np.full(n - half, 70.0)] + rng.normal(0, 1, n),
        "motor_temp_c": np.r_[np.full(half, 30.0), np.full(n - half, 75.0)] + rng.normal(0, 1, n),
        "omega_rpm": rng.uniform(2200, 2800, n), "esc_input_current_a": rng.uniform(20, 40, n),
        "battery_voltage_v": rng.uniform(42, 44, n), "voltage_v": rng.uniform(47, 49, n),
        "az_mps2": rng.normal(0, 0.3, n), "vz_mps": rng.normal(0, 0.5, n), "alt_fused_m": np.full(n, 3000.0)})


def _through_the_stages(seed: int, campaign: str) -> pd.DataFrame:
    """A flight through the label stage's frame labeler and the dataset stage: what train.parquet holds."""
    labeled, _ = label_frame(_flight(seed=seed), CALIBRATED, CONFIG, "flight", mass_kg=45.0,
                             grid_period_ns=50_000_000)
    labeled["vehicle"] = VEHICLE
    splits, _ = build_dataset({campaign: labeled}, DatasetConfig(min_sessions_per_stratum=1), 0,
                              kinds={campaign: "flight"})
    return pd.concat([splits[s] for s in SPLITS], ignore_index=True)


@pytest.fixture(scope="module")
def logged():
    return _through_the_stages(3, "fl")


def _augment(df, seed=389, **cfg):
    return augment(df, {VEHICLE: CALIBRATED}, {VEHICLE: rotor_table(CALIBRATED, CONFIG)}, CONFIG,
                   AugmentConfig.from_dict(cfg, VARIANTS), seed)


def test_a_copy_that_varies_nothing_gets_the_logged_labels_bit_for_bit(logged):
    """The copies are labelled by the label stage's own function: the same density, bus voltage (the battery's
    for a flight, carried by the dataset as bus_voltage_v) and measured speed. With the ESC's bus reading instead,
    or RH left out of the density, the labels would differ."""
    assert np.array_equal(logged["bus_voltage_v"].to_numpy(), logged.sort_values(["session", "t_ns"])[
        "bus_voltage_v"].to_numpy()) and logged["bus_voltage_v"].between(42, 44).all()
    out, stats = _augment(logged, copies=1, permute=[], thrust_scale=[1.0, 1.0])
    copy = out.iloc[len(logged):].reset_index(drop=True)
    assert stats["augmented_rows"] == len(copy) == int(logged["label_feasible"].sum())
    src = logged[logged["label_feasible"].astype(bool)].reset_index(drop=True)
    for col in ("omega_opt_rpm", "pitch_opt_deg", "current_limit_a", "current_safe_a"):
        assert np.array_equal(copy[col].to_numpy(), src[col].to_numpy()), col
    assert (copy["session"] == src["session"] + "~aug0").all()
    pd.testing.assert_frame_equal(out.iloc[:len(logged)], logged)     # the logged rows unchanged


def test_copies_decorrelate_humidity_and_motor_rise_and_spread_the_thrust(logged):
    out, stats = _augment(logged, copies=2, thrust_scale=[0.85, 1.15])
    n = len(logged)
    assert stats["copies"] == 2 and stats["augmented_rows"] + stats["infeasible"] == 2 * n
    copies = out.iloc[n:]
    # the marginals are the logged ones (permutations), their tie to the session is gone
    assert stats["infeasible"] == 0       # every copy kept, so each copy's columns are whole permutations
    for k in range(2):
        ck = copies[copies["session"].str.endswith(f"~aug{k}")]
        assert np.array_equal(np.sort(ck["rh_pct"]), np.sort(logged["rh_pct"]))
    by_session = copies.groupby(copies["session"].str[0])["rh_pct"].mean()
    assert abs(by_session["a"] - by_session["b"]) < 10.0 < logged.groupby("session")["rh_pct"].mean().diff().abs().max()
    rise = copies["motor_temp_c"] - copies["amb_temp_c"]
    logged_rise = logged["motor_temp_c"] - logged["amb_temp_c"]
    assert rise.min() >= logged_rise.min() - 1e-9 and rise.max() <= logged_rise.max() + 1e-9
    assert abs(np.corrcoef(copies["rh_pct"], rise)[0, 1]) < 0.2 < np.corrcoef(logged["rh_pct"], logged_rise)[0, 1]
    ratio = copies["thrust_req_n"].to_numpy() / logged["thrust_req_n"].to_numpy()[
        np.tile(np.arange(n), 2)[copies.index - n]]
    assert ratio.min() >= 0.85 and ratio.max() <= 1.15 and ratio.std() > 0.05
    # every copy's labels are the search's at the copy's own inputs
    sub = copies.iloc[::37]
    rho = atmosphere.air_density(sub["pressure_pa"].to_numpy(), sub["amb_temp_c"].to_numpy(), sub["rh_pct"].to_numpy())
    ref, _ = label_all(LabelInputs(sub["thrust_req_n"].to_numpy(), np.asarray(rho), sub["amb_temp_c"].to_numpy(),
                                   sub["motor_temp_c"].to_numpy(), sub["bus_voltage_v"].to_numpy(),
                                   sub["omega_rpm"].to_numpy()), CALIBRATED, CONFIG, progress=False)
    assert np.array_equal(ref["omega_opt_rpm"], sub["omega_opt_rpm"].to_numpy())
    assert np.array_equal(ref["current_limit_a"], sub["current_limit_a"].to_numpy())
    # seeded: the same seed gives the same frame, another seed another one
    assert out.equals(_augment(logged, copies=2, thrust_scale=[0.85, 1.15])[0])
    assert not out.equals(_augment(logged, seed=390, copies=2, thrust_scale=[0.85, 1.15])[0])


def test_off_by_default_and_bad_settings_are_one_sentence(logged):
    out, stats = _augment(logged)
    assert out is logged and stats["augmented_rows"] == 0
    for bad, match in (({"copis": 1}, "copis"), ({"copies": -1}, "copies"), ({"copies": 1.5}, "copies"),
                       ({"permute": ["pressure_pa"]}, "permute"), ({"thrust_scale": [1.2, 1.0]}, "thrust_scale"),
                       ({"thrust_scale": 1.1}, "thrust_scale"), ({"thrust_scale": [0.9, 1.0, 1.1]}, "thrust_scale"),
                       ({"variants": ["haarn_v2"]}, "variants")):
        with pytest.raises(AugmentError, match=match):
            AugmentConfig.from_dict(bad, VARIANTS)
    with pytest.raises(AugmentError, match="bus_voltage_v.*dvc repro dataset"):
        _augment(logged.drop(columns=["bus_voltage_v"]), copies=1)
    with pytest.raises(AugmentError, match="vehicle 'other'"):
        _augment(logged.assign(vehicle="other"), copies=1)


def test_the_train_stage_augments_the_variants_it_names_only(monkeypatch, tmp_path, logged):
    """run_stage must hand the augmented split to `haarn` and the logged one to `haarn_paper` (the paper's variant
    reads measured current and speed, which a relabelled copy does not change), and report the counts."""
    import pipeline.learn.train as train_mod
    seen = {}
    real = train_mod.train_haarn

    def spy(train_df, val_df, cfg, input_columns=None, **kw):
        seen["haarn_paper" if len(input_columns) == 7 else "haarn"] = len(train_df)
        seen["val"] = len(val_df)
        assert not set(val_df["campaign"]) & set(train_df["campaign"])   # no validation row among the fit's
        kw.update(lambda_thrust=0.0, dropout_off_epochs=0)
        return real(train_df, val_df, cfg, input_columns=input_columns, **kw)

    monkeypatch.setattr(train_mod, "train_haarn", spy)
    monkeypatch.setattr(train_mod, "calibrated_rotors", lambda root, params, splits, required: ({}, None))
    monkeypatch.setattr(train_mod, "calibrated_path", lambda name, root: _write_plant(tmp_path))
    monkeypatch.setattr(train_mod, "stage_table", lambda paths, name, plant, config: (rotor_table(plant, config), "t"))
    other = _through_the_stages(5, "fl2")          # val and test: another flight, sessions of their own
    splits = {"train": logged, "val": other[other.session == "a"], "test": other[other.session == "b"]}
    params = {"seed": 389, "train": {"epochs": 1, "batch_size": 256, "augment": {"copies": 2}}}
    root = tmp_path / "repo"
    root.mkdir()
    m = train_mod.run_stage(root, params, splits=splits, track=False)
    assert seen["haarn_paper"] == len(logged) and seen["val"] == len(splits["val"])
    assert seen["haarn"] == len(logged) + m["augment"]["augmented_rows"] > 2.9 * len(logged)
    assert m["variants"]["haarn"]["train_rows"] == seen["haarn"]
    assert m["variants"]["haarn_paper"]["augment"] == {"copies": 0}


def _write_plant(tmp_path):
    import json
    path = tmp_path / "plant.json"
    if not path.is_file():
        path.write_text(json.dumps({"plant": CALIBRATED.to_dict()}), encoding="utf-8")
    return path


def test_a_missing_calibrated_vehicle_is_one_sentence_naming_its_stage(tmp_path):
    """``train.augment`` relabels with the vehicle's calibrated plant: without its file the error names the file
    and the stage that writes it (not a bare ``No such file or directory``)."""
    from pipeline.learn.thrust import load_plant

    with pytest.raises(FileNotFoundError, match=r"my-hexa\.json: calibrated vehicle 'my-hexa' missing.*"
                                                r"`dvc repro calibrate@my-hexa`"):
        load_plant(tmp_path / "models" / "vehicles" / "my-hexa.json")
