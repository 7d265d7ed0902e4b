"""Issue 15 item 6: the prepare stage streamed (``prepare.prepare_files``: the values read one batch or one session
at a time, the outputs written by row group) writes what the whole-frame path (``prepare_campaign`` +
``write_outputs``) writes: the same JSON bytes and the same Parquet frames; with pyarrow's default row groups the
same Parquet bytes too. The stream files are cut into row groups of 1-37 rows, so row-group boundaries fall inside
the anti-alias filter's segments (sosfiltfilt over a whole gap-free stretch), inside the interpolation intervals of
the slow streams (a 1-row group of the 5 Hz ambient stream is shorter than one interval) and inside the 4-motor
ESC stream's rows of one instant."""
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline.prep import prepare
from pipeline.prep.prepare import (FrameRejected, PrepareError, load_streams, prepare_campaign, prepare_files,
                                   write_outputs)
from tests.test_prepare_fuse import NS, PARAMS, synth_flight

#: rows per row group of each stream file (others: 7); ambient is 5 Hz, so one row is less than one interval
GROUP_ROWS = {"esc": 37, "ambient": 1, "baro": 13, "motor_temp": 5}


def _campaign() -> dict[str, pd.DataFrame]:
    """Three sessions with the faults every filter counts: a re-sent message (duplicate sender stamp), a
    backwards FC stamp, a message without values, an out-of-range value, an ESC gap inside a session."""
    parts = [synth_flight(seed=k, duration_s=40.0, session=f"flight_{k:03d}", t0_ns=(1_700_000_000 + 100 * k) * NS)[0]
             for k in range(3)]
    streams = {n: pd.concat([p[n] for p in parts], ignore_index=True) for n in parts[0]}
    b = streams["baro"]
    streams["baro"] = pd.concat([b.iloc[:500], b.iloc[[499]], b.iloc[500:]], ignore_index=True)   # re-sent
    b = streams["baro"]
    b.loc[800, "t_ns"] = b.loc[799, "t_ns"] - 5_000_000                                     # backwards
    b.loc[1200, ["pressure_pa", "temp_c"]] = np.nan                                           # no value
    b.loc[1300, "pressure_pa"] = 5.0                                                          # out of range
    e = streams["esc"]
    t = e["t_ns"] - e["t_ns"].min()
    streams["esc"] = e[~((e["session"] == "flight_001") & (t > 110 * NS) & (t < 112 * NS))].reset_index(drop=True)
    return streams


def _write_streams(streams: dict[str, pd.DataFrame], folder: Path, groups: dict[str, int] | None) -> Path:
    folder.mkdir(parents=True)
    for name, df in streams.items():
        if groups is None:
            df.to_parquet(folder / f"{name}.parquet", index=False)
        else:
            pq.write_table(pa.Table.from_pandas(df, preserve_index=False), folder / f"{name}.parquet",
                           row_group_size=groups.get(name, 7))
    return folder


def _whole(folder: Path, out: Path) -> dict:
    res = prepare_campaign(load_streams(folder), PARAMS, "synth")
    write_outputs(res, out)
    return res


def _compare(a: Path, b: Path, parquet_bytes: bool) -> None:
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file()) == files
    assert len(files) == 7
    for f in files:
        if f.suffix == ".json" or parquet_bytes:
            assert (a / f).read_bytes() == (b / f).read_bytes(), f
        else:
            pd.testing.assert_frame_equal(pd.read_parquet(a / f), pd.read_parquet(b / f), check_exact=True)


@pytest.fixture(scope="module")
def streams():
    return _campaign()


def test_streamed_equals_whole_with_row_groups_inside_windows(streams, tmp_path, monkeypatch):
    folder = _write_streams(streams, tmp_path / "streams", GROUP_ROWS)
    monkeypatch.setattr(prepare, "VALUE_BATCH_ROWS", 11)       # value filter batches of 11 messages
    monkeypatch.setattr(prepare, "TICK_BATCH_ROWS", 500)       # finish / check / write every ~500 ticks
    want = _whole(folder, tmp_path / "whole")
    seen = []
    got = prepare_files(folder, PARAMS, "synth", tmp_path / "streamed", check=lambda f: seen.append(f.index),
                        row_group_rows=37)
    _compare(tmp_path / "whole", tmp_path / "streamed", parquet_bytes=False)
    assert got["alignment"] == want["alignment"] and got["quality"] == want["quality"]
    led = got["stream_ledgers"]["baro"].to_dict()["removed"]
    assert led["duplicate_timestamp"] >= 1 and led["backwards_timestamp"] >= 1 and led["nan_values"] == 1
    assert led["out_of_range:pressure_pa"] == 1
    assert got["quality"]["gap_ticks"]["esc"] > 0                    # the ESC gap is on the grid
    frame = pq.ParquetFile(tmp_path / "streamed" / "aligned.parquet")
    assert frame.metadata.num_row_groups > 10 and frame.metadata.row_group(0).num_rows == 37
    # the check saw every tick once, as rows of the whole frame, in batches of whole sessions (one each here)
    idx = np.concatenate([np.asarray(i) for i in seen])
    assert len(seen) == 3 and np.array_equal(idx, np.arange(len(want["frame"])))
    assert pq.ParquetFile(folder / "esc.parquet").metadata.num_row_groups > 600     # 37 rows each


def test_streamed_is_byte_identical_with_default_row_groups(streams, tmp_path):
    folder = _write_streams(streams, tmp_path / "streams", None)
    _whole(folder, tmp_path / "whole")
    prepare_files(folder, PARAMS, "synth", tmp_path / "streamed")
    _compare(tmp_path / "whole", tmp_path / "streamed", parquet_bytes=True)


def test_row_group_writer_writes_the_bytes_of_to_parquet(tmp_path):
    rng = np.random.default_rng(1)
    parts = [pd.DataFrame({"session": f"s{k}", "t_ns": np.arange(n, dtype=np.int64),
                           "x": rng.normal(size=n), "ok": rng.random(n) < 0.5}) for k, n in enumerate([5, 0, 40, 1, 77])]
    parts[2].loc[3, "x"] = np.nan
    w = prepare._RowGroupWriter(tmp_path / "streamed.parquet", rows=37)
    for p in parts:
        w.append(p)
    w.close()
    pd.concat(parts, ignore_index=True).to_parquet(tmp_path / "whole.parquet", index=False, row_group_size=37)
    assert (tmp_path / "streamed.parquet").read_bytes() == (tmp_path / "whole.parquet").read_bytes()
    assert pq.ParquetFile(tmp_path / "streamed.parquet").metadata.num_row_groups == 4


def test_row_group_writer_refuses_a_batch_of_another_schema(tmp_path):
    w = prepare._RowGroupWriter(tmp_path / "x.parquet", rows=37)
    w.append(pd.DataFrame({"t_ns": np.arange(3, dtype=np.int64), "x": [1.0, 2.0, 3.0]}))
    with pytest.raises(FrameRejected):
        w.append(pd.DataFrame({"t_ns": np.arange(3, dtype=np.int64), "x": [1, 2, 3]}))      # int, not float


def test_clock_fit_reads_only_the_stamp_columns(streams, tmp_path, monkeypatch):
    """The whole-stream reads are the stamp columns; every value column is read by batch or by row group."""
    folder = _write_streams(streams, tmp_path / "streams", None)
    asked = []
    real = pd.read_parquet
    monkeypatch.setattr(prepare.pd, "read_parquet", lambda path, **kw: asked.append(kw.get("columns")) or real(path, **kw))
    prepare_files(folder, PARAMS, "synth", tmp_path / "out")
    assert len(asked) == len(streams)
    assert all(cols is not None and set(cols) <= {"session", "motor", "t_ns", "t_sensor_ns"} for cols in asked)


def test_a_rejected_batch_writes_nothing(streams, tmp_path, monkeypatch):
    folder = _write_streams(streams, tmp_path / "streams", None)
    monkeypatch.setattr(prepare, "TICK_BATCH_ROWS", 500)
    calls = []

    def check(frame):
        calls.append(len(frame))
        if len(calls) == 2:
            raise FrameRejected("bad batch")
    with pytest.raises(FrameRejected):
        prepare_files(folder, PARAMS, "synth", tmp_path / "out", check=check)
    assert not [p for p in (tmp_path / "out").rglob("*") if p.is_file()]


def test_missing_column_and_empty_campaign_as_whole_path(streams, tmp_path):
    folder = _write_streams({"baro": streams["baro"].drop(columns="session")}, tmp_path / "bad", None)
    with pytest.raises(PrepareError) as streamed:
        prepare_files(folder, PARAMS, "synth", tmp_path / "o1")
    with pytest.raises(PrepareError) as whole:
        load_streams(folder)
    assert str(streamed.value) == str(whole.value)
    empty = tmp_path / "c" / "streams"        # ingest ran and read no stream: 0 ticks flow on
    empty.mkdir(parents=True)
    (tmp_path / "c" / "ingest").mkdir()
    (tmp_path / "c" / "ingest" / "report.json").write_text("{}")
    _whole(empty, tmp_path / "whole")
    prepare_files(empty, PARAMS, "synth", tmp_path / "streamed")
    _compare(tmp_path / "whole", tmp_path / "streamed", parquet_bytes=True)


def test_stage_schema_failure_falls_back_to_the_whole_frame_report(streams, tmp_path, monkeypatch, capsys):
    """A pitch of -40° passes the value filter ([-45, 60]) and fails the aligned frame's schema ([-30, 60]): the
    streamed stage stops at that batch, the whole-frame path reports it, and no output file is written."""
    import yaml

    from pipeline.stages import prepare as stage

    one = streams["baro"][streams["baro"]["session"] == "flight_001"]
    pitch = pd.DataFrame({"t_ns": one["t_ns"].to_numpy(), "t_sensor_ns": one["t_sensor_ns"].to_numpy(),
                          "session": "flight_001", "motor": 0, "pitch_deg": -40.0})
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(PARAMS))
    _write_streams({**streams, "pitch": pitch}, tmp_path / "data" / "interim" / "synth" / "streams", None)
    monkeypatch.setenv("HAARN_ROOT", str(tmp_path))
    called = []
    real = stage.prepare_campaign
    monkeypatch.setattr(stage, "prepare_campaign", lambda *a, **k: called.append(1) or real(*a, **k))
    assert stage.main(["--campaign", "synth"]) != 0
    err = capsys.readouterr().err
    assert called and "fails its schema, nothing written" in err and "pitch_deg" in err
    out = tmp_path / "data" / "interim" / "synth"
    assert not [p for p in out.rglob("*") if p.is_file() and "streams" not in p.relative_to(out).parts]
