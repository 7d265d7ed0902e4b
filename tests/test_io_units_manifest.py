import numpy as np
import pytest
import yaml

from pipeline.io import ManifestError, load_manifest
from pipeline.io import units
from pipeline.io.synthetic import manifest_dict


def test_unit_spellings_and_conversions():
    assert units.normalize_unit("Âµs") == "us"
    assert units.normalize_unit("\ufffds") == "us"
    assert units.normalize_unit("RPM") == "rpm"
    assert units.normalize_unit("N·m") == "N·m" and units.normalize_unit("Nm") == "N·m"
    assert units.normalize_unit("°C") == "degC"
    assert units.convert([1.0], "kgf", "thrust_n")[0] == pytest.approx(9.80665)
    assert units.convert([1000.0], "gf", "thrust_n")[0] == pytest.approx(9.80665)
    assert units.convert([1013.25], "hPa", "pressure_pa")[0] == pytest.approx(101325.0)
    assert units.convert([273.15], "K", "temp_c")[0] == pytest.approx(0.0)
    assert units.convert([0.5], "frac", "soc_pct")[0] == pytest.approx(50.0)
    assert units.convert([np.pi], "rad/s", "omega_rpm")[0] == pytest.approx(30.0)
    assert units.convert([66814], "mm", "alt_m")[0] == pytest.approx(66.814)


def test_unit_errors_are_sentences():
    with pytest.raises(units.UnitError, match="'rmp' is not a known unit"):
        units.normalize_unit("rmp")
    with pytest.raises(units.UnitError, match="cannot be converted"):
        units.conversion("V", "pressure_pa")


def test_split_header():
    assert units.split_header("Thrust (kgf)") == ("Thrust", "kgf")
    assert units.split_header("Motor Electrical Speed (RPM)") == ("Motor Electrical Speed", "RPM")
    assert units.split_header("App message") == ("App message", None)


def _write(folder, m):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "campaign.yaml").write_text(yaml.safe_dump(m, sort_keys=False))
    (folder / "flight_00.mcap").write_bytes(b"x")


def test_manifest_roundtrip(tmp_path):
    _write(tmp_path / "c", manifest_dict("c", 4))
    m = load_manifest(tmp_path / "c")
    assert m.id == "c" and m.kind == "flight" and m.vehicle["mass_kg"] == 42.0
    assert m.streams["esc"].source == "/esc/{motor}"
    assert m.streams["battery"].fields["soc_pct"].unit == "frac"
    assert [p.name for p, _f in m.resolve_files()] == ["flight_00.mcap"]


def test_manifest_errors_name_file_and_key(tmp_path):
    m = manifest_dict("c", 4)
    m["streams"]["esc"]["fields"]["omega_rpm"]["unit"] = "rmp"
    m["streams"]["baro"]["fields"]["altitude"] = {"field": "alt"}
    m["streams"]["wind"] = {"source": "/wind", "fields": {"x": {"field": "x"}}}
    m["kind"] = "flying"
    _write(tmp_path / "c", m)
    with pytest.raises(ManifestError) as e:
        load_manifest(tmp_path / "c")
    text = str(e.value)
    assert "campaign.yaml: streams.esc.fields.omega_rpm: unit 'rmp' is not a known unit (known:" in text
    assert "streams.baro.fields.altitude: not a column of stream 'baro'" in text
    assert "streams.wind: 'wind' is not a canonical stream" in text
    assert "kind: 'flying' is not one of flight, chamber" in text


def test_empty_folder_and_no_matching_files(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(ManifestError, match="no campaign.yaml manifest \\(the folder is empty\\)"):
        load_manifest(tmp_path / "empty")
    folder = tmp_path / "nofiles"
    folder.mkdir()
    (folder / "campaign.yaml").write_text(yaml.safe_dump(manifest_dict("c", 4)))
    with pytest.raises(ManifestError, match="flight_\\*.mcap match no file"):
        load_manifest(folder)


# ---- units: exact behaviour of every function (claims a mutant of pipeline/io/units.py could break)
def test_normalize_unit_every_path():
    assert units.normalize_unit("hPa") == "hPa"                     # canonical spelling as it is
    assert units.normalize_unit("  kPa ") == "kPa"                  # stripped
    assert units.normalize_unit("HPA") == "hPa" and units.normalize_unit("Celsius") == "degC"
    assert units.normalize_unit("Î¼s") == "us"                      # mojibake of the Greek mu
    assert units.normalize_unit("μs") == "us" and units.normalize_unit("µs") == "us"
    assert units.normalize_unit("µsec") == "us" and units.normalize_unit("\ufffdsec") == "us"
    assert units.normalize_unit("") == "1" and units.normalize_unit("-") == "1"
    assert units.normalize_unit("m/s^2") == "m/s2" and units.normalize_unit("rev/min") == "rpm"
    with pytest.raises(units.UnitError) as e:
        units.normalize_unit("µm")
    assert "unit 'µm' is not a known unit (known: Pa, hPa," in str(e.value)
    for name in units.UNITS:
        assert units.normalize_unit(name) == name


def test_canonical_unit_by_suffix():
    cases = {"density_kgm3": "kg/m3", "az_mps2": "m/s2", "vz_mps": "m/s", "omega_rpm": "rpm", "pitch_deg": "deg",
             "soc_pct": "%", "torque_nm": "N·m", "t_ns": "ns", "pressure_pa": "Pa", "alt_m": "m",
             "current_a": "A", "voltage_v": "V", "temp_c": "degC", "temp_k": "K", "thrust_n": "N",
             "power_w": "W", "duration_s": "s", "fix": "1", "hdop": "1"}
    for col, unit in cases.items():
        assert units.canonical_unit(col) == unit, col


def test_conversion_scale_offset_and_errors():
    assert units.conversion("Pa", "pressure_pa") == (1.0, 0.0)
    assert units.conversion("kPa", "pressure_pa") == (1000.0, 0.0)
    assert units.conversion("K", "temp_c") == (1.0, -273.15)
    assert units.conversion("degC", "temp_k") == (1.0, 273.15)
    assert units.conversion("mm", "alt_m") == (1e-3, 0.0)
    s, o = units.conversion("rpm", "omega_rpm")
    assert (s, o) == (1.0, 0.0)
    with pytest.raises(units.UnitError, match=r"unit 'V' \(voltage\) cannot be converted to 'Pa' \(pressure\) "
                                              r"for column 'pressure_pa'"):
        units.conversion("V", "pressure_pa")
    with pytest.raises(units.UnitError, match="not a known unit"):
        units.conversion("furlong", "alt_m")


def test_convert_identity_is_float64_and_affine_applies():
    ident = units.convert([1, 2, 3], "Pa", "pressure_pa")
    assert ident.dtype == np.float64 and ident.tolist() == [1.0, 2.0, 3.0]
    assert units.convert(np.array([0.0, 100.0]), "K", "temp_c").tolist() == [-273.15, 100.0 - 273.15]
    assert units.convert([2.0], "kPa", "pressure_pa").tolist() == [2000.0]
    assert units.convert([5.0], "cdeg", "pitch_deg").tolist() == [0.05]


def test_split_header():
    assert units.split_header("Thrust (kgf)") == ("Thrust", "kgf")
    assert units.split_header("  Torque [N·m] ") == ("Torque", "N·m")
    assert units.split_header("Voltage ( V )") == ("Voltage", "V")
    assert units.split_header("ESC signal (µs)") == ("ESC signal", "µs")
    assert units.split_header(" Time ") == ("Time", None)
    assert units.split_header("a (b) c") == ("a (b) c", None)
    assert units.split_header("Rate ()") == ("Rate", "")
