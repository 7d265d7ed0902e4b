"""ROS 2 bags (pipeline/io/ros2_bag.py): the real rosbag2 test bags, bags written with the same library's writer
(both storages), the vocabulary's conventions, bad input, and a simulated flight through
ingest -> prepare -> fuse -> label equal to the same flight written as the simulator's JSON MCAP."""
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.io import ReaderError, parse_manifest, propose_manifest
from pipeline.io.manifest import dump_manifest
from pipeline.io.ros2_bag import bag_summary, detect_format, library_store, open_bag, read_ros2
from pipeline.io.ros2_types import ROS2_VOCABULARY, understood_types

REAL = Path(__file__).parent / "data" / "real" / "ros2-bags"
NS = 1_000_000_000


# ------------------------------------------------------------------ the real rosbag2 test bags
@pytest.mark.parametrize("name, storage, topics", [
    ("talker_mcap", "mcap", {"/topic": "std_msgs/msg/String", "/rosout": "rcl_interfaces/msg/Log",
                             "/parameter_events": "rcl_interfaces/msg/ParameterEvent"}),
    ("talker_mcap/talker.mcap", "mcap", {"/topic": "std_msgs/msg/String", "/rosout": "rcl_interfaces/msg/Log",
                                         "/parameter_events": "rcl_interfaces/msg/ParameterEvent"}),
    ("sqlite3_talker_talker.db3", "sqlite3", {"/topic": "std_msgs/msg/String", "/rosout": "rcl_interfaces/msg/Log",
                                              "/parameter_events": "rcl_interfaces/msg/ParameterEvent"}),
    ("mcap_cdr_test_cdr_test_0.mcap", "mcap", {"/test_topic": "test_msgs/msg/BasicTypes",
                                               "/array_topic": "test_msgs/msg/Arrays"}),
])
def test_real_bags_open_list_topics_and_lack_every_stream(name, storage, topics):
    s = bag_summary(REAL / name)
    assert s["storage"] == storage
    assert {t: v["type"] for t, v in s["topics"].items()} == topics
    assert s["streams_found"] == {}
    assert s["streams_lacking"] == list(ROS2_VOCABULARY)          # no sensor topics: every stream lacking
    assert "lacks" in s["sentence"] and "baro" in s["sentence"]


def test_real_talker_messages_decode_in_both_storages():
    """Same recording in MCAP (definitions embedded) and sqlite3 (stub definitions): same strings decoded."""
    from pipeline.io.ros2_bag import _load
    out = {}
    for p in (REAL / "talker_mcap" / "talker.mcap", REAL / "sqlite3_talker_talker.db3"):
        bag = open_bag(p)
        t, msgs, bad = _load(p, bag, {"/topic"})["/topic"]
        assert bad == 0
        out[p.suffix] = (t.tolist(), [m.data for m in msgs])
    assert out[".mcap"] == out[".db3"]
    assert out[".mcap"][1][0] == "Hello, world! 0" and len(out[".mcap"][1]) == 10
    start = yaml.safe_load((REAL / "talker_mcap" / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]["starting_time"]["nanoseconds_since_epoch"]
    t = np.asarray(out[".mcap"][0])
    assert t[0] >= start and t[-1] - start < 4_531_096_769 + 1 and (np.diff(t) > 0).all()   # receive times, ns


def test_stub_definition_in_sqlite3_bag_falls_back_to_the_store_with_a_note():
    bag = open_bag(REAL / "sqlite3_talker_talker.db3")
    log = bag.topics["/rosout"]
    assert log.definition.startswith("rosbags store") and "does not decode" in log.note
    assert bag.topics["/topic"].definition == "bag"                  # 'string data' is right: kept
    assert open_bag(REAL / "talker_mcap" / "talker.mcap").topics["/rosout"].definition == "bag"


def test_type_known_nowhere_is_reported_by_name():
    bag = open_bag(REAL / "topics_and_services.mcap")
    assert "example_interfaces/srv/AddTwoInts_Event" in bag.unknown_types
    assert bag.topics["/parameter_events"].decode is not None
    s = bag_summary(REAL / "topics_and_services.mcap")
    assert "example_interfaces/srv/AddTwoInts_Event" in s["sentence"]


def test_format_detection_tells_ros2_mcap_from_json_mcap(tmp_path):
    from pipeline.sim.writers import Channel, write_mcap
    assert detect_format(REAL / "mcap_cdr_test_cdr_test_0.mcap") == "ros2"
    assert detect_format(REAL / "sqlite3_talker_talker.db3") == "ros2"
    p = tmp_path / "x.mcap"
    write_mcap(p, [Channel("/a", "t.A", {"v": (np.arange(3.0), "1", 2)}, np.arange(3) * NS + NS,
                           np.arange(3) * NS + NS, "a")])
    assert detect_format(p) is None


def test_damaged_bag_is_a_reader_error_naming_the_file(tmp_path):
    bad = tmp_path / "cut.db3"
    bad.write_bytes((REAL / "sqlite3_talker_talker.db3").read_bytes()[:3000])
    with pytest.raises(ReaderError, match="cut.db3"):
        open_bag(bad)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a bag at all")
    with pytest.raises(ReaderError, match="junk.mcap"):
        open_bag(junk)


# ------------------------------------------------------------------ bags written with the rosbags writer
def _write(dest, messages, storage):
    from pipeline.ros2_export import write_bag
    return write_bag(dest, messages, storage)


def _px4_and_navsat_messages(n=50):
    """A PX4 uXRCE-DDS style bag: px4_msgs SensorBaro, SensorGps, BatteryStatus, EscStatus + a NavSatFix."""
    T = library_store().types
    t0 = 1_700_000_000 * NS
    boot = 123_000_000                                         # autopilot µs since boot at t0
    out = []
    for i in range(n):
        t = t0 + i * 100_000_000                               # 10 Hz receive times
        us = boot + i * 100_000 - 2_000                        # sampled 2 ms before
        out.append(("/fmu/out/sensor_baro", "px4_msgs/msg/SensorBaro", t, T["px4_msgs/msg/SensorBaro"](
            timestamp=us + 500, timestamp_sample=us, device_id=1, pressure=61640.0 + i, temperature=5.5,
            error_count=0)))
        out.append(("/fmu/out/vehicle_gps_position", "px4_msgs/msg/SensorGps", t, T["px4_msgs/msg/SensorGps"](
            **{**{k: 0 for k, _ in library_store().fielddefs["px4_msgs/msg/SensorGps"][1]},
               "timestamp": us + 900, "timestamp_sample": us, "alt": 4_000_125 + i, "alt_ellipsoid": 3_970_125 + i,
               "hdop": 0.8, "fix_type": 3, "satellites_used": 17, "vel_ned_valid": True})))
        bs = {k: 0 for k, _ in library_store().fielddefs["px4_msgs/msg/BatteryStatus"][1]}
        bs.update(timestamp=us, connected=True, voltage_v=44.4, current_a=-1.0 if i == 0 else 60.5,
                  remaining=0.70, voltage_cell_v=np.zeros(14, np.float32), is_powering_off=False, is_required=False)
        out.append(("/fmu/out/battery_status", "px4_msgs/msg/BatteryStatus", t, T["px4_msgs/msg/BatteryStatus"](**bs)))
        zero = {k: 0 for k, _ in library_store().fielddefs["px4_msgs/msg/EscReport"][1]}
        escs = [T["px4_msgs/msg/EscReport"](**{**zero, "timestamp": us, "esc_rpm": 3000 + 10 * j,
                                               "esc_voltage": 44.0, "esc_current": 10.0 + j,
                                               "motor_temperature": 40.0 + j}) for j in range(8)]
        out.append(("/fmu/out/esc_status", "px4_msgs/msg/EscStatus", t, T["px4_msgs/msg/EscStatus"](
            timestamp=us, counter=i, esc_count=6, esc_connectiontype=1, esc_online_flags=63, esc=escs)))
        st = t - 1000                                          # stamped 1 µs before it was received
        h = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=st // NS, nanosec=st % NS),
                                     frame_id="gps")
        out.append(("/gps/fix", "sensor_msgs/msg/NavSatFix", t, T["sensor_msgs/msg/NavSatFix"](
            header=h, status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=1), latitude=34.0, longitude=108.0,
            altitude=3970.125 + i * 1e-3, position_covariance=np.zeros(9), position_covariance_type=0)))
    return out


def _manifest(folder, streams, site=None):
    data = {"id": "t", "kind": "flight", "site": site or {}, "vehicle": {"mass_kg": 50.0},
            "files": [{"path": "**/*.mcap", "format": "ros2"}, {"path": "**/*.db3", "format": "ros2"}],
            "streams": streams}
    return parse_manifest(data, Path(folder), Path(folder) / "campaign.yaml")


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_px4_msgs_bag_maps_to_canonical_streams(tmp_path, storage):
    path = _write(tmp_path / "px4", _px4_and_navsat_messages(), storage)
    prop = propose_manifest(tmp_path, "flight")
    streams = prop["streams"]
    assert [f["format"] for f in prop["files"]] == ["ros2"]
    assert streams["baro"]["source"] == "/fmu/out/sensor_baro"
    assert streams["baro"]["sensor_time"] == "timestamp_sample" and streams["baro"]["sensor_time_unit"] == "us"
    assert streams["gps"]["source"] == "/fmu/out/vehicle_gps_position"    # MSL source preferred to NavSatFix
    assert streams["esc"]["fields"]["omega_rpm"]["field"] == "esc[{motor}].esc_rpm"
    assert streams["motor_temp"]["fields"]["temp_c"]["field"] == "esc[{motor}].motor_temperature"
    fr = read_ros2(path, _manifest(tmp_path, streams))
    baro = fr.streams["baro"].frame
    assert len(baro) == 50 and baro["pressure_pa"].iloc[3] == 61643.0
    # sensor time: µs since the autopilot's boot, on its own clock (alignment maps it to t_ns)
    assert baro["t_sensor_ns"].iloc[0] == 123_000_000 * 1000 - 2_000_000
    gps = fr.streams["gps"].frame
    assert gps["alt_m"].iloc[0] == pytest.approx(4000.125) and gps["hdop"].iloc[0] == 0.8   # float32 0.8 widened
    bat = fr.streams["battery"]
    assert bat.frame["soc_pct"].iloc[1] == 70.0 and np.isnan(bat.frame["battery_current_a"].iloc[0])
    assert bat.sentinels == {"battery_current_a": 1}                   # PX4's -1 "unknown" became null, counted
    esc = fr.streams["esc"].frame
    assert len(esc) == 50 * 6 and sorted(esc["motor"].unique()) == list(range(6))   # esc_count, not 8
    assert esc.loc[esc.motor == 5, "omega_rpm"].iloc[0] == 3050.0
    assert fr.streams["esc"].rows_in == 300


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_navsatfix_is_ellipsoidal_converted_with_stated_undulation_or_flagged(tmp_path, storage):
    path = _write(tmp_path / "nav", _px4_and_navsat_messages(5), storage)
    gps = {"source": "/gps/fix", "sensor_time": "header.stamp", "fields": {"alt_m": {"field": "altitude", "unit": "m"},
                                                                           "fix": {"field": "status.status"}}}
    fr = read_ros2(path, _manifest(tmp_path, {"gps": gps}, site={"geoid_undulation_m": -30.0}))
    g = fr.streams["gps"].frame
    assert (g["fix"] == 3).all() and "NavSatStatus" in fr.info["conventions"]["fix"]   # STATUS_FIX -> 3D fix
    assert g["alt_m"].iloc[0] == pytest.approx(4000.125, abs=1e-9)           # h - N
    assert g["t_sensor_ns"].iloc[0] == g["t_ns"].iloc[0] - 1000               # header stamp, exact ns
    assert "converted to MSL" in fr.info["conventions"]["alt_m"] and "warnings" not in fr.info
    fr = read_ros2(path, _manifest(tmp_path, {"gps": gps}))
    assert fr.streams["gps"].frame["alt_m"].iloc[0] == pytest.approx(3970.125)   # kept, and said
    assert any("ellipsoid" in w and "geoid_undulation_m" in w for w in fr.info["warnings"])


def test_sensor_msgs_conventions_battery_sign_rh_fraction_and_join(tmp_path):
    T = library_store().types
    t0 = 1_700_000_000 * NS
    msgs = []
    for i in range(20):
        t = t0 + i * 200_000_000
        h = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t // NS, nanosec=t % NS), frame_id="")
        msgs.append(("/air/temperature", "sensor_msgs/msg/Temperature", t + 5,
                     T["sensor_msgs/msg/Temperature"](header=h, temperature=-3.25, variance=0.0)))
        if i != 7:                                              # one humidity reading lost
            msgs.append(("/air/humidity", "sensor_msgs/msg/RelativeHumidity", t + 9,
                         T["sensor_msgs/msg/RelativeHumidity"](header=h, relative_humidity=0.42, variance=0.0)))
        msgs.append(("/battery", "sensor_msgs/msg/BatteryState", t + 7, T["sensor_msgs/msg/BatteryState"](
            header=h, voltage=44.41, temperature=float("nan"), current=-61.5, charge=float("nan"),
            capacity=float("nan"), design_capacity=float("nan"), percentage=0.65, power_supply_status=2,
            power_supply_health=0, power_supply_technology=3, present=True, cell_voltage=np.zeros(0, np.float32),
            cell_temperature=np.zeros(0, np.float32), location="", serial_number="")))
    path = _write(tmp_path / "b", sorted(msgs, key=lambda m: m[2]), "sqlite3")
    streams = propose_manifest(tmp_path, "flight")["streams"]
    assert streams["ambient"]["fields"]["rh_pct"] == {"field": "/air/humidity:relative_humidity", "unit": "frac"}
    fr = read_ros2(path, _manifest(tmp_path, streams))
    amb = fr.streams["ambient"]
    assert amb.frame["rh_pct"].iloc[0] == pytest.approx(42.0) and amb.frame["temp_c"].iloc[0] == -3.25
    assert np.isnan(amb.frame["rh_pct"].iloc[7]) and amb.nan_counts == {"rh_pct": 1}   # no partner: null, counted
    bat = fr.streams["battery"].frame
    assert bat["battery_current_a"].iloc[0] == 61.5                   # ROS: negative while discharging -> negated
    assert bat["voltage_v"].iloc[0] == 44.41 and bat["soc_pct"].iloc[0] == 65.0       # float32 widened exactly
    assert "negative while discharging" in fr.info["conventions"]["battery_current_a"]


def test_understood_types_cover_the_issue_list():
    want = {"sensor_msgs/msg/FluidPressure", "sensor_msgs/msg/NavSatFix", "sensor_msgs/msg/BatteryState",
            "sensor_msgs/msg/Temperature", "sensor_msgs/msg/RelativeHumidity", "mavros_msgs/msg/ESCTelemetry",
            "px4_msgs/msg/SensorBaro", "px4_msgs/msg/VehicleGpsPosition", "px4_msgs/msg/BatteryStatus",
            "px4_msgs/msg/EscStatus"}
    assert want <= set(understood_types())
    store = library_store()
    assert want <= set(store.fielddefs)


# ------------------------------------------------------------------ a simulated flight, JSON MCAP vs ROS 2 bags
@pytest.fixture(scope="module")
def short_flight(tmp_path_factory):
    """One 60 s simulated flight through the SOC window: the simulator's JSON MCAP and its manifest."""
    from pipeline.config import load_params
    from pipeline.physics.plant import PlantParams
    from pipeline.sim import sensors
    from pipeline.sim.campaigns import FlightCampaign, parse_sim_config
    from pipeline.sim.flight import simulate_flight
    from pipeline.sim.manifests import flight_manifest, write_manifest
    from pipeline.sim.writers import write_mcap

    cfg = parse_sim_config(load_params(Path(__file__).parents[1] / "params.yaml"))
    site = {"name": "test-4000", "alt_m": 4000.0, "lat_deg": 33.99, "lon_deg": 107.76}
    spec = FlightCampaign("ros2_e2e", site=site, mass_kg=50.0, flights=1, soc_start=(0.74, 0.74), soc_stop=0.62,
                          max_duration_s=60.0)
    plant = PlantParams()
    plant = plant.replace(vehicle={"mass_kg": 50.0})
    res = simulate_flight(spec, 0, cfg, plant, sensors.sensor_specs(cfg.sensors),
                          np.random.SeedSequence([389, 18]), 1_750_000_000 * NS)
    root = tmp_path_factory.mktemp("ros2_e2e")
    js = root / "json"
    write_mcap(js / f"{res.session}.mcap", res.channels)
    write_manifest(js, flight_manifest("ros2_e2e", "test", site, 50.0, 6))
    return root, js, plant, _chain(js, root / "json_out", plant)


def _chain(raw: Path, out: Path, plant):
    from pipeline.config import load_params
    from pipeline.prep.fuse import fuse_frame, select_soc_window
    from pipeline.prep.ingest import ingest_campaign
    from pipeline.labels.frame import label_frame
    from pipeline.labels.problem import LabelConfig
    from pipeline.prep.prepare import load_streams, prepare_campaign

    params = load_params(Path(__file__).parents[1] / "params.yaml")
    params["campaigns"] = {"ros2_e2e": {"kind": "flight", "raw": str(raw)}}
    report = ingest_campaign(raw, out, show_progress=False)
    streams = load_streams(out / "streams")
    prep = prepare_campaign(streams, params, "ros2_e2e")
    fused_all, _ = fuse_frame(prep["frame"], params, "ros2_e2e")
    fused, _ = select_soc_window(fused_all, params, "ros2_e2e")
    labeled, _ = label_frame(fused.iloc[::8], plant, LabelConfig.from_params(params.get("labels")), "flight", 50.0,
                             grid_period_ns=50_000_000)
    return report, streams, prep["frame"], fused, labeled


def _assert_frames_equal(a: pd.DataFrame, b: pd.DataFrame, what: str, rtol: float = 1e-7):
    assert list(a.columns) == list(b.columns), what
    assert len(a) == len(b), f"{what}: {len(a)} rows vs {len(b)}"
    for c in b.columns:
        x, y = a[c], b[c]
        if x.dtype.kind in "fiub" and y.dtype.kind in "fiub" or str(y.dtype) == "Int64":
            xv, yv = x.astype(float).to_numpy(), y.astype(float).to_numpy()
            assert (np.isnan(xv) == np.isnan(yv)).all(), f"{what}.{c}: nulls differ"
            if c.startswith("t_") or c in ("motor", "fix", "sats"):
                assert np.array_equal(np.nan_to_num(xv), np.nan_to_num(yv)), f"{what}.{c} differs"
            else:
                np.testing.assert_allclose(xv, yv, rtol=rtol, atol=1e-9, equal_nan=True, err_msg=f"{what}.{c}")
        else:
            assert (x.astype(str).to_numpy() == y.astype(str).to_numpy()).all(), f"{what}.{c} differs"


@pytest.mark.slow
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_simulated_flight_as_ros2_bag_equals_json_mcap_through_labels(short_flight, tmp_path, storage):
    from pipeline.ros2_export import convert_flight

    root, js, plant, (rep_j, st_j, al_j, fu_j, lb_j) = short_flight
    bags = tmp_path / "bags"
    convert_flight(js / "flight_000.mcap", bags, storage, geoid_undulation_m=-30.0)
    proposal = propose_manifest(bags, "flight")
    notes = proposal.pop("notes")
    assert set(proposal["streams"]) == set(ROS2_VOCABULARY)            # every canonical flight stream found
    assert not any("cannot be decoded" in n for n in notes)
    proposal["vehicle"] = {"mass_kg": 50.0, "n_rotors": 6}
    proposal["site"] = yaml.safe_load((js / "campaign.yaml").read_text())["site"]
    (bags / "campaign.yaml").write_text(dump_manifest(proposal))

    rep_r, st_r, al_r, fu_r, lb_r = _chain(bags, tmp_path / "ros", plant)
    assert rep_r["usable"] == rep_j["usable"] and rep_r["usable"]["labels"]["ok"]
    assert rep_r["rows_in"] == rep_j["rows_in"] and not rep_r["quarantined"]
    for s in st_j:
        keys = ["t_ns", "motor", "t_sensor_ns"] if "motor" in st_j[s] else ["t_ns", "t_sensor_ns"]
        a = st_r[s].sort_values(keys, kind="stable").reset_index(drop=True)
        b = st_j[s].sort_values(keys, kind="stable").reset_index(drop=True)
        _assert_frames_equal(a, b, f"streams.{s}")
    _assert_frames_equal(al_r, al_j, "aligned")
    _assert_frames_equal(fu_r, fu_j, "fused", rtol=1e-6)
    assert len(lb_j) > 30 and len(al_j) > 900
    _assert_frames_equal(lb_r, lb_j, "labels", rtol=1e-6)


def test_ingest_reports_ellipsoidal_altitude_and_a_ros2_mcap_given_as_json_mcap(tmp_path):
    from pipeline.prep.ingest import ingest_campaign
    from pipeline.io.mcap_reader import read_mcap

    _write(tmp_path / "raw" / "nav", _px4_and_navsat_messages(5), "mcap")
    gps = {"source": "/gps/fix", "sensor_time": "header.stamp", "fields": {"alt_m": {"field": "altitude", "unit": "m"}}}
    manifest = {"schema_version": 1, "id": "nav", "kind": "flight", "site": {}, "vehicle": {},
                "files": [{"path": "nav/nav.mcap", "format": "ros2"}], "streams": {"gps": gps}}
    (tmp_path / "raw" / "campaign.yaml").write_text(dump_manifest(manifest))
    report = ingest_campaign(tmp_path / "raw", tmp_path / "out", show_progress=False)
    assert report["streams"]["gps"]["rows"] == 5
    assert any("ellipsoidal height" in w and "nav.mcap" in w for w in report["warnings"])
    m = _manifest(tmp_path / "raw", {"gps": gps})
    with pytest.raises(ReaderError, match="format ros2"):
        read_mcap(tmp_path / "raw" / "nav" / "nav.mcap", m)


def test_session_is_the_bag_folder_when_metadata_splits_the_recording(tmp_path):
    from pipeline.io.ros2_bag import session_of
    bag = tmp_path / "sortie_7"
    bag.mkdir()
    for i in range(2):
        (bag / f"sortie_7_{i}.mcap").write_bytes((REAL / "talker_mcap" / "talker.mcap").read_bytes())
    meta = yaml.safe_load((REAL / "talker_mcap" / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"]["relative_file_paths"] = ["sortie_7_0.mcap", "sortie_7_1.mcap"]
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))
    assert session_of(bag / "sortie_7_1.mcap") == "sortie_7"
    assert session_of(REAL / "talker_mcap" / "talker.mcap") == "talker"       # one file: its stem
    assert session_of(REAL / "sqlite3_talker_talker.db3") == "sqlite3_talker_talker"


def test_cut_ros2_mcap_is_salvaged_up_to_its_last_whole_chunk(tmp_path):
    T = library_store().types
    t0 = 1_700_000_000 * NS
    msgs = []
    for i in range(3000):                                   # ~1 kB each: three 1 MiB chunks
        t = t0 + i * 100_000_000
        h = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t // NS, nanosec=t % NS),
                                     frame_id="x" * 1000)
        msgs.append(("/baro", "sensor_msgs/msg/FluidPressure", t,
                     T["sensor_msgs/msg/FluidPressure"](header=h, fluid_pressure=60000.0 + i, variance=0.0)))
    full = _write(tmp_path / "full", msgs, "mcap")
    cut = tmp_path / "cut" / "cut.mcap"
    cut.parent.mkdir()
    cut.write_bytes(full.read_bytes()[:int(full.stat().st_size * 0.8)])
    baro = {"source": "/baro", "sensor_time": "header.stamp", "fields": {"pressure_pa": {"field": "fluid_pressure"}}}
    whole = read_ros2(full, _manifest(tmp_path, {"baro": baro})).streams["baro"].frame
    fr = read_ros2(cut, _manifest(tmp_path, {"baro": baro}))
    part = fr.streams["baro"].frame
    assert fr.salvaged and "cut short" in fr.salvaged["reason"] and fr.salvaged["messages_recovered"] == len(part)
    assert 0 < len(part) < 3000
    pd.testing.assert_frame_equal(part.drop(columns="session"),
                                  whole.iloc[:len(part)].drop(columns="session").reset_index(drop=True))
    s = bag_summary(cut)
    assert "damaged" in s["sentence"] and s["streams_found"]["baro"]["source"] == "/baro"


def test_navsatfix_only_bag_proposal_flags_ellipsoid_and_missing_hdop(tmp_path):
    msgs = [m for m in _px4_and_navsat_messages(5) if m[0] == "/gps/fix"]
    _write(tmp_path / "fixonly", msgs, "sqlite3")
    prop = propose_manifest(tmp_path, "flight")
    assert prop["streams"]["gps"]["source"] == "/gps/fix"
    assert prop["streams"]["gps"]["fields"]["fix"] == {"field": "status.status"}
    assert any("WGS-84 ellipsoid" in n and "geoid_undulation_m" in n for n in prop["notes"])
    assert any("no HDOP" in n for n in prop["notes"])
