"""``reports.quality.truth_altitude_at_ticks`` finds each session's truth rows once instead of one boolean mask
per session (issue 15, item 5: ~0.5 CPU s of a 90-session chamber campaign's fuse stage); the result is the
same array as the mask per session gave, also with sessions interleaved and out of time order in the truth,
a session with one truth row, one without truth, and integer session names."""
from __future__ import annotations

import numpy as np
import pandas as pd

from pipeline.reports.quality import truth_altitude_at_ticks


def _reference(fused: pd.DataFrame, truth: pd.DataFrame) -> np.ndarray:
    out = np.full(len(fused), np.nan)
    if "alt_m" not in truth.columns:
        return out
    truth_sessions = truth["session"].astype(str).to_numpy()
    for sess, ix in fused.groupby("session", sort=True).indices.items():
        tr = truth[truth_sessions == str(sess)].sort_values("t_ns", kind="stable")
        if len(tr) < 2:
            continue
        t = fused["t_ns"].to_numpy(np.int64)[ix]
        tt = tr["t_ns"].to_numpy(np.int64)
        v = np.interp((t - tt[0]).astype(float), (tt - tt[0]).astype(float), tr["alt_m"].to_numpy(float))
        v[(t < tt[0]) | (t > tt[-1])] = np.nan
        out[ix] = v
    return out


def _frames(seed: int, session_type=str):
    rng = np.random.default_rng(seed)
    names = [session_type(i) if session_type is int else f"s{i:02d}" for i in range(12)]
    rows = []
    for k, s in enumerate(names[:10]):                        # names[10]: fused only; names[11]: one truth row
        n = 50 + 10 * k
        t = np.sort(rng.integers(0, 10**10, n))
        rows.append(pd.DataFrame({"session": s, "t_ns": t, "alt_m": rng.normal(1000.0, 50.0, n)}))
    rows.append(pd.DataFrame({"session": names[11], "t_ns": [5], "alt_m": [3.0]}))
    truth = pd.concat(rows, ignore_index=True).sample(frac=1.0, random_state=seed).reset_index(drop=True)
    # duplicated stamps with other altitudes: which of two tied rows comes first changes the interpolation, so the
    # stable order (file order among ties) counts
    truth = pd.concat([truth, truth.iloc[:7].assign(alt_m=lambda d: d["alt_m"] + 500.0)], ignore_index=True)
    fused = pd.DataFrame({"session": rng.choice(names, 3000),
                          "t_ns": rng.integers(-10**8, 11 * 10**9, 3000)})
    return fused, truth


def test_truth_altitude_at_ticks_equals_the_mask_per_session():
    for seed in range(4):
        for kind in (str, int):
            fused, truth = _frames(seed, kind)
            got = truth_altitude_at_ticks(fused, truth)
            ref = _reference(fused, truth)
            assert np.isfinite(ref).sum() > 1000
            assert np.array_equal(got, ref, equal_nan=True)


def test_no_truth_column_and_empty_truth():
    fused, truth = _frames(0)
    assert np.isnan(truth_altitude_at_ticks(fused, truth.drop(columns="alt_m"))).all()
    assert np.isnan(truth_altitude_at_ticks(fused, truth.iloc[:0])).all()


def test_arrow_backed_sessions_give_the_same_array():
    """The fused frame read from Parquet has an arrow-backed ``session`` column (the reason the columns are taken
    as arrays once: ``iloc`` per session went through its chunks, O(sessions x rows))."""
    fused, truth = _frames(2)
    ref = _reference(fused, truth)
    fused = fused.astype({"session": "string[pyarrow]"})
    truth = truth.astype({"session": "string[pyarrow]"})
    assert np.array_equal(truth_altitude_at_ticks(fused, truth), ref, equal_nan=True)


def _baro_reference(fused: pd.DataFrame, bias_init_s: float) -> np.ndarray:
    """``baro_alone_m`` as it was written before issue 15 (``fused.iloc[ix]`` per session)."""
    from pipeline.prep.fusion import initial_bias_m
    from pipeline.prep.timebase import NS_PER_S

    out = np.full(len(fused), np.nan)
    for _, ix in fused.groupby("session", sort=True).indices.items():
        sub = fused.iloc[ix]
        t_s = (sub["t_ns"].to_numpy(np.int64) - int(sub["t_ns"].iloc[0])) / NS_PER_S
        b, _ = initial_bias_m(t_s, sub["alt_baro_m"].to_numpy(float), sub["gps_alt_m"].to_numpy(float),
                              sub["gps_ok"].to_numpy(bool), bias_init_s)
        out[ix] = sub["alt_baro_m"].to_numpy(float) - b
    return out


def test_baro_alone_equals_the_frame_per_session():
    from pipeline.reports.quality import baro_alone_m

    rng = np.random.default_rng(7)
    n = 4000
    sess = rng.choice([f"s{i}" for i in range(9)], n)
    t = np.zeros(n, np.int64)
    for s in np.unique(sess):                         # each session's ticks in time order, 50 ms apart
        m = sess == s
        t[m] = 10**9 * int(s[1:]) + 50_000_000 * np.arange(m.sum())
    gps_ok = rng.random(n) > 0.2
    gps_ok[sess == "s3"] = False                      # a session without a GPS fix: no initial bias from it
    fused = pd.DataFrame({"session": pd.array(sess, dtype="string[pyarrow]"), "t_ns": t,
                          "alt_baro_m": rng.normal(4000.0, 3.0, n), "gps_alt_m": rng.normal(4010.0, 2.0, n),
                          "gps_ok": gps_ok})
    got, ref = baro_alone_m(fused, 5.0), _baro_reference(fused, 5.0)
    assert np.isfinite(ref).sum() > 3000
    assert np.array_equal(got, ref, equal_nan=True)
