"""prepare -> fuse on synthetic streams with known clocks, plus the bad-input cases and the ledger identity."""
import json

import numpy as np
import pandas as pd
import pytest

from pipeline.prep.fusion import run_ekf
from pipeline.physics.atmosphere import isa
from pipeline.prep.prepare import build_aligned_frame, clean_and_align, merged_params, prepare_campaign
from pipeline.reports.quality import alignment_errors_ms, altitude_errors, truth_altitude_at_ticks
from pipeline.sim import sensors as SS
from pipeline.sim.clocks import ClockSpec, sample_instants
from pipeline.reports.fusion_summary import summarise

NS = 1_000_000_000
PARAMS = {"campaigns": {"synth": {"kind": "flight"}},
          "align": {"latency_floor_ms": {"default": 2.0}},
          "filters": {"soc_center_pct": 70.0, "soc_halfwidth_pct": 5.0}, "fusion": {}}


def true_alt(t_s):
    return 3000.0 + 60.0 * np.clip((t_s - 40) / 60, 0, 1) + 2.0 * np.sin(t_s / 7.0)


def synth_flight(seed=0, duration_s=160.0, session="flight_000", t0_ns=1_700_000_000 * NS):
    """Streams of a synthetic flight on clocks drawn like the simulator's; returns (streams, meta, truth)."""
    rng = np.random.default_rng(seed)
    spec = ClockSpec(latency_ms=2.0, latency_jitter_ms=1.0)
    t_end = t0_ns + int(duration_s * NS)
    streams, clocks = {}, {}

    def stamped(name, rate):
        c = spec.draw(rng)
        clocks[name] = {**c.to_dict(), "t_ref_ns": t0_ns}
        s = sample_instants(t0_ns, t_end, rate, c, rng)
        return s, (s.t_true_ns - t0_ns) / NS

    s, t = stamped("baro", 50)
    # The simulator's own sensor error models (pipeline.sim.sensors); a warm, non-standard atmosphere makes
    # the ISA pressure altitude drift with height (scale error ΔT/T), as over a plateau in summer.
    pressure_alt = 3000.0 + (true_alt(t) - 3000.0) * 268.65 / (268.65 + 12.0)
    m = SS.measure_baro(t, isa(pressure_alt).pressure_pa, 5.0 + 0 * t, SS.BaroSpec(), rng)
    streams["baro"] = pd.DataFrame({"t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns, "session": session,
                                    "pressure_pa": m["pressure"], "temp_c": m["temperature"]})
    s, t = stamped("gps", 10)
    g = SS.measure_gps(t, true_alt(t), 0 * t, 0 * t, 34.0, 108.0, SS.GpsSpec(jump_rate_per_s=0.0,
                       dropout_rate_per_s=0.0, fixloss_rate_per_s=0.0), rng)
    alt = g["alt"].copy()
    alt[(t > 100) & (t < 104)] += 8.0                  # a multipath jump
    hdop = g["hdop"]
    keep = ~((t > 120) & (t < 126))                    # a GPS outage: no message for 6 s
    streams["gps"] = pd.DataFrame({"t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns, "session": session,
                                   "alt_m": alt, "hdop": hdop, "fix": g["fix_type"], "sats": g["satellites_used"]}
                                  )[keep].reset_index(drop=True)
    s, t = stamped("battery", 10)
    soc = 78.0 - 12.0 * t / duration_s                 # 78 % -> 66 %: the start is outside 70 ± 5 %
    streams["battery"] = pd.DataFrame({"t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns, "session": session,
                                       "voltage_v": 46.0 - t / 100, "battery_current_a": 60.0, "soc_pct": soc})
    s, t = stamped("ambient", 5)
    streams["ambient"] = pd.DataFrame({"t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns, "session": session,
                                       "temp_c": 0.0, "rh_pct": 40.0})
    parts = []
    s, t = stamped("esc", 50)
    for m in range(4):
        parts.append(pd.DataFrame({"t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns, "session": session,
                                   "motor": m, "omega_rpm": 3000.0 + 10 * m + rng.normal(0, 5, len(t)),
                                   "esc_input_current_a": 20.0 + m, "voltage_v": 45.0}))
    streams["esc"] = pd.concat(parts, ignore_index=True).sort_values(["session", "t_ns"], kind="stable") \
        .reset_index(drop=True)
    parts = []
    s, t = stamped("motor_temp", 10)
    for m in range(4):
        parts.append(pd.DataFrame({"t_ns": s.log_time_ns, "t_sensor_ns": s.publish_time_ns, "session": session,
                                   "motor": m, "temp_c": 40.0 + m + t / 100}))
    streams["motor_temp"] = pd.concat(parts, ignore_index=True).sort_values(["session", "t_ns"], kind="stable") \
        .reset_index(drop=True)
    tt = np.arange(t0_ns, t_end, NS // 50)
    truth = pd.DataFrame({"t_ns": tt, "session": session, "alt_m": true_alt((tt - t0_ns) / NS)})
    meta = {"sessions": {session: {"t0_ns": t0_ns, "clocks": clocks}}}
    return streams, meta, truth


@pytest.fixture(scope="module")
def flight():
    return synth_flight()


@pytest.fixture(scope="module")
def prepared(flight):
    streams, _, _ = flight
    return prepare_campaign(streams, PARAMS, "synth")


def test_prepare_aligns_within_one_ms_and_balances_ledgers(flight, prepared):
    streams, meta, _ = flight
    err = alignment_errors_ms(prepared["aligned_streams"], meta)
    assert set(err) == set(streams)
    for s, e in err.items():
        assert e["p99_ms"] <= 1.0, (s, e)
    led = prepared["ledger"]
    # Ledger.finish already enforced in = out + removed; check the counts against the data instead.
    assert led.rows_out == len(prepared["frame"]) == sum(prepared["quality"]["sessions"].values())
    assert led.rows_in == prepared["quality"]["ticks_in"] and led.removed_total == 0
    assert "soc_out_of_range" not in led.removed        # prepare marks the SOC window, fuse removes
    assert (~prepared["frame"]["soc_ok"]).sum() > 0       # 78 -> 66 % leaves the 65..75 window at the start
    for s, sl in prepared["stream_ledgers"].items():
        assert sl.rows_in == len(streams[s]) and sl.rows_out == len(prepared["aligned_streams"][s]), s


def test_aligned_frame_has_contract_columns_and_validates(prepared):
    frame = prepared["frame"]
    from schemas.frames import AlignedFrame
    AlignedFrame.validate(frame, lazy=True)
    soc = frame["soc_pct"].to_numpy(float)
    inside = np.isfinite(soc) & (np.abs(soc - 70.0) <= 5.0)
    assert (frame["soc_ok"].to_numpy() == (inside | ~np.isfinite(soc))).all()
    assert (np.diff(frame["t_ns"].to_numpy()) == NS // 20).mean() > 0.99
    assert frame["gap_gps"].sum() >= 20 * 5             # the 6 s GPS outage is marked, not interpolated
    outage = frame["gap_gps"].to_numpy()
    assert frame.loc[outage, "gps_alt_m"].isna().all() and not frame.loc[outage, "gps_ok"].any()
    assert not frame["gap"].all()


def test_fusion_beats_gps_and_baro_against_truth(flight, prepared):
    _, _, truth = flight
    fused, counts = run_ekf(prepared["frame"], PARAMS["fusion"])
    from schemas.frames import FusedFrame
    FusedFrame.validate(fused, lazy=True)
    assert len(fused) == len(prepared["frame"])
    ta = truth_altitude_at_ticks(fused, truth)
    m = altitude_errors(fused, ta, 30.0)
    assert m["rmse_fused_m"] < m["rmse_gps_m"] and m["rmse_fused_m"] < m["rmse_baro_m"], m
    assert counts["gps_gated_ticks"] > 0                 # the 8 m jump is gated
    jump = ((fused["t_ns"] - fused["t_ns"].iloc[0]) / NS).between(101, 104).to_numpy()
    assert np.nanmax(np.abs(fused["alt_fused_m"].to_numpy()[jump] - ta[jump])) < 3.0


def test_fuse_removes_the_ticks_outside_the_soc_window_with_a_ledger(prepared):
    from pipeline.prep.fuse import select_soc_window

    fused, _ = run_ekf(prepared["frame"], PARAMS["fusion"])
    kept, led = select_soc_window(fused, PARAMS, "synth")
    outside = int((~prepared["frame"]["soc_ok"]).sum())
    assert outside > 0
    assert led.removed["soc_out_of_range"] == outside
    assert led.rows_in == len(fused) == len(kept) + outside
    soc = kept["soc_pct"].dropna()
    assert soc.between(65.0, 75.0).all()


def test_bad_inputs_are_salvaged_and_counted(flight):
    streams, meta, _ = flight
    bad = {k: v.copy() for k, v in streams.items()}
    b = bad["baro"]
    b.loc[100:109, "pressure_pa"] = np.nan                              # NaN cells
    b.loc[200:204, ["pressure_pa", "temp_c"]] = np.nan                  # rows with no value
    j = len(b) // 2
    b.loc[j:, "t_sensor_ns"] += 40_000_000                              # sender clock jumps 40 ms
    b = pd.concat([b, b.iloc[[300, 301, 302]]], ignore_index=True)     # duplicated messages (re-sent)
    b.loc[400, "t_ns"] = b.loc[400, "t_ns"] - 3 * NS                   # a stamp that goes backwards
    b.loc[500, "pressure_pa"] = 5.0                                     # outside the physical range
    bad["baro"] = b
    res = prepare_campaign(bad, PARAMS, "synth")
    sl = res["stream_ledgers"]["baro"]
    assert sl.rows_in == len(b) and sl.rows_out == len(res["aligned_streams"]["baro"])
    assert sl.removed["duplicate_timestamp"] == 3
    assert sl.removed["backwards_timestamp"] == 1
    assert sl.removed["nan_values"] == 5
    assert sl.removed["out_of_range:pressure_pa"] == 1
    assert res["alignment"]["baro"]["jumps"] == 1
    # the jump is modelled: the true instants are still recovered within 1 ms (shift the truth too)
    al = res["aligned_streams"]["baro"].copy()
    clock = meta["sessions"]["flight_000"]["clocks"]["baro"]
    from pipeline.reports.quality import true_sample_time_ns
    jumped = al["t_log_ns"].to_numpy() >= b.loc[j, "t_ns"]
    pub = al["t_sensor_ns"].to_numpy() - np.where(jumped, 40_000_000, 0)
    e = np.abs(al["t_ns"].to_numpy() - true_sample_time_ns(pub, clock)) / 1e6
    assert np.percentile(e, 99) <= 1.0


def test_ledger_identity_over_many_random_corruptions():
    rng = np.random.default_rng(7)
    streams, _, _ = synth_flight(seed=3, duration_s=40.0)
    for case in range(12):
        bad = {}
        for name, df in streams.items():
            d = df.copy()
            n = len(d)
            k = rng.integers(0, 6)
            for _ in range(k):
                op = rng.integers(0, 4)
                i = int(rng.integers(0, n))
                col = [c for c in d.columns if c not in ("t_ns", "t_sensor_ns", "session", "motor")][0]
                if op == 0:
                    d.loc[i, col] = np.nan
                elif op == 1:
                    d = pd.concat([d, d.iloc[[i]]], ignore_index=True)
                elif op == 2:
                    d.loc[i, "t_ns"] -= int(rng.integers(1, 5 * NS))
                else:
                    d.loc[i, col] = 1e9
            bad[name] = d
        res = prepare_campaign(bad, PARAMS, "synth")
        for name, led in res["stream_ledgers"].items():
            assert led.rows_in == len(bad[name]), (case, name)
            assert led.rows_out == len(res["aligned_streams"][name]), (case, name)
            n_dup_in = int(bad[name].duplicated().sum())
            assert led.removed_total >= n_dup_in, (case, name, led.removed, n_dup_in)  # exact copies go
        assert res["ledger"].rows_out == len(res["frame"])


def test_chamber_single_clock_goes_through_without_gps_or_soc():
    rng = np.random.default_rng(1)
    t = (np.arange(0, 60, 0.1) * NS).astype(np.int64)
    stand = pd.DataFrame({"t_ns": t, "t_sensor_ns": t, "session": "run_000", "thrust_n": 50 + rng.normal(0, 1, len(t)),
                          "torque_nm": 2.0, "voltage_v": 44.0, "esc_input_current_a": 20.0, "omega_rpm": 3000.0,
                          "pitch_deg": 12.0})
    amb = pd.DataFrame({"t_ns": t[::10], "t_sensor_ns": t[::10], "session": "run_000", "temp_c": -10.0,
                        "rh_pct": 30.0, "pressure_pa": 60_000.0})
    params = {"campaigns": {"ch": {"kind": "chamber"}}}
    res = prepare_campaign({"stand": stand, "ambient": amb}, params, "ch")
    f = res["frame"]
    assert {"thrust_n", "torque_nm"} <= set(f.columns)
    have = f["pressure_pa"].notna().to_numpy()
    assert (f.loc[have, "pressure_pa"] == 60_000.0).all()
    # ambient ends at 59 s, the stand at 59.9 s: the last ticks are a marked gap, not a held value
    assert (~have).sum() > 0 and (f["gap_ambient"].to_numpy() == ~have).all() and f.loc[~have, "gap"].all()
    assert not f["gps_ok"].any()
    assert any("not applicable" in n for n in res["ledger"].notes)
    assert res["alignment"]["stand"]["method"] == ["none"]
    fused, counts = run_ekf(f, {})
    assert np.isfinite(fused["alt_fused_m"]).all()


def test_summary_shape():
    per = {"a": {"alignment_p99_ms": {"baro": 0.1}, "rmse_fused_m": 0.5, "rmse_gps_m": 2.0, "rmse_baro_m": 1.0,
                 "rmse_ticks": 100, "fused_beats_both": True, "ticks": 100},
           "b": {"alignment_p99_ms": {"baro": 0.3}, "rmse_fused_m": 1.0, "rmse_gps_m": 2.0, "rmse_baro_m": 3.0,
                 "rmse_ticks": 300, "fused_beats_both": True, "ticks": 300}}
    out = summarise(per)
    assert set(out) == {"overall", "campaigns"}
    assert out["overall"]["alignment_p99_ms"] == {"baro": 0.3}
    assert out["overall"]["rmse_fused_m"] == pytest.approx(np.sqrt((0.25 * 100 + 1.0 * 300) / 400))
    assert out["overall"]["fused_beats_both"] is True
    json.dumps(out)


def test_stages_write_outputs_and_summary(tmp_path, monkeypatch):
    import yaml

    from pipeline.stages import fuse, fusion_summary, prepare
    from pipeline.atomicio import write_parquet
    from pipeline.truth import write_truth

    streams, meta, truth = synth_flight(seed=5, duration_s=120.0)
    params = {**PARAMS, "campaigns": {"synth": {"kind": "flight"}, "real": {"kind": "flight"}}}
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    for cid in ("synth", "real"):
        for name, df in streams.items():
            write_parquet(tmp_path / "data" / "interim" / cid / "streams" / f"{name}.parquet", df)
    write_truth(tmp_path / "data" / "truth" / "synth", meta, truth)
    monkeypatch.setenv("HAARN_ROOT", str(tmp_path))
    for cid in ("synth", "real"):
        assert prepare.main(["--campaign", cid]) == 0
        assert fuse.main(["--campaign", cid]) == 0
        assert (tmp_path / "reports" / "quality" / f"{cid}.md").is_file()
        assert (tmp_path / "reports" / "quality" / cid / "altitude.png").is_file()
        for f in ("ledger.json", "ledger_streams.json", "alignment.json", "quality.json"):
            assert (tmp_path / "data" / "interim" / cid / "prepare" / f).is_file()
    assert fusion_summary.main([]) == 0
    out = json.loads((tmp_path / "reports" / "metrics" / "fusion.json").read_text())
    syn = out["campaigns"]["synth"]
    assert set(syn["alignment_p99_ms"]) == set(streams) and max(syn["alignment_p99_ms"].values()) <= 1.0
    for k in ("rmse_fused_m", "rmse_gps_m", "rmse_baro_m"):
        assert syn[k] > 0
    assert out["campaigns"]["real"]["rmse_fused_m"] is None                 # no truth: no invented figure
    assert out["overall"]["campaigns_with_truth_and_gps"] == ["synth"]
    fused = pd.read_parquet(tmp_path / "data" / "interim" / "synth" / "fused.parquet")
    aligned = pd.read_parquet(tmp_path / "data" / "interim" / "synth" / "aligned.parquet")
    # fused keeps the aligned ticks inside the SOC window, in order; the fuse ledger counts the rest
    inside = aligned[aligned["soc_ok"]]
    assert len(fused) == len(inside) and (fused["t_ns"].to_numpy() == inside["t_ns"].to_numpy()).all()
    led = json.loads((tmp_path / "data" / "interim" / "synth" / "fuse" / "ledger.json").read_text())
    assert led["rows_in"] == len(aligned) == led["rows_out"] + led["removed"]["soc_out_of_range"]
    assert prepare.main(["--campaign", "unknown"]) == 2
