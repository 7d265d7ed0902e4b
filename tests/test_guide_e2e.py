"""The guide "Adding a flight campaign" (docs/campaigns.md), followed end to end in a temporary copy of the repository.

A data engineer clones the repository, runs ``dvc repro`` (the simulated default), copies a real PX4 log
with ``haarn campaign add``, runs ``dvc repro`` again. The second run must rerun only the new campaign's
own stages (``<stage>@<id>``) and the combining stages downstream, never another campaign's stages nor
the simulation, and the campaign that lacks ESC data must flow through fusion while the label stage
records why it skipped it.

The simulation is shrunk (``SMALL``) so the test fits a few minutes; everything else is the default.
"""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest
import yaml

from bench.bench_repro import (REAL_ULOG, copy_repo, dvc_cmd, env_for, fail_message, haarn_cmd, run_cmd,
                               set_params, stages_run)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]

_PARAMS = yaml.safe_load((Path(__file__).resolve().parents[1] / "params.yaml").read_text())
#: The simulated campaigns the copy keeps (``campaigns`` and ``simulation.campaigns`` both, same entries as
#: params.yaml): both chambers (the thermal fit needs the transients) and two flights, so that another flight's
#: stages can be seen not to rerun. Each campaign costs five stages of process start-up and DVC bookkeeping (the
#: largest part of a first repro at this scale); the other campaigns' own stages are covered by their tests.
KEEP_CAMPAIGNS = ("chamber_env", "chamber_thermal", "flight_2000m", "flight_4000m")
#: Small sizes for the copy's params.yaml. Every key must exist (``set_params(strict=True)`` rejects the
#: rest) and the sections are then parsed by the stages' own typed configs, which reject unknown keys.
SMALL = {
    "campaigns": {c: _PARAMS["campaigns"][c] for c in KEEP_CAMPAIGNS},
    "dataset.train_campaigns": list(KEEP_CAMPAIGNS),     # the dataset stage refuses a list naming absent campaigns
    "simulation.campaigns": {c: _PARAMS["simulation"]["campaigns"][c] for c in KEEP_CAMPAIGNS},
    "labels.audit_samples": 5,
    "simulation.scale": 0.05,
    "train.epochs": 3,
    "evaluate.seeds": 1,
    "evaluate.table3.duration_s": 20.0,
    "evaluate.sweep.duration_s": 20.0,
    # the flight envelope's closed-loop capacity runs (5 seeds x 4 figures x 7 controllers) are the single largest
    # cost of `evaluate` and say nothing about which stages rerun; tests/test_envelope.py covers them
    "evaluate.envelope.closed_loop": False,
}
#: Besides the new campaign's own ``<stage>@<id>`` stages (``calibration_input@<id>`` among them: a flight's writes
#: only its campaign.json, under data/calibration_input/flight/), exactly these rerun after adding a flight that has
#: no ESC data: the fusion summary (reads every campaign's fused output), the dataset (reads every campaign's label
#: folder), the calibration report (its label error samples the simulated campaigns' labels: it depends on
#: data/labeled as a whole), the headline metrics (`summary`, reads fusion.json and dataset.json) and docs/results.md
#: (`results_doc`, renders fusion.json, calibration.json and dataset.json among the others). Not calibrate@<vehicle>
#: (it depends on data/calibration_input/chamber, which a flight leaves alone), not train/quantize/evaluate (the
#: dataset's content does not change: the new campaign contributes no labelled rows).
COMBINING_AFTER_ADD = {"fusion_summary", "dataset", "summary", "calibration_report", "results_doc"}
NAME = "cubeorange_vtol"
ONCE_ONLY = {"simulate", "plant_report"}


def _stage_names(copy: Path, env: dict) -> list[str]:
    proc, _ = run_cmd(dvc_cmd("stage", "list", "--name-only"), copy, env, timeout=120)
    assert proc.returncode == 0, fail_message("`dvc stage list`", proc)
    return [line.strip() for line in proc.stdout.splitlines() if line.strip()]


def _stale(copy: Path, env: dict) -> set[str]:
    proc, _ = run_cmd(dvc_cmd("status", "--json"), copy, env, timeout=300)
    assert proc.returncode == 0, fail_message("`dvc status`", proc)
    text = proc.stdout.strip()
    return set(json.loads(text)) if text.startswith("{") else set()


def _typed_configs_accept(params_path: Path) -> None:
    """Parse the shrunk params with the stages' own loaders (each rejects unknown keys)."""
    from pipeline.evaluation.schedule import stage_config
    from pipeline.sim.campaigns import parse_sim_config

    params = yaml.safe_load(params_path.read_text())
    parse_sim_config(params)
    stage_config(params)          # EvaluateConfig: an unknown key at any level of `evaluate` raises


def test_small_overrides_name_only_existing_keys(tmp_path):
    """The shrink is real: a misspelt override fails instead of being dropped silently."""
    p = tmp_path / "params.yaml"
    shutil.copy2(Path(__file__).resolve().parents[1] / "params.yaml", p)
    assert set_params(p, SMALL, strict=True) == SMALL
    _typed_configs_accept(p)
    before = p.read_text()
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['train.max_epochs'\]"):
        set_params(p, {"train.epochs": 2, "train.max_epochs": 3}, strict=True)
    assert p.read_text() == before


def test_guide_end_to_end(tmp_path):
    copy = copy_repo(tmp_path / "repo")
    applied = set_params(copy / "params.yaml", SMALL, strict=True)
    assert applied == SMALL
    _typed_configs_accept(copy / "params.yaml")
    env = env_for(copy, f"sqlite:///{tmp_path / 'mlflow.db'}")

    # Step 0 of the guide: the default pipeline, from a clean clone.
    proc, _ = run_cmd(dvc_cmd("repro"), copy, env)
    assert proc.returncode == 0, fail_message("first `dvc repro`", proc)
    before = _stage_names(copy, env)
    per_campaign = [s for s in before if "@" in s]
    assert per_campaign, f"dvc.yaml defines no per-campaign (foreach) stages yet; stages: {before}"
    assert _stale(copy, env) == set(), "the pipeline is not up to date right after `dvc repro`"

    # Step 1: the user's log lives outside the repository; `haarn campaign add` copies it in.
    user_log = tmp_path / "logs" / f"{NAME}.ulg"
    user_log.parent.mkdir()
    shutil.copy2(REAL_ULOG, user_log)
    proc, _ = run_cmd(haarn_cmd("campaign", "add", str(user_log), "--kind", "flight", "--site-alt", "50"), copy, env)
    assert proc.returncode == 0, fail_message("`haarn campaign add`", proc)
    assert "usable for fusion" in proc.stdout and "not for labels" in proc.stdout, proc.stdout
    assert user_log.is_file(), "the user's original file must stay where it was"
    raw = copy / "data" / "raw" / NAME
    assert (raw / "campaign.yaml").is_file() and (raw / user_log.name).is_file()
    assert (copy / "data" / "raw" / f"{NAME}.dvc").is_file(), "the raw files are not tracked by DVC"
    assert f"/{NAME}" in (copy / "data" / "raw" / ".gitignore").read_text()
    params = yaml.safe_load((copy / "params.yaml").read_text())
    assert params["campaigns"][NAME] == {"kind": "flight", "raw": f"data/raw/{NAME}", "vehicle": "haarn-hex-50kg"}

    # Step 2: `haarn campaign check` re-validates.
    proc, _ = run_cmd(haarn_cmd("campaign", "check", NAME), copy, env)
    assert proc.returncode == 0, fail_message("`haarn campaign check`", proc)

    # Step 3: `dvc repro` reruns the new campaign's stages and the combining ones, nothing else.
    after = _stage_names(copy, env)
    new_stages = {s for s in after if s.endswith(f"@{NAME}")}
    assert new_stages, f"dvc.yaml made no stage for the new campaign; stages: {after}"
    other_campaign_stages = {s for s in after if "@" in s and not s.endswith(f"@{NAME}")
                             and not s.startswith("calibrate@")}
    combining = {s for s in after if "@" not in s or s.startswith("calibrate@")} - ONCE_ONLY
    assert {s.split("@", 1)[1] for s in other_campaign_stages} - set(_PARAMS["vehicles"]) == set(KEEP_CAMPAIGNS), \
        sorted(other_campaign_stages)
    stale = _stale(copy, env)
    assert new_stages <= stale, f"not all of the new campaign's stages are stale: {sorted(new_stages - stale)}"
    assert not stale & (other_campaign_stages | ONCE_ONLY), \
        f"other campaigns' stages are stale: {sorted(stale & (other_campaign_stages | ONCE_ONLY))}"

    proc, _ = run_cmd(dvc_cmd("repro"), copy, env)
    assert proc.returncode == 0, fail_message("second `dvc repro`", proc)
    ran = set(stages_run(proc.stdout + proc.stderr))
    assert new_stages <= ran, f"the new campaign's stages did not run: {sorted(new_stages - ran)}"
    assert not ran & other_campaign_stages, f"other campaigns' stages reran: {sorted(ran & other_campaign_stages)}"
    assert not ran & ONCE_ONLY, f"the simulation reran: {sorted(ran & ONCE_ONLY)}"
    assert ran <= new_stages | combining, f"unexpected stages ran: {sorted(ran - new_stages - combining)}"
    assert ran == new_stages | COMBINING_AFTER_ADD, \
        f"stages that reran: {sorted(ran)}; expected exactly {sorted(new_stages | COMBINING_AFTER_ADD)}"
    assert _stale(copy, env) == set(), "the pipeline is not up to date after the second `dvc repro`"

    # Step 4: check the results the guide points at. Fusion ran; labels skipped the campaign, saying why.
    interim = copy / "data" / "interim" / NAME
    assert (interim / "fused.parquet").is_file(), "the campaign did not flow through fusion"
    assert (copy / "reports" / "quality" / f"{NAME}.md").is_file(), "no quality report for the campaign"
    # A flight is no calibration input: its folder holds its campaign.json alone, away from the fits' dependency.
    assert f"calibration_input@{NAME}" in ran
    note = json.loads((copy / "data" / "calibration_input" / "flight" / NAME / "campaign.json").read_text())
    assert note["kind"] == "flight" and note["frame"] is None, note
    assert not (copy / "data" / "calibration_input" / "chamber" / NAME).exists()
    ledgers = sorted((copy / "data" / "labeled" / NAME).glob("ledger/label*.json"))
    assert ledgers, f"no label ledger for {NAME}"
    skipped = json.loads(ledgers[0].read_text()).get("skipped")
    assert skipped and "esc" in skipped.lower() and "mass_kg" in skipped, \
        f"the label ledger does not say why it skipped: {skipped!r}"

    proc, _ = run_cmd(haarn_cmd("campaign", "list"), copy, env)
    assert proc.returncode == 0 and NAME in proc.stdout, fail_message("`haarn campaign list`", proc)
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith(NAME))
    assert " fused " in line and " fused 0" not in line and " fused -" not in line, line   # rows, not a tick


def test_copy_repo_leaves_out_data_and_stores(tmp_path):
    copy = copy_repo(tmp_path / "repo")
    assert (copy / "dvc.yaml").is_file() and (copy / "params.yaml").is_file()
    assert (copy / "pipeline" / "cli.py").is_file()
    assert not (copy / "data").exists() and not (copy / ".venv").exists() and not (copy / "mlflow.db").exists()
    out = subprocess.run(["git", "rev-parse", "--is-inside-work-tree"], cwd=copy, capture_output=True, text=True)
    assert out.stdout.strip() == "true"
