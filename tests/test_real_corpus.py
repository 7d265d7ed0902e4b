"""Every real file goes through ``haarn campaign add`` + ``campaign check`` + the ingest, prepare, fuse and label
stages with exit 0, and ends with fused and labeled rows or with a named reason that ``campaign list`` shows.

The licence-clear files vendored in tests/data/real/ always run; the rest of ../shared/data/real/ (the 2014
ArduCopter logs, which have no stated licence, and the two large pyulog samples) run when it is beside the
checkout and are skipped with that reason otherwise.
"""
from __future__ import annotations

import pytest

from pipeline.config import shared_dir, vendored_real_dir
from pipeline.real_corpus import corpus_inputs, run_input, scratch_repo

VENDORED = vendored_real_dir()
SHARED = shared_dir() / "data" / "real"
vendored = [str(p.relative_to(VENDORED)) for p in corpus_inputs(VENDORED)]
shared_only = [str(p.relative_to(SHARED)) for p in corpus_inputs(SHARED)] if SHARED.is_dir() else []
shared_only = [p for p in shared_only if p not in vendored]


def _check(row: dict) -> None:
    assert row["add_exit"] == 0 and row["check_exit"] == 0, row.get("error")
    assert row["stage_exit"] == {"ingest": 0, "prepare": 0, "fuse": 0, "label": 0}, row.get("error")
    assert row["label_ledger_balanced"] is True
    if row["labeled_rows"]:
        assert row["fused_rows"] and row["skip_reason"] is None
    else:
        reason = row["skip_reason"]
        assert reason and len(reason) > 20
        # campaign list shows the count and the reason, never a check mark for an empty output
        assert f"labeled 0 ({reason[:40]}" in row["campaign_list"], row["campaign_list"]


@pytest.mark.parametrize("rel", vendored)
def test_vendored_real_file_flows_or_says_why(rel, tmp_path):
    root = scratch_repo(tmp_path)
    row = run_input(VENDORED / rel, root, "corpus")
    _check(row)
    if "SITL" in rel:   # ESCs 4 and 5 log RPM 0 throughout: absent, said in the CLI data and the quality report
        assert "esc.omega_rpm[4,5]" in row["all_zero"]
        report = (root / "reports" / "quality" / "corpus.md").read_text()
        assert "absent (all zero): esc.omega_rpm[4,5]" in report
    if rel.endswith(".ulg") and "cubeorange" in rel:
        assert row["streams"] == {"baro": 120, "gps": 32, "battery": 21} and row["fused_rows"] > 0
        assert "no vehicle.mass_kg" in row["skip_reason"]
    if rel.endswith("REAL_fragment.BIN"):
        assert set(row["streams"]) == {"baro", "gps", "battery"}


@pytest.mark.slow
@pytest.mark.skipif(not shared_only, reason="../shared/data/real is not beside the checkout (the 2014 ArduCopter "
                                            "logs have no stated licence and are not vendored)")
@pytest.mark.parametrize("rel", shared_only or ["-"])
def test_shared_real_file_flows_or_says_why(rel, tmp_path):
    row = run_input(SHARED / rel, scratch_repo(tmp_path), "corpus")
    _check(row)
    if "erlerobot-2014" in rel:
        assert "baro" in row["streams"] and row["streams"]["baro"] > 500      # TimeMS logs are read
        assert row["fused_rows"] > 0
