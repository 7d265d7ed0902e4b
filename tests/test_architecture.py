"""Rules of the architecture that a test can hold: truth stays out of the computation."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Modules that compute what the pipeline learns from. They must never see the simulator's truth,
# not even through another import. Reporting and evaluation modules may read it.
TRUTH_FREE = [
    "pipeline.ingest", "pipeline.io", "pipeline.align", "pipeline.resample", "pipeline.filters",
    "pipeline.fusion", "pipeline.prepare", "pipeline.calibrate", "pipeline.labels", "pipeline.dataset",
    "pipeline.model", "pipeline.train", "pipeline.quantize",
    # Controllers run on the vehicle: they see observations, never truth. (The oracle is handed the true
    # plant state by the evaluation, as an argument; it imports no truth store either.)
    "pipeline.control",
]


def _exists(module: str) -> bool:
    rel = Path(*module.split("."))
    return (ROOT / f"{rel}.py").is_file() or (ROOT / rel / "__init__.py").is_file()


@pytest.mark.parametrize("module", TRUTH_FREE)
def test_computation_never_imports_truth(module):
    if not _exists(module):
        pytest.fail(f"{module} is listed as a pipeline stage but does not exist")
    code = (f"import sys, importlib; importlib.import_module({module!r}); "
            "bad=[m for m in sys.modules if m=='pipeline.truth']; print(bad); sys.exit(1 if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, f"{module} imports pipeline.truth (directly or transitively): {out.stdout}{out.stderr[-2000:]}"


def _sources(module: str):
    rel = ROOT / Path(*module.split("."))
    if rel.is_dir():
        yield from rel.rglob("*.py")
    elif rel.with_suffix(".py").is_file():
        yield rel.with_suffix(".py")


@pytest.mark.parametrize("module", TRUTH_FREE)
def test_computation_never_opens_truth_folder(module):
    """Nor may they open data/truth/ by path, behind the import rule's back."""
    for path in _sources(module):
        text = path.read_text(encoding="utf-8")
        for needle in ("data/truth", '"truth"', "'truth'", ".truth("):
            assert needle not in text, f"{path.relative_to(ROOT)} names the truth folder ({needle})"


def test_truth_import_check_can_fail(tmp_path):
    """The import rule is live: a module that imports pipeline.truth is caught by the same code."""
    code = ("import sys, importlib; importlib.import_module('pipeline.truth'); "
            "bad=[m for m in sys.modules if m=='pipeline.truth']; sys.exit(1 if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
