"""Two claims that had no test: atomic writes keep the old file when a write dies half way, and
``dvc repro --keep-going`` isolates a campaign that cannot be read (its stages fail, the others run)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import yaml

from pipeline import atomicio

ROOT = Path(__file__).resolve().parents[1]


class _DiesHalfWay:
    """A frame whose ``to_parquet`` writes some bytes and then fails (disk full, killed converter ...)."""

    def to_parquet(self, path, index=False):
        Path(path).write_bytes(b"PAR1 half a file")
        raise OSError("No space left on device")


def _only(folder: Path):
    return sorted(p.name for p in folder.iterdir())


def test_failed_write_leaves_old_file_and_no_temp(tmp_path):
    target = tmp_path / "out.parquet"
    pd.DataFrame({"a": [1, 2, 3]}).to_parquet(target, index=False)
    old = target.read_bytes()
    with pytest.raises(OSError, match="No space"):
        atomicio.write_parquet(target, _DiesHalfWay())
    assert target.read_bytes() == old and _only(tmp_path) == ["out.parquet"]

    j = tmp_path / "m.json"
    atomicio.write_json(j, {"x": 1})
    with pytest.raises(ValueError):              # NaN is refused, after nothing reached the target
        atomicio.write_json(j, {"x": float("nan")})
    with pytest.raises(TypeError):
        atomicio.write_json(j, {"x": object()})
    assert json.loads(j.read_text()) == {"x": 1} and _only(tmp_path) == ["m.json", "out.parquet"]


def test_process_killed_mid_write_leaves_old_file(tmp_path):
    """A real crash (os._exit: no finally, no cleanup) half way through: the target is the old file."""
    target = tmp_path / "report.json"
    atomicio.write_json(target, {"version": "old"})
    script = f"""
import os, sys
sys.path.insert(0, {str(ROOT)!r})
from pipeline import atomicio
with atomicio.atomic_path({str(target)!r}) as tmp:
    with open(tmp, "w") as f:
        f.write('{{"version": "ne')
        f.flush()
        os._exit(9)
"""
    r = subprocess.run([sys.executable, "-c", script], timeout=60)
    assert r.returncode == 9
    assert json.loads(target.read_text()) == {"version": "old"}
    leftovers = [p for p in _only(tmp_path) if p != "report.json"]
    assert all(p.startswith(".report.json.") for p in leftovers), leftovers   # only a hidden temp


def test_successful_write_replaces_and_is_complete(tmp_path):
    target = tmp_path / "t.txt"
    atomicio.write_text(target, "old")
    atomicio.write_text(target, "new text")
    assert target.read_text() == "new text" and _only(tmp_path) == ["t.txt"]
    atomicio.write_bytes(target, b"\x00\x01")
    assert target.read_bytes() == b"\x00\x01"


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_keep_going_isolates_a_broken_campaign(tmp_path):
    """The project's own ingest + prepare stages (from dvc.yaml) over a good and a broken campaign, with one
    stage that combines both: the broken campaign's ingest fails with its reason, the good campaign's
    stages still run to the end, only the combining stage is skipped, and the exit code is non-zero."""
    from bench.bench_repro import copy_repo, dvc_cmd, env_for, run_cmd, stages_run
    from pipeline.io.synthetic import write_flight_campaign

    copy = copy_repo(tmp_path / "repo")
    real = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    stages = {"code_ingest": real["code_ingest"], "code_prepare": real["code_prepare"],   # their code fingerprints
              "ingest": real["ingest"], "prepare": real["prepare"],
              "combine": {"cmd": "python -c \"open('combined.txt','w').write('both')\"",
                          "deps": ["data/interim/good/aligned.parquet", "data/interim/bad/aligned.parquet"],
                          "outs": ["combined.txt"]}}
    (copy / "dvc.yaml").write_text(yaml.safe_dump({"stages": stages}, sort_keys=False))
    params = yaml.safe_load((copy / "params.yaml").read_text())
    params["campaigns"] = {"good": {"kind": "flight", "raw": "data/raw/good"},
                           "bad": {"kind": "flight", "raw": "data/raw/bad"}}
    (copy / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    write_flight_campaign(copy / "data" / "raw" / "good", "good", n_sessions=1, duration_s=20.0, n_motors=4)
    bad = copy / "data" / "raw" / "bad"
    bad.mkdir(parents=True)
    (bad / "campaign.yaml").write_text("id: bad\nkind: [unclosed\n")      # a manifest that cannot be read
    env = env_for(copy)
    for cmd in (["init", "-q", "--force"],):
        proc, _ = run_cmd(dvc_cmd(*cmd), copy, env, timeout=120)
        assert proc.returncode == 0, proc.stderr
    proc, _ = run_cmd(dvc_cmd("repro", "--keep-going"), copy, env, timeout=500)
    out = proc.stdout + proc.stderr
    assert proc.returncode != 0, out[-3000:]
    ran = set(stages_run(out))
    assert {"ingest@good", "prepare@good", "ingest@bad"} <= ran, sorted(ran)
    assert "prepare@bad" not in ran and "combine" not in ran, sorted(ran)
    assert (copy / "data" / "interim" / "good" / "aligned.parquet").is_file()
    assert len(pd.read_parquet(copy / "data" / "interim" / "good" / "aligned.parquet")) > 0
    assert not (copy / "combined.txt").exists()
    assert "campaign.yaml" in out and "ingest:" in out, out[-3000:]   # the reason, naming the file
