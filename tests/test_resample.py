"""20 Hz resampling: anti-aliasing (no plain decimation), interpolation, gaps never bridged."""
import numpy as np
import pandas as pd

from pipeline.resample import ResampleParams, grid, resample_channel, resample_stream

NS = 1_000_000_000


def test_fast_stream_is_low_passed_not_decimated():
    p = ResampleParams()
    t = np.arange(0, 20 * NS, NS // 100)                          # 100 Hz
    ts = t / NS
    tone = np.sin(2 * np.pi * 19.0 * ts)                          # 19 Hz: would alias to 1 Hz if decimated
    ticks = grid(NS, 19 * NS, p.period_ns)
    out, gap = resample_channel(t, {"v": tone}, ticks, "baro", p)
    assert not gap.any()
    assert np.std(out["v"]) < 0.05                                # -32 dB or better at 19 Hz
    decimated = np.interp(ticks, t, tone)
    assert np.std(decimated) > 0.5
    slow = np.sin(2 * np.pi * 1.0 * ts)                           # 1 Hz passes
    out, _ = resample_channel(t, {"v": slow}, ticks, "baro", p)
    assert np.max(np.abs(out["v"] - np.sin(2 * np.pi * ticks / NS))) < 0.02


def test_slow_stream_interpolates_and_marks_gaps():
    p = ResampleParams(max_gap_s={"default": 0.5})
    t = np.arange(0, 30 * NS, NS // 5)                            # 5 Hz
    keep = ~((t > 10 * NS) & (t < 12 * NS))                       # 2 s hole
    t = t[keep]
    v = (t / NS) * 2.0
    ticks = grid(0, 29 * NS, p.period_ns)
    out, gap = resample_channel(t, {"v": v, "fix": np.full(len(t), 3.0)}, ticks, "gps", p)
    inside = (ticks > 10 * NS + NS // 40) & (ticks < 12 * NS - NS // 40)
    assert gap[inside].all() and np.isnan(out["v"][inside]).all()
    assert not gap[~inside].any()
    assert np.allclose(out["v"][~inside], ticks[~inside] / NS * 2.0)
    assert (out["fix"][~inside] == 3.0).all()


def test_motor_reduction_mean_and_max_and_strict_gaps():
    p = ResampleParams()
    t = np.arange(0, 5 * NS, NS // 10)
    df = pd.concat([pd.DataFrame({"t_ns": t, "session": "s", "motor": m, "temp_c": 40.0 + m}) for m in range(3)])
    df = df[~((df["motor"] == 1) & (df["t_ns"] > 2 * NS) & (df["t_ns"] < 3 * NS))]
    ticks = grid(0, 4 * NS, p.period_ns)
    out = resample_stream(df, "motor_temp", {"s": ticks}, p)
    ok = ~out["gap_motor_temp"].to_numpy()
    assert (out.loc[ok, "motor_temp_c"] == 42.0).all()
    assert out.loc[~ok, "motor_temp_c"].isna().all() and (~ok).sum() > 10


def test_sparse_step_export_is_not_inflated_and_keeps_its_plateaus():
    """A 0.5 Hz stand export (samples 2.3 s apart): one tick per sample, each the sample's own value."""
    from pipeline.resample import session_grids
    p = ResampleParams()
    t = np.array([0.0, 2.31, 4.62, 6.93, 9.24, 11.55]) * NS
    thrust = np.array([0.15, 0.40, 0.72, 1.11, 1.52, 2.00])
    df = pd.DataFrame({"session": "c3", "t_ns": t.astype(np.int64), "thrust_n": thrust})
    grids = session_grids({"stand": df}, p)
    assert len(grids["c3"]) == 6                                  # not the 232 ticks of a full 20 Hz grid
    out = resample_stream(df, "stand", grids, p)
    assert np.allclose(out["thrust_n"], thrust)                    # no blend of two step plateaus
    assert not out["gap_stand"].any()


def test_an_explicit_max_gap_is_a_hard_limit():
    """max_gap_s.<stream> caps the gap bridged even when gap_factor x median interval is larger."""
    p = ResampleParams(max_gap_s={"default": 0.5, "battery": 0.5}, gap_factor=2.5)
    t = np.arange(0, 20 * NS, 2 * NS // 5)                        # 2.5 Hz: gap_factor x 0.4 s would bridge 1.0 s
    t = t[t != 8 * NS]                                            # one sample lost: 7.6 s .. 8.4 s, a 0.8 s gap
    ticks = grid(0, 19 * NS, p.period_ns)
    out, gap = resample_channel(t, {"v": np.ones(len(t))}, ticks, "battery", p)
    hole = (ticks > 7_600_000_000 + p.period_ns // 2) & (ticks < 8_400_000_000 - p.period_ns // 2)
    assert hole.sum() == 15 and gap[hole].all() and np.isnan(out["v"][hole]).all()
    assert int(gap.sum()) == int(hole.sum())                      # counted: the hole's ticks, nothing else
    loose = ResampleParams(max_gap_s={"default": 0.5}, gap_factor=2.5)   # no entry: the median rule bridges it
    _, gap2 = resample_channel(t, {"v": np.ones(len(t))}, ticks, "battery", loose)
    assert not gap2.any()
