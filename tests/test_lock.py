"""constraints.txt, the release lock of `make install`: complete, exact, and installable from PyPI alone."""
from __future__ import annotations

import re
import tomllib
from pathlib import Path

from packaging.requirements import Requirement
from packaging.specifiers import SpecifierSet

ROOT = Path(__file__).resolve().parents[1]
LINE = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]*)==([^\s;#]+)$")


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _locked() -> dict[str, str]:
    out = {}
    for n, raw in enumerate((ROOT / "constraints.txt").read_text().splitlines(), 1):
        if not raw.strip() or raw.startswith("#"):
            continue
        m = LINE.match(raw.strip())
        assert m, f"constraints.txt line {n}: {raw!r} is not name==version"
        out[_norm(m.group(1))] = m.group(2)
    return out


def _declared() -> list[Requirement]:
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs = list(project["dependencies"])
    for extra in project.get("optional-dependencies", {}).values():
        reqs += extra
    return [Requirement(r) for r in reqs]


def test_no_locked_release_carries_a_local_version_label():
    """`torch==2.13.0+cpu` matches only the PyTorch CPU index (PEP 440: a local label in the pin must match);
    `torch==2.13.0` admits that file and PyPI's release alike, so a PyPI-only machine can install the lock."""
    labelled = {k: v for k, v in _locked().items() if "+" in v}
    assert not labelled, f"constraints.txt: local version labels {labelled} (make lock strips them)"


def test_every_declared_dependency_is_locked_to_a_release_it_admits():
    locked = _locked()
    for req in _declared():
        name = _norm(req.name)
        assert name in locked, f"constraints.txt does not lock {req.name} (pyproject.toml declares it): make lock"
        assert SpecifierSet(str(req.specifier)).contains(locked[name], prereleases=True), \
            f"constraints.txt locks {req.name}=={locked[name]}, outside pyproject.toml's {req.specifier}"


def test_torch_is_pinned_exactly_in_both_files():
    torch = next(r for r in _declared() if _norm(r.name) == "torch")
    assert str(torch.specifier) == "==2.13.0" and _locked()["torch"] == "2.13.0"


def test_make_install_uses_the_lock():
    makefile = (ROOT / "Makefile").read_text()
    assert "pip install --quiet -c constraints.txt -e '.[dev]'" in makefile
    assert re.search(r"^\$\(STAMP\): .*constraints\.txt", makefile, re.M)
