"""The structure drawn from imports (issue 16, item 1): no circle, no import running up a floor, imports at
module top unless a comment says why not. AST only: nothing under ``pipeline/`` is imported.

Graph. A node is a module of ``pipeline/`` (a package is its ``__init__.py``). Every import statement
anywhere in a module — top level, inside ``if``/``try``, inside functions and methods — adds an edge:
``import pipeline.a.b`` and ``from pipeline.a import b`` / ``from .a import b`` point at the submodule
``pipeline.a.b`` when ``b`` is one, else at ``pipeline.a``. Edges that Python adds implicitly (importing
``pipeline.a.b`` first runs ``pipeline/a/__init__.py``) are *not* drawn: every submodule would otherwise sit
in a circle with a package ``__init__`` that re-exports it, and that re-export is the normal shape of a
package, not a circle of knowledge. A package ``__init__`` that re-exports a submodule *which imports a
name back from the ``__init__``* is a real circle (the submodule sees a half-initialised package) and is
caught, because that back edge is explicit. A module importing itself (an edge to itself) is not drawn.
A circle is a strongly connected component of more than one module.

Lazy imports. An ``import`` inside a function or method needs a comment saying why it is not at the top:
on one of its own lines (a trailing ``# lazy: ...``) or on a comment-only line directly above it.

Floors. ``FLOORS`` lists the bottom floors (physics, io, control, the small helpers): a module of a lower
floor imports only from its own floor or lower ones, never from a stage-level module above.
"""
from __future__ import annotations

import ast
import io
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "pipeline"

# Floors, lowest first. A module on floor k may import modules on floors <= k only; every module of
# ``pipeline/`` that is not named here is on the top floor (stages, reports, CLI) and may import anything.
# A name covers the module and, for a package, everything under it.
FLOORS: list[tuple[str, ...]] = [
    # 0: helpers with no knowledge of the domain, the typed configs, and the streams' time base
    ("pipeline.atomicio", "pipeline.procutil", "pipeline.progress", "pipeline.config", "pipeline.prep.timebase"),
    # 1: the plant's physics and the typed configs it reads
    ("pipeline.physics",),
    # 2: reading and writing logs (units, vocabulary, manifests), the controllers that run on the vehicle and
    # the network the HAARN controller runs
    ("pipeline.io", "pipeline.control", "pipeline.learn.model"),
]


# ---------------------------------------------------------------- graph

def _dotted(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules(root: Path, package: str = PACKAGE) -> dict[str, Path]:
    """Dotted name -> source file of every module under ``root/package``."""
    return {_dotted(f, root): f for f in sorted((root / package).rglob("*.py")) if "__pycache__" not in f.parts}


def _targets(node: ast.AST, own: str, is_pkg: bool, mods: dict[str, Path], package: str) -> set[str]:
    """The modules of ``mods`` that the import statement ``node`` of module ``own`` points at."""
    if isinstance(node, ast.Import):
        cands = [[a.name] for a in node.names]
    else:
        if node.level:
            anchor = (own if is_pkg else own.rpartition(".")[0]).split(".")
            anchor = anchor[: len(anchor) - (node.level - 1)]
            base = ".".join(anchor + ([node.module] if node.module else []))
        else:
            base = node.module or ""
        # `from base import x`: the submodule base.x when there is one, else base itself
        cands = [[f"{base}.{a.name}", base] for a in node.names]
    out = set()
    for options in cands:
        for name in options:
            if not (name == package or name.startswith(package + ".")):
                break
            # `import pipeline.a.b` where b is not a module (never valid) or a name of pipeline.a: walk up
            while name and name not in mods:
                name = name.rpartition(".")[0]
            if name and name in mods:
                out.add(name)
                break
    out.discard(own)
    return out


def module_graph(root: Path = ROOT, package: str = PACKAGE) -> dict[str, set[str]]:
    """Module -> the modules it imports (anywhere in its source), inside ``package``."""
    mods = _modules(root, package)
    graph: dict[str, set[str]] = {}
    for name, f in mods.items():
        tree = ast.parse(f.read_text(encoding="utf-8"), filename=str(f))
        edges: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                edges |= _targets(node, name, f.name == "__init__.py", mods, package)
        graph[name] = edges
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan), each sorted, sorted by first name."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return sorted(out)


def _witness(graph: dict[str, set[str]], comp: list[str]) -> str:
    """One circle through the component's first module, for the failure message (a -> b -> a)."""
    start, members = comp[0], set(comp)
    paths = {start: [start]}
    todo = [start]
    while todo:
        v = todo.pop(0)
        for w in sorted(graph[v] & members):
            if w == start:
                return " -> ".join(paths[v] + [start])
            if w not in paths:
                paths[w] = paths[v] + [w]
                todo.append(w)
    return " <-> ".join(comp)


# ---------------------------------------------------------------- lazy imports

def _comment_lines(text: str) -> tuple[set[int], set[int]]:
    """(lines holding a comment, lines holding only a comment)."""
    any_c, only_c = set(), set()
    code_lines: set[int] = set()
    for tok in tokenize.generate_tokens(io.StringIO(text).readline):
        if tok.type == tokenize.COMMENT:
            any_c.add(tok.start[0])
        elif tok.type not in (tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT, tokenize.ENDMARKER):
            for ln in range(tok.start[0], tok.end[0] + 1):
                code_lines.add(ln)
    only_c = any_c - code_lines
    return any_c, only_c


def uncommented_lazy_imports(root: Path = ROOT, package: str = PACKAGE) -> list[str]:
    """``path:line`` of every import inside a function/method with no comment on its lines or just above."""
    found = []
    for f in sorted((root / package).rglob("*.py")):
        if "__pycache__" in f.parts:
            continue
        text = f.read_text(encoding="utf-8")
        tree = ast.parse(text, filename=str(f))
        any_c, only_c = _comment_lines(text)
        rel = f.relative_to(root).as_posix()

        def visit(node: ast.AST, in_func: bool) -> None:
            for child in ast.iter_child_nodes(node):
                if in_func and isinstance(child, (ast.Import, ast.ImportFrom)):
                    own = set(range(child.lineno, child.end_lineno + 1))
                    if not (own & any_c or child.lineno - 1 in only_c):
                        found.append(f"{rel}:{child.lineno}")
                visit(child, in_func or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))
        visit(tree, False)
    return found


# ---------------------------------------------------------------- floors

def _floor(module: str) -> int:
    for k, names in enumerate(FLOORS):
        if any(module == n or module.startswith(n + ".") for n in names):
            return k
    return len(FLOORS)


def imports_up_a_floor(graph: dict[str, set[str]]) -> list[str]:
    """``a -> b`` for every import of a module ``b`` on a higher floor than the importing module ``a``.

    The package ``pipeline`` itself (its ``__init__``) is not on a floor: every module runs it anyway."""
    return sorted(f"{a} (floor {_floor(a)}) -> {b} (floor {_floor(b)})"
                  for a, bs in graph.items() for b in bs if b != PACKAGE and _floor(b) > _floor(a))


# ---------------------------------------------------------------- the checks on pipeline/

def test_no_import_circle():
    graph = module_graph()
    assert len(graph) > 50 and "pipeline.tracking" in graph, "the graph should hold every module of pipeline/"
    found = cycles(graph)
    assert not found, "import circles (move the shared thing to its one home):\n" + "\n".join(
        _witness(graph, c) + f"   [component: {', '.join(c)}]" for c in found)


def test_no_import_runs_up_a_floor():
    mods = set(_modules(ROOT))
    for names in FLOORS:
        for n in names:
            assert n in mods, f"FLOORS names {n}, which is no module of pipeline/"
    up = imports_up_a_floor(module_graph())
    assert not up, "imports running up a floor:\n" + "\n".join(up)


def test_every_lazy_import_says_why():
    bad = uncommented_lazy_imports()
    assert not bad, (f"{len(bad)} imports inside functions without a comment saying why they are not at module "
                     "top (move them up, or add e.g. `# lazy: mlflow costs ~1.5 s`):\n" + "\n".join(bad))


# ---------------------------------------------------------------- the checks can fail

def _plant(tmp_path: Path) -> Path:
    pkg = tmp_path / "pipeline"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from .leaf import LEAF\n")       # a re-export: no circle
    (pkg / "sub" / "leaf.py").write_text("LEAF = 1\n")
    (pkg / "a.py").write_text("from .b import B\nA = 1\n")
    (pkg / "b.py").write_text(
        "B = 2\n\n\ndef f():\n    from .a import A\n    return A\n\n\n"       # a -> b -> a, lazy, no comment
        "def g():\n    # lazy: the reason is given on the line above\n    from .sub import leaf\n    return leaf\n\n\n"
        "def h():\n    import json  # lazy: the reason is given on the import line\n    return json\n\n\n"
        "def k():\n    x = '# not a comment'\n    import os\n    return os, x\n")
    (pkg / "physics").mkdir()
    (pkg / "physics" / "__init__.py").write_text("")
    (pkg / "physics" / "plant.py").write_text("from .. import a\n")            # floor 1 -> top floor
    return tmp_path


def test_the_checks_catch_a_planted_circle_a_lazy_import_and_a_floor_breach(tmp_path):
    root = _plant(tmp_path)
    graph = module_graph(root)
    assert graph["pipeline.a"] == {"pipeline.b"}
    assert graph["pipeline.b"] == {"pipeline.a", "pipeline.sub.leaf"}
    assert graph["pipeline.sub"] == {"pipeline.sub.leaf"}
    assert cycles(graph) == [["pipeline.a", "pipeline.b"]]
    assert _witness(graph, ["pipeline.a", "pipeline.b"]) == "pipeline.a -> pipeline.b -> pipeline.a"
    assert uncommented_lazy_imports(root) == ["pipeline/b.py:5", "pipeline/b.py:22"]
    assert imports_up_a_floor(graph) == ["pipeline.physics.plant (floor 1) -> pipeline.a (floor 3)"]


def test_a_submodule_importing_back_from_its_package_init_is_a_circle(tmp_path):
    root = _plant(tmp_path)
    (root / "pipeline" / "sub" / "leaf.py").write_text("from . import OTHER\nLEAF = 1\n")
    assert ["pipeline.sub", "pipeline.sub.leaf"] in cycles(module_graph(root))
