"""docs/campaigns.md shows measured output of `haarn campaign add` and `haarn campaign list` on the real sample
files. This doc test runs those commands on the same files and fails when a number in the guide drifts from what
the code prints (issue 16 review: the guide once said baro 19.9 Hz and fused 130 where the code said 18.9 and 129).

Checked: every stream row (``baro 120 1 6.5 s 18.9 Hz ...``) of a block that starts with ``$ haarn campaign add``,
and every ``ingested N → fused M`` of a campaign the guide lists, after the ingest, prepare and fuse stages ran.
"""
from __future__ import annotations

import re
import shlex
import shutil
from pathlib import Path

import pytest

from pipeline import cli
from pipeline.config import real_data_dir

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "campaigns.md"
REAL = real_data_dir()
#: the file names the guide uses -> the real sample
SOURCES = {"cubeorange_vtol.ulg": REAL / "px4-ulog" / "pyulog_sample_log_small_REAL_cubeorange_vtol.ulg",
           "rcbenchmark1520-raw": REAL / "test-stand-csv" / "rcbenchmark1520-raw"}
STREAM_ROW = re.compile(r"^\s+(baro|gps|battery|esc|ambient|motor_temp|stand|pitch|command)\s+\d[\d,]*\s+\d+\s+.*Hz.*$",
                        re.M)
COUNTS = re.compile(r"^(\S+)\s+\w+\s+\w+\s+(ingested [\d,]+ → fused [\d,]+)", re.M)


def _blocks(text: str) -> list[str]:
    return re.findall(r"^```[^\n]*\n(.*?)^```", text, re.M | re.S)


def _norm(line: str) -> str:
    return " ".join(line.split())


def _add_commands(text: str) -> list[tuple[list[str], list[str]]]:
    """(arguments of `haarn campaign add`, the stream rows the guide shows after it), per block."""
    out = []
    for block in _blocks(text):
        lines = block.splitlines()
        if not lines or not lines[0].startswith("$ haarn campaign add "):
            continue
        rows = [_norm(m.group(0)) for m in STREAM_ROW.finditer(block)]
        out.append((shlex.split(lines[0][2:])[3:], rows))
    return out


@pytest.fixture
def repo(tmp_path, monkeypatch):
    root = tmp_path / "repo"
    root.mkdir()
    for f in ("params.yaml", "dvc.yaml"):
        shutil.copy2(ROOT / f, root / f)
    shutil.copytree(ROOT / "vehicles", root / "vehicles")
    monkeypatch.setenv("HAARN_ROOT", str(root))
    return root


def test_the_guide_names_measured_blocks():
    adds = _add_commands(DOC.read_text(encoding="utf-8"))
    assert len(adds) >= 3 and all(rows for _, rows in adds), adds
    assert len(COUNTS.findall(DOC.read_text(encoding="utf-8"))) >= 3


def test_the_guide_prints_what_the_commands_print(repo, tmp_path, capsys):
    from pipeline.stages import fuse, ingest, prepare

    text = DOC.read_text(encoding="utf-8")
    added: set[str] = set()
    for args, rows in _add_commands(text):
        name = Path(args[0]).name
        src = tmp_path / "user" / name
        if not src.exists():
            src.parent.mkdir(parents=True, exist_ok=True)
            (shutil.copytree if SOURCES[name].is_dir() else shutil.copy2)(SOURCES[name], src)
        argv = [str(src), *[a for a in args[1:] if a != "-v"], "--no-dvc"]
        cid = args[args.index("--name") + 1] if "--name" in args else Path(name).stem.lower().replace("-", "_")
        if cid in added:
            assert cli.main(["campaign", "remove", cid, "--no-dvc"]) == 0
        capsys.readouterr()
        assert cli.main(["campaign", "add", *argv]) == 0, capsys.readouterr().err
        printed = {_norm(m.group(0)) for m in STREAM_ROW.finditer(capsys.readouterr().out)}
        assert set(rows) <= printed, f"docs/campaigns.md `{' '.join(args)}`: {sorted(set(rows) - printed)} " \
                                     f"not printed; the command prints {sorted(printed)}"
        added.add(cid)
    for cid in sorted(added):
        for stage in (ingest, prepare, fuse):
            assert stage.main(["--campaign", cid]) == 0, capsys.readouterr().err
    capsys.readouterr()
    assert cli.main(["campaign", "list"]) == 0
    listed = dict(COUNTS.findall(capsys.readouterr().out))
    for cid, counts in COUNTS.findall(text):
        assert cid in listed and listed[cid] == counts, (cid, counts, listed.get(cid))
