"""Filters count every row they remove; rows in = rows out + removed (many random cases)."""
import numpy as np
import pandas as pd

from pipeline.filters import FilterParams, gps_gate, monotone_mask, soc_filter, timestamp_filter, value_filter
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
