"""The common tail of the stage entry points (pipeline/stages/_entry.py) and the registry's vehicle entry."""
import pytest
import yaml

from pipeline import campaigns as reg
from pipeline.stages._entry import run_stage_call


class StageError(Exception):
    pass


def test_expected_error_is_one_sentence_and_exit_2(capsys):
    def fails():
        raise StageError("data/x.parquet missing (run `dvc repro x`)")

    assert run_stage_call("x", fails, StageError, lambda m: "never") == 2
    out = capsys.readouterr()
    assert out.err == "x: data/x.parquet missing (run `dvc repro x`)\n" and out.out == ""


def test_summary_printed_on_success_and_other_errors_keep_their_traceback(capsys):
    assert run_stage_call("x", lambda: {"n": 3}, StageError, lambda m: f"x: {m['n']} rows") == 0
    assert capsys.readouterr().out == "x: 3 rows\n"
    assert run_stage_call("x", lambda: None, StageError) == 0 and capsys.readouterr().out == ""

    def bug():
        raise KeyError("a bug, not an expected error")

    with pytest.raises(KeyError):
        run_stage_call("x", bug, (StageError, FileNotFoundError))


def test_register_vehicle_keeps_comments_and_refuses_a_duplicate(tmp_path):
    p = tmp_path / "params.yaml"
    p.write_text("seed: 1  # the seed\nvehicles:\n  a: {file: vehicles/a.yaml}\ncampaigns: {}\n")
    reg.register_vehicle(p, "b", "vehicles/b.yaml")
    text = p.read_text()
    assert "# the seed" in text
    assert yaml.safe_load(text)["vehicles"] == {"a": {"file": "vehicles/a.yaml"}, "b": {"file": "vehicles/b.yaml"}}
    assert text.index("  b: {file") < text.index("campaigns:")          # inside its section, not at the end
    with pytest.raises(reg.CampaignError, match="already registered"):
        reg.register_vehicle(p, "b", "vehicles/b.yaml")
    q = tmp_path / "no_section.yaml"
    q.write_text("seed: 1")
    reg.register_vehicle(q, "c", "vehicles/c.yaml")
    assert yaml.safe_load(q.read_text()) == {"seed": 1, "vehicles": {"c": {"file": "vehicles/c.yaml"}}}


def test_label_stage_turns_a_bad_manifest_into_one_sentence(monkeypatch, capsys):
    """A campaign.yaml the loader refuses reaches the label stage as ManifestError: exit 2 and its sentence on
    stderr, not a traceback (the stage used to catch LabelError only)."""
    from pipeline.io.manifest import ManifestError
    from pipeline.stages import label

    def bad(cid):
        raise ManifestError(f"data/raw/{cid}/campaign.yaml: vehicle.mass_kg: 'heavy' is not a number")

    monkeypatch.setattr(label, "run_stage", bad)
    assert label.main(["--campaign", "f1"]) == 2
    err = capsys.readouterr().err
    assert "label f1: data/raw/f1/campaign.yaml: vehicle.mass_kg: 'heavy' is not a number" in err
