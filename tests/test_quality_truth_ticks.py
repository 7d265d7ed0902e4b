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
    truth = pd.concat([truth, truth.iloc[:7]], ignore_index=True)          # duplicated stamps: stable order counts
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
