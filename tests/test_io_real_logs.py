"""Each real sample log ingests (via a proposed manifest) and its contents are what the file holds."""
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.prep.ingest import ingest_campaign
from pipeline.io import load_manifest, propose_manifest
from pipeline.io.dataflash import read_dataflash
from pipeline.io.ulog import read_ulog
from pipeline.config import real_data_dir

REAL = real_data_dir()
CUBE = "pyulog_sample_log_small_REAL_cubeorange_vtol.ulg"
SITL = "pyulog_sample_px4_events_SITL.ulg"
BIN = "pymavlink_test_REAL_fragment.BIN"


def _folder(tmp_path, src: Path, kind="flight"):
    folder = tmp_path / src.stem
    folder.mkdir()
    shutil.copy(src, folder / src.name)
    p = propose_manifest(folder, kind)
    (folder / "campaign.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    return folder, p


def test_px4_real_cubeorange_old_field_names(tmp_path):
    folder, p = _folder(tmp_path, REAL / "px4-ulog" / CUBE)
    assert p["streams"]["gps"]["fields"]["alt_m"] == {"field": "alt", "unit": "mm"}   # old PX4 name
    assert p["streams"]["baro"]["source"] == "vehicle_air_data"
    assert "esc" not in p["streams"]
    fr = read_ulog(folder / CUBE, load_manifest(folder))
    baro, gps, bat = (fr.streams[s].frame for s in ("baro", "gps", "battery"))
    assert len(baro) == 120 and len(gps) == 32 and len(bat) == 21
    assert baro["pressure_pa"].between(100_200, 100_400).all()
    assert gps["alt_m"].between(62.9, 66.9).all()             # 62938..66814 mm
    assert (gps["fix"] == 3).all() and gps["sats"].between(14, 15).all()
    assert bat["voltage_v"].between(23.3, 23.5).all()          # instance 0 kept (instance 1 is ~49.7 V)
    assert bat["soc_pct"].between(73.9, 74.1).all()            # remaining 0.74 -> %
    assert baro["t_ns"].iloc[0] == 20305864 * 1000     # timestamp_sample: the FC's clock (publish: 20328449)
    assert "instances" in fr.info and "battery" in fr.info["instances"]


def test_px4_sensor_baro_in_mbar_is_recognised(tmp_path):
    folder, _ = _folder(tmp_path, REAL / "px4-ulog" / CUBE)
    # the proposal's ULog vocabulary tries sensor_baro.pressure in Pa then mbar; in this old log it is mbar
    from pipeline.io.propose import _choose_field
    from pipeline.io.ulog import inspect_ulog
    data = inspect_ulog(folder / CUBE, ["sensor_baro"])["sensor_baro"]
    notes = []
    spec = _choose_field("baro", "pressure_pa", (("pressure", "Pa"), ("pressure", "mbar")), data, {}, notes, "x")
    assert spec == {"field": "pressure", "unit": "mbar"} and notes


def test_px4_sitl_esc_new_field_names(tmp_path):
    folder, p = _folder(tmp_path, REAL / "px4-ulog" / SITL)
    assert p["streams"]["gps"]["fields"]["alt_m"] == {"field": "altitude_msl_m", "unit": "m"}
    fr = read_ulog(folder / SITL, load_manifest(folder))
    esc = fr.streams["esc"].frame
    assert sorted(esc["motor"].unique()) == list(range(6))       # esc_count = 6
    assert len(esc) == 126 * 6
    assert esc["omega_rpm"].max() == pytest.approx(3324, abs=40) and esc["omega_rpm"].min() == 0
    assert esc["voltage_v"].between(15.7, 16.3).all()
    gps = fr.streams["gps"].frame
    assert gps["alt_m"].between(487.9, 490.2).all()
    bat = fr.streams["battery"].frame
    assert bat["battery_current_a"].isna().all() and fr.streams["battery"].sentinels["battery_current_a"] == len(bat)  # -1 = unknown
    assert (gps["t_sensor_ns"] > 0).all()   # timestamp_sample 0 (unset) falls back to t_ns


def test_ardupilot_dataflash_fragment(tmp_path):
    folder, p = _folder(tmp_path, REAL / "ardupilot-dataflash" / BIN)
    assert set(p["streams"]) == {"baro", "gps", "battery"}
    fr = read_dataflash(folder / BIN, load_manifest(folder))
    baro, gps, bat = (fr.streams[s].frame for s in ("baro", "gps", "battery"))
    assert len(baro) == 8 and len(gps) == 5 and len(bat) == 8
    assert baro["pressure_pa"].between(94_000, 94_300).all()
    assert gps["alt_m"].between(580, 600).all() and (gps["hdop"] == 0.77).any()
    assert (gps["fix"] == 3).all() and (gps["sats"] == 11).all()
    assert bat["voltage_v"].between(12.0, 12.8).all()
    assert bat["soc_pct"].isna().all()                      # no RemPct on this firmware
    assert baro["t_ns"].iloc[0] == 81875711 * 1000


@pytest.mark.parametrize("sub,name,kind,usable,lacking", [
    ("px4-ulog", CUBE, "flight", "fusion", "esc stream"),
    ("px4-ulog", SITL, "flight", "fusion", "ambient stream"),
    ("ardupilot-dataflash", BIN, "flight", "fusion", "esc stream"),
    ("test-stand-csv", "a1_7.csv", "chamber", None, "stand.torque_nm"),
])
def test_each_real_file_ingests_and_says_what_it_lacks(tmp_path, sub, name, kind, usable, lacking):
    folder, _ = _folder(tmp_path, REAL / sub / name, kind)
    report = ingest_campaign(folder, tmp_path / "out", show_progress=False)
    if usable:
        assert report["usable"][usable]["ok"], report["summary"]
    uses = [u for u, v in report["usable"].items() if not v["ok"]]
    assert any(lacking in report["usable"][u]["lacks"] for u in uses), report["summary"]
    assert lacking in report["summary"]
    for s in report["streams"]:
        df = pd.read_parquet(tmp_path / "out" / "streams" / f"{s}.parquet")
        assert len(df) == report["streams"][s]["rows"] > 0
