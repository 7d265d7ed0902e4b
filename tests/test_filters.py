"""Filters count every row they remove; rows in = rows out + removed (many random cases)."""
import numpy as np
import pandas as pd

from pipeline.prep.filters import FilterParams, gps_gate, monotone_mask, soc_filter, timestamp_filter, value_filter
from pipeline.ledger import Ledger


def test_monotone_mask_removes_fewest():
    t = np.array([0, 1, 2, 100, 3, 4, 5, 2, 6])
    keep = monotone_mask(t)
    assert list(t[keep]) == [0, 1, 2, 3, 4, 5, 6]


def test_timestamp_and_value_filters_balance_on_random_frames():
    rng = np.random.default_rng(0)
    p = FilterParams()
    for case in range(40):
        n = int(rng.integers(1, 300))
        t = np.sort(rng.integers(0, 10**9, n))
        df = pd.DataFrame({"t_ns": t, "t_sensor_ns": t + 5, "session": rng.choice(["a", "b"], n),
                           "pressure_pa": rng.uniform(1e4, 1.2e5, n), "temp_c": rng.normal(10, 50, n)})
        df.loc[rng.random(n) < 0.05, "pressure_pa"] = np.nan
        df.loc[rng.random(n) < 0.05, ["pressure_pa", "temp_c"]] = np.nan
        swap = rng.random(n) < 0.05
        df.loc[swap, "t_ns"] = rng.integers(0, 10**9, swap.sum())
        df = pd.concat([df, df.sample(int(rng.integers(0, 5)), random_state=case)], ignore_index=True)
        led = Ledger("c", "prepare:baro").start(len(df))
        out = value_filter(timestamp_filter(df, "baro", led), "baro", p, led)
        led.finish(len(out))
        assert led.rows_in == len(df) == len(out) + led.removed_total
        for _, g in out.groupby("session"):
            assert (np.diff(g["t_ns"].to_numpy()) >= 0).all()
            assert not g["t_sensor_ns"].duplicated().any()


def test_soc_window_and_gps_gate():
    f = pd.DataFrame({"soc_pct": [60, 65, 70, 75.0, 75.1, np.nan], "gps_alt_m": [1, 1, np.nan, 1, 1, 1.0],
                      "hdop": [1.0, 2.0, 1.0, 1.9, 0.8, 1.0], "fix": [3, 3, 3, 2, 3, 3]})
    led = Ledger("c", "prepare").start(len(f))
    gated, counts = gps_gate(f, FilterParams())
    assert list(gated["gps_ok"]) == [True, False, False, False, True, True]
    assert counts["hdop_rejected"] == 1 and counts["fix_rejected"] == 1 and counts["no_gps_value"] == 1
    out = soc_filter(gated, FilterParams(), led)
    led.finish(len(out))
    assert led.removed["soc_out_of_range"] == 2 and len(out) == 4      # NaN SOC kept (marked by its gap)
    led2 = Ledger("c", "prepare").start(3)
    soc_filter(pd.DataFrame({"x": [1, 2, 3]}), FilterParams(), led2, battery_present=False)
    assert "not applicable" in led2.notes[0]


# ---- exact behaviour (each claim below is one a mutant of pipeline/prep/filters.py broke while the suite passed)
import pytest

from pipeline.prep.filters import (DEFAULT_RANGES, FilterError, mark_soc_window, soc_outside_window)


def test_params_defaults_and_unknown_keys():
    p = FilterParams.from_dict(None)
    assert (p.soc_center_pct, p.soc_halfwidth_pct, p.hdop_max, p.gps_min_fix, p.ranges) == (70.0, 5.0, 2.0, 3, {})
    assert FilterParams.from_dict({"hdop_max": 1.5}).hdop_max == 1.5
    with pytest.raises(FilterError, match=r"params.yaml filters: unknown key 'hdop' \(did you mean 'hdop_max'\?\)"):
        FilterParams.from_dict({"hdop": 1.0})


def test_range_for_lookup_order_and_validation():
    p = FilterParams()
    assert p.range_for("baro", "pressure_pa") == (20_000.0, 110_000.0)
    assert p.range_for("ambient", "temp_c") == (-60.0, 70.0)        # stream-qualified entry wins
    assert p.range_for("baro", "temp_c") == (-60.0, 150.0)
    assert p.range_for("baro", "no_such_column") is None
    q = FilterParams(ranges={"temp_c": [-10, 40], "esc.esc_input_current_a": [0, 90]})
    assert q.range_for("baro", "temp_c") == (-10.0, 40.0) and q.range_for("ambient", "temp_c") == (-60.0, 70.0)
    assert q.range_for("esc", "esc_input_current_a") == (0.0, 90.0) \
        and q.range_for("battery", "battery_current_a") == (-100.0, 500.0)
    assert type(q.range_for("baro", "temp_c")[0]) is float
    for old in ("current_a", "esc.current_a"):   # the retired name: refused with the new ones, never ignored
        with pytest.raises(FilterError, match=rf"params.yaml filters.ranges.{old}: 'current_a' was renamed; use "
                                              r"'esc_input_current_a' \(ESC, stand\) or 'battery_current_a'"):
            FilterParams.from_dict({"ranges": {old: [0, 90]}})
    assert FilterParams(ranges={"x": [1, 1]}).range_for("s", "x") == (1.0, 1.0)       # lo == hi is allowed
    with pytest.raises(FilterError, match=r"filters.ranges: s.x must be \[lo, hi\], got \[2, 1\]"):
        FilterParams(ranges={"x": [2, 1]}).range_for("s", "x")
    with pytest.raises(FilterError, match="must be"):
        FilterParams(ranges={"x": [1, 2, 3]}).range_for("s", "x")
    assert FilterParams(ranges=None).range_for("baro", "hdop") == (0.0, 100.0)
    assert DEFAULT_RANGES["soc_pct"] == [0.0, 100.0]


def test_monotone_mask_edge_cases():
    assert monotone_mask(np.zeros(0, np.int64)).tolist() == []
    assert monotone_mask(np.array([5])).tolist() == [True]
    assert monotone_mask(np.array([1, 1, 2, 2])).tolist() == [True] * 4      # equal stamps are not backwards
    assert monotone_mask([3.0, 1.0, 2.0]).tolist() == [False, True, True]
    assert monotone_mask(np.array([1, 5, 2, 3, 4])).tolist() == [True, False, True, True, True]
    assert monotone_mask(np.array([1, 3, 3, 2, 3])).tolist() == [True, True, True, False, True]
    assert monotone_mask(np.array([9, 1, 2])).tolist() == [False, True, True]
    assert monotone_mask(np.array([1, 2, 0])).tolist() == [True, True, False]
    assert monotone_mask(np.array([10**15, 10**15 - 1])).sum() == 1


def test_timestamp_filter_exact_counts_per_channel():
    df = pd.DataFrame({
        "t_ns": [10, 20, 20, 30, 15, 40, np.nan, 10, 20, 10],
        "t_sensor_ns": [1, 2, 2, 3, 4, 5, 6, 1, 2, 1],
        "session": ["a"] * 7 + ["b", "b", "a"], "motor": [0] * 7 + [0, 0, 1], "v": np.arange(10.0)})
    led = Ledger("c", "prepare:esc").start(len(df))
    out = timestamp_filter(df, "esc", led)
    # a: row 2 repeats row 1's sensor stamp; row 4 goes back (15 after 30); row 6 has no stamp.
    # b and a/motor 1 are their own channels: the same stamps there are not duplicates.
    assert led.removed == {"missing_timestamp": 1, "duplicate_timestamp": 1, "backwards_timestamp": 1}
    assert out["v"].tolist() == [0.0, 1.0, 3.0, 5.0, 7.0, 8.0, 9.0]
    assert out["t_ns"].dtype == np.int64 and out.index.tolist() == list(range(7))
    led.finish(len(out))


def test_timestamp_filter_without_sensor_clock_uses_t_ns():
    df = pd.DataFrame({"t_ns": [1, 2, 2, 3], "t_sensor_ns": [1, 2, 2, 3], "session": "s", "v": [1.0, 2, 3, 4]})
    led = Ledger("c", "x").start(4)
    out = timestamp_filter(df, "stand", led)
    assert led.removed["duplicate_timestamp"] == 1 and out["v"].tolist() == [1.0, 2.0, 4.0]
    # a sensor clock that differs from t_ns: duplicates are judged on it (two sends, one sample)
    df2 = pd.DataFrame({"t_ns": [1, 2, 3], "t_sensor_ns": [7, 7, 8], "session": "s", "v": [1.0, 2, 3]})
    led2 = Ledger("c", "x").start(3)
    assert timestamp_filter(df2, "baro", led2)["v"].tolist() == [1.0, 3.0]
    assert led2.removed["duplicate_timestamp"] == 1
    # no sensor column and no session column: one channel
    df3 = pd.DataFrame({"t_ns": [5, 5, 4, 6], "v": [1.0, 2, 3, 4]})
    led3 = Ledger("c", "x").start(4)
    assert timestamp_filter(df3, "x", led3)["v"].tolist() == [3.0, 4.0]     # a tie: the later run is kept
    assert led3.removed == {"missing_timestamp": 0, "duplicate_timestamp": 1, "backwards_timestamp": 1}
    # an all-NaN sensor column is no sensor clock
    df4 = pd.DataFrame({"t_ns": [1, 1, 2], "t_sensor_ns": [np.nan] * 3, "session": "s", "v": [1.0, 2, 3]})
    led4 = Ledger("c", "x").start(3)
    assert timestamp_filter(df4, "x", led4)["v"].tolist() == [1.0, 3.0]
    empty = pd.DataFrame({"t_ns": pd.Series([], dtype="int64"), "session": pd.Series([], dtype=str)})
    led5 = Ledger("c", "x").start(0)
    assert len(timestamp_filter(empty, "x", led5)) == 0 and led5.removed_total == 0


def test_value_filter_exact_reasons_and_boundaries():
    df = pd.DataFrame({"t_ns": np.arange(7), "session": "s", "motor": 0, "clock_outlier": False,
                       "pressure_pa": [20_000.0, 110_000.0, 19_999.0, np.nan, 50_000.0, np.nan, 60_000.0],
                       "temp_c": [0.0, 0.0, 0.0, 151.0, np.nan, np.nan, "x"]})
    led = Ledger("c", "prepare:baro").start(len(df))
    out = value_filter(df, "baro", FilterParams(), led)
    assert led.removed == {"nan_values": 1, "out_of_range:pressure_pa": 1, "out_of_range:temp_c": 1}
    assert out["t_ns"].tolist() == [0, 1, 4, 6] and out.index.tolist() == [0, 1, 2, 3]
    # a column without a range is kept as it is; a stream-qualified range applies to its stream only
    df2 = pd.DataFrame({"t_ns": [0, 1], "session": "s", "temp_c": [65.0, 75.0], "weird": [1e12, 2.0]})
    led2 = Ledger("c", "x").start(2)
    assert value_filter(df2, "ambient", FilterParams(), led2)["temp_c"].tolist() == [65.0]
    assert led2.removed == {"nan_values": 0, "out_of_range:temp_c": 1}
    led3 = Ledger("c", "x").start(2)
    assert len(value_filter(df2, "baro", FilterParams(), led3)) == 2
    # nothing but keys: nothing to check, nothing removed
    keys = pd.DataFrame({"t_ns": [1, 2], "session": "s", "t_sensor_ns": [1, 2], "t_log_ns": [1, 2]})
    led4 = Ledger("c", "x").start(2)
    assert len(value_filter(keys, "x", FilterParams(), led4)) == 2 and led4.removed == {"nan_values": 0}


def test_gps_gate_exact_counts_and_boundaries():
    f = pd.DataFrame({"gps_alt_m": [1.0, 1.0, 1.0, 1.0, np.nan, 1.0, 1.0],
                      "fix": [3, 2, 3, np.nan, 3, 3, 8], "hdop": [1.99, 1.0, 2.0, 1.0, 1.0, np.nan, 0.0]})
    out, c = gps_gate(f, FilterParams())
    assert out["gps_ok"].tolist() == [True, False, False, False, False, False, True]
    assert out["gps_ok"].dtype == bool
    assert c == {"applicable": True, "gps_ok": 2, "no_gps_value": 1, "fix_rejected": 2, "hdop_rejected": 2}
    assert "gps_ok" not in f.columns                                    # the input is not modified
    _, c2 = gps_gate(f, FilterParams(gps_min_fix=2, hdop_max=2.5))
    assert c2["gps_ok"] == 4 and c2["fix_rejected"] == 1 and c2["hdop_rejected"] == 1
    no_fix = f.drop(columns=["fix"])
    assert gps_gate(no_fix, FilterParams())[1]["fix_rejected"] == 6
    no_hdop = f.drop(columns=["hdop"])
    assert gps_gate(no_hdop, FilterParams())[1]["hdop_rejected"] == 4
    for frame in (pd.DataFrame({"x": [1.0, 2.0]}), pd.DataFrame({"gps_alt_m": [np.nan, np.nan]})):
        out, c = gps_gate(frame, FilterParams())
        assert out["gps_ok"].tolist() == [False, False] and out["gps_ok"].dtype == bool
        assert c == {"applicable": False, "gps_ok": 0, "no_gps_value": 2, "fix_rejected": 0, "hdop_rejected": 0}


def test_soc_window_boundaries_and_marking():
    f = pd.DataFrame({"soc_pct": [64.99, 65.0, 70.0, 75.0, 75.01, np.nan]})
    assert soc_outside_window(f, FilterParams()).tolist() == [True, False, False, False, True, False]
    assert soc_outside_window(f, FilterParams(soc_center_pct=60.0, soc_halfwidth_pct=10.0)).tolist() == \
        [False, False, False, True, True, False]
    assert soc_outside_window(pd.DataFrame({"x": [1, 2]}), FilterParams()).tolist() == [False, False]
    marked = mark_soc_window(f, FilterParams())
    assert marked["soc_ok"].tolist() == [False, True, True, True, False, True] and "soc_ok" not in f.columns
    assert marked["soc_pct"].equals(f["soc_pct"])


def test_soc_filter_removes_exactly_and_resets_index():
    f = pd.DataFrame({"soc_pct": [80.0, 72.0, 60.0, 70.0], "v": [1, 2, 3, 4]}, index=[10, 11, 12, 13])
    led = Ledger("c", "fuse").start(4)
    out = soc_filter(f, FilterParams(), led)
    assert out["v"].tolist() == [2, 4] and out.index.tolist() == [0, 1]
    assert led.removed == {"soc_out_of_range": 2} and led.notes == []
    for frame, present in ((pd.DataFrame({"x": [1, 2]}), True), (pd.DataFrame({"soc_pct": [np.nan, np.nan]}), True),
                           (f, False)):
        led = Ledger("c", "fuse").start(len(frame))
        got = soc_filter(frame, FilterParams(), led, battery_present=present)
        assert got is frame and led.removed == {"soc_out_of_range": 0}
        assert led.notes == ["soc filter: not applicable (no battery stream)"]


def test_filters_keep_columns_and_a_session_that_is_nan():
    df = pd.DataFrame({"t_ns": [3, 1, 2, 2, 5], "session": ["a", np.nan, np.nan, np.nan, "a"],
                       "v": [1.0, 2.0, 3.0, 4.0, 5.0]}, index=[7, 8, 9, 10, 11])
    led = Ledger("c", "x").start(5)
    out = timestamp_filter(df, "x", led)
    assert list(out.columns) == ["t_ns", "session", "v"] and out.index.tolist() == [0, 1, 2, 3]
    assert out["v"].tolist() == [1.0, 2.0, 3.0, 5.0] and led.removed["duplicate_timestamp"] == 1   # NaN session: a channel
    led2 = Ledger("c", "x").start(4)
    vf = value_filter(out.assign(pressure_pa=[1e3, 6e4, 6e4, 6e4]), "baro", FilterParams(), led2)
    assert list(vf.columns) == ["t_ns", "session", "v", "pressure_pa"] and vf.index.tolist() == [0, 1, 2]
    f = pd.DataFrame({"soc_pct": [80.0, 70.0]}, index=[5, 6])
    assert list(soc_filter(f, FilterParams(), Ledger("c", "x").start(2)).columns) == ["soc_pct"]
    missing = pd.DataFrame({"t_ns": [1.0, np.nan, 2.0], "session": "s"}, index=[4, 5, 6])
    m = timestamp_filter(missing, "x", Ledger("c", "x").start(3))
    assert list(m.columns) == ["t_ns", "session"] and m["t_ns"].tolist() == [1, 2]
