"""The EKF: agreement with filterpy (3-state without gating, and the shipped 4-state gated filter), step ==
batch, gating, missing measurements."""
import numpy as np
import pandas as pd
import pytest
from filterpy.kalman import KalmanFilter

from pipeline.prep.fusion import AltitudeEKF, FusionError, FusionParams, run_ekf
from pipeline.physics.atmosphere import isa

NS = 1_000_000_000


def _inputs(n=1500, seed=0):
    rng = np.random.default_rng(seed)
    h = 3000 + np.cumsum(rng.normal(0, 0.05, n))
    zb = h + rng.normal(0, 0.3, n)
    zg = h + rng.normal(0, 2, n)
    zg[rng.random(n) < 0.2] = np.nan
    return zb, zg, rng.uniform(0.7, 1.9, n), rng.uniform(0.04, 0.06, n)


def _filterpy(p, zb, zg, hd, dts):
    kf = KalmanFilter(dim_x=3, dim_z=2)
    kf.x = np.array([[zb[0]], [0.0], [0.0]])          # the filter starts from the (calibrated) baro
    kf.P = np.diag([p.p0_h_m2, p.p0_v_m2ps2, p.p0_a_m2ps4])
    out = []
    for i in range(len(zb)):
        if i:
            dt = dts[i]
            F = np.array([[1, dt, 0.5 * dt * dt], [0, 1, dt], [0, 0, 1]])
            kf.predict(F=F, Q=np.diag([p.q_h_m2ps, p.q_v_m2ps3, p.q_a_m2ps5]) * dt)
        if np.isfinite(zg[i]):
            sg = p.sigma_gps0_m * max(hd[i], p.hdop_min)
            kf.update(np.array([[zb[i]], [zg[i]]]), R=np.diag([p.sigma_baro_m ** 2, sg * sg]),
                      H=np.array([[1.0, 0, 0], [1.0, 0, 0]]))
        else:
            kf.update(np.array([[zb[i]]]), R=np.array([[p.sigma_baro_m ** 2]]), H=np.array([[1.0, 0, 0]]))
        out.append(kf.x[:, 0].copy())
    return np.array(out)


def test_agrees_with_filterpy_to_1e6_m():
    p = FusionParams(bias_mode="calibrated", gate_chi2=0.0)
    zb, zg, hd, dts = _inputs()
    ekf = AltitudeEKF(p)
    ours = np.array([(ekf.step(zb[i], zg[i], hd[i], dts[i] if i else 0.0), *ekf.state[1:3])
                     for i in range(len(zb))])
    ref = _filterpy(p, zb, zg, hd, dts)
    assert np.max(np.abs(ours[:, 0] - ref[:, 0])) <= 1e-6
    assert np.max(np.abs(ours[:, 1] - ref[:, 1])) <= 1e-6


def _filterpy_4state_gated(p, zb, zg, hd, dts, bias0):
    """Reference of the shipped default: state [H, v, a, b], baro row [1 0 0 1], then GPS row [1 0 0 0]
    through filterpy's KalmanFilter (two sequential scalar updates); the GPS innovation gate and its reset
    are applied here, on filterpy's own state and covariance. Returns (states, GPS decision per tick)."""
    kf = KalmanFilter(dim_x=4, dim_z=1)
    kf.x = np.array([[zb[0] - bias0], [0.0], [0.0], [bias0]])
    kf.P = np.diag([p.p0_h_m2, p.p0_v_m2ps2, p.p0_a_m2ps4, p.p0_b_m2])
    hb, hg = np.array([[1.0, 0, 0, 1.0]]), np.array([[1.0, 0, 0, 0]])
    gated_s, out, used = 0.0, [], []
    for i in range(len(zb)):
        if i:
            dt = dts[i]
            F = np.array([[1, dt, 0.5 * dt * dt, 0], [0, 1, dt, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
            kf.predict(F=F, Q=np.diag([p.q_h_m2ps, p.q_v_m2ps3, p.q_a_m2ps5, p.q_b_m2ps]) * dt)
        kf.update(np.array([[zb[i]]]), R=np.array([[p.sigma_baro_m ** 2]]), H=hb)
        flag = 0
        if np.isfinite(zg[i]):
            h = max(hd[i], p.hdop_min)
            nu = zg[i] - kf.x[0, 0]
            d2 = nu * nu / (kf.P[0, 0] + (p.gate_sigma_gps0_m * h) ** 2)
            if gated_s >= p.gate_reset_s or d2 <= p.gate_chi2:
                kf.update(np.array([[zg[i]]]), R=np.array([[(p.sigma_gps0_m * h) ** 2]]), H=hg)
                gated_s, flag = 0.0, 1
            else:
                gated_s += dts[i] if i else 0.0
                flag = 2
        out.append(kf.x[:, 0].copy())
        used.append(flag)
    return np.array(out), np.array(used)


def test_shipped_4state_gated_filter_agrees_with_filterpy():
    p = FusionParams()                                   # the shipped default: 4 states, gating on
    assert p.bias_mode == "state" and p.n_state == 4 and p.gate_chi2 > 0
    rng = np.random.default_rng(11)
    n = 3000
    h = 3000 + np.cumsum(rng.normal(0, 0.05, n))
    bias_true = 4.0 + np.cumsum(rng.normal(0, 0.01, n))          # a baro bias that wanders
    zb = h + bias_true + rng.normal(0, 0.3, n)
    zg = h + rng.normal(0, 1.5, n)
    zg[rng.random(n) < 0.15] = np.nan
    zg[700:760] += 25.0                                          # a GPS jump: gated
    zg[1500:] += np.where(np.arange(n - 1500) < 400, 18.0, 0.0)  # gated long enough to be trusted again
    hd = rng.uniform(0.4, 2.0, n)
    dts = np.full(n, 0.05)
    bias0 = 4.2
    ekf = AltitudeEKF(p, baro_bias_m=bias0)
    ours, flags = [], []
    for i in range(n):
        ekf.step(zb[i], zg[i], hd[i], dts[i] if i else 0.0)
        ours.append(ekf.state.copy())
        flags.append(ekf.last_gps)
    ours, flags = np.array(ours), np.array(flags)
    ref, ref_flags = _filterpy_4state_gated(p, zb, zg, hd, dts, bias0)
    assert (flags == ref_flags).all(), np.flatnonzero(flags != ref_flags)[:10]
    assert (flags == 2).sum() >= 60 and (flags[700:760] == 2).sum() >= 50         # gating was exercised
    assert (flags[1500 + int(p.gate_reset_s / 0.05) + 5:1900] == 1).any()        # ... and its reset
    for k in range(4):
        assert np.max(np.abs(ours[:, k] - ref[:, k])) <= 1e-6, k
    assert np.allclose(ekf.covariance, ekf.covariance.T)


def _frame(zb, zg, hd, dts, session="s"):
    t = np.cumsum(np.r_[0, (dts[1:] * NS).astype(np.int64)]) + 10 * NS
    p = isa(zb).pressure_pa
    return pd.DataFrame({"session": session, "t_ns": t.astype(np.int64), "pressure_pa": p, "gps_alt_m": zg,
                         "hdop": hd, "gps_ok": np.isfinite(zg)})


@pytest.mark.parametrize("mode", ["state", "calibrated"])
def test_batch_equals_step_by_step(mode):
    zb, zg, hd, dts = _inputs(600, seed=2)
    f = _frame(zb, zg, hd, dts)
    fused, _ = run_ekf(f, {"bias_mode": mode})
    p = FusionParams(bias_mode=mode)
    ekf = AltitudeEKF(p, baro_bias_m=float(fused["baro_bias_m"].iloc[0]) if mode == "calibrated" else 0.0)
    if mode == "state":   # same initial bias as the batch
        from pipeline.prep.fusion import initial_bias_m
        b, _ = initial_bias_m((f["t_ns"] - f["t_ns"].iloc[0]).to_numpy() / NS, fused["alt_baro_m"].to_numpy(),
                              zg, np.isfinite(zg), p.bias_init_s)
        ekf = AltitudeEKF(p, baro_bias_m=b)
    t = f["t_ns"].to_numpy()
    steps = [ekf.step(fused["alt_baro_m"].iloc[i], zg[i] if np.isfinite(zg[i]) else np.nan, hd[i],
                      (t[i] - t[i - 1]) / NS if i else 0.0) for i in range(len(f))]
    assert np.allclose(steps, fused["alt_fused_m"].to_numpy(), atol=1e-9, rtol=0)


def test_gating_rejects_gps_jump_and_recovers_after_reset():
    zb, zg, hd, dts = _inputs(2000, seed=3)
    zg = zb + np.random.default_rng(0).normal(0, 0.5, len(zb))
    zg[800:900] += 15.0                      # a 5 s multipath jump
    f = _frame(zb, zg, np.full(len(zb), 1.0), np.full(len(zb), 0.05))
    gated, c = run_ekf(f, {"gate_chi2": 16.0})
    free, _ = run_ekf(f, {"gate_chi2": 0.0})
    assert c["gps_gated_ticks"] >= 90
    err_gated = np.abs(gated["alt_fused_m"] - zb)[800:900].max()
    err_free = np.abs(free["alt_fused_m"] - zb)[800:900].max()
    assert err_gated < 1.5 < err_free
    zg2 = zg.copy()
    zg2[1000:] += 30.0                       # a permanent step: trusted again after gate_reset_s
    g2, c2 = run_ekf(_frame(zb, zg2, np.full(len(zb), 1.0), np.full(len(zb), 0.05)), {"gate_reset_s": 5.0})
    assert g2["gps_used"].iloc[1200:].any()


def test_missing_measurements_and_sessions():
    zb, zg, hd, dts = _inputs(400, seed=4)
    f = pd.concat([_frame(zb, zg, hd, dts, "a"), _frame(zb, zg, hd, dts, "b")], ignore_index=True)
    f.loc[10:30, "pressure_pa"] = np.nan
    f.loc[0:5, ["pressure_pa"]] = np.nan
    f.loc[0:5, "gps_ok"] = False
    fused, c = run_ekf(f, {})
    assert fused["alt_fused_m"].iloc[:6].isna().all()          # nothing to start from yet
    assert fused["alt_fused_m"].iloc[6:].notna().all()
    assert len(fused) == len(f) and set(c["sessions"]) == {"a", "b"}
    bad = f.copy()
    bad.loc[50, "t_ns"] = bad.loc[49, "t_ns"]
    with pytest.raises(FusionError, match="row 50"):
        run_ekf(bad, {})
    with pytest.raises(FusionError, match=r"fusion: unknown key 'sigma_gps' \(did you mean 'sigma_gps0_m'\?\)"):
        run_ekf(f, {"sigma_gps": 1.0})


# ---- exact behaviour of the Python layer (claims a mutant of pipeline/prep/fusion.py broke while the suite passed)
from pipeline.prep.fusion import initial_bias_m


def test_params_defaults_validation_and_kernel_vector():
    p = FusionParams.from_dict(None)
    assert p == FusionParams() and p.bias_mode == "state" and p.n_state == 4
    assert FusionParams(bias_mode="calibrated").n_state == 3
    assert FusionParams.from_dict({"bias_mode": "calibrated"}).n_state == 3
    with pytest.raises(FusionError, match=r"fusion.bias_mode: 'kalman' is not 'state' or 'calibrated'"):
        FusionParams.from_dict({"bias_mode": "kalman"})
    q = FusionParams(q_h_m2ps=1.0, q_v_m2ps3=2.0, q_a_m2ps5=3.0, q_b_m2ps=4.0, sigma_baro_m=5.0,
                     sigma_gps0_m=6.0, hdop_min=7.0, gate_chi2=8.0, gate_reset_s=9.0, p0_h_m2=10.0,
                     p0_v_m2ps2=11.0, p0_a_m2ps4=12.0, p0_b_m2=13.0, gate_sigma_gps0_m=14.0)
    assert q.cfg().tolist() == [1.0, 2.0, 3.0, 4.0, 25.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0]
    assert q.cfg().dtype == np.float64
    d = FusionParams()
    assert (d.sigma_baro_m, d.sigma_gps0_m, d.gate_sigma_gps0_m, d.hdop_min, d.gate_chi2, d.gate_reset_s,
            d.reset_gap_s, d.bias_init_s, d.p_ref_pa) == (0.35, 10.0, 1.5, 0.5, 9.0, 10.0, 1.0, 30.0, 101325.0)


def test_step_filter_state_and_flags():
    ekf = AltitudeEKF({"bias_mode": "calibrated"}, baro_bias_m=2.0)
    assert not ekf.initialized and ekf.state.shape == (3,) and ekf.covariance.shape == (3, 3)
    assert np.isnan(ekf.step(np.nan, np.nan, 1.0, 0.05)) and not ekf.initialized and ekf.last_gps == 0
    h = ekf.step(102.0, np.nan, np.nan, 0.0)
    assert ekf.initialized and h == pytest.approx(100.0) and ekf.last_gps == 0   # baro minus its bias
    assert ekf.covariance[0, 0] < FusionParams().p0_h_m2
    ekf.step(102.0, 100.0, 1.0, 0.05)
    assert ekf.last_gps == 1
    ekf.step(102.0, 180.0, 1.0, 0.05)
    assert ekf.last_gps == 2                                                      # an 80 m jump is gated
    e4 = AltitudeEKF(None)
    assert e4.state.shape == (4,) and e4.covariance.shape == (4, 4) and e4.params == FusionParams()
    e4.step(np.nan, 50.0, np.nan, 0.0)                                           # GPS only: starts from it
    assert e4.initialized and e4.state[0] == pytest.approx(50.0) and e4.last_gps == 1
    s = e4.state
    s[0] = -1.0
    assert e4.state[0] != -1.0                                                   # copies, not views


def test_initial_bias_exact():
    t = np.arange(10.0)
    baro = np.full(10, 105.0)
    gps = np.array([np.nan, 100.0, 101.0, 99.0, 50.0, 50.0, 50.0, 50.0, 50.0, 50.0])
    ok = np.isfinite(gps)
    assert initial_bias_m(t, baro, gps, ok, 2.0) == (5.0, 3)                 # ticks 1..3 (1 + 2 s, inclusive)
    assert initial_bias_m(t, baro, gps, ok, 1.0) == (4.5, 2)
    assert initial_bias_m(t, baro, gps, np.zeros(10, bool), 2.0) == (0.0, 0)
    b, n = initial_bias_m(t, baro, gps, ok, 100.0)
    assert (b, n) == (55.0, 9)
    ok2 = ok.copy()
    ok2[1] = False
    assert initial_bias_m(t, baro, gps, ok2, 0.5) == (4.0, 1)
    baro2 = baro.copy()
    baro2[1] = np.nan
    assert initial_bias_m(t, baro2, gps, ok, 0.5) == (4.0, 1)
    assert isinstance(initial_bias_m(t, baro, gps, ok, 2.0)[0], float)


def test_run_ekf_counts_columns_restarts_and_errors():
    n = 200
    t = (np.arange(n) * 0.05 * NS).astype(np.int64) + 7 * NS
    t[120:] += 3 * NS                                                       # a 3 s hole: restart H, v, a
    zb = np.full(n, 1000.0)
    f = pd.DataFrame({"session": "s", "t_ns": t, "pressure_pa": isa(zb).pressure_pa, "gps_alt_m": 995.0,
                      "hdop": 1.0, "gps_ok": True})
    f.loc[[3, 4], "gps_ok"] = False
    f.loc[5, "gps_alt_m"] = np.nan
    f.loc[150, "gps_alt_m"] = 2000.0                                        # gated
    out, c = run_ekf(f, {"bias_init_s": 1.0})
    assert c["ticks"] == n and c["gps_ok_ticks"] == n - 2 and c["filter_restarts"] == 1
    assert c["gps_used_ticks"] == n - 4 and c["gps_gated_ticks"] == 1 and c["ticks_without_estimate"] == 0
    assert c["bias_mode"] == "state" and c["sessions"]["s"]["bias_ticks"] == 18
    assert c["sessions"]["s"]["baro_bias_init_m"] == pytest.approx(5.0, abs=1e-6)
    assert list(out.columns) == list(f.columns) + ["alt_baro_m", "alt_fused_m", "vz_mps", "az_mps2",
                                                   "baro_bias_m", "gps_used"]
    assert out["gps_used"].dtype == bool and not out["gps_used"].iloc[[3, 4, 5, 150]].any()
    assert np.allclose(out["alt_baro_m"], 1000.0, atol=1e-6)
    assert np.allclose(out["alt_fused_m"], 995.0, atol=0.05) and np.allclose(out["baro_bias_m"], 5.0, atol=0.05)
    cal, cc = run_ekf(f, {"bias_mode": "calibrated", "bias_init_s": 1.0})
    assert cc["bias_mode"] == "calibrated" and (cal["baro_bias_m"] == cc["sessions"]["s"]["baro_bias_init_m"]).all()
    # p_ref: a different reference pressure shifts the baro altitude, not the GPS-anchored estimate much
    shifted, _ = run_ekf(f, {"p_ref_pa": 100000.0})
    assert (shifted["alt_baro_m"] < out["alt_baro_m"] - 50).all()
    for col in ("session", "t_ns", "pressure_pa", "gps_alt_m", "gps_ok", "hdop"):
        with pytest.raises(FusionError, match=f"aligned frame: column '{col}' missing"):
            run_ekf(f.drop(columns=[col]), {})
    two = pd.concat([f.iloc[:50], f.iloc[:50].assign(session="t")], ignore_index=True)
    o2, c2 = run_ekf(two, {})                                                # sessions restart, no error
    assert set(c2["sessions"]) == {"s", "t"} and c2["filter_restarts"] == 0 and len(o2) == 100
    assert o2["alt_fused_m"].iloc[50] == pytest.approx(o2["alt_fused_m"].iloc[0])
    back = f.copy()
    back.loc[7, "t_ns"] = back.loc[6, "t_ns"] - 1
    with pytest.raises(FusionError, match=r"not increasing within session 's' at row 7 \(t_ns="):
        run_ekf(back, {})
    one, c1 = run_ekf(f.iloc[:1], {})
    assert c1["ticks"] == 1 and np.isfinite(one["alt_fused_m"].iloc[0])


def test_run_ekf_initial_bias_per_session_uses_exactly_its_rows():
    """Each session's initial bias (``sessions.<s>.baro_bias_init_m``) is the median over its own rows: its last
    row counts, the next session's first row does not (issue 15: the session bounds are found once, not by a
    search of the rest of the frame per session). Three-row sessions whose window holds all their rows, so one
    row more or less moves the median; every session's clock starts again at 0 (as in ``chamber_env`` and real
    multi-file campaigns, where the time goes back at each new session), so the next session's first row lies
    inside the window and would count if a session ran one row late."""
    rows = []
    for name, d in [("a", [1.0, 2.0, 9.0]), ("b", [20.0, 21.0, 40.0]), ("c", [3.0, 4.0, 5.0])]:
        t = (np.arange(3) * 0.05) * NS
        rows.append(pd.DataFrame({"session": name, "t_ns": t.astype(np.int64),
                                  "pressure_pa": isa(np.full(3, 1000.0)).pressure_pa,
                                  "gps_alt_m": 1000.0 - np.asarray(d), "hdop": 1.0, "gps_ok": True}))
    f = pd.concat(rows, ignore_index=True)
    _, c = run_ekf(f, {"bias_init_s": 10.0})
    got = {s: round(v["baro_bias_init_m"], 6) for s, v in c["sessions"].items()}
    assert got == {"a": 2.0, "b": 21.0, "c": 4.0}
    assert {s: v["bias_ticks"] for s, v in c["sessions"].items()} == {"a": 3, "b": 3, "c": 3}


# ---- the batched online filter (closed loop: every vehicle of a batch in one call per tick)
from pipeline.prep.fusion import AltitudeEKFBatch, _batch_estimate


def _member_inputs(n_members, n, seed):
    """Per member: baro with a wandering bias, GPS with gaps, jumps (gated) and per-fix HDOP."""
    rng = np.random.default_rng(seed)
    h = 3000 + np.cumsum(rng.normal(0, 0.05, (n, n_members)), axis=0)
    zb = h + 3.0 + np.cumsum(rng.normal(0, 0.01, (n, n_members)), axis=0) + rng.normal(0, 0.3, (n, n_members))
    zg = h + rng.normal(0, 1.5, (n, n_members))
    zg[rng.random((n, n_members)) < 0.3] = np.nan
    zg[300:340, ::2] += 25.0
    zb[:4, 1] = np.nan                       # a member whose baro starts late
    zb[500:520, 2] = np.nan
    hd = rng.uniform(0.4, 2.2, (n, n_members))
    hd[rng.random((n, n_members)) < 0.05] = np.nan
    return zb, zg, hd


@pytest.mark.parametrize("mode", ["state", "calibrated"])
def test_batched_online_filter_is_bit_identical_to_one_filter_per_member(mode):
    """Members that start late, leave (crash) and are restarted with a new bias at any tick, in any row order:
    every member's estimate, covariance and GPS decision equal, bit for bit, its own AltitudeEKF's."""
    p = FusionParams(bias_mode=mode)
    k, n = 7, 900
    zb, zg, hd = _member_inputs(k, n, seed=21)
    bias0 = np.linspace(-1.0, 4.0, k)
    batch = AltitudeEKFBatch(k, p, baro_bias_m=bias0)
    single = [AltitudeEKF(p, baro_bias_m=float(b)) for b in bias0]
    rng = np.random.default_rng(3)
    gated = 0
    for i in range(n):
        rows = [j for j in range(k) if not (j == 5 and i >= 400)]          # member 5 leaves at tick 400
        rows = list(rng.permutation(rows))
        if i == 200:
            batch.reset(3, 1.25)
            single[3] = AltitudeEKF(p, baro_bias_m=1.25)
        dt = 0.05 if i else 0.0
        loop = i % 2 == 0      # both entry points: AltitudeEKFBatch.step, and the closed loop's _batch_estimate
        if loop:               # (its read-out: the baro's altitude, v = 0, until the filter is initialised)
            h, v = np.empty(len(rows)), np.empty(len(rows))
            assert _batch_estimate(batch._bufs, np.asarray(rows, dtype=np.int64), zb[i, rows], zg[i, rows],
                                   hd[i, rows], dt, h, v) == -1
        else:
            h, v = batch.step(rows, zb[i, rows], zg[i, rows], hd[i, rows], dt)
        for q, j in enumerate(rows):
            hs = single[j].step(zb[i, j], zg[i, j], hd[i, j], dt)
            m = batch.member(j)
            vs = single[j].state[1] if single[j].initialized else np.nan
            if loop:
                hs = hs if np.isfinite(hs) else zb[i, j]
                vs = vs if single[j].initialized else 0.0
            assert np.array_equal([h[q]], [hs], equal_nan=True), (i, j)
            assert np.array_equal([v[q]], [vs], equal_nan=True), (i, j)
            assert m.last_gps == single[j].last_gps and m.initialized == single[j].initialized
            assert np.array_equal(m.state, single[j].state) and np.array_equal(m.covariance, single[j].covariance)
            gated += single[j].last_gps == 2
    assert gated > 20                                                      # gating was exercised
    assert batch.initialized([5, 1]).tolist() == [True, True]              # a member that left keeps its state


def test_batched_online_filter_agrees_with_filterpy_to_1e9_m():
    p = FusionParams(bias_mode="calibrated", gate_chi2=0.0)
    k = 4
    runs = [_inputs(1200, seed=30 + j) for j in range(k)]
    batch, loop = AltitudeEKFBatch(k, p), AltitudeEKFBatch(k, p)
    rows = np.arange(k)
    ours, closed = [], []
    for i in range(1200):
        zb, zg, hd = (np.array([r[c][i] for r in runs]) for c in range(3))
        dt = runs[0][3][i] if i else 0.0
        h, v = batch.step(rows, zb, zg, hd, dt)
        ours.append(np.stack([h, v]))
        h, v = np.empty(k), np.empty(k)           # the closed loop's call (harness._Batch._estimate)
        assert _batch_estimate(loop._bufs, rows, zb, zg, hd, dt, h, v) == -1
        closed.append(np.stack([h, v]))
    ours, closed = np.array(ours), np.array(closed)
    assert closed.tobytes() == ours.tobytes()     # initialised at the first tick: no read-out fallback
    dts = runs[0][3]
    for j, (zb, zg, hd, _) in enumerate(runs):
        ref = _filterpy(p, zb, zg, hd, dts)
        assert np.max(np.abs(ours[:, 0, j] - ref[:, 0])) <= 1e-9, j
        assert np.max(np.abs(ours[:, 1, j] - ref[:, 1])) <= 1e-9, j


def test_batched_online_filter_rejects_bad_rows_and_shapes():
    batch = AltitudeEKFBatch(3, None)
    assert len(batch) == 3 and batch.member(0).params == FusionParams()
    with pytest.raises(IndexError, match=r"row 3 \(position 1\) is not a filter 0..2"):
        batch.step([0, 3], [1.0, 1.0], [np.nan, np.nan], [1.0, 1.0], 0.05)
    with pytest.raises(IndexError, match="row -1"):
        batch.step([-1], [1.0], [np.nan], [1.0], 0.05)
    with pytest.raises(ValueError, match="must have one shape"):
        batch.step([0, 1], [1.0], [np.nan, np.nan], [1.0, 1.0], 0.05)
    h, v = batch.step([], [], [], [], 0.05)
    assert h.shape == v.shape == (0,)
    one, h2 = np.ones(2), np.empty(2)
    before = batch._bufs.copy()
    assert _batch_estimate(batch._bufs, np.array([7, 0]), one, one, one, 0.05, h2, h2.copy()) == 0
    assert _batch_estimate(batch._bufs, np.array([-1]), one, one, one, 0.05, h2, h2.copy()) == 0
    assert batch._bufs.tobytes() == before.tobytes()                       # nothing done from the bad row on
    assert _batch_estimate(batch._bufs, np.array([1, 3]), one, one, one, 0.05, h2, h2.copy()) == 1
    assert batch.initialized([1, 2]).tolist() == [True, False]             # the filter before it was advanced
