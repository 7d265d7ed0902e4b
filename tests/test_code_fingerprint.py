"""The code_<stage> stages (pipeline/stages/code_fingerprint.py): the fingerprint of a per-campaign stage's modules
changes iff a file the stage runs changes, so a ``<stage>@<campaign>`` that lists the fingerprint instead of the
modules still reruns on every code change that can change its output, and on no other."""
from __future__ import annotations

import json

import pytest

from pipeline import codedeps
from pipeline.stages import code_fingerprint as cf


def _package(root):
    (root / "pipeline" / "stages").mkdir(parents=True)
    (root / "pipeline" / "__init__.py").write_text("")
    (root / "pipeline" / "stages" / "__init__.py").write_text("")
    (root / "pipeline" / "stages" / "x.py").write_text("from ..a import f\n\ndef main():\n    return f()\n")
    (root / "pipeline" / "a.py").write_text("def f():\n    from . import b\n    return b.g()\n")
    (root / "pipeline" / "b.py").write_text("def g():\n    return 1\n")
    (root / "pipeline" / "unused.py").write_text("X = 1\n")


def test_fingerprint_follows_the_closure_and_only_it(tmp_path):
    _package(tmp_path)
    codedeps.import_closure.cache_clear()
    fp = codedeps.fingerprint("pipeline.stages.x", tmp_path)
    assert sorted(fp["files"]) == ["pipeline/__init__.py", "pipeline/a.py", "pipeline/b.py",
                                   "pipeline/stages/__init__.py", "pipeline/stages/x.py"]
    (tmp_path / "pipeline" / "unused.py").write_text("X = 2\n")          # not run by the stage: no change
    codedeps.import_closure.cache_clear()
    assert codedeps.fingerprint("pipeline.stages.x", tmp_path) == fp
    (tmp_path / "pipeline" / "b.py").write_text("def g():\n    return 2\n")  # a function-level import's module
    codedeps.import_closure.cache_clear()
    changed = codedeps.fingerprint("pipeline.stages.x", tmp_path)
    assert changed["files"]["pipeline/b.py"] != fp["files"]["pipeline/b.py"]
    assert {k: v for k, v in changed["files"].items() if k != "pipeline/b.py"} == \
        {k: v for k, v in fp["files"].items() if k != "pipeline/b.py"}
    codedeps.import_closure.cache_clear()


def test_stage_writes_the_fingerprint_of_the_repository_modules(tmp_path):
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    out = cf.write_fingerprint("label", tmp_path)
    assert out["out"] == "data/code/label.json"
    written = json.loads((tmp_path / "data" / "code" / "label.json").read_text())
    assert written == codedeps.fingerprint("pipeline.stages.label")
    assert "pipeline/labels/search.py" in written["files"] and out["files"] == len(written["files"])
    with pytest.raises(cf.FingerprintError, match="'dataset'"):
        cf.write_fingerprint("dataset", tmp_path)


def test_main_rejects_an_unknown_stage(capsys):
    with pytest.raises(SystemExit):
        cf.main(["--stage", "dataset"])
    assert "invalid choice" in capsys.readouterr().err
