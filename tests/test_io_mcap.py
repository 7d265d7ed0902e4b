import numpy as np
import orjson
import pytest

from pipeline.io import load_manifest
from pipeline.io.canonical import ReaderError
from pipeline.io.mcap_reader import read_mcap, scan_mcap
from pipeline.io.synthetic import flight_messages, mcap_bytes, write_flight_campaign


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    return write_flight_campaign(tmp_path_factory.mktemp("raw") / "fx", n_sessions=1, duration_s=10.0,
                                 n_motors=4)


def test_reads_canonical_streams(campaign):
    m = load_manifest(campaign)
    fr = read_mcap(campaign / "flight_00.mcap", m)
    assert fr.salvaged is None and not fr.missing_streams
    esc = fr.streams["esc"].frame
    assert list(esc.columns) == ["t_ns", "t_sensor_ns", "session", "motor", "omega_rpm", "current_a", "voltage_v"]
    assert esc["t_ns"].dtype == np.int64 and esc["motor"].dtype == np.int64
    assert sorted(esc["motor"].unique()) == [0, 1, 2, 3]
    assert len(esc) == 4 * 500 and (np.diff(esc["t_ns"].to_numpy()) >= 0).all()
    assert esc["session"].iloc[0] == "flight_00"
    bat = fr.streams["battery"].frame
    assert 80 < bat["soc_pct"].median() < 95  # frac -> %
    gps = fr.streams["gps"].frame
    assert str(gps["fix"].dtype) == "Int64" and (gps["fix"] == 3).all()
    baro = fr.streams["baro"].frame
    # publish_time is the sensor clock: 20 ppm drift and -3 ms offset from log_time
    off = (baro["t_sensor_ns"] - baro["t_ns"]).to_numpy()
    assert np.all(np.abs(off + 3_000_000) < 1_000_000)


def test_values_match_payloads(tmp_path):
    msgs = [("/sensors/baro", 10_000 + i, 9_000 + i, {"pressure": 60000.0 + i, "temperature": 5.0})
            for i in range(5)]
    (tmp_path / "c").mkdir()
    from pipeline.io.synthetic import manifest_dict
    import yaml
    (tmp_path / "c" / "campaign.yaml").write_text(yaml.safe_dump(manifest_dict("c", 1)))
    (tmp_path / "c" / "flight_00.mcap").write_bytes(mcap_bytes(msgs, compression="none"))
    fr = read_mcap(tmp_path / "c" / "flight_00.mcap", load_manifest(tmp_path / "c"))
    b = fr.streams["baro"].frame
    assert b["t_ns"].tolist() == [10_000 + i for i in range(5)]
    assert b["t_sensor_ns"].tolist() == [9_000 + i for i in range(5)]
    assert b["pressure_pa"].tolist() == [60000.0 + i for i in range(5)]
    assert set(fr.missing_streams) == {"gps", "esc", "battery", "ambient", "motor_temp", "pitch"}
    assert "no channel matches topic '/sensors/gps'" in fr.missing_streams["gps"]


def test_truncated_file_is_salvaged_up_to_last_whole_chunk(campaign, tmp_path):
    data = (campaign / "flight_00.mcap").read_bytes()
    full = scan_mcap(campaign / "flight_00.mcap").n_messages
    cut = tmp_path / "flight_cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    fr = read_mcap(cut, load_manifest(campaign))
    assert fr.salvaged is not None and "cut short" in fr.salvaged["reason"]
    got = fr.salvaged["messages_recovered"]
    assert 0.3 * full < got < full
    assert sum(len(s.frame) for s in fr.streams.values()) == got


def test_not_an_mcap_raises_reader_error(campaign, tmp_path):
    bad = tmp_path / "flight_bad.mcap"
    bad.write_bytes(b"this is not an mcap file at all")
    with pytest.raises(ReaderError, match="not an MCAP file"):
        read_mcap(bad, load_manifest(campaign))


def test_unparseable_payload_is_counted(tmp_path):
    import yaml
    from pipeline.io.synthetic import manifest_dict
    import io
    from mcap.writer import Writer
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    sid = w.register_schema(name="baro", encoding="jsonschema", data=b"{}")
    cid = w.register_channel(topic="/sensors/baro", message_encoding="json", schema_id=sid)
    for i in range(10):
        payload = b"{broken" if i == 3 else orjson.dumps({"pressure": 6e4, "temperature": 1.0})
        w.add_message(cid, log_time=i * 1000, data=payload, publish_time=i * 1000)
    w.finish()
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "campaign.yaml").write_text(yaml.safe_dump(manifest_dict("c", 1)))
    (tmp_path / "c" / "flight_00.mcap").write_bytes(buf.getvalue())
    fr = read_mcap(tmp_path / "c" / "flight_00.mcap", load_manifest(tmp_path / "c"))
    s = fr.streams["baro"]
    assert s.rows_in == 10 and s.removed == {"unparseable": 1} and len(s.frame) == 9


def test_protobuf_channel(tmp_path):
    import io
    import yaml
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.writer import Writer
    from pipeline.io.synthetic import manifest_dict

    fdp = descriptor_pb2.FileDescriptorProto(name="baro.proto", package="haarn", syntax="proto3")
    msg = fdp.message_type.add(name="Baro")
    for i, n in enumerate(("pressure", "temperature"), start=1):
        msg.field.add(name=n, number=i, type=descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE,
                      label=descriptor_pb2.FieldDescriptorProto.LABEL_OPTIONAL)
    pool = descriptor_pool.DescriptorPool()
    pool.Add(fdp)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("haarn.Baro"))
    fds = descriptor_pb2.FileDescriptorSet(file=[fdp])
    buf = io.BytesIO()
    w = Writer(buf)
    w.start()
    sid = w.register_schema(name="haarn.Baro", encoding="protobuf", data=fds.SerializeToString())
    cid = w.register_channel(topic="/sensors/baro", message_encoding="protobuf", schema_id=sid)
    for i in range(4):
        w.add_message(cid, log_time=i, publish_time=i,
                      data=cls(pressure=70000.0 + i, temperature=3.0).SerializeToString())
    w.finish()
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "campaign.yaml").write_text(yaml.safe_dump(manifest_dict("c", 1)))
    (tmp_path / "c" / "flight_00.mcap").write_bytes(buf.getvalue())
    fr = read_mcap(tmp_path / "c" / "flight_00.mcap", load_manifest(tmp_path / "c"))
    assert fr.streams["baro"].frame["pressure_pa"].tolist() == [70000.0, 70001.0, 70002.0, 70003.0]
