"""Issue 16 "one home per fact": the nominal bus voltage, the data layout and the simulator's default site have
one definition each in ``pipeline/``; the others read it. The checks scan the source (numeric literals with
``tokenize``, path joins with a regular expression), so a new copy fails here.

``REMAINING`` lists the copies that sit in files another piece of work owns (issue 16's report names them); a
file may only lose entries, never gain them.
"""
from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

import pytest

from pipeline.config import Paths
from pipeline.physics.params import NOMINAL_BUS_V
from pipeline.sim.campaigns import DEFAULT_SITE_LAT_DEG, DEFAULT_SITE_LON_DEG

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted((ROOT / "pipeline").rglob("*.py"))


def _numbers(path: Path) -> list[tuple[float, int]]:
    out = []
    for tok in tokenize.generate_tokens(io.StringIO(path.read_text(encoding="utf-8")).readline):
        if tok.type == tokenize.NUMBER:
            try:
                out.append((float(tok.string.replace("_", "")), tok.start[0]))
            except ValueError:
                pass
    return out


def _literal_counts(value: float) -> dict[str, int]:
    counts: dict[str, int] = {}
    for p in SOURCES:
        n = sum(1 for v, _ in _numbers(p) if v == value)
        if n:
            counts[p.relative_to(ROOT).as_posix()] = n
    return counts


def _within(found: dict[str, int], home: dict[str, int], remaining: dict[str, int]) -> list[str]:
    bad = []
    for f, n in sorted(found.items()):
        allowed = home.get(f, 0) + remaining.get(f, 0)
        if n > allowed:
            bad.append(f"{f}: {n} literal(s), {allowed} allowed")
    return bad


def test_bus_voltage_has_one_home():
    assert NOMINAL_BUS_V == 44.4
    remaining: dict[str, int] = {}
    found = _literal_counts(44.4)
    assert found.get("pipeline/physics/params.py") == 1
    assert not _within(found, {"pipeline/physics/params.py": 1}, remaining), _within(
        found, {"pipeline/physics/params.py": 1}, remaining)


def test_default_site_has_one_home():
    home = {"pipeline/sim/campaigns.py": 1}
    for value in (DEFAULT_SITE_LAT_DEG, DEFAULT_SITE_LON_DEG):
        found = _literal_counts(value)
        assert found.get("pipeline/sim/campaigns.py", 0) >= 1
        assert not _within(found, home, {}), (value, found)


#: ``<something> / "data"`` (or reports, models) builds the layout by hand: ``Paths`` is its home.
LAYOUT_JOIN = re.compile(r'/\s*"(data|reports|models)"(?=\s*(/|\)|$))', re.M)
LAYOUT_REMAINING = {
                    # builds a scratch repository (copies models/vehicles/ into it) and reads shared/data/real
                    "pipeline/real_corpus.py": 6}


#: a string literal (or f-string) that spells a layout path: ``"data/..."``, ``"models/..."``, ``"reports/..."``
LAYOUT_PREFIX = re.compile(r"^(data|models|reports)/")
#: path-building methods and lookups a layout string is handed to
_PATH_CALLS = {"Path", "PurePath", "PurePosixPath", "startswith", "endswith", "get", "joinpath", "glob", "rglob"}


def _literal_text(node: ast.AST) -> str | None:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return node.value
    if isinstance(node, ast.JoinedStr) and node.values and isinstance(node.values[0], ast.Constant):
        return str(node.values[0].value)
    return None


def _layout_literals(source: str) -> int:
    """Layout strings built as paths: an argument of ``Path(...)`` / ``.startswith`` / ``.get`` ..., an operand of
    ``/`` or of a comparison, an assigned or returned value, a dict value. Messages (exception arguments,
    ``print``, help texts) and docstrings are not paths and are not counted."""
    n = 0
    for node in ast.walk(ast.parse(source)):
        cands: list[ast.AST] = []
        if isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
            if name in _PATH_CALLS:
                cands = list(node.args)
        elif isinstance(node, ast.BinOp) and isinstance(node.op, ast.Div):
            cands = [node.left, node.right]
        elif isinstance(node, ast.Compare):
            cands = [node.left, *node.comparators]
        elif isinstance(node, (ast.Assign, ast.AnnAssign, ast.Return)) and node.value is not None:
            cands = [node.value]
        elif isinstance(node, ast.Dict):
            cands = [v for v in node.values if v is not None]
        n += sum(1 for c in cands if (t := _literal_text(c)) is not None and LAYOUT_PREFIX.match(t))
    return n


def test_data_layout_is_built_by_paths_only():
    found = {}
    for p in SOURCES:
        rel = p.relative_to(ROOT).as_posix()
        text = p.read_text(encoding="utf-8")
        n = len(LAYOUT_JOIN.findall(text)) + _layout_literals(text)
        if n and rel != "pipeline/config.py":
            found[rel] = n
    assert not _within(found, {}, LAYOUT_REMAINING), _within(found, {}, LAYOUT_REMAINING)


def test_the_layout_checker_catches_literal_paths():
    src = ('a = Path("data/processed/dataset")\nb = f"data/raw/sim/{cid}"\nc = str(x).startswith("data/raw/sim/")\n'
           'd = {"model_file": f"models/{name}"}\nraise ValueError(f"models/haarn_int8: bad")\nprint("data/x")\n'
           'e = root / "models/haarn.pt"\n')
    assert _layout_literals(src) == 5


def test_the_checker_catches_a_copy(tmp_path):
    f = tmp_path / "x.py"
    f.write_text('V = 44.4\nroot = base / "data" / "interim"\n')
    assert [v for v, _ in _numbers(f)] == [44.4]
    assert len(LAYOUT_JOIN.findall(f.read_text())) == 1
    assert _within({"x.py": 1}, {}, {}) == ["x.py: 1 literal(s), 0 allowed"]


@pytest.mark.parametrize("attr,rel", [("data", "data"), ("sim_raw", "data/raw/sim"), ("truth_root", "data/truth"),
                                      ("dataset", "data/processed/dataset"), ("models", "models"),
                                      ("figures", "reports/figures")])
def test_paths_layout(tmp_path, attr, rel):
    assert getattr(Paths(tmp_path), attr) == tmp_path / rel
    assert Paths(tmp_path).labeled("c") == tmp_path / "data" / "labeled" / "c"
    assert Paths(tmp_path).truth("c") == tmp_path / "data" / "truth" / "c"
    assert Paths(tmp_path).metrics("mcu") == tmp_path / "reports" / "metrics" / "mcu.json"


def test_rate_defaults_agree_with_params_yaml():
    """Sample rates live in params.yaml (``simulation.rates_hz``, ``align.rate_hz``); the dataclass defaults that
    stand in when a key is omitted must be the same figures, and the closed loop's sensors (harness.RATES_HZ,
    once gps 5 / ambient 10 Hz against the rig's 10 / 5) sample at them."""
    from pipeline.config import load_params
    from pipeline.prep.resample import ResampleParams
    from pipeline.closedloop.harness import RATES_HZ
    from pipeline.sim.campaigns import DEFAULT_RATES_HZ

    params = load_params(ROOT / "params.yaml")
    assert {k: float(v) for k, v in params["simulation"]["rates_hz"].items()} == DEFAULT_RATES_HZ
    assert float(params["align"]["rate_hz"]) == ResampleParams().rate_hz
    assert RATES_HZ and all(RATES_HZ[k] == DEFAULT_RATES_HZ[k] for k in RATES_HZ)


def test_params_yaml_spells_each_site_once():
    """A site two campaigns share is written once (a YAML anchor and merge key), and loads as two equal copies."""
    from pipeline.config import load_params
    text = (ROOT / "params.yaml").read_text(encoding="utf-8")
    spelled = re.findall(r"\{name: ([\w-]+), alt_m", text)
    assert len(spelled) == len(set(spelled)), sorted(spelled)
    camp = load_params(ROOT / "params.yaml")["simulation"]["campaigns"]
    a, b = camp["flight_3000m"]["site"], camp["flight_clockfault"]["site"]
    assert a == b and a is not b and a["lat_deg"] == 33.96
