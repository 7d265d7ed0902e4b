"""``prepare.aligned_duplicates``: the duplicate-aligned-instant mask of a stream in linear time where the aligned
order holds (each channel's rows together, time ascending inside it), and the same mask as pandas'
``DataFrame.duplicated`` on any frame (the fallback)."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from pipeline.prep import prepare
from pipeline.prep.prepare import aligned_duplicates


def _frame(rng, n_sess=4, motors=4, n=400, session_dtype="str", dup_frac=0.1):
    parts = []
    for s in range(n_sess):
        for m in range(motors):
            t = np.sort(rng.integers(0, n * 3, n)).astype(np.int64)     # ties: duplicates inside a channel
            k = max(1, int(dup_frac * n))
            t[rng.integers(1, n, k)] = t[rng.integers(0, n - 1, k)]
            t = np.sort(t)
            parts.append(pd.DataFrame({"session": f"flight_{s:03d}", "motor": np.full(n, m, np.int64), "t_ns": t,
                                       "x": rng.normal(size=n)}))
    df = pd.concat(parts, ignore_index=True)
    if session_dtype == "category":
        df["session"] = df["session"].astype("category")
    df["motor"] = df["motor"].astype(np.int8)
    return df


def _reference(df):
    keys = ["session", *(["motor"] if "motor" in df.columns else []), "t_ns"]
    return df.duplicated(keys, keep="first").to_numpy()


@pytest.mark.parametrize("session_dtype", ["str", "category"])
@pytest.mark.parametrize("motors", [1, 4])
def test_linear_path_equals_duplicated_and_is_taken(monkeypatch, session_dtype, motors):
    rng = np.random.default_rng(7 + motors)
    df = _frame(rng, motors=motors, session_dtype=session_dtype)
    if motors == 1:
        df = df.drop(columns="motor")
    want = _reference(df)
    assert want.sum() > 10                     # the frame has duplicates to find
    # the aligned order holds: the linear path must answer without pandas' hash-based duplicated
    monkeypatch.setattr(pd.DataFrame, "duplicated", lambda *a, **k: (_ for _ in ()).throw(AssertionError("hash path")))
    got = aligned_duplicates(df)
    assert got.dtype == bool and np.array_equal(got, want)


@pytest.mark.parametrize("case", ["shuffled", "channel_back", "time_back", "nullable_motor", "nan_session"])
def test_other_orders_fall_back_to_the_same_mask(case):
    rng = np.random.default_rng(3)
    df = _frame(rng)
    if case == "shuffled":
        df = df.sample(frac=1.0, random_state=1).reset_index(drop=True)
    elif case == "channel_back":          # a channel's rows come back after another channel's
        df = pd.concat([df, df.iloc[:50]], ignore_index=True)
    elif case == "time_back":             # one backwards step inside a channel
        df.loc[10, "t_ns"] = df.loc[9, "t_ns"] - 5
    elif case == "nullable_motor":
        df["motor"] = df["motor"].astype("Int64")
    elif case == "nan_session":
        df["session"] = df["session"].astype(object)
        df.loc[df.index[:30], "session"] = None
    assert np.array_equal(aligned_duplicates(df), _reference(df))


def test_short_and_single_row_frames():
    for n in (0, 1, 2):
        df = pd.DataFrame({"session": ["a"] * n, "t_ns": np.zeros(n, np.int64)})
        assert np.array_equal(aligned_duplicates(df), _reference(df))


def test_align_filtered_uses_it(monkeypatch):
    """The stage's dedupe after the clock fit goes through ``aligned_duplicates`` (the ledger counts its rows)."""
    calls = []
    real = prepare.aligned_duplicates
    monkeypatch.setattr(prepare, "aligned_duplicates", lambda df: calls.append(len(df)) or real(df))
    monkeypatch.setattr(prepare, "align_stream", lambda df, name, ap: (df, {"stream": name}))
    from pipeline.ledger import Ledger
    df = _frame(np.random.default_rng(1), n_sess=2, motors=2, n=50)
    led = Ledger("c", "prepare:esc").start(len(df))
    out, _ = prepare._align_filtered(df, "esc", None, led)
    assert calls == [len(df)]
    assert len(out) == len(df) - int(_reference(df).sum())
    assert led.removed["duplicate_aligned_timestamp"] == int(_reference(df).sum())
