"""No function in pipeline/ over 80 lines (issue 16), and every stage entry point under 80 lines.

A function is counted from its ``def`` (decorators excluded) to its last line, docstring and comments included.
``ALLOWED`` names the exceptions: the numba kernels (one compiled body each; their docstrings say why).
"""
from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 80

ALLOWED = {
    # numba kernels: one @njit body each, split would cost a call per sample in the hot loop (docstrings say why)
    "pipeline/physics/_step_kernel.py::_step_core",
    "pipeline/prep/fusion.py::_step_s",
}


def long_functions(root: Path, max_lines: int = MAX_LINES) -> dict[str, int]:
    """``path::qualname`` -> length in lines of every function under ``root`` longer than ``max_lines``."""
    found = {}
    for f in sorted(root.rglob("*.py")):
        tree = ast.parse(f.read_text(encoding="utf-8"), filename=str(f))
        rel = f.relative_to(ROOT).as_posix() if f.is_relative_to(ROOT) else f.name

        def visit(node, prefix=""):
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    n = child.end_lineno - child.lineno + 1
                    if n > max_lines:
                        found[f"{rel}::{prefix}{child.name}"] = n
                    visit(child, f"{prefix}{child.name}.")
                elif isinstance(child, ast.ClassDef):
                    visit(child, f"{prefix}{child.name}.")
        visit(tree)
    return found


def test_no_function_in_pipeline_over_80_lines():
    long = {k: v for k, v in long_functions(ROOT / "pipeline").items() if k not in ALLOWED}
    assert not long, f"functions over {MAX_LINES} lines (split them): {long}"


def test_allow_list_names_only_existing_long_functions():
    """An entry that is no longer long (or no longer exists) must leave the list, so it cannot hide a new one."""
    long = long_functions(ROOT / "pipeline")
    stale = sorted(ALLOWED - set(long))
    assert not stale, f"remove from ALLOWED (now at most {MAX_LINES} lines, or gone): {stale}"


def test_kernels_say_why_they_are_long():
    for entry in ("pipeline/physics/_step_kernel.py::_step_core", "pipeline/prep/fusion.py::_step_s"):
        path, name = entry.split("::")
        tree = ast.parse((ROOT / path).read_text(encoding="utf-8"))
        fn = next(n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == name)
        doc = ast.get_docstring(fn) or ""
        assert "one function" in doc.lower() or "not split" in doc.lower(), f"{entry}: docstring must say why it is long"


def test_stage_modules_are_thin():
    for f in sorted((ROOT / "pipeline" / "stages").glob("*.py")):
        n = len(f.read_text(encoding="utf-8").splitlines())
        assert n <= MAX_LINES, f"{f.name}: {n} lines; a stage parses params and paths and calls package functions"


def test_the_check_catches_a_long_function(tmp_path):
    body = "\n".join(f"        x{i} = {i}" for i in range(MAX_LINES))
    (tmp_path / "m.py").write_text(f"def short():\n    return 1\n\n\nclass C:\n    def long(self):\n{body}\n")
    assert long_functions(tmp_path) == {"m.py::C.long": MAX_LINES + 1}
