"""The repository modules a ``python -m <module>`` entry point runs: its import closure, read from the source.

Every ``import`` / ``from … import`` anywhere in a module (top level or inside a function, relative or absolute,
and ``__import__("name")`` with a literal), transitively, with the ``__init__.py`` of every package on the way, inside
the repository's own packages (:data:`PACKAGES`). Used by the ``code_<stage>`` stages (their fingerprint of a stage's
modules, :mod:`pipeline.stages.code_fingerprint`) and by ``tests/test_dvc_deps.py`` (which checks that ``dvc.yaml``
lists exactly these files).
"""
from __future__ import annotations

import ast
import hashlib
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("pipeline", "schemas")
#: The non-Python files under the packages, and the module that reads each: a stage runs one iff it runs the reader.
DATA_FILES = {
    "pipeline/paper_figures.yaml": "pipeline/paper.py",
    "pipeline/deploy/codegen/templates": "pipeline/deploy/codegen/emit.py",
}


def module_file(dotted: str, root: Path = ROOT) -> Path | None:
    """The source file of a dotted module name inside the repo (package -> its __init__.py), else None."""
    parts = dotted.split(".")
    if parts[0] not in PACKAGES:
        return None
    base = root.joinpath(*parts)
    if base.with_suffix(".py").is_file():
        return base.with_suffix(".py")
    if (base / "__init__.py").is_file():
        return base / "__init__.py"
    return None


def dotted_of(path: Path, root: Path = ROOT) -> str:
    rel = path.relative_to(root).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _names(node: ast.AST, pkg: str) -> list[str]:
    """The dotted names one AST node imports (``from pkg import mod``: ``pkg`` and ``pkg.mod``, which may be a
    module)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if isinstance(node, ast.ImportFrom):
        if node.level:
            anchor = pkg.split(".")
            anchor = anchor[: len(anchor) - (node.level - 1)]
            base = ".".join(anchor + ([node.module] if node.module else []))
        else:
            base = node.module or ""
        return [base] + [f"{base}.{a.name}" for a in node.names]
    if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "__import__"
            and node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str)):
        return [node.args[0].value]
    return []


def imports(path: Path, root: Path = ROOT) -> set[str]:
    """Dotted names of the repo modules ``path`` imports (and the packages they sit in)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    own = dotted_of(path, root)
    pkg = own if path.name == "__init__.py" else own.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        for name in _names(node, pkg):
            parts = name.split(".")
            for i in range(1, len(parts) + 1):          # importing a.b.c runs a/__init__, a/b/__init__ too
                if module_file(".".join(parts[:i]), root) is not None:
                    found.add(".".join(parts[:i]))
    return found


@functools.lru_cache(maxsize=None)
def import_closure(entry: str, root: Path = ROOT) -> frozenset[Path]:
    """Every repo module file that ``python -m entry`` imports, transitively (entry included)."""
    todo, seen = [entry], set()
    parts = entry.split(".")
    todo += [".".join(parts[:i]) for i in range(1, len(parts))]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        f = module_file(name, root)
        if f is not None:
            todo.extend(imports(f, root) - seen)
    return frozenset(f for f in (module_file(n, root) for n in seen) if f is not None)


def code_files(entry: str, root: Path = ROOT) -> list[str]:
    """Repo-relative POSIX paths of every file ``python -m entry`` runs or reads from the packages: its import
    closure and the package data files (:data:`DATA_FILES`, a folder expanded to its files) whose reader is in it;
    sorted."""
    closure = {f.relative_to(root).as_posix() for f in import_closure(entry, root)}
    out = set(closure)
    for data, reader in DATA_FILES.items():
        if reader in closure:
            path = root / data
            out |= ({f.relative_to(root).as_posix() for f in path.rglob("*") if f.is_file()} if path.is_dir()
                    else {data})
    return sorted(out)


def fingerprint(entry: str, root: Path = ROOT) -> dict:
    """``{"entry", "files": {path: sha256}}`` of :func:`code_files`: it changes iff a file the entry point runs or
    reads changes (its content, or the set of files)."""
    return {"entry": entry,
            "files": {rel: hashlib.sha256((root / rel).read_bytes()).hexdigest() for rel in code_files(entry, root)}}
