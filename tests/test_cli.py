"""The ``haarn`` command on every real sample log, its params.yaml editing, its errors and exit codes.

Every file of ../shared/data/real/ goes through ``haarn campaign add`` (copied into tmp_path first: the
originals are read-only) in a temporary repository, then through the stage functions that its data allows.
"""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pipeline import campaigns as reg
from pipeline import cli
from pipeline.config import real_data_dir

ROOT = Path(__file__).resolve().parents[1]
REAL = real_data_dir()
CUBE = REAL / "px4-ulog" / "pyulog_sample_log_small_REAL_cubeorange_vtol.ulg"
SITL = REAL / "px4-ulog" / "pyulog_sample_px4_events_SITL.ulg"
BIN = REAL / "ardupilot-dataflash" / "pymavlink_test_REAL_fragment.BIN"
STAND = REAL / "test-stand-csv"

assert REAL.is_dir(), f"the real sample logs are missing: {REAL} (set HAARN_SHARED to the shared/ folder)"
def needs_real(test):
    """Marks the tests that read the real sample logs (they fail, never skip, when the logs are missing)."""
    return test


@pytest.fixture
def repo(tmp_path, monkeypatch):
    """A minimal repository: the project's params.yaml and dvc.yaml, nothing else."""
    root = tmp_path / "repo"
    root.mkdir()
    shutil.copy2(ROOT / "params.yaml", root / "params.yaml")
    shutil.copy2(ROOT / "dvc.yaml", root / "dvc.yaml")
    shutil.copytree(ROOT / "vehicles", root / "vehicles")
    monkeypatch.setenv("HAARN_ROOT", str(root))
    return root


def _user_copy(tmp_path: Path, source: Path, name: str | None = None) -> Path:
    """The user's own copy of a sample (outside the repository)."""
    dest = tmp_path / "user" / (name or source.name)
    dest.parent.mkdir(parents=True, exist_ok=True)
    if source.is_dir():
        shutil.copytree(source, dest)
    else:
        shutil.copy2(source, dest)
    return dest


def _add(capsys, *args: str) -> tuple[int, str, str]:
    code = cli.main(["campaign", "add", *args])
    out = capsys.readouterr()
    return code, out.out, out.err


# ------------------------------------------------------------------------------ params.yaml editing

PARAMS_WITH_COMMENTS = """\
# top comment
seed: 1
simulation:
  scale: 1.0   # keep me

# Every campaign, keyed by id.
campaigns: {}   # appended by haarn

fusion: {}  # after
"""


def test_insert_keeps_comments_and_round_trips():
    text = reg.insert_campaign_text(PARAMS_WITH_COMMENTS, "a", {"kind": "flight", "raw": "data/raw/a"})
    text = reg.insert_campaign_text(text, "b", {"kind": "chamber", "raw": "data/raw/b"})
    for line in PARAMS_WITH_COMMENTS.splitlines():
        if not line.startswith("campaigns:"):
            assert line in text.splitlines()
    assert "campaigns:   # appended by haarn" in text
    data = yaml.safe_load(text)
    assert data["campaigns"] == {"a": {"kind": "flight", "raw": "data/raw/a"},
                                 "b": {"kind": "chamber", "raw": "data/raw/b"}}
    assert data["fusion"] == {} and data["simulation"] == {"scale": 1.0}
    assert text.index("b: {kind: chamber") < text.index("fusion:")
    back = reg.remove_campaign_text(reg.remove_campaign_text(text, "a"), "b")
    assert back == PARAMS_WITH_COMMENTS


def test_insert_into_existing_block_flow_and_missing_key():
    block = "campaigns:\n    sim_a:\n      kind: flight\n      raw: data/raw/sim/sim_a\n# next\nfusion: {}\n"
    text = reg.insert_campaign_text(block, "new", {"kind": "flight", "raw": "data/raw/new"})
    assert yaml.safe_load(text)["campaigns"]["new"] == {"kind": "flight", "raw": "data/raw/new"}
    assert "    new: {kind: flight" in text and text.endswith("# next\nfusion: {}\n")
    flow = "campaigns: {x: {kind: chamber}}\nseed: 2\n"
    assert yaml.safe_load(reg.insert_campaign_text(flow, "y", {"kind": "flight"}))["campaigns"] == \
        {"x": {"kind": "chamber"}, "y": {"kind": "flight"}}
    assert yaml.safe_load(reg.insert_campaign_text("seed: 2", "y", {"kind": "flight"})) == \
        {"seed": 2, "campaigns": {"y": {"kind": "flight"}}}


def test_register_refuses_duplicate_and_checks_the_file(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text(PARAMS_WITH_COMMENTS)
    reg.register(params, "a", {"kind": "flight", "raw": "data/raw/a"})
    with pytest.raises(reg.CampaignError, match="already registered"):
        reg.register(params, "a", {"kind": "flight", "raw": "data/raw/a"})
    reg.unregister(params, "a")
    assert params.read_text() == PARAMS_WITH_COMMENTS
    with pytest.raises(reg.CampaignError, match="not registered"):
        reg.unregister(params, "a")


def test_names():
    assert reg.slugify("Flight 2024-05-01.ulg") == "flight_2024_05_01_ulg"
    assert reg.default_name(CUBE) == "pyulog_sample_log_small_real_cubeorange_vtol"
    assert reg.slugify("4000m") == "c_4000m"
    for bad in ("Bad-Name", "sim", "dataset", "1abc", "a.b"):
        with pytest.raises(reg.CampaignError):
            reg.validate_name(bad)


# ------------------------------------------------------------------------------ every real file

@needs_real
def test_add_cubeorange_ulog_usable_for_fusion_not_labels(repo, tmp_path, capsys):
    src = _user_copy(tmp_path, CUBE, "cubeorange.ulg")
    code, out, err = _add(capsys, str(src), "--kind", "flight", "--site-alt", "120", "--no-dvc")
    assert code == 0, err
    manifest = yaml.safe_load((repo / "data/raw/cubeorange/campaign.yaml").read_text())
    assert manifest["id"] == "cubeorange" and manifest["kind"] == "flight"
    assert manifest["site"]["alt_m"] == 120.0
    assert manifest["files"] == [{"path": "cubeorange.ulg", "format": "ulog"}]
    assert {"baro", "gps", "battery"} <= set(manifest["streams"]) and "esc" not in manifest["streams"]
    assert "usable for fusion, not for labels" in out
    assert "esc stream" in out and "vehicle.mass_kg" in out
    for stream in ("baro", "gps", "battery"):
        assert f"\n  {stream} " in out
    assert src.is_file(), "the user's file must be copied, not moved"
    params = yaml.safe_load((repo / "params.yaml").read_text())
    assert params["campaigns"]["cubeorange"] == {"kind": "flight", "raw": "data/raw/cubeorange",
                                                 "vehicle": "haarn-hex-50kg"}
    assert "# Every campaign the pipeline ingests" in (repo / "params.yaml").read_text()


@needs_real
def test_add_sitl_ulog_with_mass_is_ready_for_labels(repo, tmp_path, capsys):
    src = _user_copy(tmp_path, SITL, "sitl.ulg")
    code, out, err = _add(capsys, str(src), "--kind", "flight", "--mass-kg", "1.6", "--no-dvc")
    assert code == 0, err
    manifest = yaml.safe_load((repo / "data/raw/sitl/campaign.yaml").read_text())
    assert "esc" in manifest["streams"] and manifest["vehicle"]["mass_kg"] == 1.6
    labels_line = next(ln for ln in out.splitlines() if ln.strip().startswith("labels"))
    # ESC and mass are there; a PX4 log has no ambient air sensor, so labels still lack that alone.
    assert "ambient" in labels_line and "esc" not in labels_line and "mass_kg" not in labels_line, labels_line
    assert "\n  esc " in out and "motors 0,1,2,3,4,5" in out
    assert "Held out: the model is not retrained on it" in out and "haarn campaign train sitl" in out


@needs_real
def test_add_sitl_ulog_without_mass_says_labels_will_skip(repo, tmp_path, capsys):
    src = _user_copy(tmp_path, SITL, "sitl.ulg")
    code, out, _ = _add(capsys, str(src), "--kind", "flight", "--no-dvc", "--dry-run")
    assert code == 0
    labels_line = next(ln for ln in out.splitlines() if ln.strip().startswith("labels"))
    assert "vehicle.mass_kg" in labels_line and "esc" not in labels_line
    assert "Dry run" in out
    assert not (repo / "data").exists(), "a dry run must not copy anything"
    assert "sitl" not in (yaml.safe_load((repo / "params.yaml").read_text()).get("campaigns") or {})


@needs_real
def test_add_dataflash_bin(repo, tmp_path, capsys):
    src = _user_copy(tmp_path, BIN, "plane.BIN")
    code, out, err = _add(capsys, str(src), "--kind", "flight", "--no-dvc")
    assert code == 0, err
    manifest = yaml.safe_load((repo / "data/raw/plane/campaign.yaml").read_text())
    assert manifest["files"] == [{"path": "plane.BIN", "format": "dataflash"}]
    assert {"baro", "gps"} <= set(manifest["streams"])
    assert "usable for fusion" in out


@needs_real
def test_add_stand_csv_folder_as_chamber(repo, tmp_path, capsys):
    src = tmp_path / "user" / "stand_a1"          # the two top-level exports (not the rcbenchmark subfolder)
    src.mkdir(parents=True)
    for p in STAND.glob("*.csv"):
        shutil.copy2(p, src / p.name)
    code, out, err = _add(capsys, str(src), "--kind", "chamber", "--no-dvc")
    assert code == 0, err
    folder = repo / "data/raw/stand_a1"
    manifest = yaml.safe_load((folder / "campaign.yaml").read_text())
    assert manifest["kind"] == "chamber"
    assert {f["format"] for f in manifest["files"]} == {"stand_csv"}
    assert manifest["streams"]["stand"]["source"] == "csv"
    assert "thrust_n" in manifest["streams"]["stand"]["fields"]
    assert (folder / "a1_7.csv").is_file() and (folder / "a1_11.csv").is_file()
    stand_line = next(ln for ln in out.splitlines() if ln.strip().startswith("stand "))
    assert stand_line.split()[1] == "22" and stand_line.split()[2] == "2", stand_line  # 13 + 9 rows, 2 sessions


# ------------------------------------------------------------------------------ errors, exit codes

def test_missing_path_is_a_sentence_and_exit_2(repo, tmp_path, capsys):
    code, out, err = _add(capsys, str(tmp_path / "nope.ulg"), "--kind", "flight", "--no-dvc")
    assert code == 2 and "nope.ulg: no such file or folder" in err and "Traceback" not in err


def test_bad_kind_and_bad_name_exit_2(repo, tmp_path, capsys):
    src = tmp_path / "x.csv"
    src.write_text("Time (s),Thrust (N)\n0,1\n")
    assert cli.main(["campaign", "add", str(src), "--kind", "rover"]) == 2
    code, _, err = _add(capsys, str(src), "--kind", "chamber", "--name", "Bad-Name", "--no-dvc")
    assert code == 2 and "'Bad-Name' is not allowed" in err


@needs_real
def test_duplicate_campaign_refused(repo, tmp_path, capsys):
    src = _user_copy(tmp_path, BIN, "plane.BIN")
    assert _add(capsys, str(src), "--kind", "flight", "--no-dvc")[0] == 0
    code, _, err = _add(capsys, str(src), "--kind", "flight", "--no-dvc")
    assert code == 2 and "already registered" in err
    # An unregistered folder in the way is refused too (never overwritten).
    (repo / "data/raw/other").mkdir(parents=True)
    code, _, err = _add(capsys, str(src), "--kind", "flight", "--name", "other", "--no-dvc")
    assert code == 2 and "already exists" in err


def test_unreadable_files_leave_nothing_behind(repo, tmp_path, capsys):
    src = tmp_path / "notes"
    src.mkdir()
    (src / "readme.txt").write_text("no logs here\n")
    code, _, err = _add(capsys, str(src), "--kind", "flight", "--no-dvc")
    assert code == 2 and "Traceback" not in err
    assert "data/raw/notes: no file with a known ending" in err, err
    assert not (repo / "data/raw/notes").exists()
    assert not list((repo / "data/raw").glob(".notes*")), "the staging folder was left behind"


def test_unknown_unit_in_a_csv_header_names_the_file(repo, tmp_path, capsys):
    src = tmp_path / "rig.csv"
    src.write_text("Time (s),Thrust (furlong)\n0,1\n1,2\n")
    code, _, err = _add(capsys, str(src), "--kind", "chamber", "--no-dvc")
    assert code == 2 and "rig.csv" in err and "furlong" in err and "Traceback" not in err
    assert "notes" not in (yaml.safe_load((repo / "params.yaml").read_text()).get("campaigns") or {})


@needs_real
def test_check_after_a_bad_edit_names_file_and_field(repo, tmp_path, capsys):
    src = _user_copy(tmp_path, BIN, "plane.BIN")
    assert _add(capsys, str(src), "--kind", "flight", "--no-dvc")[0] == 0
    path = repo / "data/raw/plane/campaign.yaml"
    manifest = yaml.safe_load(path.read_text())
    column = next(iter(manifest["streams"]["baro"]["fields"]))
    manifest["streams"]["baro"]["fields"][column]["unit"] = "furlongs"
    path.write_text(yaml.safe_dump(manifest, sort_keys=False))
    code = cli.main(["campaign", "check", "plane", "--no-dvc"])
    err = capsys.readouterr().err
    assert code == 2
    assert "data/raw/plane/campaign.yaml" in err and f"streams.baro.fields.{column}" in err and "furlongs" in err
    assert "Traceback" not in err
    assert cli.main(["campaign", "check", "unknown"]) == 2
    assert "campaigns.unknown: not registered" in capsys.readouterr().err


@needs_real
def test_check_and_list(repo, tmp_path, capsys):
    src = _user_copy(tmp_path, CUBE, "cube.ulg")
    assert _add(capsys, str(src), "--kind", "flight", "--no-dvc")[0] == 0
    assert cli.main(["campaign", "check", "cube", "--no-dvc"]) == 0
    assert "OK: cube is valid" in capsys.readouterr().out
    assert cli.main(["campaign", "list"]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.startswith("cube "))
    assert "flight" in line and "real" in line and "ingested -" in line and "labeled -" in line
    block = out[out.index(line):].split("\n\n")[0]
    assert "labels: esc.omega_rpm" in block and "vehicle.mass_kg" in block


# ------------------------------------------------------------------------------ DVC and removal

def _git_dvc_repo(root: Path) -> None:
    subprocess.run(["git", "init", "-q"], cwd=root, check=True)
    proc = reg.dvc(["init", "--quiet"], root)
    assert proc.returncode == 0, proc.stderr


@needs_real
def test_add_tracks_with_dvc_and_remove_undoes_it(repo, tmp_path, capsys):
    _git_dvc_repo(repo)
    original_params = (repo / "params.yaml").read_text()
    src = _user_copy(tmp_path, BIN, "plane.BIN")
    code, out, err = _add(capsys, str(src), "--kind", "flight")
    assert code == 0, err
    assert (repo / "data/raw/plane.dvc").is_file()
    assert "/plane" in (repo / "data/raw/.gitignore").read_text()
    assert "git add params.yaml data/raw/plane.dvc data/raw/.gitignore" in out
    assert cli.main(["campaign", "check", "plane"]) == 0
    assert "DVC tracking is up to date" in capsys.readouterr().out
    assert cli.main(["campaign", "remove", "plane"]) == 0
    assert not (repo / "data/raw/plane.dvc").exists() and not (repo / "data/raw/plane").exists()
    assert (repo / "params.yaml").read_text() == original_params
    assert src.is_file()


@needs_real
def test_remove_deletes_every_per_campaign_output(repo, tmp_path, capsys):
    """campaign remove deletes what ingest@/prepare@/fuse@/calibration_input@/label@ wrote for the campaign
    (dvc.yaml's outs), and nothing of another campaign."""
    from pipeline.config import Paths
    src = _user_copy(tmp_path, BIN, "plane.BIN")
    code, out, err = _add(capsys, str(src), "--kind", "flight", "--no-dvc")
    assert code == 0, err
    written = [repo / "data/interim/plane/fused.parquet", repo / "data/labeled/plane/labels.parquet",
               repo / "reports/quality/plane/alt.png", repo / "data/calibration_input/flight/plane/campaign.json"]
    for f in written:
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(b"x")
    (repo / "reports/quality/plane.md").write_text("report")
    other = [repo / "data/labeled/other/labels.parquet", repo / "reports/quality/other.md",
             repo / "data/calibration_input/chamber/other/campaign.json"]
    for f in other:
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text("keep")
    assert cli.main(["campaign", "remove", "plane", "--no-dvc"]) == 0
    for p in [*written, repo / "reports/quality/plane.md", *Paths(repo).campaign_outputs("plane"),
              repo / "data/raw/plane"]:
        assert not p.exists(), p
    assert all(f.is_file() for f in other)


def test_ui_command_uses_the_project_store(repo, monkeypatch, capsys):
    monkeypatch.setenv("HAARN_MLFLOW_URI", "sqlite:////tmp/somewhere/mlflow.db")
    cmd = cli.ui_command(port=5123)
    assert cmd[cmd.index("--backend-store-uri") + 1] == "sqlite:////tmp/somewhere/mlflow.db"
    assert cmd[cmd.index("--port") + 1] == "5123" and "--workers" in cmd and "ui" in cmd
    assert cli.main(["ui", "--port", "5123", "--print-only"]) == 0
    assert "sqlite:////tmp/somewhere/mlflow.db" in capsys.readouterr().out


def test_python_dash_m_pipeline_and_help():
    proc = subprocess.run([sys.executable, "-m", "pipeline", "campaign", "--help"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "add" in proc.stdout and "list" in proc.stdout
    proc = subprocess.run([sys.executable, "-m", "pipeline", "frobnicate"], cwd=ROOT, capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2


# ------------------------------------------------------------------------------ through the stages

SAMPLES = [  # (sample, kind, name, streams the ingest must find)
    (CUBE, "flight", "cube", {"baro", "gps", "battery"}),
    (SITL, "flight", "sitl", {"baro", "gps", "battery", "esc"}),
    (BIN, "flight", "plane", {"baro", "gps", "battery"}),
    (STAND, "chamber", "stand", {"stand"}),
]


@needs_real
@pytest.mark.parametrize("sample,kind,name,expected", SAMPLES, ids=[s[2] for s in SAMPLES])
def test_added_sample_flows_through_the_stage_functions(repo, tmp_path, capsys, sample, kind, name, expected):
    """`haarn campaign add`, then the stage functions as far as the sample's data allows."""
    import json

    from pipeline.config import load_params
    from pipeline.prep.ingest import ingest_campaign
    from pipeline.prep.prepare import load_streams, prepare_campaign

    src = _user_copy(tmp_path, sample, name + ("" if sample.is_dir() else sample.suffix))
    code, out, err = _add(capsys, str(src), "--kind", kind, "--no-dvc")
    assert code == 0, err
    interim = tmp_path / "interim" / name
    report = ingest_campaign(repo / "data/raw" / name, interim, show_progress=False)
    assert expected <= set(report["streams"]), report["streams"].keys()
    ledgers = [json.loads(p.read_text()) for p in sorted(interim.rglob("*.json")) if "ledger" in str(p)]
    ledger = next(d for d in ledgers if isinstance(d, dict) and d.get("stage") == "ingest")
    import pandas as pd
    written = sum(len(pd.read_parquet(f)) for f in (interim / "streams").glob("*.parquet"))
    assert ledger["rows_out"] == written == report["rows_out"]     # the ledger counts what was written
    # The CLI's summary is the ingest report: same verdict as the stage will write.
    assert report["usable"]["fusion" if kind == "flight" else "calibration"]["ok"] == (
        ("fusion" if kind == "flight" else "calibration") in out.split("=> ")[-1].split(", not for")[0])
    result = prepare_campaign(load_streams(interim / "streams"), load_params(repo / "params.yaml"), name)
    frame, led = result["frame"], result["ledger"]
    assert led.rows_out == len(frame)
    assert len(frame) > 0 and {"session", "t_ns"} <= set(frame.columns)
    if kind == "flight":
        assert frame["pressure_pa"].notna().any() and frame["gps_alt_m"].notna().any()
        from pipeline.prep.fuse import fuse_frame

        fused, _ = fuse_frame(frame, load_params(repo / "params.yaml"), name)
        assert len(fused) == len(frame) and fused["alt_fused_m"].notna().any()
    else:
        assert frame["thrust_n"].notna().any()


@needs_real
def test_a_folder_with_its_own_manifest_is_kept(repo, tmp_path, capsys):
    src = _user_copy(tmp_path, STAND, "rig")
    manifest = ("# my own comments survive\nschema_version: 1\nid: rig\nkind: chamber\n"
                "files:\n  - {path: '*.csv', format: stand_csv}\n"
                "streams:\n  stand:\n    source: csv\n    fields: {thrust_n: {field: Thrust}, esc_input_current_a: {field: Current}}\n")
    (src / "campaign.yaml").write_text(manifest)
    code, out, err = _add(capsys, str(src), "--no-dvc")
    assert code == 0, err
    assert (repo / "data/raw/rig/campaign.yaml").read_text() == manifest
    assert "yours, kept" in out


# ------------------------------------------------------------------------------ the campaign's vehicle (issue 12)

def _stand_campaign(repo, tmp_path, capsys, *extra: str) -> Path:
    src = tmp_path / "user" / "stand_v"
    src.mkdir(parents=True)
    for p in STAND.glob("*.csv"):
        shutil.copy2(p, src / p.name)
    code, _out, err = _add(capsys, str(src), "--kind", "chamber", "--no-dvc", *extra)
    assert code == 0, err
    return repo / "data/raw/stand_v"


def test_check_refuses_a_vehicle_name_that_disagrees_with_params(repo, tmp_path, capsys):
    folder = _stand_campaign(repo, tmp_path, capsys, "--vehicle", "rcbenchmark-1520")
    assert cli.main(["campaign", "check", "stand_v", "--no-dvc"]) == 0
    capsys.readouterr()
    manifest = yaml.safe_load((folder / "campaign.yaml").read_text())
    assert manifest["vehicle"]["name"] == "rcbenchmark-1520"
    manifest["vehicle"]["name"] = "my-qaud"
    (folder / "campaign.yaml").write_text(yaml.safe_dump(manifest, sort_keys=False))
    assert cli.main(["campaign", "check", "stand_v", "--no-dvc"]) == 2
    err = capsys.readouterr().err
    assert "campaign.yaml: vehicle.name 'my-qaud'" in err and "campaigns.stand_v.vehicle is 'rcbenchmark-1520'" in err


def test_check_refuses_an_invalid_vehicle_file_before_any_stage(repo, tmp_path, capsys):
    _stand_campaign(repo, tmp_path, capsys, "--vehicle", "rcbenchmark-1520")
    capsys.readouterr()
    f = repo / "vehicles/rcbenchmark-1520.yaml"
    f.write_text(f.read_text().replace('diameter_m: {value: 0.127, unit: "m"', 'diameter_m: {value: 5.0, unit: "in"'))
    assert cli.main(["campaign", "check", "stand_v", "--no-dvc"]) == 2
    err = capsys.readouterr().err
    assert "campaigns.stand_v.vehicle 'rcbenchmark-1520'" in err and "datasheet.rotor.diameter_m: unit 'in'" in err


def test_list_names_an_unregistered_vehicle_instead_of_a_missing_stage(repo, tmp_path, capsys):
    _stand_campaign(repo, tmp_path, capsys)
    params = yaml.safe_load((repo / "params.yaml").read_text())
    text = (repo / "params.yaml").read_text()
    assert params["campaigns"]["stand_v"]["vehicle"] == "haarn-hex-50kg"
    (repo / "params.yaml").write_text(text.replace("raw: data/raw/stand_v, vehicle: haarn-hex-50kg",
                                                   "raw: data/raw/stand_v, vehicle: my-qaud"))
    capsys.readouterr()
    campaigns = yaml.safe_load((repo / "params.yaml").read_text())["campaigns"]
    rows = {c: cli.campaign_status(repo, c, e) for c, e in campaigns.items()}
    assert "vehicle my-qaud: not registered in params.yaml vehicles" in rows["stand_v"]["plant"]
    assert "calibrate@my-qaud" not in rows["stand_v"]["plant"]
    # one campaign naming an unknown vehicle does not make the others' (registered) vehicle unknown
    others = [r["plant"] for c, r in rows.items() if c != "stand_v"]
    assert others and not any("not registered" in p for p in others), others


def test_a_torque_less_stand_is_usable_for_calibration_not_for_the_torque_fit(repo, tmp_path, capsys):
    from pipeline.prep.ingest import ingest_campaign
    _stand_campaign(repo, tmp_path, capsys)
    report = ingest_campaign(repo / "data/raw/stand_v", tmp_path / "interim", show_progress=False)
    # the exports carry no ambient stream (the README: declare the lab's constants); torque is not asked for
    assert report["usable"]["calibration"] == {"ok": False, "lacks": ["ambient stream"]}
    assert report["usable"]["torque fit"] == {"ok": False, "lacks": ["stand.torque_nm"]}


# ------------------------------------------------------------------------------ training a held-out campaign

def test_train_campaign_text_appends_to_the_list_and_keeps_every_other_line():
    text = ("seed: 1\ndataset:   # the data set\n  vehicles: [v]\n  # which campaigns\n"
            "  train_campaigns: [a, b,\n                    c]   # trained\ntrain:\n  epochs: 3\n")
    new = reg.train_campaign_text(text, "d")
    assert yaml.safe_load(new) == {"seed": 1, "dataset": {"vehicles": ["v"], "train_campaigns": ["a", "b", "c", "d"]},
                                   "train": {"epochs": 3}}
    assert "# which campaigns\n" in new and "# trained" in new and new.startswith("seed: 1\ndataset:   # the data set\n")
    many = reg.train_campaign_text(new, "x" * 60)
    assert max(len(line) for line in many.splitlines()) <= 110 and yaml.safe_load(many)["dataset"]["train_campaigns"][-1] == "x" * 60
    with pytest.raises(reg.CampaignError, match="missing"):
        reg.train_campaign_text("dataset:\n  vehicles: [v]\n", "d")


def test_campaign_train_moves_a_held_out_campaign_into_training(repo, capsys):
    params = yaml.safe_load((repo / "params.yaml").read_text())
    trained = params["dataset"]["train_campaigns"]
    reg.register(repo / "params.yaml", "new_flight", {"kind": "flight", "raw": "data/raw/new_flight"})
    assert cli.training_role({"id": "new_flight", "vehicle": "haarn-hex-50kg", "rows": {"labeled": 5}},
                             yaml.safe_load((repo / "params.yaml").read_text())["dataset"]).startswith("training: held out")
    labeled = repo / "data" / "labeled" / "new_flight"
    labeled.mkdir(parents=True)
    (labeled / "label_metrics.json").write_text('{"samples": 2110}')
    assert cli.main(["campaign", "train", "new_flight"]) == 0
    after = yaml.safe_load((repo / "params.yaml").read_text())
    assert after["dataset"]["train_campaigns"] == trained + ["new_flight"]
    assert {k: v for k, v in after.items() if k != "dataset"} == {k: v for k, v in params.items() if k != "dataset"} | \
        {"campaigns": {**params["campaigns"], "new_flight": {"kind": "flight", "raw": "data/raw/new_flight"}}}
    assert "reruns dataset, then train, quantize, evaluate and track on its 2,110 labeled rows" in capsys.readouterr().out
    assert cli.main(["campaign", "train", "new_flight"]) == 0 and "trained on already" in capsys.readouterr().out
    assert cli.main(["campaign", "train", "nope"]) == 2
    assert "campaign 'nope' is not registered" in capsys.readouterr().err


def test_campaign_without_labels_is_said_so_and_remove_drops_it_from_training(repo, capsys):
    reg.register(repo / "params.yaml", "nolabels", {"kind": "flight", "raw": "data/raw/nolabels"})
    section = yaml.safe_load((repo / "params.yaml").read_text())["dataset"]
    r = {"id": "nolabels", "vehicle": "haarn-hex-50kg", "rows": {"labeled": 0}}
    assert cli.training_role(r, section) == "training: no labeled rows, so none in the data set"
    assert cli.training_role({**r, "rows": {"labeled": 10}}, section).startswith("training: held out")
    assert cli.main(["campaign", "train", "nolabels"]) == 0
    assert "no labeled rows yet (run `dvc repro`): nothing retrains" in capsys.readouterr().out
    section = yaml.safe_load((repo / "params.yaml").read_text())["dataset"]
    assert cli.training_role(r, section).endswith("(listed in dataset.train_campaigns)")
    reg.unregister(repo / "params.yaml", "nolabels")            # a later campaign of the same id starts held out
    after = yaml.safe_load((repo / "params.yaml").read_text())
    assert "nolabels" not in after["campaigns"] and "nolabels" not in after["dataset"]["train_campaigns"]
    assert after["dataset"]["train_campaigns"] == section["train_campaigns"][:-1]


def test_train_on_refuses_a_training_list_that_is_not_a_list(repo):
    text = (repo / "params.yaml").read_text()
    start = text.index("  train_campaigns: [")
    end = text.index("]", start) + 1
    (repo / "params.yaml").write_text(text[:start] + "  train_campaigns: flight_0000m_and_more" + text[end:])
    with pytest.raises(reg.CampaignError, match="must be a list of campaign ids"):
        reg.train_on(repo / "params.yaml", "flight_0000m")
