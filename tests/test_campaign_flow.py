"""``haarn campaign add`` always helps; labels never take the pipeline down (issue 10).

Real vendored files (tests/data/real/) in a temporary repository; no DVC (``--no-dvc``) except where noted.
"""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline import campaigns as reg
from pipeline import cli
from pipeline.labels import audit as label_audit
from pipeline.labels.frame import label_frame
from pipeline.labels.problem import LabelConfig
from pipeline.labels.run import run_stage
from pipeline.physics.params import PlantParams
from pipeline.config import vendored_real_dir
from pipeline.ledger import Ledger
from pipeline.real_corpus import scratch_repo

REAL = vendored_real_dir()
SITL = REAL / "px4-ulog" / "pyulog_sample_px4_events_SITL.ulg"
CUBE = REAL / "px4-ulog" / "pyulog_sample_log_small_REAL_cubeorange_vtol.ulg"
RAW_STAND = REAL / "test-stand-csv" / "rcbenchmark1520-raw"


@pytest.fixture
def repo(tmp_path, monkeypatch):
    root = scratch_repo(tmp_path)
    monkeypatch.setenv("HAARN_ROOT", str(root))
    return root


def _run(capsys, *argv):
    code = cli.main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def _esc0(tmp_path) -> Path:
    from pyulog import ULog
    u = ULog(str(SITL))
    for d in u.data_list:
        if d.name == "esc_status":
            d.data["esc_count"][:] = 0
    p = tmp_path / "user" / "esc0.ulg"
    p.parent.mkdir(parents=True, exist_ok=True)
    u.write_ulog(str(p))
    return p


def test_dry_run_prints_the_manifest_with_the_failed_stream_commented(repo, tmp_path, capsys):
    before = (repo / "params.yaml").read_text()
    code, out, err = _run(capsys, "campaign", "add", str(_esc0(tmp_path)), "--kind", "flight", "--dry-run", "-v")
    assert code == 0, err
    assert "Proposed campaign.yaml:" in out
    manifest = out.split("Proposed campaign.yaml:")[1].split("\n\n")[0]
    assert "# esc: left out, it could not be read:" in manifest and "esc_count = 0" in manifest
    assert "#   source: esc_status" in manifest                # the block, commented, ready to edit
    body = yaml.safe_load("\n".join(ln[2:] for ln in manifest.splitlines()[1:]))
    assert set(body["streams"]) == {"baro", "gps", "battery"}   # the rest still read
    assert (repo / "params.yaml").read_text() == before and not (repo / "data" / "raw").exists()


def test_stand_without_ambient_gets_a_commented_constant_block_and_a_named_skip(repo, tmp_path, capsys):
    code, out, err = _run(capsys, "campaign", "add", str(RAW_STAND), "--kind", "chamber", "--name", "stand")
    assert code == 0, err
    text = (repo / "data" / "raw" / "stand" / "campaign.yaml").read_text()
    assert "  # ambient:\n  #   source: csv\n  #   fields:\n  #     temp_c:\n  #       value: 21.0" in text
    assert "ambient: not in the files" in out
    # the user's edit: uncomment the block (put in the real values) -> a valid manifest with lab constants
    lines = text.splitlines()
    start = next(i for i, ln in enumerate(lines) if "uncomment this block" in ln) + 1
    i = start
    while i < len(lines) and lines[i].startswith("  # "):
        lines[i] = "  " + lines[i][4:]
        i += 1
    (repo / "data" / "raw" / "stand" / "campaign.yaml").write_text("\n".join(lines) + "\n")
    code, out, err = _run(capsys, "campaign", "check", "stand", "--no-dvc")
    assert code == 0, err
    ambient = next(ln for ln in out.splitlines() if ln.strip().startswith("ambient "))
    assert ambient.split()[1] == "55"                  # one constant row per stand row


def test_same_content_twice_is_refused_naming_the_holder(repo, tmp_path, capsys):
    assert _run(capsys, "campaign", "add", str(CUBE), "--kind", "flight", "--name", "first", "--no-dvc")[0] == 0
    copy = tmp_path / "user" / "renamed.ulg"
    copy.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy2(CUBE, copy)
    before = (repo / "params.yaml").read_text()
    code, out, err = _run(capsys, "campaign", "add", str(copy), "--kind", "flight", "--name", "second", "--no-dvc")
    assert code == 2
    assert "renamed.ulg: the same content" in err and "already in campaign 'first'" in err
    assert "data/raw/first/pyulog_sample_log_small_REAL_cubeorange_vtol.ulg" in err
    assert (repo / "params.yaml").read_text() == before and not (repo / "data" / "raw" / "second").exists()


@pytest.mark.parametrize("where", ["register", "dvc_track"])
def test_ctrl_c_leaves_nothing_half_added(repo, tmp_path, capsys, monkeypatch, where):
    before = (repo / "params.yaml").read_text()
    untracked = []

    def interrupt(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(reg, where, interrupt)
    monkeypatch.setattr(reg, "dvc_untrack", lambda root, rel: untracked.append(rel) or reg.DvcResult(True, "", []))
    argv = ["campaign", "add", str(CUBE), "--kind", "flight", "--name", "cube"] + (["--no-dvc"] if where == "register" else [])
    code, out, err = _run(capsys, *argv)
    assert code == 130 and "interrupted" in err
    assert (repo / "params.yaml").read_text() == before
    assert not (repo / "data" / "raw" / "cube").exists()
    assert not list((repo / "data" / "raw").glob(".cube.adding.*"))
    if where == "dvc_track":
        assert untracked == ["data/raw/cube"]     # the .dvc file, if any was written, is removed too


def _chamber_frame(n=40):
    from pipeline.physics import atmosphere
    rng = np.random.default_rng(1)
    return pd.DataFrame({"session": ["s"] * n, "t_ns": np.arange(n, dtype=np.int64) * 50_000_000,
                         "pressure_pa": np.full(n, 101325.0), "thrust_n": rng.uniform(20, 60, n),
                         "omega_rpm": rng.uniform(2000, 3000, n), "esc_input_current_a": rng.uniform(10, 30, n),
                         "voltage_v": np.full(n, 44.0), "rh_pct": np.full(n, np.nan),
                         "amb_temp_c": np.full(n, np.nan), "motor_temp_c": np.full(n, np.nan)})


def test_label_stage_skips_a_stand_without_lab_conditions_with_the_fix(tmp_path):
    root = scratch_repo(tmp_path)
    text = (root / "params.yaml").read_text().replace("campaigns: {}", "campaigns:\n  st: {kind: chamber, raw: data/raw/st}")
    (root / "params.yaml").write_text(text)
    (root / "data" / "interim" / "st").mkdir(parents=True)
    _chamber_frame().to_parquet(root / "data" / "interim" / "st" / "fused.parquet")
    m = run_stage("st", root)
    assert m["samples"] == 0
    assert "no ambient temperature: add ambient.temp_c" in m["skipped"]
    assert "no motor temperature" in m["skipped"] and "no humidity" in m["skipped"]
    led = json.loads((root / "data" / "labeled" / "st" / "ledger" / "label.json").read_text())
    assert led["rows_in"] == 40 == led["removed"]["campaign_skipped"] and led["skipped"] == m["skipped"]


def test_an_audit_sample_that_cannot_be_solved_is_counted_not_raised(monkeypatch):
    df = _chamber_frame(30)
    df["amb_temp_c"], df["rh_pct"], df["motor_temp_c"] = 15.0, 40.0, 30.0
    calls = []

    def flaky(k, inp, params, n_starts=6, current_cap_a=float("inf")):
        calls.append(k)
        if len(calls) % 2:
            raise ValueError("f(a) and f(b) must have different signs")
        return 1e9 + 1.0

    monkeypatch.setattr(label_audit, "continuous_best_power", flaky)
    config = LabelConfig.from_params({"audit_samples": 6, "thin_chamber": 1, "workers": 1, "pitch_step_deg": 1.0,
                                      "mach_step": 0.02, "n_kappa": 3})   # a coarse, quick table
    led = Ledger("st", "label")
    out, stats = label_frame(df, PlantParams(), config, "chamber", ledger=led, grid_period_ns=50_000_000)
    assert len(out) == 30 and led.rows_out == 30
    assert stats["audit"]["audit_errors"] == {"ValueError: f(a) and f(b) must have different signs": 3}
    assert stats["audit"]["checked"] == 3
