"""The bad-input corpus, built from good synthetic files: each ends in a clear message or in salvage plus
ledger entries, no row disappears uncounted, and other campaigns still finish."""
import json
import shutil

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.prep.ingest import IngestError, ingest_campaign
from pipeline.stages.ingest import main
from pipeline.io.synthetic import flight_messages, mcap_bytes, write_flight_campaign


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    return write_flight_campaign(tmp_path_factory.mktemp("good") / "fx", n_sessions=2, duration_s=8.0, n_motors=3)


def _copy(good, tmp_path, name="c"):
    dst = tmp_path / name
    shutil.copytree(good, dst)
    return dst


def _mcap_messages(path):
    """Messages in an MCAP file counted by the official ``mcap`` library (independent of our reader)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages())


def _ledger(out):
    return json.loads((out / "ingest" / "ledger.json").read_text())


def test_good_campaign(good, tmp_path):
    out = tmp_path / "out"
    rep = ingest_campaign(good, out, show_progress=False)
    assert rep["usable"]["fusion"]["ok"] and rep["usable"]["labels"]["ok"] and rep["usable"]["training"]["ok"]
    led = _ledger(out)
    n_messages = sum(_mcap_messages(p) for p in sorted(good.glob("*.mcap")))
    assert n_messages > 0 and led["rows_in"] == n_messages    # every message of the files is one row in
    written = sum(len(pd.read_parquet(p)) for p in (out / "streams").glob("*.parquet"))
    assert led["rows_out"] == rep["rows_out"] == written == n_messages and led["removed_total"] == 0
    esc = pd.read_parquet(out / "streams" / "esc.parquet")
    assert esc["session"].unique().tolist() == ["flight_00", "flight_01"]
    assert rep["streams"]["esc"]["rate_hz"] == pytest.approx(50.0, rel=0.01)
    assert json.loads((out / "ingest" / "quarantine.json").read_text()) == []


def test_truncated_mcap_salvaged_and_garbage_quarantined(good, tmp_path):
    raw = _copy(good, tmp_path)
    data = mcap_bytes(flight_messages(8.0, 3, 390), chunk_size=8192)   # many chunks
    (raw / "flight_01.mcap").write_bytes(data[: len(data) // 2])
    (raw / "flight_02.mcap").write_bytes(b"\x00garbage" * 100)
    rep = ingest_campaign(raw, tmp_path / "out", show_progress=False)
    assert rep["salvaged"] == ["flight_01.mcap"]
    assert [q["file"] for q in rep["quarantined"]] == ["flight_02.mcap"]
    assert "not an MCAP file" in rep["quarantined"][0]["reason"]
    led = _ledger(tmp_path / "out")
    assert any("salvaged" in n for n in led["notes"]) and any("quarantined" in n for n in led["notes"])
    baro = pd.read_parquet(tmp_path / "out" / "streams" / "baro.parquet")
    n0 = (baro["session"] == "flight_00").sum()
    n1 = (baro["session"] == "flight_01").sum()
    assert n0 == 400 and 0 < n1 < n0
    # rows in = every message of the whole files + exactly the messages of flight_01's whole chunks
    from tests.test_io_mcap import _chunks
    cut_at = len(data) // 2
    recovered = sum(n for start, length, _d, _s, n in _chunks(data) if start + length <= cut_at)
    assert rep["files"][1]["salvaged"]["messages_recovered"] == recovered
    assert led["rows_in"] == _mcap_messages(raw / "flight_00.mcap") + recovered
    written = sum(len(pd.read_parquet(p)) for p in (tmp_path / "out" / "streams").glob("*.parquet"))
    assert led["rows_out"] == written


def test_mcap_missing_a_channel_and_manifest_naming_absent_stream(good, tmp_path):
    raw = _copy(good, tmp_path)
    msgs = [m for m in flight_messages(5.0, 3, 1) if not m[0].startswith("/esc/")]
    (raw / "flight_01.mcap").write_bytes(mcap_bytes(msgs))
    m = yaml.safe_load((raw / "campaign.yaml").read_text())
    m["streams"]["command"] = {"source": "/cmd/{motor}", "fields": {"duty": {"field": "duty"}}}
    (raw / "campaign.yaml").write_text(yaml.safe_dump(m))
    rep = ingest_campaign(raw, tmp_path / "out", show_progress=False)
    f1 = next(f for f in rep["files"] if f["file"] == "flight_01.mcap")
    assert "esc" in f1["missing_streams"]
    # The reason is the reader's own sentence per file (never "found in no file" for a file that was read).
    why = rep["missing_streams"]["command"]
    assert "flight_00.mcap: no channel matches topic '/cmd/{motor}'" in why and "found in no file" not in why
    assert rep["streams"]["esc"]["sessions"] == ["flight_00"]
    assert not (tmp_path / "out" / "streams" / "command.parquet").exists()


def _custom(tmp_path, baro_msgs, gps_msgs=()):
    raw = tmp_path / "c"
    raw.mkdir()
    from pipeline.io.synthetic import manifest_dict
    (raw / "campaign.yaml").write_text(yaml.safe_dump(manifest_dict("c", 1)))
    (raw / "flight_00.mcap").write_bytes(mcap_bytes(list(baro_msgs) + list(gps_msgs), compression="none"))
    return raw


def test_nans_duplicates_backwards_and_clock_jump_are_kept_and_counted(tmp_path):
    t = [0, 10, 20, 20, 15, 40, 50, 60]                 # a duplicate and a backwards step (log order)
    pub = [0, 10, 20, 20, 15, 40, 5_000_050, 5_000_060]  # sensor clock jumps by 5 ms
    msgs = [("/sensors/baro", ti * 1_000_000, pi * 1_000_000 if pi < 1e6 else pi * 1000,
             {"pressure": (None if i == 2 else 60000.0 + i), "temperature": 1.0}) for i, (ti, pi) in enumerate(zip(t, pub))]
    raw = _custom(tmp_path, msgs)
    rep = ingest_campaign(raw, tmp_path / "out", show_progress=False)
    s = rep["streams"]["baro"]
    assert s["rows"] == 8 and s["duplicate_t"] == 1 and s["backwards_t"] == 1
    assert s["nan_counts"] == {"pressure_pa": 1}
    baro = pd.read_parquet(tmp_path / "out" / "streams" / "baro.parquet")
    assert (np.diff(baro["t_ns"]) >= 0).all()
    assert np.isnan(baro["pressure_pa"]).sum() == 1
    assert any("backwards timestamp" in w for w in rep["warnings"])
    assert _ledger(tmp_path / "out")["rows_out"] == 8


def test_gps_outage_is_reported_as_a_gap(tmp_path):
    gps = [("/sensors/gps", int(t * 1e8), int(t * 1e8), {"alt": 4000.0, "hdop": 1.0, "fix_type": 3,
                                                          "satellites_used": 12})
           for t in list(range(0, 50)) + list(range(150, 200))]   # 10 s outage at 10 Hz
    baro = [("/sensors/baro", int(t * 1e8), int(t * 1e8), {"pressure": 6e4, "temperature": 1.0})
            for t in range(200)]
    rep = ingest_campaign(_custom(tmp_path, baro, gps), tmp_path / "out", show_progress=False)
    assert rep["streams"]["gps"]["max_gap_s"] == pytest.approx(10.1)
    assert any("stream gps: largest gap 10.10 s" in w for w in rep["warnings"])


def test_out_of_range_values_are_reported_and_kept(tmp_path):
    baro = [("/sensors/baro", i * 1000, i * 1000, {"pressure": 6e4 if i != 3 else 2e6, "temperature": 1.0})
            for i in range(6)]
    rep = ingest_campaign(_custom(tmp_path, baro), tmp_path / "out", show_progress=False)
    rf = rep["streams"]["baro"]["range_failures"]
    assert rf and rf[0]["column"] == "pressure_pa" and rf[0]["count"] == 1 and rf[0]["examples"] == [2e6]
    assert rep["streams"]["baro"]["rows"] == 6


def test_empty_folder_and_all_files_unreadable_fail_with_sentences(tmp_path, good, capsys, monkeypatch):
    (tmp_path / "empty").mkdir()
    with pytest.raises(IngestError, match="no campaign.yaml manifest"):
        ingest_campaign(tmp_path / "empty", tmp_path / "o1", show_progress=False)
    raw = _copy(good, tmp_path)
    for p in raw.glob("*.mcap"):
        p.write_bytes(b"junk")
    # Every file unreadable: the campaign is not an error that stops the pipeline but a skip with its reason
    # (each file quarantined with its own sentence); no stream file is written.
    rep = ingest_campaign(raw, tmp_path / "o2", show_progress=False)
    assert rep["skipped"].startswith("no stream could be read from 2 file(s): ") and not rep["streams"]
    assert all(q["file"] in rep["skipped"] for q in rep["quarantined"]) and len(rep["quarantined"]) == 2
    assert not list((tmp_path / "o2" / "streams").glob("*.parquet"))
    # The CLI: a sentence and exit status 2, no traceback; a good campaign afterwards still ingests.
    assert main(["--campaign", "x", "--raw", str(tmp_path / "empty"), "--out", str(tmp_path / "o3")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("ingest: ") and "Traceback" not in err
    assert main(["--campaign", "fx", "--raw", str(good), "--out", str(tmp_path / "o4")]) == 0


def test_campaign_id_from_params(tmp_path, good, monkeypatch, capsys):
    root = tmp_path / "repo"
    root.mkdir()
    (root / "dvc.yaml").write_text("stages: {}\n")
    shutil.copytree(good, root / "data" / "raw" / "sim" / "fx")
    (root / "params.yaml").write_text(yaml.safe_dump({"campaigns": {"fx": {"raw": "data/raw/sim/fx"}}}))
    monkeypatch.setenv("HAARN_ROOT", str(root))
    assert main(["--campaign", "fx"]) == 0
    assert (root / "data" / "interim" / "fx" / "streams" / "baro.parquet").is_file()
    assert (root / "data" / "interim" / "fx" / "ingest" / "ledger.json").is_file()
    assert main(["--campaign", "nope"]) == 2
    assert "campaign 'nope' is not in params.yaml" in capsys.readouterr().err


def test_a_campaign_yaml_with_the_retired_current_a_ingests_the_same_and_says_so_once(good, tmp_path, capsys):
    """A data engineer's campaign.yaml written before the currents were named (``esc.current_a``,
    ``battery.current_a``) ingests to the same streams as one with the new names, with one warning sentence per
    retired name naming the file, the field and the new name (stderr and report.json)."""
    raw = _copy(good, tmp_path, "old")
    m = yaml.safe_load((raw / "campaign.yaml").read_text())
    fields = {s: m["streams"][s]["fields"] for s in ("esc", "battery")}
    fields["esc"]["current_a"] = fields["esc"].pop("esc_input_current_a")
    fields["battery"]["current_a"] = fields["battery"].pop("battery_current_a")
    (raw / "campaign.yaml").write_text(yaml.safe_dump(m, sort_keys=False))
    new = ingest_campaign(good, tmp_path / "new", show_progress=False)
    assert main(["--campaign", "old", "--raw", str(raw), "--out", str(tmp_path / "out")]) == 0
    old = json.loads((tmp_path / "out" / "ingest" / "report.json").read_text())
    dep = [w for w in old["warnings"] if "deprecated" in w]
    assert [w.split(": ", 1)[1] for w in dep] == [
        "streams.esc.fields.current_a: 'current_a' is a deprecated canonical name, read as 'esc_input_current_a'; "
        "rename it to 'esc_input_current_a' in the file",
        "streams.battery.fields.current_a: 'current_a' is a deprecated canonical name, read as 'battery_current_a'; "
        "rename it to 'battery_current_a' in the file"]
    assert all(w.split(": ", 1)[0].endswith("old/campaign.yaml") for w in dep)
    assert not [w for w in new["warnings"] if "deprecated" in w]
    assert capsys.readouterr().err.count("deprecated canonical name") == 2
    for s in ("esc", "battery"):
        pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "out" / "streams" / f"{s}.parquet"),
                                      pd.read_parquet(tmp_path / "new" / "streams" / f"{s}.parquet"))
    assert "esc_input_current_a" in pd.read_parquet(tmp_path / "out" / "streams" / "esc.parquet")
