"""Stage entry points take ``argv`` (callable from tests and other code) and share ``_entry.run_stage_call``'s
error tail (issue 16 review, item 11)."""
from __future__ import annotations

import importlib
import json

import pytest

from pipeline.labels.problem import LabelError

NO_ARG_STAGES = ("calibration_report", "plant_report", "results_doc", "summary", "track")


@pytest.mark.parametrize("stage", NO_ARG_STAGES)
def test_main_parses_the_argv_it_is_given(stage):
    main = importlib.import_module(f"pipeline.stages.{stage}").main
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    with pytest.raises(SystemExit) as exc:
        main(["--no-such-option"])
    assert exc.value.code == 2


def test_label_table_turns_its_error_into_one_sentence_and_exit_2(monkeypatch, capsys):
    from pipeline.stages import label_table

    def fail(vehicle):
        raise LabelError(f"no calibrated rotor for {vehicle}")

    monkeypatch.setattr(label_table, "run_table_stage", fail)
    assert label_table.main(["--vehicle", "x8"]) == 2
    assert capsys.readouterr().err.strip() == "label_table: no calibrated rotor for x8"
    monkeypatch.setattr(label_table, "run_table_stage", lambda vehicle: {"vehicle": vehicle, "rows": 3})
    assert label_table.main(["--vehicle", "x8"]) == 0
    assert json.loads(capsys.readouterr().out) == {"vehicle": "x8", "rows": 3}
