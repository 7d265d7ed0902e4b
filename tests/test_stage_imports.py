"""Start-up of the stage processes (issue 15, item 5): DVC starts one Python process per stage, so a heavy
module imported by a stage that never uses it is paid once per stage run. Each check imports a stage module in a
fresh interpreter and fails if a module it does not need is loaded at import time (someone re-adding an eager
import): mlflow (~3 s) in none, torch (~1-2 s) outside the model stages, numba and the plant kernel
(``pipeline.physics.plant``, ~0.3-0.6 s) in the stages that read only ``physics.atmosphere`` / ``params``
(``pipeline/physics/__init__`` imports its submodules on first use). Also: ``tracking.read_dvc_lock`` (libyaml,
read once per process) returns what ``yaml.safe_load`` returns."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
STAGES = sorted(p.stem for p in (ROOT / "pipeline" / "stages").glob("*.py") if not p.stem.startswith("_"))
MODEL_STAGES = {"train", "quantize", "evaluate"}           # they load or build the torch model
NO_PLANT = {"ingest", "dataset", "summary", "track", "fusion_summary", "results_doc", "calibration_input"}
HEAVY = ("mlflow", "torch", "numba", "pipeline.physics.plant")


def _loaded(module: str) -> set[str]:
    code = f"import json, sys, {module}; print(json.dumps([m for m in {list(HEAVY)!r} if m in sys.modules]))"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def _forbidden(stage: str) -> set[str]:
    bad = {"mlflow"}
    if stage not in MODEL_STAGES:
        bad.add("torch")
    if stage in NO_PLANT:
        bad |= {"numba", "pipeline.physics.plant"}
    return bad


@pytest.mark.parametrize("stage", STAGES)
def test_a_stage_module_does_not_import_what_it_does_not_use(stage):
    loaded = _loaded(f"pipeline.stages.{stage}") & _forbidden(stage)
    assert not loaded, f"pipeline.stages.{stage} imports {sorted(loaded)} at import time (make the import lazy)"


def test_the_physics_package_loads_its_submodules_on_first_use():
    assert _loaded("pipeline.physics") == set()
    assert _loaded("pipeline.physics.atmosphere") == set()
    code = "import sys, pipeline.physics as p; p.plant.step; print('pipeline.physics.plant' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert out.stdout.strip() == "True", out.stderr[-2000:]
    import pipeline.physics as physics
    with pytest.raises(AttributeError):
        physics.no_such_module


def test_the_check_sees_an_eager_import(tmp_path):
    """The subprocess check itself: a module that imports numba at its top is caught."""
    (tmp_path / "eager_mod.py").write_text("import numba\n")
    code = "import sys; sys.path.insert(0, %r); import eager_mod; print('numba' in sys.modules)" % str(tmp_path)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.stdout.strip() == "True", out.stderr[-2000:]


def test_read_dvc_lock_is_safe_load_and_follows_the_file(tmp_path):
    from pipeline import tracking

    lock = ROOT / "dvc.lock"
    if lock.is_file():
        assert tracking.read_dvc_lock(ROOT) == yaml.safe_load(lock.read_text())
    assert tracking.read_dvc_lock(tmp_path) == {}
    doc = {"schema": "2.0", "stages": {"a": {"cmd": "x", "deps": [{"path": "p", "md5": "0" * 32, "size": 3}],
                                              "outs": [{"path": "o/", "md5": "1" * 32 + ".dir"}]}}}
    (tmp_path / "dvc.lock").write_text(yaml.safe_dump(doc))
    assert tracking.read_dvc_lock(tmp_path) == doc
    assert tracking.dvc_lock_hashes("a", tmp_path) == {"p": "0" * 32}
    assert tracking.dvc_outputs(tmp_path) == ["dvc.lock", "o/"]
    doc["stages"]["a"]["deps"][0]["md5"] = "2" * 32
    (tmp_path / "dvc.lock").write_text(yaml.safe_dump(doc) + "# rewritten\n")     # another size: re-read
    assert tracking.dvc_lock_hashes("a", tmp_path) == {"p": "2" * 32}
