"""``bench/profile_stage.py compare``: call counts and their ratio per function of two profiles (the tool behind
docs/scaling.md's seventh-session section). Counts only: times are never asserted in tests."""
from __future__ import annotations

import cProfile

from bench.profile_stage import compare


def _leaf(x: int) -> int:
    return x * x


def _per_item(n: int) -> int:
    return sum(_leaf(i) for i in range(n))


def _dump(path, n: int) -> None:
    prof = cProfile.Profile()
    prof.enable()
    for _ in range(3):
        _per_item(n)
    prof.disable()
    prof.dump_stats(str(path))


def test_compare_reports_call_counts_and_their_ratio(tmp_path):
    _dump(tmp_path / "small.prof", 20_000)
    _dump(tmp_path / "large.prof", 80_000)
    rows = {r["function"].split(" ")[-1]: r for r in compare(tmp_path / "small.prof", tmp_path / "large.prof", min_s=0.0)}
    assert rows["_leaf"]["calls"] == [60_000, 240_000] and rows["_leaf"]["calls_ratio"] == 4.0
    assert rows["_per_item"]["calls"] == [3, 3] and rows["_per_item"]["calls_ratio"] == 1.0
    assert rows["_leaf"]["cum_s"][1] > 0 and len(rows["_leaf"]["cum_s"]) == 2


def test_a_function_missing_from_the_small_profile_has_no_ratio(tmp_path):
    prof = cProfile.Profile()
    prof.enable()
    _leaf(3)
    prof.disable()
    prof.dump_stats(str(tmp_path / "small.prof"))
    _dump(tmp_path / "large.prof", 1_000)
    rows = {r["function"].split(" ")[-1]: r for r in compare(tmp_path / "small.prof", tmp_path / "large.prof", min_s=0.0)}
    assert rows["_per_item"]["calls"] == [0, 3] and rows["_per_item"]["calls_ratio"] is None
