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
    assert list(esc.columns) == ["t_ns", "t_sensor_ns", "session", "motor", "omega_rpm", "esc_input_current_a", "voltage_v"]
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


def _chunks(data: bytes):
    """Independent of the reader under test: (start, length, compressed-data offset, size, messages) per
    chunk, from the official ``mcap`` library's summary (offsets) and its own chunk decoding (counts)."""
    import io

    from mcap.reader import make_reader
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    index = sorted(make_reader(io.BytesIO(data)).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    chunks = [r for r in StreamReader(io.BytesIO(data), emit_chunks=True).records if isinstance(r, Chunk)]
    assert len(index) == len(chunks) > 3
    out = []
    for ci, ch in zip(index, chunks):
        n = sum(isinstance(r, Message) for r in breakup_chunk(ch))
        data_at = ci.chunk_start_offset + 9 + 28 + 4 + len(ci.compression) + 8
        out.append((ci.chunk_start_offset, ci.chunk_length, data_at, ci.compressed_size, n))
    return out


@pytest.fixture(scope="module")
def many_chunks(tmp_path_factory):
    data = mcap_bytes(flight_messages(10.0, 4, 389), chunk_size=16384)
    return data, _chunks(data)


@pytest.mark.parametrize("frac", [0.31, 0.5, 0.7, 0.93])
def test_truncated_file_is_salvaged_exactly_up_to_last_whole_chunk(campaign, many_chunks, tmp_path, frac):
    data, chunks = many_chunks
    full = sum(c[4] for c in chunks)
    cut_at = int(len(data) * frac)
    expected = sum(n for start, length, _d, _s, n in chunks if start + length <= cut_at)
    assert 0 < expected < full
    cut = tmp_path / "flight_cut.mcap"
    cut.write_bytes(data[:cut_at])
    fr = read_mcap(cut, load_manifest(campaign))
    assert fr.salvaged is not None and "cut short" in fr.salvaged["reason"]
    assert fr.salvaged["messages_recovered"] == expected
    assert fr.salvaged["corrupt_chunks"] == 0
    # it stops at the record the cut falls in: after the last whole chunk (its message-index records
    # follow it), at the latest at the first chunk that is not whole
    first_partial = next(start for start, length, _d, _s, _n in chunks if start + length > cut_at)
    last_whole_end = max([start + length for start, length, _d, _s, _n in chunks if start + length <= cut_at])
    assert last_whole_end <= fr.salvaged["stopped_at_byte"] <= min(first_partial, cut_at)
    assert sum(s.rows_in for s in fr.streams.values()) == expected
    assert sum(len(s.frame) for s in fr.streams.values()) == expected


def test_whole_file_reads_every_message_the_library_counts(campaign, many_chunks, tmp_path):
    data, chunks = many_chunks
    f = tmp_path / "flight_00.mcap"
    f.write_bytes(data)
    fr = read_mcap(f, load_manifest(campaign))
    assert fr.salvaged is None
    assert sum(s.rows_in for s in fr.streams.values()) == sum(c[4] for c in chunks)


@pytest.mark.parametrize("k", [0, 2, -2])
def test_corrupt_chunk_is_skipped_counted_and_the_rest_kept(campaign, many_chunks, tmp_path, k):
    data, chunks = many_chunks
    start, length, data_at, size, n_bad = chunks[k]
    bad = bytearray(data)
    bad[data_at:data_at + size] = b"\xff" * size     # framing intact, content not decompressible
    f = tmp_path / "flight_00.mcap"
    f.write_bytes(bytes(bad))
    fr = read_mcap(f, load_manifest(campaign))
    full = sum(c[4] for c in chunks)
    assert fr.salvaged == {"reason": "1 corrupt chunk(s) skipped", "messages_recovered": full - n_bad,
                           "corrupt_chunks": 1}
    assert sum(len(s.frame) for s in fr.streams.values()) == full - n_bad
    # the messages lost are exactly those of the corrupt chunk: the times around it survive
    esc = fr.streams["esc"].frame
    assert esc["t_ns"].is_monotonic_increasing


def test_two_corrupt_chunks_and_a_cut(campaign, many_chunks, tmp_path):
    data, chunks = many_chunks
    bad = bytearray(data)
    for k in (1, 3):
        _s, _l, data_at, size, _n = chunks[k]
        bad[data_at:data_at + size] = b"\x00" * size
    cut_at = chunks[-2][0] + chunks[-2][1] // 2
    f = tmp_path / "flight_00.mcap"
    f.write_bytes(bytes(bad[:cut_at]))
    fr = read_mcap(f, load_manifest(campaign))
    expected = sum(c[4] for i, c in enumerate(chunks[:-2]) if i not in (1, 3))
    assert "cut short" in fr.salvaged["reason"]
    assert fr.salvaged["corrupt_chunks"] == 2 and fr.salvaged["messages_recovered"] == expected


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


def _real_mcaps():
    from pipeline.config import real_data_dir
    return sorted((real_data_dir() / "ros2-bags").glob("*.mcap"))


@pytest.mark.skipif(not _real_mcaps(), reason="shared/data/real/ros2-bags not beside the checkout")
def test_real_ros2_mcaps_count_like_the_library_and_salvage_exactly(tmp_path):
    import io

    from mcap.reader import make_reader
    for path in _real_mcaps():
        data = path.read_bytes()
        with open(path, "rb") as f:
            n_lib = sum(1 for _ in make_reader(f).iter_messages())
        scan = scan_mcap(path)
        assert scan.complete and scan.corrupt_chunks == 0 and scan.n_messages == n_lib > 0, path.name
        index = sorted(make_reader(io.BytesIO(data)).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
        first = index[0]
        cut = tmp_path / path.name
        cut.write_bytes(data[: first.chunk_start_offset + first.chunk_length // 2])
        s = scan_mcap(cut)
        assert not s.complete and "cut short" in s.stop_reason and s.n_messages == 0, path.name
        data_at = first.chunk_start_offset + 9 + 28 + 4 + len(first.compression) + 8
        bad = bytearray(data)
        bad[data_at:data_at + first.compressed_size] = b"\xff" * first.compressed_size
        cut.write_bytes(bytes(bad))
        s = scan_mcap(cut)
        assert len(index) == 1 and s.corrupt_chunks == 1 and s.n_messages == 0    # these bags hold one chunk
        # the summary still names every channel: a lost chunk does not lose the file's layout
        assert {c.topic for c in s.channels.values()} == {c.topic for c in scan.channels.values()}, path.name
