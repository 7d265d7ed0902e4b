"""ingest's per-stream concat: the files in session order when that is already the stable (session, t_ns) sort,
else the sort itself; the result equals the stable sort in every case."""
import numpy as np
import pandas as pd
import pytest

from pipeline.prep.ingest import _concat_sorted


def _file(session, t, value=0.0):
    return pd.DataFrame({"session": session, "t_ns": np.asarray(t, np.int64), "v": value + np.arange(len(t))})


def _stable(frames):
    return pd.concat(frames, ignore_index=True).sort_values(["session", "t_ns"], kind="stable").reset_index(drop=True)


@pytest.mark.parametrize("frames", [
    [_file("flight_002", [5, 6, 6, 9]), _file("flight_000", [1, 2]), _file("flight_010", [0, 3])],  # one session per file
    [_file("flight_001", [5, 6]), _file("flight_001", [1, 2], 10.0), _file("flight_000", [3])],      # a session in two files
    [_file("flight_001", [5, 4, 6]), _file("flight_000", [1, 2])],                                    # a backwards step
    [pd.concat([_file("a", [1, 2]), _file("b", [0])], ignore_index=True), _file("c", [1])],           # two sessions in a file
    [_file("flight_000", []), _file("flight_001", [1, 2])],                                           # an empty file
])
def test_concat_sorted_equals_the_stable_sort(frames):
    pd.testing.assert_frame_equal(_concat_sorted(frames), _stable(frames), check_exact=True)
