"""Issue 12, end to end: a second vehicle defined only by a YAML file and one stand campaign is calibrated and
labeled by ``dvc repro``, with no code change.

In a temporary copy of the repository (no simulated campaigns, so no simulation runs): ``haarn vehicle new``
scaffolds a vehicle from the paper's, the test writes the datasheet of the small RCbenchmark 1520 unit into it
(what a user does by hand), ``dvc repro calibrate@<vehicle>`` keeps the datasheet and says so (no chamber campaign
yet), ``haarn campaign add --kind chamber --vehicle`` copies the real RCbenchmark exports, the manifest gets the
lab constants the exports lack, and ``dvc repro label@<campaign>`` calibrates the vehicle from them and labels
the campaign on the calibrated plant. ``haarn campaign list`` shows the vehicle and its calibration.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import yaml

from bench.bench_repro import copy_repo, dvc_cmd, env_for, fail_message, haarn_cmd, run_cmd, stages_run
from pipeline.config import real_data_dir
from pipeline.real_corpus import empty_campaigns_text

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]

STAND = real_data_dir() / "test-stand-csv" / "rcbenchmark1520-raw"
VEHICLE = "rc-stand"
CAMPAIGN = "rc1520"
ROOT = Path(__file__).resolve().parents[1]


def _empty_campaigns(params_path: Path) -> None:
    params_path.write_text(empty_campaigns_text(params_path.read_text(encoding="utf-8")), encoding="utf-8")


@pytest.mark.skipif(not STAND.is_dir(), reason=f"{STAND} not available")
def test_second_vehicle_from_yaml_and_one_stand_campaign(tmp_path):
    copy = copy_repo(tmp_path / "repo")
    _empty_campaigns(copy / "params.yaml")
    env = env_for(copy, f"sqlite:///{tmp_path / 'mlflow.db'}")

    proc, _ = run_cmd(haarn_cmd("vehicle", "new", VEHICLE, "--from", "haarn-hex-50kg"), copy, env)
    assert proc.returncode == 0, fail_message("`haarn vehicle new`", proc)
    scaffold = (copy / "vehicles" / f"{VEHICLE}.yaml").read_text()
    assert "CHECK" in scaffold and "diameter_m" in scaffold
    # The user's edit: the stand unit's datasheet (the committed example file, under the new name).
    text = (ROOT / "vehicles" / "rcbenchmark-1520.yaml").read_text().replace("name: rcbenchmark-1520",
                                                                             f"name: {VEHICLE}")
    (copy / "vehicles" / f"{VEHICLE}.yaml").write_text(text)
    params = yaml.safe_load((copy / "params.yaml").read_text())
    assert params["vehicles"][VEHICLE] == {"file": f"vehicles/{VEHICLE}.yaml"}

    # No chamber campaign names it yet: its calibration is the datasheet, and says so.
    # (the stage's own command: this copy has no data/calibration_input/chamber yet, no chamber campaign having
    # written it, and DVC needs it as the stage's dependency)
    proc, _ = run_cmd(["python", "-m", "pipeline.stages.calibrate", "--vehicle", VEHICLE], copy, env, timeout=600)
    assert proc.returncode == 0, fail_message(f"calibrate --vehicle {VEHICLE}", proc)
    cal = json.loads((copy / "models" / "vehicles" / f"{VEHICLE}.json").read_text())
    assert cal["fit"]["calibrated"] is False and "no chamber campaign" in cal["fit"]["reason"]
    assert cal["plant"] == cal["datasheet"]

    proc, _ = run_cmd(haarn_cmd("campaign", "add", str(STAND), "--kind", "chamber", "--name", CAMPAIGN,
                                "--vehicle", VEHICLE), copy, env)
    assert proc.returncode == 0, fail_message("`haarn campaign add --vehicle`", proc)
    params = yaml.safe_load((copy / "params.yaml").read_text())
    assert params["campaigns"][CAMPAIGN]["vehicle"] == VEHICLE
    manifest_path = copy / "data" / "raw" / CAMPAIGN / "campaign.yaml"
    manifest = yaml.safe_load(manifest_path.read_text())
    assert manifest["vehicle"]["name"] == VEHICLE
    # The exports carry no air data nor motor temperature: a lab at steady conditions (stated constants).
    manifest["streams"]["ambient"] = {"source": "csv", "sensor_time": "none",
                                      "fields": {"temp_c": {"value": 21.0}, "pressure_pa": {"value": 101325.0},
                                                 "rh_pct": {"value": 40.0}}}
    manifest["streams"]["motor_temp"] = {"source": "csv", "sensor_time": "none",
                                         "fields": {"temp_c": {"value": 30.0}}}
    manifest_path.write_text(yaml.safe_dump(manifest, sort_keys=False))
    proc, _ = run_cmd(haarn_cmd("campaign", "check", CAMPAIGN), copy, env)
    assert proc.returncode == 0, fail_message("`haarn campaign check`", proc)

    proc, _ = run_cmd(dvc_cmd("repro", f"label@{CAMPAIGN}"), copy, env, timeout=900)
    assert proc.returncode == 0, fail_message(f"`dvc repro label@{CAMPAIGN}`", proc)
    ran = set(stages_run(proc.stdout + proc.stderr))
    # the user vehicle gets its own rotor table stage (a foreach over `vehicles`, like calibrate@)
    assert {f"calibrate@{VEHICLE}", f"label_table@{VEHICLE}", f"label@{CAMPAIGN}"} <= ran, ran
    assert "simulate" not in ran

    cal = json.loads((copy / "models" / "vehicles" / f"{VEHICLE}.json").read_text())
    fit = cal["fit"]
    assert fit["calibrated"] is True and fit["campaigns"] == [CAMPAIGN]
    stand = fit["parts"]["stand"]
    assert stand["success"], stand["message"]
    fitted_slope = stand["parameters"]["rotor.lift_slope_per_rad"]["fitted"]
    assert fitted_slope != pytest.approx(cal["datasheet"]["rotor"]["lift_slope_per_rad"], rel=1e-3)
    # The fit explains the measured points: thrust within 10 % of the mean measured thrust (RMS).
    assert stand["residual_rms"]["thrust_n"] < 0.10 * 1.6, stand["residual_rms"]

    labeled = copy / "data" / "labeled" / CAMPAIGN
    metrics = json.loads((labeled / "label_metrics.json").read_text())
    assert metrics["skipped"] is None, metrics["skipped"]
    assert metrics["samples"] > 0 and metrics["vehicle"] == VEHICLE and metrics["plant_calibrated"] is True
    import pandas as pd

    df = pd.read_parquet(labeled / "labeled.parquet")
    assert set(df["vehicle"]) == {VEHICLE}
    assert df.loc[df["label_feasible"], "pitch_opt_deg"].round(6).unique().tolist() == [20.9]   # fixed pitch
    ledger = json.loads((labeled / "ledger" / "label.json").read_text())
    assert any(f"vehicle {VEHICLE}, calibrated from" in n for n in ledger["notes"]), ledger["notes"]

    proc, _ = run_cmd(haarn_cmd("campaign", "list"), copy, env)
    assert proc.returncode == 0, fail_message("`haarn campaign list`", proc)
    assert f"vehicle {VEHICLE}: calibrated from {CAMPAIGN}" in proc.stdout, proc.stdout
