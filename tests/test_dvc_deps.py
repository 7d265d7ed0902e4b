"""DVC sees everything a stage runs (issue 16, item 2).

For every stage of ``dvc.yaml`` whose command is ``python -m <module>``, the import closure of that entry point
inside the repository's own packages (``pipeline``, ``schemas``) is computed from the source with ``ast`` —
every ``import``/``from … import`` anywhere in a module (top level or inside a function), transitively, with
the ``__init__.py`` of every package on the way — and every module file of it must be covered by a ``deps``
entry of the stage (the file itself or a folder holding it). A behaviour change in any module a stage runs
then reruns the stage. ``test_checker_catches_a_removed_dep`` shows the check fails when a dep is removed.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "schemas")


def _module_file(dotted: str) -> Path | None:
    """The source file of a dotted module name inside the repo (package -> its __init__.py), else None."""
    parts = dotted.split(".")
    if parts[0] not in PACKAGES:
        return None
    base = ROOT.joinpath(*parts)
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    return None


def _dotted_of(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Dotted names of the repo modules ``path`` imports (and the packages they sit in)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    own = _dotted_of(path)
    pkg = own if path.name == "__init__.py" else own.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        names: list[str] = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = pkg.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            names = [base] + [f"{base}.{a.name}" for a in node.names]   # `from pkg import mod` may be a module
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "__import__"
              and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
            names = [node.args[0].value]
        for name in names:
            parts = name.split(".")
            for i in range(1, len(parts) + 1):          # importing a.b.c runs a/__init__, a/b/__init__ too
                if _module_file(".".join(parts[:i])) is not None:
                    found.add(".".join(parts[:i]))
    return found


def import_closure(entry: str) -> set[Path]:
    """Every repo module file that ``python -m entry`` imports, transitively (entry included)."""
    todo, seen = [entry], set()
    parts = entry.split(".")
    todo += [".".join(parts[:i]) for i in range(1, len(parts))]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        f = _module_file(name)
        if f is not None:
            todo.extend(_imports(f) - seen)
    return {f for f in (_module_file(n) for n in seen) if f is not None}


def _stages() -> dict[str, dict]:
    doc = yaml.safe_load((ROOT / "dvc.yaml").read_text(encoding="utf-8"))
    out = {}
    for name, st in doc["stages"].items():
        body = st.get("do", st)
        m = re.match(r"python -m ([\w.]+)", body.get("cmd", ""))
        if m:
            out[name] = {"module": m.group(1), "deps": [str(d) for d in body.get("deps", [])]}
    return out


def missing_deps(module: str, deps: list[str]) -> list[str]:
    """Repo-relative module files of ``module``'s closure that no dep of ``deps`` covers."""
    covered = [d.rstrip("/") for d in deps if "${" not in d]
    miss = []
    for f in sorted(import_closure(module)):
        rel = f.relative_to(ROOT).as_posix()
        if not any(rel == d or rel.startswith(d + "/") for d in covered):
            miss.append(rel)
    return miss


STAGES = _stages()


def test_every_stage_with_a_python_entry_point_is_checked():
    assert len(STAGES) >= 12, sorted(STAGES)
    for name, st in STAGES.items():
        assert _module_file(st["module"]) is not None, f"stage {name}: entry point {st['module']} has no source"


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_dvc_lists_every_module_the_stage_runs(stage):
    st = STAGES[stage]
    miss = missing_deps(st["module"], st["deps"])
    assert not miss, (f"dvc.yaml stage '{stage}' ({st['module']}) runs these modules without listing them (or "
                      f"their folder) in deps, so a change there would not rerun it: {', '.join(miss)}")


def test_checker_catches_a_removed_dep():
    st = STAGES["label"]
    assert not missing_deps(st["module"], st["deps"])
    closure = {f.relative_to(ROOT).as_posix() for f in import_closure(st["module"])}
    assert "pipeline/labels/refine.py" in closure and "pipeline/physics/plant.py" in closure
    without = [d for d in st["deps"] if d != "pipeline/physics"]
    miss = missing_deps(st["module"], without)
    assert "pipeline/physics/plant.py" in miss and all(m.startswith("pipeline/physics/") for m in miss)


def test_closure_follows_relative_and_function_level_imports(tmp_path):
    closure = {f.relative_to(ROOT).as_posix() for f in import_closure("pipeline.evaluation.run")}
    # the evaluation imports the model code and the physics through relative imports (``..model``: a module of
    # the parent package), and the report imports ``..tracking`` inside a function (mlflow loads only when it logs)
    assert {"pipeline/learn/model.py", "pipeline/physics/plant.py", "pipeline/__init__.py", "pipeline/tracking.py",
            "pipeline/evaluation/__init__.py", "pipeline/evaluation/report.py"} <= closure
