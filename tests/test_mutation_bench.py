"""``bench.mutation`` counts honestly: mutants not yet run make an entry incomplete, an entry of other code is
stale, and neither passes for the module's score in ``min_score``."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from bench import mutation

ROOT = Path(__file__).resolve().parents[1]
SPEC = mutation.MODULES["ledger"]


def _workdir(tmp_path: Path, codes: dict[str, int | None], source: str | None = None) -> Path:
    dst = tmp_path / "ledger"
    (dst / "pipeline").mkdir(parents=True)
    (dst / "tests").mkdir()
    if source is None:
        shutil.copy2(ROOT / SPEC["path"], dst / SPEC["path"])
    else:
        (dst / SPEC["path"]).write_text(source)
    for t in SPEC["tests"]:
        shutil.copy2(ROOT / t, dst / t)
    meta = dst / "mutants" / (SPEC["path"] + ".meta")
    meta.parent.mkdir(parents=True)
    meta.write_text(json.dumps({"exit_code_by_key": codes}))
    return tmp_path


def test_collect_counts_each_outcome_and_the_mutants_not_run(tmp_path):
    codes = {"pipeline.ledger.x_a__mutmut_1": 1, "pipeline.ledger.x_a__mutmut_2": 1,
             "pipeline.ledger.x_a__mutmut_3": 0, "pipeline.ledger.x_a__mutmut_4": -24,
             "pipeline.ledger.x_b__mutmut_1": None, "pipeline.ledger.x_b__mutmut_2": 33}
    r = mutation.run_module("ledger", SPEC, _workdir(tmp_path, codes), 1, collect_only=True)
    assert (r["killed"], r["survived"], r["timeout"], r["no_tests"], r["not_run"]) == (2, 1, 1, 1, 1)
    assert r["total"] == 6 and r["complete"] is False
    assert r["score"] == round(3 / 5, 4)                       # of the 5 decided
    assert r["surviving_mutants"] == ["pipeline.ledger.x_a__mutmut_3", "pipeline.ledger.x_b__mutmut_2"]
    assert r["tests_match_repo"] is True


def test_collect_refuses_a_work_dir_of_other_code(tmp_path):
    wd = _workdir(tmp_path, {"pipeline.ledger.x_a__mutmut_1": 1}, source="x = 1\n")
    with pytest.raises(RuntimeError, match="not the repository's pipeline/ledger.py"):
        mutation.run_module("ledger", SPEC, wd, 1, collect_only=True)


def test_min_score_counts_only_complete_and_current_entries():
    sha = mutation._sha256(ROOT / SPEC["path"])
    result = {"modules": {
        "ledger": {"module": SPEC["path"], "source_sha256": sha, "complete": True, "score": 0.9},
        "filters": {"module": "pipeline/prep/filters.py", "source_sha256": "0" * 64, "complete": True, "score": 0.95},
        "units": {"module": "pipeline/io/units.py",
                  "source_sha256": mutation._sha256(ROOT / "pipeline/io/units.py"), "complete": False,
                  "score": 0.99},
    }}
    mutation._summarise(result)
    assert result["modules"]["ledger"]["current"] is True
    assert result["modules"]["filters"]["current"] is False
    assert result["stale_modules"] == ["filters"] and result["incomplete_modules"] == ["units"]
    assert result["min_score"] == 0.0
    del result["modules"]["filters"], result["modules"]["units"]
    mutation._summarise(result)
    assert result["min_score"] == 0.9
