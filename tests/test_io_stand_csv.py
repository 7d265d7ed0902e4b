import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.io import load_manifest, propose_manifest
from pipeline.io.stand_csv import StandCsvError, decode_text, read_stand_csv
from pipeline.config import real_data_dir

REAL = real_data_dir() / "test-stand-csv"
G0 = 9.80665


def _campaign(tmp_path, files: dict[str, bytes], fields=None, sign=None):
    folder = tmp_path / "stand"
    folder.mkdir()
    for name, data in files.items():
        (folder / name).write_bytes(data)
    m = {"schema_version": 1, "id": "stand", "kind": "chamber", "files": [{"path": "*.csv", "format": "stand_csv"}],
         "streams": {"stand": {"source": "csv", "fields": fields or {
             "thrust_n": {"field": "Thrust"}, "voltage_v": {"field": "Voltage"},
             "esc_input_current_a": {"field": "Current"}, "omega_rpm": {"field": "Motor Electrical Speed"}}}}}
    if sign:
        m["sign"] = sign
    (folder / "campaign.yaml").write_text(yaml.safe_dump(m, sort_keys=False))
    return folder


def test_real_exports_bom_and_latin1_cr(tmp_path):
    folder = _campaign(tmp_path, {p.name: p.read_bytes() for p in REAL.glob("*.csv")})
    m = load_manifest(folder)
    a7 = read_stand_csv(folder / "a1_7.csv", m)
    a11 = read_stand_csv(folder / "a1_11.csv", m)
    assert a7.info["encoding"] == "utf-8-sig" and a7.info["line_ending"] == "LF"
    assert a11.info["encoding"] == "cp1252" and a11.info["line_ending"] in ("CR", "mixed")
    assert "ESC signal (µs)" in a11.info["headers"] and "ESC signal (µs)" in a7.info["headers"]
    for fr, n, thrust_gf_last, rpm_last in ((a7, 11, 287.8976349569503, 15065), (a11, 11, 415.7730241, 17986)):
        df = fr.streams["stand"].frame
        assert len(df) == n
        assert df["thrust_n"].iloc[-1] == pytest.approx(thrust_gf_last * G0 / 1000)   # gf -> N
        assert df["omega_rpm"].iloc[-1] == rpm_last
        assert df["t_ns"].iloc[0] == 0 and (df["t_sensor_ns"] == df["t_ns"]).all()
        assert df["torque_nm"].isna().all() and "torque_nm" in fr.streams["stand"].unmapped_columns
        assert "Motor Optical Speed" in fr.info["all_zero_columns"]
    assert a11.streams["stand"].frame["t_ns"].iloc[1] == round(2.225955137e9)


def test_proposal_for_real_exports_prefers_live_speed_column(tmp_path):
    folder = _campaign(tmp_path, {p.name: p.read_bytes() for p in REAL.glob("*.csv")})
    p = propose_manifest(folder, "chamber")
    f = p["streams"]["stand"]["fields"]
    assert f["thrust_n"] == {"field": "Thrust"} and f["omega_rpm"] == {"field": "Motor Electrical Speed"}
    assert "torque_nm" not in f and "sign" not in p


def _variant(text: str, sep=",", decimal_comma=False, eol="\n", encoding="utf-8") -> bytes:
    lines = text.strip("\n").split("\n")
    if sep != ",":
        out = []
        for ln in lines:
            cells = ln.split(",")
            if decimal_comma:
                cells = [c.replace(".", ",") for c in cells]
            out.append(sep.join(cells))
        lines = out
    return eol.join(lines).encode(encoding) + eol.encode()


BASE = """Time (s),Thrust (kgf),Torque (N·m),Voltage (V),Current (A),Motor Electrical Speed (RPM)
0.0,-1.5,-0.25,48.1,20.5,3000
0.5,-1.6,-0.26,48.0,21.0,3050
1.0,-1.7,-0.27,47.9,21.5,3100
"""


@pytest.mark.parametrize("sep,dec,eol,enc", [(",", False, "\n", "utf-8"), (";", True, "\r", "cp1252"),
                                            (";", False, "\r\n", "utf-8-sig"), ("\t", False, "\r", "utf-8")])
def test_separator_decimal_eol_encoding_and_sign(tmp_path, sep, dec, eol, enc):
    data = _variant(BASE, sep, dec, eol, enc)
    fields = {"thrust_n": {"field": "Thrust"}, "torque_nm": {"field": "Torque"}, "voltage_v": {"field": "voltage"},
              "esc_input_current_a": {"field": "Current"}, "omega_rpm": {"field": "Motor Electrical Speed"}}
    folder = _campaign(tmp_path, {"run_1.csv": data}, fields, sign={"thrust_n": -1, "torque_nm": -1})
    df = read_stand_csv(folder / "run_1.csv", load_manifest(folder)).streams["stand"].frame
    assert df["thrust_n"].tolist() == pytest.approx([1.5 * G0, 1.6 * G0, 1.7 * G0])
    assert df["torque_nm"].tolist() == pytest.approx([0.25, 0.26, 0.27])
    assert df["voltage_v"].tolist() == pytest.approx([48.1, 48.0, 47.9])
    assert df["t_ns"].tolist() == [0, 500_000_000, 1_000_000_000]


def test_proposal_proposes_negative_sign(tmp_path):
    folder = _campaign(tmp_path, {"run_1.csv": BASE.encode()})
    p = propose_manifest(folder, "chamber")
    assert p["sign"] == {"thrust_n": -1, "torque_nm": -1}


def test_wrong_unit_in_header_is_a_clear_error(tmp_path):
    bad = BASE.replace("Thrust (kgf)", "Thrust (lbf)")
    folder = _campaign(tmp_path, {"run_1.csv": bad.encode()})
    with pytest.raises(StandCsvError, match=r"run_1.csv: column 'Thrust' \(-> thrust_n\): unit 'lbf' is not a known"):
        read_stand_csv(folder / "run_1.csv", load_manifest(folder))


def test_header_unit_disagreeing_with_manifest(tmp_path):
    fields = {"thrust_n": {"field": "Thrust", "unit": "gf"}}
    folder = _campaign(tmp_path, {"run_1.csv": BASE.encode()}, fields)
    with pytest.raises(StandCsvError, match="header unit 'kgf' disagrees with the manifest's unit 'gf'"):
        read_stand_csv(folder / "run_1.csv", load_manifest(folder))


def test_missing_column_and_nan_and_bad_time(tmp_path):
    text = BASE.replace(",Current (A)", "").replace(",20.5,", ",").replace(",21.0,", ",").replace(",21.5,", ",")
    text = text.replace("0.5,-1.6", "0.5,").replace("1.0,-1.7", "x,-1.7")
    folder = _campaign(tmp_path, {"run_1.csv": text.encode()})
    sr = read_stand_csv(folder / "run_1.csv", load_manifest(folder)).streams["stand"]
    assert sr.rows_in == 3 and sr.removed == {"unparseable_time": 1} and len(sr.frame) == 2
    assert sr.missing_fields == {"esc_input_current_a": "Current"} and sr.frame["esc_input_current_a"].isna().all()
    assert sr.nan_counts == {"thrust_n": 1}


def test_decode_text_latin1_micro():
    text, enc, eol = decode_text("Time (s),ESC (µs)\r0,1\r".encode("latin-1"))
    assert enc == "cp1252" and eol == "CR" and text == "Time (s),ESC (µs)\n0,1\n"
