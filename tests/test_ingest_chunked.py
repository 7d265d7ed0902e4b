"""The chunked ingest (each file's frames spilled to disk, each stream written one row group at a time,
validated and summarised per batch of whole sessions) writes what the whole-frame ingest writes: the same
rows (with a tiny row group: many batches and row groups), the same bytes (with the default row group), the
same report, ledger and quarantine; and a stream it cannot stream (a range failure, a backwards step) takes
the whole-frame path with the same result."""
import hashlib
import shutil

import pandas as pd
import pyarrow.parquet as pq
import pytest
import yaml

from pipeline.io.synthetic import manifest_dict, mcap_bytes, write_flight_campaign
from pipeline.prep.ingest import ingest_campaign


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    return write_flight_campaign(tmp_path_factory.mktemp("chunk") / "fx", n_sessions=4, duration_s=5.0, n_motors=2)


def _files(out):
    return sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())


def _md5(path):
    return hashlib.md5(path.read_bytes()).hexdigest()


def _run(raw, out, **kw):
    rep = ingest_campaign(raw, out, show_progress=False, **kw)
    return rep


def _same_outputs(ref, out, same_bytes):
    assert _files(out) == _files(ref)          # the scratch folder is gone, nothing extra is left
    for rel in _files(ref):
        if rel.endswith(".parquet"):
            pd.testing.assert_frame_equal(pd.read_parquet(out / rel), pd.read_parquet(ref / rel), check_exact=True)
            if same_bytes:
                assert _md5(out / rel) == _md5(ref / rel), rel
        else:
            assert (out / rel).read_bytes() == (ref / rel).read_bytes(), rel


def test_chunked_equals_whole_frame_with_a_tiny_row_group(campaign, tmp_path):
    ref_rep = _run(campaign, tmp_path / "ref", chunked=False)
    rep = _run(campaign, tmp_path / "chunked", chunked=True, row_group_rows=37)
    assert rep == ref_rep
    _same_outputs(tmp_path / "ref", tmp_path / "chunked", same_bytes=False)
    esc = tmp_path / "chunked" / "streams" / "esc.parquet"
    n = pq.ParquetFile(esc).metadata
    # streamed, not the whole-frame fallback: row groups of 37 rows (the whole-frame write makes one group)
    assert n.num_row_groups == -(-n.num_rows // 37) and n.num_row_groups > 4
    assert pq.ParquetFile(tmp_path / "ref" / "streams" / "esc.parquet").metadata.num_row_groups == 1


def test_chunked_is_byte_identical_with_the_default_row_group(campaign, tmp_path):
    _run(campaign, tmp_path / "ref", chunked=False)
    _run(campaign, tmp_path / "chunked")
    _same_outputs(tmp_path / "ref", tmp_path / "chunked", same_bytes=True)


def _two_files(tmp_path, first, second):
    raw = tmp_path / "c"
    raw.mkdir()
    (raw / "campaign.yaml").write_text(yaml.safe_dump(manifest_dict("c", 1)))
    (raw / "flight_00.mcap").write_bytes(mcap_bytes(first, compression="none"))
    (raw / "flight_01.mcap").write_bytes(mcap_bytes(second, compression="none"))
    return raw


def _baro(t_ms, pressure=lambda i: 6e4):
    return [("/sensors/baro", t * 1_000_000, t * 1_000_000, {"pressure": pressure(i), "temperature": 1.0})
            for i, t in enumerate(t_ms)]


@pytest.mark.parametrize("second, streamed", [
    # a range failure: the report names rows of the whole stream, so the stream takes the whole-frame path
    (_baro(range(0, 400, 20), pressure=lambda i: 2e6 if i == 3 else 6e4), False),
    # a backwards step: the reader re-sorts the file's rows (counted), so the stream is still streamed
    (_baro([0, 20, 40, 30, 60, 80]), True),
])
def test_chunked_equals_whole_frame_with_edge_cases(tmp_path, second, streamed):
    raw = _two_files(tmp_path, _baro(range(0, 600, 20)), second)
    ref_rep = _run(raw, tmp_path / "ref", chunked=False)
    rep = _run(raw, tmp_path / "chunked", chunked=True, row_group_rows=7)
    assert rep == ref_rep
    _same_outputs(tmp_path / "ref", tmp_path / "chunked", same_bytes=not streamed)
    groups = pq.ParquetFile(tmp_path / "chunked" / "streams" / "baro.parquet").metadata.num_row_groups
    assert groups == (-(-rep["streams"]["baro"]["rows"] // 7) if streamed else 1)


def test_a_failed_ingest_leaves_no_scratch(campaign, tmp_path):
    raw = tmp_path / "c"
    shutil.copytree(campaign, raw)
    for p in raw.glob("*.mcap"):
        p.write_bytes(b"junk")
    out = tmp_path / "out"
    _run(raw, out)
    assert not [p for p in out.iterdir() if p.name.startswith(".ingest-scratch-")]
