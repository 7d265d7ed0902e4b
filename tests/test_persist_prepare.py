"""Issue 16 "persist, don't recompute": the prepare stage writes the aligned message stamps
(``prepare/aligned_stamps.parquet``) and the fuse stage's quality report reads them instead of re-running
``prepare.clean_and_align`` on the raw streams; the fuse stage imports nothing of the prepare stage."""
import json

import numpy as np
import pandas as pd
import pytest

from pipeline.prep import prepare
from pipeline.reports import quality as quality_report
from pipeline.config import Paths, campaign_section
from pipeline.prep.fuse import fuse_frame, fusion_params, select_soc_window
from pipeline.prep.prepare import STAMP_COLUMNS, aligned_stamps, prepare_campaign, write_outputs
from pipeline.reports.quality import alignment_errors_ms, load_aligned_stamps, write_report
from tests.test_dvc_deps import ROOT, import_closure
from tests.test_prepare_fuse import PARAMS, synth_flight


@pytest.fixture(scope="module")
def flight():
    return synth_flight(seed=3, duration_s=120.0)


@pytest.fixture(scope="module")
def prepared(flight):
    return prepare_campaign(flight[0], PARAMS, "synth")


def test_aligned_stamps_hold_every_kept_message(prepared):
    st = aligned_stamps(prepared["aligned_streams"])
    assert list(st.columns) == STAMP_COLUMNS
    assert st["t_ns"].dtype == np.int64 and st["t_sensor_ns"].dtype == np.int64
    for name, df in prepared["aligned_streams"].items():
        part = st[st["stream"] == name]
        assert len(part) == len(df) == prepared["stream_ledgers"][name].rows_out
        np.testing.assert_array_equal(part["t_ns"].to_numpy(), df["t_ns"].to_numpy())
        np.testing.assert_array_equal(part["t_sensor_ns"].to_numpy(), df["t_sensor_ns"].to_numpy())
    # a stream without sender stamps has no clock to check: left out; no streams at all: an empty table
    no_sender = {"x": pd.DataFrame({"session": ["s"], "t_ns": [1]})}
    assert len(aligned_stamps(no_sender)) == 0 and list(aligned_stamps({}).columns) == STAMP_COLUMNS


def test_persisted_stamps_give_the_same_alignment_errors(tmp_path, flight, prepared):
    _, meta, _ = flight
    write_outputs(prepared, tmp_path)
    loaded = load_aligned_stamps(tmp_path / "prepare" / "aligned_stamps.parquet")
    assert set(loaded) == set(prepared["aligned_streams"])
    assert alignment_errors_ms(loaded, meta) == alignment_errors_ms(prepared["aligned_streams"], meta)
    bad = tmp_path / "bad.parquet"
    pd.DataFrame({"stream": ["baro"], "t_ns": [1]}).to_parquet(bad)
    with pytest.raises(ValueError, match=r"bad\.parquet: column\(s\) \['session', 't_sensor_ns'\] missing"):
        load_aligned_stamps(bad)


def test_quality_report_reads_prepare_outputs_and_never_realigns(tmp_path, monkeypatch, flight, prepared):
    _, meta, truth = flight
    paths = Paths(tmp_path)
    interim = paths.interim("synth")
    write_outputs(prepared, interim)                      # no streams/ folder: nothing to re-align from
    paths.truth("synth").mkdir(parents=True)
    (paths.truth("synth") / "truth.json").write_text(json.dumps(meta))
    truth.to_parquet(paths.truth("synth") / "truth.parquet")

    def boom(*a, **k):
        raise AssertionError("the quality report re-ran the prepare stage's alignment")
    monkeypatch.setattr(prepare, "clean_and_align", boom)
    monkeypatch.setattr(prepare, "align_stream", boom)
    fused_all, counts = fuse_frame(prepared["frame"], PARAMS, "synth")
    _, led = select_soc_window(fused_all, PARAMS, "synth")
    m = write_report("synth", fused_all, counts, fusion_params(PARAMS, "synth"), paths, fuse_ledger=led.to_dict())
    expected = alignment_errors_ms(prepared["aligned_streams"], meta)
    assert m["truth_available"] and m["alignment_error"] == expected
    assert m["alignment_p99_ms"] == {s: e["p99_ms"] for s, e in expected.items()}
    assert (paths.reports / "quality" / "synth.md").is_file()


def test_fuse_stage_runs_no_prepare_code():
    closure = {p.relative_to(ROOT).as_posix() for p in import_closure("pipeline.stages.fuse")}
    assert "pipeline/reports/quality.py" in closure and "pipeline/prep/fusion.py" in closure
    for mod in ("pipeline/prep/prepare.py", "pipeline/prep/align.py", "pipeline/prep/resample.py"):
        assert mod not in closure, mod


def test_campaign_section_overrides_per_campaign():
    params = {"filters": {"a": 1, "b": 2}, "campaigns": {"c": {"filters": {"b": 3}}, "d": {}}}
    assert campaign_section(params, "c", "filters") == {"a": 1, "b": 3}
    assert campaign_section(params, "d", "filters") == {"a": 1, "b": 2}
    assert campaign_section(params, "missing", "fusion") == {}
