"""constraints.txt, the release lock of `make install`: complete, exact, and installable from PyPI alone."""
from __future__ import annotations

import re
import shutil
import subprocess
import tomllib
from importlib import metadata
from pathlib import Path

import pytest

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


def test_the_numeric_libraries_are_locked_and_installed_at_the_locked_release():
    """What `make install` put in this venv is the lock (every package, local labels aside): a lock edited by hand,
    or a venv installed without it, fails here. The numeric libraries must be in it (their releases change bits)."""
    from pipeline import numerics
    locked = _locked()
    assert set(map(_norm, numerics.NUMERIC_LIBRARIES)) <= set(locked)
    for name, version in locked.items():
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            pytest.fail(f"constraints.txt locks {name}=={version}, which is not installed: make install")
        assert installed.split("+")[0] == version, f"{name}: installed {installed}, locked {version}: make install"


def _make_n(*targets: str) -> list[str]:
    if not shutil.which("make"):
        pytest.skip("make is not installed")
    out = subprocess.run(["make", "-n", "-B", *targets], cwd=ROOT, capture_output=True, text=True, check=True)
    return out.stdout.splitlines()


def test_make_install_uses_the_lock():
    makefile = (ROOT / "Makefile").read_text()
    assert re.search(r"^\$\(STAMP\): .*constraints\.txt", makefile, re.M)
    lines = _make_n(".venv/.installed")            # the commands make would run, not the Makefile's text
    assert any(re.match(r"[^#]*/pip install [^#]*-c constraints\.txt -e '\.\[dev\]'", line) for line in lines), lines


def test_make_lock_resolves_from_pyproject_alone_and_strips_local_labels(tmp_path):
    """The recipe's own commands: the scratch venv installs without the old lock, and its freeze goes through the
    filter that keeps the comment header and strips local version labels."""
    lines = _make_n("lock")
    installs = [line for line in lines if "pip install" in line and "-e" in line]
    assert installs and not any("-c " in line or "constraints" in line for line in installs), installs
    freeze = next(line for line in lines if "pip freeze" in line)
    (tmp_path / "constraints.txt").write_text("# header one\n# header two\nold==1.0\n")
    fake = "printf 'torch==2.13.0+cpu\\nnumpy==2.4.6\\nfoo==1.0.post1+cu121.abc\\n'"
    cmd = re.sub(r"\S*pip freeze --exclude-editable", fake, freeze)
    subprocess.run(["bash", "-c", cmd], cwd=tmp_path, check=True)
    assert (tmp_path / "constraints.txt.tmp").read_text() == (
        "# header one\n# header two\ntorch==2.13.0\nnumpy==2.4.6\nfoo==1.0.post1\n")
