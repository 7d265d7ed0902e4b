"""Issue 15 item 6: the quality report streams ``aligned_stamps.parquet`` (one stream, one batch at a time) and
reads 3 of the truth's columns; its alignment errors equal the whole-frame computation's, value for value."""
import json

import numpy as np
import pandas as pd
import pytest

from pipeline import truth
from pipeline.config import Paths
from pipeline.reports.quality import alignment_errors_ms, iter_stamp_streams, load_aligned_stamps

T0 = 1_760_000_000_000_000_000          # ns since the epoch: beyond float64's exact integers (2^53)
CLOCKS = {"s0": {"baro": {"offset_ns": 3_000_000, "drift_ppm": 12.5, "t_ref_ns": T0},
                 "esc": {"offset_ns": -7_000_000, "drift_ppm": -40.0, "t_ref_ns": T0 + 5},
                 "gps": {"offset_ns": 90_000_000, "drift_ppm": 150.0, "t_ref_ns": T0 - 10**12}},
          "s1": {"baro": {"offset_ns": 11_000, "drift_ppm": 0.0, "t_ref_ns": T0},
                 "esc": {"offset_ns": 250_000, "drift_ppm": 3.0, "t_ref_ns": T0}}}   # s1 has no gps clock
META = {"sessions": {s: {"clocks": c} for s, c in CLOCKS.items()}}


def _stamps(rng) -> pd.DataFrame:
    rows = []
    for stream, n in (("baro", 23), ("esc", 41), ("gps", 9), ("imu", 6)):   # imu: no clock anywhere
        for sess in ("s0", "s1"):
            t_true = T0 + np.sort(rng.integers(0, 60_000_000_000, n))
            pub = t_true + rng.integers(-5_000_000, 5_000_000, n)
            rows.append(pd.DataFrame({"stream": stream, "session": sess, "t_sensor_ns": pub,
                                      "t_ns": t_true + rng.integers(-2_000_000, 2_000_000, n)}))
    return pd.concat(rows, ignore_index=True)


def _faulted(st: pd.DataFrame, rng) -> pd.DataFrame:
    """True instants of s1/esc's messages, all but three of them, one duplicated (the first counts)."""
    part = st[(st["stream"] == "esc") & (st["session"] == "s1")].iloc[3:]
    f = pd.DataFrame({"session": "s1", "stream": "esc", "publish_ns": part["t_sensor_ns"].to_numpy(),
                      "t_true_ns": part["t_sensor_ns"].to_numpy() - rng.integers(0, 9_000_000, len(part))})
    return pd.concat([f, f.iloc[[0]].assign(t_true_ns=0)], ignore_index=True)


def _reference(st: pd.DataFrame, faulted: pd.DataFrame) -> dict:
    """Message by message, in Python integers: the whole-frame definition of the module docstring."""
    table = {}
    for r in faulted.itertuples():
        table.setdefault((r.session, r.stream, int(r.publish_ns)), int(r.t_true_ns))
    errs: dict[str, list[float]] = {}
    for r in st.itertuples():
        clock = CLOCKS.get(r.session, {}).get(r.stream)
        if clock is None:
            continue
        pub = int(r.t_sensor_ns)
        if (r.session, r.stream) == ("s1", "esc"):
            if (r.session, r.stream, pub) not in table:
                continue
            t_true = table[(r.session, r.stream, pub)]
        else:
            d = clock["drift_ppm"] * 1e-6
            t_true = clock["t_ref_ns"] + int(np.rint(float(pub - clock["t_ref_ns"] - clock["offset_ns"]) / (1.0 + d)))
        errs.setdefault(r.stream, []).append(abs((int(r.t_ns) - t_true) / 1e6))
    return {s: {"p50_ms": float(np.percentile(e, 50)), "p99_ms": float(np.percentile(e, 99)),
                "max_ms": float(max(e)), "n": len(e)} for s, e in sorted(errs.items())}


@pytest.mark.parametrize("shuffle", [False, True])
def test_streamed_errors_equal_whole_frame(tmp_path, shuffle):
    rng = np.random.default_rng(7)
    st = _stamps(rng)
    faulted = _faulted(st, rng)
    if shuffle:      # streams interleaved over the row groups: each stream is still gathered from all of them
        st = st.sample(frac=1.0, random_state=1).reset_index(drop=True)
    path = tmp_path / "aligned_stamps.parquet"
    st.to_parquet(path, index=False, row_group_size=11)
    expected = _reference(st, faulted)
    assert set(expected) == {"baro", "esc", "gps"} and expected["esc"]["n"] == 2 * 41 - 3
    assert expected["gps"]["n"] == 9                     # s1 has no gps clock: only s0's messages
    whole = alignment_errors_ms(load_aligned_stamps(path), META, faulted)
    assert whole == expected
    for batch_rows in (1, 4, 1 << 16):
        streamed = alignment_errors_ms(iter_stamp_streams(path, batch_rows), META, faulted)
        assert streamed == whole, batch_rows
        assert json.dumps(streamed, sort_keys=True) == json.dumps(whole, sort_keys=True)


def test_stream_chunks_hold_each_stream_once_in_order(tmp_path):
    st = _stamps(np.random.default_rng(2)).sample(frac=1.0, random_state=3).reset_index(drop=True)
    path = tmp_path / "s.parquet"
    st.to_parquet(path, index=False, row_group_size=10)
    seen = []
    for name, rows, chunks in iter_stamp_streams(path, batch_rows=3):
        got = pd.concat(list(chunks), ignore_index=True)
        assert list(got.columns) == ["session", "t_sensor_ns", "t_ns"] and len(got) == rows
        want = st[st["stream"] == name][["session", "t_sensor_ns", "t_ns"]].reset_index(drop=True)
        pd.testing.assert_frame_equal(got, want)
        seen.append(name)
    assert seen == sorted(st["stream"].unique())


def test_streamed_read_names_missing_columns(tmp_path):
    bad = tmp_path / "bad.parquet"
    pd.DataFrame({"stream": ["baro"], "t_ns": [1]}).to_parquet(bad)
    with pytest.raises(ValueError, match=r"bad\.parquet: column\(s\) \['session', 't_sensor_ns'\] missing"):
        next(iter_stamp_streams(bad))


def test_truth_columns_read_only_what_is_asked(tmp_path):
    folder = Paths(tmp_path).truth("c")
    frame = pd.DataFrame({"t_ns": np.arange(5, dtype=np.int64), "session": ["a"] * 5,
                          "alt_m": np.linspace(0, 1, 5), "thrust_n": np.ones(5)})
    truth.write_truth(folder, {"sessions": {}}, frame)
    _, full = truth.load_truth("c", tmp_path)
    _, some = truth.load_truth("c", tmp_path, columns=["alt_m", "not_there"])
    assert list(some.columns) == ["t_ns", "session", "alt_m"]
    pd.testing.assert_frame_equal(some, full[["t_ns", "session", "alt_m"]])
