"""The bad-input corpus: each damaged or mis-described input ends in one sentence naming the file and the field
(or a salvage note), loses nothing (ledgers conserve rows) and leaves no half-written state.

The inputs are the vendored real files (tests/data/real/, licence-clear) damaged on purpose, DataFlash logs
written byte by byte in the ArduCopter 3.x layout (tests/dataflash_synth.py), and manifests/params with the
misspellings users make.
"""
from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.config import ParamsError, check_params, vendored_real_dir
from pipeline.prep.ingest import IngestError, ingest_campaign
from pipeline.io import ManifestError, parse_manifest, propose_manifest
from pipeline.io.manifest import dump_manifest

sys.path.insert(0, str(Path(__file__).parent))
from dataflash_synth import COPTER_31, copter31_log, write_log  # noqa: E402

REAL = vendored_real_dir()
SITL = REAL / "px4-ulog" / "pyulog_sample_px4_events_SITL.ulg"
CUBE = REAL / "px4-ulog" / "pyulog_sample_log_small_REAL_cubeorange_vtol.ulg"
BIN = REAL / "ardupilot-dataflash" / "pymavlink_test_REAL_fragment.BIN"
STAND = REAL / "test-stand-csv" / "rcbenchmark1520-raw" / "c3_11.csv"


# ------------------------------------------------------------------------------------------ helpers

def campaign(tmp_path: Path, files: dict[str, bytes], kind: str = "flight", edit=None) -> Path:
    """A campaign folder holding ``files`` with the manifest ``haarn campaign add`` would propose (``edit``
    changes it first)."""
    folder = tmp_path / "c"
    folder.mkdir()
    for name, data in files.items():
        (folder / name).write_bytes(data)
    m = propose_manifest(folder, kind, "c")
    (tmp_path / "notes.txt").write_text("\n".join(m.pop("notes")))   # what `haarn campaign add` would print
    if edit:
        edit(m)
    (folder / "campaign.yaml").write_text(dump_manifest(m))
    return folder


def ingest(folder: Path, tmp_path: Path) -> dict:
    """Ingest, then check the ledger balances (rows in = rows out + removed) and matches the files written."""
    out = tmp_path / "out"
    rep = ingest_campaign(folder, out, show_progress=False)
    led = json.loads((out / "ingest" / "ledger.json").read_text())
    assert led["rows_in"] == led["rows_out"] + led["removed_total"]
    written = sum(len(pd.read_parquet(p)) for p in (out / "streams").glob("*.parquet"))
    assert written == led["rows_out"] == rep["rows_out"]
    return rep


def text(rep: dict) -> str:
    return "\n".join(rep["warnings"] + list(rep["missing_streams"].values())
                     + [q["reason"] for q in rep["quarantined"]] + [rep.get("skipped") or ""])


def esc_count_zero_ulog(tmp_path: Path) -> bytes:
    from pyulog import ULog

    u = ULog(str(SITL))
    for d in u.data_list:
        if d.name == "esc_status":
            d.data["esc_count"][:] = 0
    path = tmp_path / "esc0.ulg"
    u.write_ulog(str(path))
    return path.read_bytes()


STAND_HEAD = "Time (s),ESC signal (µs),Thrust (N),Voltage (V),Current (A),Motor Electrical Speed (RPM)\n"


def stand_csv(rows: list[str], head: str = STAND_HEAD) -> bytes:
    return (head + "\n".join(rows) + "\n").encode("utf-8")


# ------------------------------------------------------------------------------------------ the corpus

def case_ulog_truncated(tmp_path):
    raw = SITL.read_bytes()
    rep = ingest(campaign(tmp_path, {"cut.ulg": raw[:int(len(raw) * 0.6) + 3]}), tmp_path)
    f = rep["files"][0]
    assert f["status"] == "salvaged" and f["salvaged"]["messages_recovered"] > 1000
    assert "ends inside a message" in f["salvaged"]["reason"] and "salvaged cut.ulg" in text(rep)
    assert rep["streams"]["baro"]["rows"] > 100


def case_ulog_cut_in_header(tmp_path):
    raw = SITL.read_bytes()
    folder = campaign(tmp_path, {"full.ulg": raw})                 # proposed from the whole file ...
    (folder / "full.ulg").write_bytes(raw[:2000])                  # ... then the recorder lost power early
    rep = ingest(folder, tmp_path)
    assert rep["skipped"] and "full.ulg" in rep["skipped"] and not rep["streams"]
    assert "vehicle_air_data" in rep["skipped"]


def case_ulog_not_a_ulog(tmp_path):
    folder = campaign(tmp_path, {"real.ulg": CUBE.read_bytes()})
    (folder / "real.ulg").write_bytes(b"this is a text file, renamed" * 10)
    rep = ingest(folder, tmp_path)
    assert rep["quarantined"][0]["file"] == "real.ulg" and "not a ULog file" in rep["quarantined"][0]["reason"]


def case_ulog_esc_count_zero(tmp_path):
    rep = ingest(campaign(tmp_path, {"esc0.ulg": SITL.read_bytes()}), tmp_path)   # proposed with ESCs
    folder = tmp_path / "c"
    (folder / "esc0.ulg").write_bytes(esc_count_zero_ulog(tmp_path))
    shutil.rmtree(tmp_path / "out")
    rep = ingest(folder, tmp_path)
    assert "esc" not in rep["streams"] and {"baro", "gps", "battery"} <= set(rep["streams"])
    assert "esc_count" in rep["missing_streams"]["esc"] and "esc_status" in rep["missing_streams"]["esc"]


def case_ulog_missing_instance(tmp_path):
    def edit(m):
        m["streams"]["battery"]["instance"] = 3
    rep = ingest(campaign(tmp_path, {"cube.ulg": CUBE.read_bytes()}, edit=edit), tmp_path)
    why = rep["missing_streams"]["battery"]
    assert "battery_status" in why and "no instance 3" in why and "instances: [0, 1]" in why
    assert "baro" in rep["streams"]


def case_ulog_sensor_time_misspelt(tmp_path):
    def edit(m):
        m["streams"]["baro"]["sensor_time"] = "timestamp_smaple"
    folder = campaign(tmp_path, {"cube.ulg": CUBE.read_bytes()}, edit=edit)
    with pytest.raises(IngestError, match=r"cube.ulg: streams.baro.sensor_time: 'timestamp_smaple' .*"
                                          r"did you mean 'timestamp_sample'"):
        ingest_campaign(folder, tmp_path / "out", show_progress=False)
    assert not (tmp_path / "out" / "streams").exists()


def case_ulog_topic_absent(tmp_path):
    def edit(m):
        m["streams"]["esc"] = {"source": "esc_status", "fields": {"omega_rpm": {"field": "esc[{motor}].esc_rpm"}}}
    rep = ingest(campaign(tmp_path, {"cube.ulg": CUBE.read_bytes()}, edit=edit), tmp_path)
    assert "no ULog topic 'esc_status'" in rep["missing_streams"]["esc"] and "cube.ulg" in rep["missing_streams"]["esc"]


def case_ulog_unused_esc_slots(tmp_path):
    rep = ingest(campaign(tmp_path, {"sitl.ulg": SITL.read_bytes()}), tmp_path)
    # esc_count 6; ESCs 4 and 5 report current and voltage but an RPM of 0 in every message (SITL)
    assert rep["streams"]["esc"]["motors"] == [0, 1, 2, 3, 4, 5]
    assert any("esc_status.esc[4].esc_rpm (and 1 more ESC) is 0 in all 126 message(s)" in w for w in rep["warnings"])
    esc = pd.read_parquet(tmp_path / "out" / "streams" / "esc.parquet")
    assert esc.loc[esc["motor"] >= 4, "omega_rpm"].isna().all() and esc.loc[esc["motor"] < 4, "omega_rpm"].notna().all()


def case_ulog_all_zero_field(tmp_path):
    rep = ingest(campaign(tmp_path, {"sitl.ulg": SITL.read_bytes()},
                          edit=lambda m: m["streams"]["gps"]["fields"].update(hdop={"field": "hdop"})), tmp_path)
    assert any("gps.hdop" in w and "is 0 in all 583 message(s)" in w for w in rep["warnings"])


def case_dataflash_truncated(tmp_path):
    raw = BIN.read_bytes()
    rep = ingest(campaign(tmp_path, {"cut.BIN": raw[:int(len(raw) * 0.7) + 5]}), tmp_path)
    f = rep["files"][0]
    assert f["status"] == "salvaged" and f["salvaged"]["messages_recovered"] > 0
    assert "ends inside a record" in f["salvaged"]["reason"]


def case_dataflash_junk(tmp_path):
    folder = campaign(tmp_path, {"log.BIN": BIN.read_bytes()})
    (folder / "log.BIN").write_bytes(b"\x00" * 5000)
    rep = ingest(folder, tmp_path)
    assert rep["skipped"] and "log.BIN" in rep["skipped"] and "no BARO messages" in rep["skipped"]


def case_dataflash_timems_curr(tmp_path):
    rep = ingest(campaign(tmp_path, {"old.BIN": copter31_log()}), tmp_path)
    assert rep["streams"]["baro"]["rows"] == 200 and rep["streams"]["gps"]["rows"] == 100
    info = rep["files"][0]["info"]
    assert info["time_base"]["baro"] == "BARO.TimeMS (ms since boot)"
    assert info["time_base"]["gps"] == "GPS.T (ms since boot)"          # not the GPS time of week
    out = tmp_path / "out" / "streams"
    gps = pd.read_parquet(out / "gps.parquet")
    assert gps["t_ns"].iloc[0] == 60_000 * 1_000_000
    bat = pd.read_parquet(out / "battery.parquet")
    assert np.allclose(bat["voltage_v"], 11.5) and bat["battery_current_a"].isna().all()   # cV; no current sensor
    notes = (tmp_path / "notes.txt").read_text()
    assert "old.BIN: CURR: Curr is 0 (or empty) in all 200 messages" in notes and "battery.battery_current_a left out" in notes


def case_dataflash_all_zero_battery(tmp_path):
    rep = ingest(campaign(tmp_path, {"old.BIN": copter31_log(volt_cv=False)}), tmp_path)
    assert "battery" not in rep["streams"]            # Volt and Curr all zero: no power module, no stream
    assert rep["streams"]["baro"]["rows"] == 200


def case_dataflash_bar2_only(tmp_path):
    types = {"BAR2": (140, "Qfff", "TimeUS,Alt,Press,Temp")}
    rows = [("BAR2", (1_000_000 + 20_000 * k, 0.0, 90_000.0, 20.0)) for k in range(50)]
    rep = ingest(campaign(tmp_path, {"b2.BIN": write_log(types, rows)}), tmp_path)
    assert rep["streams"]["baro"]["rows"] == 50 and rep["files"][0]["info"]["time_base"]["baro"].startswith("BAR2.TimeUS")


def case_dataflash_no_time_field(tmp_path):
    types = {"BARO": (130, "fff", "Alt,Press,Temp")}
    rows = [("BARO", (0.0, 90_000.0 + k, 20.0)) for k in range(30)]
    folder = campaign(tmp_path, {"nt.BIN": write_log(types, rows)},
                      edit=lambda m: m["streams"].setdefault("baro", {"source": "BARO", "fields": {
                          "pressure_pa": {"field": "Press", "unit": "Pa"}}}))
    rep = ingest(folder, tmp_path)
    assert "BARO: 30 messages without a time field (TimeUS, TimeMS or T" in rep["missing_streams"]["baro"]


def case_stand_empty(tmp_path):
    folder = campaign(tmp_path, {"a.csv": STAND.read_bytes()}, kind="chamber")
    (folder / "a.csv").write_bytes(b"")
    rep = ingest(folder, tmp_path)
    assert "a.csv: empty file" in rep["quarantined"][0]["reason"] and rep["skipped"]


def case_stand_no_time(tmp_path):
    folder = campaign(tmp_path, {"a.csv": STAND.read_bytes()}, kind="chamber")
    (folder / "a.csv").write_bytes(b"Thrust (N),Voltage (V)\n1,12\n")
    rep = ingest(folder, tmp_path)
    assert "a.csv: no 'Time (s)' column (headers: Thrust (N), Voltage (V))" in rep["quarantined"][0]["reason"]


def case_stand_unknown_unit(tmp_path):
    folder = campaign(tmp_path, {"a.csv": stand_csv(["0,1000,5,12,1,3000"])}, kind="chamber")
    (folder / "a.csv").write_bytes(stand_csv(["0,1000,5,12,1,3000"], STAND_HEAD.replace("Thrust (N)", "Thrust (lbz)")))
    rep = ingest(folder, tmp_path)
    why = rep["quarantined"][0]["reason"]
    assert "a.csv: column 'Thrust' (-> thrust_n)" in why and "'lbz' is not a known unit" in why


def case_stand_inf_cell(tmp_path):
    rows = [f"{t},1100,{'inf' if t == 2 else 5.0},12,1,3000" for t in range(6)]
    rep = ingest(campaign(tmp_path, {"a.csv": stand_csv(rows)}, kind="chamber"), tmp_path)
    assert rep["files"][0]["streams"]["stand"]["nonfinite"] == {"thrust_n": 1}
    assert any("column thrust_n: 1 infinite value(s)" in w for w in rep["warnings"])
    df = pd.read_parquet(tmp_path / "out" / "streams" / "stand.parquet")
    assert len(df) == 6 and df["thrust_n"].isna().sum() == 1


def case_stand_bad_time_rows(tmp_path):
    rows = ["0,1100,5,12,1,3000", "x,1100,5,12,1,3000", "2,1100,5,12,1,3000", ",1100,5,12,1,3000"]
    rep = ingest(campaign(tmp_path, {"a.csv": stand_csv(rows)}, kind="chamber"), tmp_path)
    assert rep["files"][0]["streams"]["stand"]["removed"] == {"unparseable_time": 2}
    assert rep["streams"]["stand"]["rows"] == 2


def case_stand_all_zero_rpm(tmp_path):
    rows = [f"{t},1100,9.0,12,3,0" for t in range(5)]
    rep = ingest(campaign(tmp_path, {"a.csv": stand_csv(rows)}, kind="chamber",
                          edit=lambda m: m["streams"]["stand"]["fields"].update(
                              omega_rpm={"field": "Motor Electrical Speed"})), tmp_path)
    assert any("stand.omega_rpm" in w and "'Motor Electrical Speed' is 0 in all 5 rows" in w for w in rep["warnings"])
    assert pd.read_parquet(tmp_path / "out" / "streams" / "stand.parquet")["omega_rpm"].isna().all()


def case_stand_sign_per_session(tmp_path):
    pos = [f"{t},1100,{5.0 + t},12,1,3000" for t in range(5)] + ["5,1100,-0.2,12,1,3000"]
    neg = [f"{t},1100,{-5.0 - t},12,1,3000" for t in range(5)]
    rep = ingest(campaign(tmp_path, {"pos.csv": stand_csv(pos), "neg.csv": stand_csv(neg)}, kind="chamber",
                          edit=lambda m: m.pop("sign", None)), tmp_path)
    signs = {f["file"]: f["streams"]["stand"]["signs"]["thrust_n"] for f in rep["files"]}
    assert signs["neg.csv"]["sign"] == -1 and signs["pos.csv"]["sign"] == 1
    assert signs["pos.csv"]["rows_disagreeing"] == 1 and signs["neg.csv"]["rows_disagreeing"] == 0
    df = pd.read_parquet(tmp_path / "out" / "streams" / "stand.parquet")
    assert (df.loc[df["session"] == "neg", "thrust_n"] > 0).all()
    assert (df.loc[df["session"] == "pos", "thrust_n"] < 0).sum() == 1        # counted, not flipped


def _manifest_error(tmp_path, mutate, *needles):
    data = {"schema_version": 1, "id": "c", "kind": "flight", "vehicle": {"mass_kg": 2.0},
            "files": [{"path": "*.ulg", "format": "ulog"}],
            "streams": {"baro": {"source": "vehicle_air_data", "fields": {"pressure_pa": {"field": "baro_pressure_pa",
                                                                                            "unit": "Pa"}}}}}
    mutate(data)
    with pytest.raises(ManifestError) as exc:
        parse_manifest(data, tmp_path, tmp_path / "campaign.yaml")
    msg = str(exc.value)
    assert "campaign.yaml: " in msg
    for n in needles:
        assert n in msg, msg


def case_manifest_vehicle_misspelt(tmp_path):
    _manifest_error(tmp_path, lambda d: d.update(vehicel=d.pop("vehicle")), "unknown key 'vehicel'",
                    "did you mean 'vehicle'")


def case_manifest_stream_key_misspelt(tmp_path):
    _manifest_error(tmp_path, lambda d: d["streams"]["baro"].update(sensor_tiem="timestamp_sample"),
                    "streams.baro: unknown key 'sensor_tiem'", "did you mean 'sensor_time'")


def case_manifest_sign_key(tmp_path):
    _manifest_error(tmp_path, lambda d: d.update(sign={"thrust": -1}), "sign: unknown key 'thrust'",
                    "did you mean 'thrust_n'")


def case_manifest_negative_mass(tmp_path):
    _manifest_error(tmp_path, lambda d: d["vehicle"].update(mass_kg=-3.0), "vehicle.mass_kg: -3.0 must be a positive")


def case_manifest_unknown_unit(tmp_path):
    _manifest_error(tmp_path, lambda d: d["streams"]["baro"]["fields"]["pressure_pa"].update(unit="Paa"),
                    "streams.baro.fields.pressure_pa", "'Paa' is not a known unit")


def case_manifest_unknown_stream(tmp_path):
    _manifest_error(tmp_path, lambda d: d["streams"].update(barro=d["streams"].pop("baro")),
                    "streams.barro", "did you mean 'baro'")


def case_manifest_field_key(tmp_path):
    _manifest_error(tmp_path, lambda d: d["streams"]["baro"]["fields"].update(temp_c={"feild": "t"}),
                    "streams.baro.fields.temp_c: unknown key 'feild'", "did you mean 'field'")


def case_manifest_column_misspelt(tmp_path):
    _manifest_error(tmp_path, lambda d: d["streams"]["baro"]["fields"].update(pressure_p={"field": "p"}),
                    "streams.baro.fields.pressure_p: not a column of stream 'baro'", "did you mean 'pressure_pa'")


def case_manifest_site_key(tmp_path):
    _manifest_error(tmp_path, lambda d: d.update(site={"alt": 4000}), "site: unknown key 'alt'", "did you mean 'alt_m'")


def case_params_keys(tmp_path):
    params = {"seed": 1, "fusoin": {}, "campaigns": {"x": {"kind": "flight", "raw": "data/raw/x", "kindd": 1}}}
    with pytest.raises(ParamsError) as exc:
        check_params(params, "params.yaml")
    msg = str(exc.value)
    assert "params.yaml: unknown key 'fusoin' (did you mean 'fusion'?)" in msg
    assert "params.yaml: campaigns.x: unknown key 'kindd' (did you mean 'kind'?)" in msg


def case_params_align_key(tmp_path):
    from pipeline.prep.resample import ResampleParams
    with pytest.raises(ValueError, match=r"params.yaml align: unknown key 'max_gapp_s' \(did you mean 'max_gap_s'"):
        ResampleParams.from_dict({"max_gapp_s": {"default": 1.0}})


CASES = {name[5:]: fn for name, fn in sorted(globals().items()) if name.startswith("case_")}


def test_the_corpus_has_at_least_30_cases():
    assert len(CASES) >= 30, sorted(CASES)


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_input(case, tmp_path):
    CASES[case](tmp_path)
