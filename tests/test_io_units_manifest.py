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


# ---- manifest: exact parsing, every error sentence, file resolution
from pathlib import Path

from pipeline.io.manifest import SIGNED_COLUMNS, FieldSpec, dump_manifest, parse_manifest
from schemas.streams import STREAM_COLUMNS


def _m(**over):
    d = {"id": "c", "kind": "flight", "files": [{"path": "*.mcap", "format": "mcap"}],
         "streams": {"baro": {"source": "/baro", "fields": {"pressure_pa": {"field": "p", "unit": "hPa"}}}}}
    d.update(over)
    return d


def _errors(data):
    with pytest.raises(ManifestError) as e:
        parse_manifest(data, Path("/f"), Path("/f/campaign.yaml"))
    return str(e.value).splitlines()


def test_parse_manifest_values_and_defaults():
    m = parse_manifest(_m(description="d", site={"alt_m": 5}, vehicle={"mass_kg": 40}, rig={"r": 1},
                          sign={"thrust_n": -1}, schema_version=2), Path("/f"), Path("/f/campaign.yaml"))
    assert (m.id, m.kind, m.description, m.site, m.vehicle, m.rig, m.schema_version) == \
        ("c", "flight", "d", {"alt_m": 5}, {"mass_kg": 40}, {"r": 1}, 2)
    assert m.sign == {"thrust_n": -1.0} and isinstance(m.sign["thrust_n"], float)
    assert m.files[0].path == "*.mcap" and m.files[0].format == "mcap"
    s = m.streams["baro"]
    assert (s.name, s.source, s.sensor_time, s.sensor_time_unit, s.instance) == ("baro", "/baro", "none", "ns", None)
    assert s.fields["pressure_pa"] == FieldSpec("pressure_pa", "p", "hPa", None, ())
    d = parse_manifest(_m(), Path("/f"), Path("/f/campaign.yaml"))
    assert d.description == "" and d.site == {} and d.vehicle == {} and d.sign == {} and d.schema_version == 1


def test_field_spec_forms():
    st = {"source": "/x", "sensor_time": "publish_time", "sensor_time_unit": "us", "instance": 1, "fields": {
        "pressure_pa": "press", "temp_c": {"value": 5, "invalid": -999},
    }}
    m = parse_manifest(_m(streams={"baro": st}), Path("/f"), Path("/f/campaign.yaml"))
    s = m.streams["baro"]
    assert s.fields["pressure_pa"] == FieldSpec("pressure_pa", "press")
    assert s.fields["temp_c"] == FieldSpec("temp_c", None, None, 5.0, (-999.0,))
    assert (s.sensor_time, s.sensor_time_unit, s.instance) == ("publish_time", "us", 1)
    alt = {"source": "/x", "fields": {"pressure_pa": [{"field": "old", "unit": "Pa"}, "new"]}}
    f = parse_manifest(_m(streams={"baro": alt}), Path("/f"), Path("/f/c.yaml")).streams["baro"].fields["pressure_pa"]
    assert f.field == "old" and f.unit == "Pa" and [a.field for a in f.alternatives] == ["old", "new"]
    assert f.pick(lambda name: name == "new").field == "new"
    assert f.pick(lambda name: False).field == "old"
    plain = FieldSpec("x", "a")
    assert plain.pick(lambda n: False) is plain
    assert FieldSpec("x", alternatives=(FieldSpec("x", None, value=1.0), FieldSpec("x", "b"))).pick(
        lambda n: True).field == "b"
    for false_like in ("null", "False"):
        st2 = {"source": "/x", "sensor_time": false_like, "fields": {"pressure_pa": "p"}}
        assert parse_manifest(_m(streams={"baro": st2}), Path("/f"), Path("/f/c")).streams["baro"].sensor_time == "none"


def test_every_manifest_error_sentence():
    assert _errors([1]) == ["/f/campaign.yaml: expected a YAML mapping at the top level"]
    e = _errors({})
    assert e[:4] == [f"/f/campaign.yaml: {k}: missing (required keys: id, kind, files, streams)"
                     for k in ("id", "kind", "files", "streams")]
    e = _errors(_m(files=["x", {"path": "a", "format": "zip"}], sign={"a": 1, "thrust_n": 2}, vehicle={"mass_kg": "heavy"},
                   streams=[1]))
    assert "/f/campaign.yaml: files[0]: expected {path: ..., format: ...}, got 'x'" in e
    assert "/f/campaign.yaml: files[1].format: 'zip' is not one of " + ", ".join(__import__(
        "pipeline.io.manifest", fromlist=["FORMATS"]).FORMATS) in e
    assert "/f/campaign.yaml: sign.thrust_n: 2 must be +1 or -1" in e
    assert "/f/campaign.yaml: sign: unknown key 'a'; valid keys: esc_input_current_a, omega_rpm, pitch_deg, " \
        "thrust_n, torque_nm, voltage_v" in e
    assert "/f/campaign.yaml: vehicle.mass_kg: 'heavy' is not a number (take-off mass in kg)" in e
    assert "/f/campaign.yaml: streams: expected a mapping of canonical stream -> spec" in e
    bad = {
        "baro": "nope",
        "gps": {"fields": {"alt_m": "a"}},
        "esc": {"source": "/e", "fields": {}},
        "battery": {"source": "/b", "colour": 1, "sensor_time_unit": "m", "instance": "two",
                    "fields": {"voltage_v": {"field": "v", "value": 1}, "battery_current_a": {"unit": "A"},
                               "soc_pct": 5, "bogus": "x"}},
        "pitch": {"source": "/p", "fields": {"pitch_deg": {"field": "p", "scale": 2}}},
        "ambient": {"source": "/a", "fields": {"temp_c": {"value": "warm"}, "rh_pct": []}},
    }
    e = _errors(_m(streams=bad))
    p = "/f/campaign.yaml: "
    assert p + "streams.baro: expected a mapping with 'source' and 'fields'" in e
    assert p + "streams.gps.source: missing (an MCAP topic, ULog topic, DataFlash message or 'csv')" in e
    assert p + "streams.esc.fields: missing or empty (canonical column -> {field, unit})" in e
    assert p + ("streams.battery: unknown key 'colour'; valid keys: fields, instance, sensor_time, "
                "sensor_time_unit, source") in e
    assert any(x.startswith(p + "streams.battery.sensor_time_unit: unit 'm' is not a time unit") for x in e)
    assert p + "streams.battery.instance: 'two' is not an integer" in e
    assert p + "streams.battery.fields.voltage_v: give exactly one of 'field' or 'value'" in e
    assert p + "streams.battery.fields.battery_current_a: give exactly one of 'field' or 'value'" in e
    assert p + "streams.battery.fields.soc_pct: expected a mapping like {field: name, unit: U}, got 5" in e
    assert any(x.startswith(p + "streams.battery.fields.bogus: not a column of stream 'battery' (columns: ") for x in e)
    assert p + ("streams.pitch.fields.pitch_deg: unknown key 'scale' (did you mean 'value'?); valid keys: field, "
                "invalid, unit, value") in e
    assert p + "streams.ambient.fields.temp_c: value 'warm' is not a number" in e
    assert p + "streams.ambient.fields.rh_pct: an empty list of alternatives" in e
    e = _errors(_m(streams={"baro": {"source": "/b", "sensor_time_unit": "furlong", "fields": {"pressure_pa": "p"}}}))
    assert any("streams.baro.sensor_time_unit: unit 'furlong' is not a known unit" in x for x in e)


def test_resolve_files_and_streams_for(tmp_path):
    for name in ("b.mcap", "a.mcap", "sub/c.mcap", "t.csv"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_bytes(b"x")
    (tmp_path / "d.mcap").mkdir()                                 # a folder that matches is not a file
    data = _m(files=[{"path": "*.mcap", "format": "mcap"}, {"path": "**/*.mcap", "format": "mcap"},
                     {"path": "t.csv", "format": "stand_csv"}],
              streams={"baro": {"source": "/b", "fields": {"pressure_pa": "p"}},
                       "stand": {"source": "csv", "fields": {"thrust_n": "T"}}})
    m = parse_manifest(data, tmp_path, tmp_path / "campaign.yaml")
    got = [(p.relative_to(tmp_path).as_posix(), f) for p, f in m.resolve_files()]
    assert got == [("a.mcap", "mcap"), ("b.mcap", "mcap"), ("sub/c.mcap", "mcap"), ("t.csv", "stand_csv")]
    assert list(m.streams_for("stand_csv")) == ["stand"] and list(m.streams_for("mcap")) == ["baro"]


def test_load_manifest_folder_errors(tmp_path):
    with pytest.raises(ManifestError, match="campaign folder does not exist"):
        load_manifest(tmp_path / "missing")
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "log.ulg").write_bytes(b"")
    with pytest.raises(ManifestError, match=r"no campaign.yaml manifest \(it holds log.ulg\); add the files with "
                                            r"`haarn campaign add`"):
        load_manifest(tmp_path / "x")
    (tmp_path / "x" / "campaign.yaml").write_text("id: [unclosed\n")
    with pytest.raises(ManifestError, match=r"campaign.yaml: not valid YAML"):
        load_manifest(tmp_path / "x")
    (tmp_path / "x" / "campaign.yaml").write_text(yaml.safe_dump(_m(files=[])))
    with pytest.raises(ManifestError, match=r"files: \(none\) match no file in"):
        load_manifest(tmp_path / "x")
    assert dump_manifest({"b": 1, "a": "µ"}) == "b: 1\na: µ\n"


def test_isa_pressure_altitude_converts_to_pressure_by_the_isa_law():
    """Old PX4 logs give baro_alt_meter (ISA pressure altitude), converted back by p = p0 (1 - L h / T0)^(g M / R L)."""
    import warnings

    from pipeline.physics.atmosphere import LAPSE_K_PER_M, P0_PA, PRESSURE_EXPONENT, T0_K

    h = np.array([0.0, 1000.0, 4000.0, 11000.0])
    expect = P0_PA * (1.0 - LAPSE_K_PER_M * h / T0_K) ** PRESSURE_EXPONENT
    for spelling in ("m_isa", "M_ISA", "m (ISA)"):
        got = units.convert(h, spelling, "pressure_pa")
        np.testing.assert_array_equal(got, expect)
    assert units.convert([0.0], "m_isa", "pressure_pa")[0] == P0_PA == 101325.0
    assert 89870.0 < units.convert([1000.0], "m_isa", "pressure_pa")[0] < 89880.0     # ISA table: 89,875 Pa
    # above the troposphere law's zero (h > T0/L = 44.3 km) the base is negative: NaN, and no warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert np.isnan(units.convert([50000.0], "m_isa", "pressure_pa")[0])
    scale, offset = units.conversion("m_isa", "pressure_pa")       # not affine: no scale/offset to give
    assert np.isnan(scale) and np.isnan(offset)
    with pytest.raises(units.UnitError, match=r"^unit 'm_isa' \(ISA pressure altitude\) converts to a pressure "
                                              r"column only, not 'alt_baro_m'$"):
        units.conversion("m_isa", "alt_baro_m")


def test_conversion_divides_by_the_column_units_scale():
    """canonical = (src.scale / dst.scale) v: seconds into a nanosecond column is x 1e9, not x 1e-9."""
    scale, offset = units.conversion("s", "t_ns")
    assert scale == pytest.approx(1e9, rel=1e-12) and offset == 0.0
    assert units.convert([2.5], "ms", "t_ns")[0] == pytest.approx(2.5e6, rel=1e-12)
    assert units.normalize_unit("µsec") == "us" and units.normalize_unit("\u00b5SEC") == "us"


def test_a_retired_current_name_keeps_working_with_one_sentence_naming_file_field_and_new_name():
    """campaign.yaml files written before the currents were named (``current_a`` in esc, battery, stand and
    ``sign``) still parse: each old name is read as its new column, and the manifest says so once per use."""
    from pipeline.io.manifest import DEPRECATED_SIGN
    from schemas.streams import DEPRECATED_COLUMNS
    m = parse_manifest(_m(streams={
        "esc": {"source": "/esc/{motor}", "fields": {"omega_rpm": "rpm", "current_a": {"field": "current", "unit": "A"}}},
        "battery": {"source": "/battery", "fields": {"voltage_v": "v", "current_a": "i"}},
        "stand": {"source": "csv", "fields": {"thrust_n": "Thrust", "current_a": "Current"}}},
        sign={"current_a": -1}), Path("/f"), Path("/f/campaign.yaml"))
    assert set(m.streams["esc"].fields) == {"omega_rpm", "esc_input_current_a"}
    assert m.streams["esc"].fields["esc_input_current_a"].field == "current"
    assert m.streams["esc"].fields["esc_input_current_a"].column == "esc_input_current_a"
    assert set(m.streams["battery"].fields) == {"voltage_v", "battery_current_a"}
    assert set(m.streams["stand"].fields) == {"thrust_n", "esc_input_current_a"}
    assert m.sign == {"esc_input_current_a": -1.0}
    assert m.deprecations == [
        "/f/campaign.yaml: streams.esc.fields.current_a: 'current_a' is a deprecated canonical name, read as "
        "'esc_input_current_a'; rename it to 'esc_input_current_a' in the file",
        "/f/campaign.yaml: streams.battery.fields.current_a: 'current_a' is a deprecated canonical name, read as "
        "'battery_current_a'; rename it to 'battery_current_a' in the file",
        "/f/campaign.yaml: streams.stand.fields.current_a: 'current_a' is a deprecated canonical name, read as "
        "'esc_input_current_a'; rename it to 'esc_input_current_a' in the file",
        "/f/campaign.yaml: sign.current_a: 'current_a' is a deprecated canonical name, read as "
        "'esc_input_current_a'; rename it to 'esc_input_current_a' in the file"]
    # the new names: no sentence; every retired name maps to a column of its stream
    assert parse_manifest(_m(), Path("/f"), Path("/f/campaign.yaml")).deprecations == []
    assert all(new in STREAM_COLUMNS[s] for (s, _old), new in DEPRECATED_COLUMNS.items())
    assert all(new in SIGNED_COLUMNS for new in DEPRECATED_SIGN.values())
    # both names for one column is ambiguous: refused, one sentence
    e = _errors(_m(streams={"esc": {"source": "/e", "fields": {"current_a": "c", "esc_input_current_a": "c2"}}}))
    assert "/f/campaign.yaml: streams.esc.fields: both 'current_a' (deprecated) and 'esc_input_current_a' are " \
           "mapped; keep 'esc_input_current_a'" in e
    # no current column of the old name is left in any stream
    assert not any("current_a" == c for cols in STREAM_COLUMNS.values() for c in cols)
