"""Rules of the architecture that a test can hold: truth stays out of the computation."""
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Modules that compute what the pipeline learns from. They must never see the simulator's truth,
# not even through another import. Reporting and evaluation modules may read it.
TRUTH_FREE = [
    "pipeline.prep.ingest", "pipeline.io", "pipeline.prep.align", "pipeline.prep.resample", "pipeline.prep.filters",
    "pipeline.prep.fusion", "pipeline.prep.prepare", "pipeline.calibration.fit", "pipeline.labels", "pipeline.learn.dataset",
    "pipeline.learn.model", "pipeline.learn.train", "pipeline.learn.augment", "pipeline.deploy.quantize",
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
    out = subprocess.run([sys.executable, "-c", _IMPORT_ALL.format(module=module)], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0, f"{module} imports pipeline.truth (directly or transitively): {out.stdout}{out.stderr[-2000:]}"


# Imports the module and, for a package, every module under it (a package's __init__ need not import its
# submodules, so importing the package alone would miss e.g. pipeline/control/haarn.py).
_IMPORT_ALL = ("import sys, importlib, pkgutil; m = importlib.import_module({module!r}); "
               "[importlib.import_module(i.name) for i in pkgutil.walk_packages(getattr(m, '__path__', []), "
               "m.__name__ + '.')]; bad=[k for k in sys.modules if k=='pipeline.truth']; print(bad); "
               "sys.exit(1 if bad else 0)")


def _names_truth(text: str) -> list[str]:
    """Every import statement of ``text`` that reaches ``pipeline.truth`` (absolute or relative, any form)."""
    import ast

    hits = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, ast.Import):
            hits += [a.name for a in node.names if a.name == "pipeline.truth" or a.name.startswith("pipeline.truth.")]
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if mod.split(".")[-1] == "truth" or mod.startswith(("pipeline.truth", "truth")):
                hits.append(f"from {'.' * node.level}{mod} import ...")
            elif (mod in ("", "pipeline") or node.level) and any(a.name == "truth" for a in node.names):
                hits.append(f"from {'.' * node.level}{mod} import truth")
    return hits


def test_truth_import_scan_finds_every_form():
    for text in ("from .. import truth", "from . import truth as t", "from ..truth import load", "import pipeline.truth",
                 "from pipeline import truth", "from pipeline.truth import x"):
        assert _names_truth(text), text
    assert not _names_truth("from ..physics import truthy\nimport pipeline.trust\nfrom . import truthful")


def test_import_check_walks_submodules(tmp_path):
    """A truth import in a submodule that the package's __init__ does not load is still caught."""
    pkg = tmp_path / "pipeline"
    shutil.copytree(ROOT / "pipeline", pkg, ignore=shutil.ignore_patterns("__pycache__"))
    (pkg / "control" / "haarn.py").write_text((pkg / "control" / "haarn.py").read_text()
                                             + "\nfrom .. import truth as _leak\n")
    out = subprocess.run([sys.executable, "-c", _IMPORT_ALL.format(module="pipeline.control")], cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1, out.stdout + out.stderr[-2000:]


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
        assert not _names_truth(text), f"{path.relative_to(ROOT)} imports pipeline.truth: {_names_truth(text)}"


def test_truth_import_check_can_fail(tmp_path):
    """The import rule is live: a module that imports pipeline.truth is caught by the same code."""
    code = ("import sys, importlib; importlib.import_module('pipeline.truth'); "
            "bad=[m for m in sys.modules if m=='pipeline.truth']; sys.exit(1 if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
