"""Vehicle files (issue 12): loader checks, the default vehicle reproduces PlantParams(), the true plant is a
production unit, and the CLI scaffolds and registers vehicles."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml

from pipeline import vehicles as V
from pipeline.physics.params import PlantParams

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "vehicles" / "haarn-hex-50kg.yaml"


def test_default_vehicle_reproduces_todays_plant_params_with_unit_and_source_per_field():
    v = V.load_vehicle_file(DEFAULT)
    assert v.name == V.DEFAULT_VEHICLE and v.datasheet == PlantParams()
    n_fields = sum(len(cls.__dataclass_fields__) for cls in V.PARTS.values())
    assert len(v.sources) == n_fields == 62 and all(s.strip() for s in v.sources.values())
    assert v.unchecked == [] and not v.fixed_pitch
    data = yaml.safe_load(DEFAULT.read_text())
    assert data["datasheet"]["rotor"]["diameter_m"]["unit"] == "m"
    assert data["datasheet"]["motor"]["kv_rpm_per_v"]["unit"] == "rpm/V"


def test_rcbenchmark_vehicle_is_fixed_pitch_and_loads():
    v = V.load_vehicle_file(ROOT / "vehicles" / "rcbenchmark-1520.yaml")
    assert v.fixed_pitch and v.datasheet.rotor.diameter_m < 0.2 and v.datasheet.battery.n_series == 3


def _edited(tmp_path, edit) -> Path:
    data = yaml.safe_load(DEFAULT.read_text())
    edit(data)
    p = tmp_path / "haarn-hex-50kg.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["datasheet"]["rotor"].pop("chord_m"), r"datasheet.rotor.chord_m: missing"),
    (lambda d: d["datasheet"]["rotor"].__setitem__("chrod_m", d["datasheet"]["rotor"]["chord_m"]),
     r"unknown key 'chrod_m' \(did you mean 'chord_m'\?"),
    (lambda d: d["datasheet"]["rotor"]["diameter_m"].__setitem__("unit", "in"),
     r"datasheet.rotor.diameter_m: unit 'in', but this field is in 'm'"),
    (lambda d: d["datasheet"]["motor"]["r20_ohm"].__setitem__("source", ""), r"motor.r20_ohm: source missing"),
    (lambda d: d["datasheet"]["motor"]["r20_ohm"].__setitem__("value", "thirty"), r"is not a number"),
    (lambda d: d.__setitem__("colour", "red"), r"unknown key 'colour'"),
    (lambda d: d["unit_to_unit"].__setitem__("motor.r21_ohm", {"rel_sigma": 0.1, "source": "x"}),
     r"unit_to_unit.motor.r21_ohm: not a datasheet field"),
    (lambda d: d["datasheet"]["rotor"]["pitch_max_deg"].__setitem__("value", -1.0), r"pitch_max_deg -1.0 < pitch_min_deg"),
])
def test_bad_vehicle_file_is_one_clear_sentence_naming_file_and_field(tmp_path, edit, message):
    p = _edited(tmp_path, edit)
    with pytest.raises(V.VehicleError, match=message) as exc:
        V.load_vehicle_file(p)
    assert str(p) in str(exc.value)


def test_true_plant_is_a_seeded_production_unit_not_the_datasheet():
    v = V.load_vehicle_file(DEFAULT)
    true, drawn = V.perturbed_plant(v, 389)
    again, _ = V.perturbed_plant(v, 389)
    other, _ = V.perturbed_plant(v, 390)
    assert true == again and true != other and true != v.datasheet
    assert set(drawn) == set(v.spreads)
    for key, sp in v.spreads.items():
        part, name = key.split(".", 1)
        d, t = getattr(getattr(v.datasheet, part), name), getattr(getattr(true, part), name)
        if sp.rel_sigma is not None:
            assert abs(t / d - 1.0) <= 2 * sp.rel_sigma + 1e-12
        else:
            assert abs(t - d) <= 2 * sp.abs_sigma + 1e-12
    # geometry and limits are measured, not drawn
    assert true.rotor.diameter_m == v.datasheet.rotor.diameter_m and true.battery == v.datasheet.battery.__class__(
        **{**v.datasheet.battery.__dict__, "r_internal_ohm": true.battery.r_internal_ohm})


def test_scaffold_marks_every_field_to_check_and_loads(tmp_path):
    base = V.load_vehicle_file(DEFAULT)
    p = tmp_path / "mine.yaml"
    p.write_text(V.scaffold("mine", base))
    v = V.load_vehicle_file(p)
    assert v.datasheet == base.datasheet and len(v.unchecked) == 62


def test_cli_vehicle_new_scaffolds_and_registers(tmp_path, monkeypatch):
    from pipeline import cli

    shutil.copytree(ROOT / "vehicles", tmp_path / "vehicles")
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    (tmp_path / "params.yaml").write_text("seed: 1\n# vehicles\nvehicles:\n  haarn-hex-50kg: {file: vehicles/haarn-hex-50kg.yaml}\n"
                                          "campaigns: {}\n")
    monkeypatch.setenv("HAARN_ROOT", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    assert cli.main(["vehicle", "new", "my-quad", "--from", "haarn-hex-50kg"]) == 0
    params = yaml.safe_load((tmp_path / "params.yaml").read_text())
    assert params["vehicles"]["my-quad"] == {"file": "vehicles/my-quad.yaml"}
    assert "# vehicles" in (tmp_path / "params.yaml").read_text()         # comments kept
    assert V.load_vehicle("my-quad", params, tmp_path).unchecked
    assert cli.main(["vehicle", "new", "my-quad"]) == 2                    # already registered: a user error
    assert cli.main(["vehicle", "new", "Bad Name"]) == 2


def test_params_accept_the_vehicle_keys():
    from pipeline.config import check_params

    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    check_params(params)
    assert all(e["vehicle"] == V.DEFAULT_VEHICLE for e in params["campaigns"].values())
    assert V.registered(params) == {V.DEFAULT_VEHICLE: {"file": "vehicles/haarn-hex-50kg.yaml"},
                                    "rcbenchmark-1520": {"file": "vehicles/rcbenchmark-1520.yaml"}}


def test_dataset_mixes_vehicles_only_when_params_say_so():
    import numpy as np
    import pandas as pd

    from pipeline.learn.dataset import DatasetConfig, build_dataset
    from pipeline.ledger import Ledger

    def frame(n):
        rng = np.random.default_rng(n)
        cols = ["alt_fused_m", "amb_temp_c", "pressure_pa", "rh_pct", "esc_input_current_a", "omega_rpm", "motor_temp_c",
                "omega_opt_rpm", "pitch_opt_deg", "current_limit_a", "current_safe_a", "thrust_req_n"]
        df = pd.DataFrame(rng.uniform(1, 2, (n, len(cols))), columns=cols)
        df["session"] = [f"s{i % 30}" for i in range(n)]
        df["t_ns"] = np.arange(n)
        df["label_feasible"] = True
        return df

    frames = {"a": frame(300), "b": frame(200)}
    veh = {"a": "haarn-hex-50kg", "b": "small"}
    led = Ledger("all", "dataset")
    splits, notes = build_dataset(frames, DatasetConfig(), 1, led, {"a": "flight", "b": "flight"}, veh)
    assert sum(len(s) for s in splits.values()) == 300 and led.removed["other_vehicle"] == 200
    assert set(pd.concat(splits.values())["vehicle"]) == {"haarn-hex-50kg"} and any("small" in n for n in notes)
    mixed, _ = build_dataset(frames, DatasetConfig(vehicles=("haarn-hex-50kg", "small")), 1, None,
                             {"a": "flight", "b": "flight"}, veh)
    assert set(pd.concat(mixed.values())["vehicle"]) == {"haarn-hex-50kg", "small"}


def test_a_campaign_naming_an_unregistered_vehicle_is_refused():
    from pipeline.config import ParamsError, check_params

    params = yaml.safe_load((ROOT / "params.yaml").read_text())
    params["campaigns"]["flight_2000m"]["vehicle"] = "my-quad"
    with pytest.raises(ParamsError, match=r"campaigns.flight_2000m.vehicle: 'my-quad' is not registered"):
        check_params(params)
