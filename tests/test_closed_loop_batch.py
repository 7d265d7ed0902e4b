"""The member-array pieces of the batched closed loop (harness._Batch) give the same bits as the per-member
computations they replace (issue 15: closed loop batched); the whole loop's equality with one-member batches is
tests/test_control_haarn.py::test_batched_runs_equal_the_per_run_loop."""
import numpy as np
import pytest

from pipeline.closedloop import harness as S
from pipeline.control import Observation
from pipeline.control.lookup import LookupTableController
from pipeline.control.pid import AltitudeHold, PidController, SpeedLoop, speed_duty_batch
from pipeline.physics import air_batch, atmosphere, plant
from pipeline.physics.params import PlantParams

P = PlantParams()


def _obs(thrust, alt=4000.0, v=44.4, w=3000.0):
    return Observation(1.0, alt, 0.0, 61640.0, 16.0, 10.0, 40.0, w, 50.0, v, 40.0, thrust)


def test_pressure_altitude_per_element_equals_the_scalar_call():
    rng = np.random.default_rng(0)
    p = np.concatenate([rng.uniform(20000.0, 110000.0, 5000), [101325.0, 61640.0, np.nan]])
    got = air_batch.pressure_altitude(p)
    ref = np.array([float(atmosphere.pressure_altitude(float(x))) for x in p])
    assert np.array_equal(got, ref, equal_nan=True)


def test_sensor_bank_reads_the_newest_arrived_sample_as_each_members_stream():
    sc = S.Scenario("s", 4000.0, 10.0, 3.0)
    su = S._scenario_setup(sc, P, P)
    sens = [S.OnlineSensors(sc, su["nominal"], np.random.default_rng(k)) for k in range(4)]
    bank = S._SensorBank(sens)
    rows = np.arange(4)
    for t in np.arange(0.0, 3.2, 0.05):
        for name in S.RATES_HZ:
            got = bank.latest(name, rows, float(t))
            assert got.tolist() == [s.latest(name, float(t)) for s in sens], (name, t)
    # a subset of the members advances alone
    assert bank.latest("baro", np.array([2]), 3.5).tolist() == [sens[2].latest("baro", 3.5)]


def test_truth_at_many_equals_at_including_the_leap_fallback():
    tr = S._BatchTruth(2.0, 0.01, 3)
    rng = np.random.default_rng(2)
    tr.cols["alt_m"][:, :120] = rng.normal(4000.0, 1.0, (3, 120))
    tr.cols["alt_m"][1, 40:60] = np.nan                         # a leap: no values, the last simulated one is read
    rows = np.array([0, 1, 2, 1, 1])
    t = np.array([0.005, 0.455, 1.0, 0.0, 3.0])
    assert np.array_equal(tr.at_many("alt_m", rows, t), [tr.at("alt_m", int(j), float(x)) for j, x in zip(rows, t)],
                          equal_nan=True)


def test_step_batch_equals_step():
    rng = np.random.default_rng(3)
    b, n = 7, P.vehicle.n_rotors
    st = plant.PlantState(rng.uniform(2000, 4000, (b, n)), rng.uniform(5, 20, (b, n)), rng.uniform(10, 90, (b, n)),
                          rng.uniform(10, 60, (b, n)), rng.uniform(0.3, 1.0, b), rng.uniform(0, 5000, b),
                          rng.normal(0, 1, b), 2.0, rng.uniform(0, 300, b), -np.inf)
    cmd = plant.Command(rng.uniform(0.3, 0.9, (b, 1)), rng.uniform(5, 20, (b, 1)), rng.uniform(30, 90, (b, 1)))
    env = plant.Environment(rng.uniform(0.6, 1.2, b), 5.0, rng.uniform(50000, 100000, b), 40.0, rng.normal(0, 0.3, b))
    a, b_ = plant.step(st, cmd, env, 0.01, P), plant.step_batch(st, cmd, env, 0.01, P)
    for x, y in zip(plant._flatten_step(*a), plant._flatten_step(*b_)):
        assert np.array_equal(x, y, equal_nan=True)


@pytest.mark.parametrize("make", [lambda: PidController(P, 80.0), lambda: LookupTableController(P, 80.0)])
def test_actuation_batch_equals_actuation(make):
    c = make()
    thrust = np.array([-5.0, 0.0, 50.0, 81.7, 120.3, 399.0, 1000.0])
    alt = np.array([np.nan, -500.0, 0.0, 1234.5, 4000.0, 5999.9, 9000.0])
    w, d, i = c.actuation_batch(thrust, alt)
    for k in range(len(thrust)):
        a = c.actuation(_obs(float(thrust[k]), float(alt[k])), 0.05)
        assert (w[k], d[k], i[k]) == (a.omega_sp_rpm, a.pitch_deg, a.current_limit_a)
    assert make().batch_key() == c.batch_key() is not None


def test_hold_and_speed_loop_batches_equal_the_scalar_loops():
    rng = np.random.default_rng(4)
    k = 9
    holds = [AltitudeHold(50.0, 6, 4000.0) for _ in range(k)]
    loops = [SpeedLoop(P) for _ in range(k)]
    hi, si = np.zeros(k), np.zeros(k)
    kt, md = np.full(k, loops[0].kt), np.full(k, loops[0].max_duty)
    for step in range(300):
        alt = 4000.0 + rng.normal(0, 30, k)
        vz = rng.normal(0, 2, k)
        alt[step % k] = np.nan if step % 7 == 0 else alt[step % k]      # a lost estimate now and then
        ref_t = [h.thrust_demand_n(float(a), float(v), 0.05) for h, a, v in zip(holds, alt, vz)]
        got_t = holds[0].thrust_demand_batch(alt, vz, hi, 0.05)
        assert got_t.tolist() == ref_t and hi.tolist() == [h.integral for h in holds]
        w_sp = rng.uniform(0, 7000, k)
        v = rng.choice([44.4, 0.5, np.nan, 40.0], k)
        w = np.where(rng.random(k) < 0.1, np.nan, rng.uniform(0, 7000, k))
        ref_d = [lp.duty(float(a), _obs(0.0, v=float(b), w=float(c)), 0.05) for lp, a, b, c in zip(loops, w_sp, v, w)]
        got_d = speed_duty_batch(loops[0].g, kt, md, w_sp, v, w, si, 0.05)
        assert got_d.tolist() == ref_d and si.tolist() == [lp.integral for lp in loops]


# ---- the fused tick (one compiled call for the plant steps of a tick) and the compiled sensor reading
from pipeline.physics import _step_kernel  # noqa: E402
from pipeline.sim import sensors  # noqa: E402

FUSED_SCENARIOS = [
    S.Scenario("hover", 4000.0, 10.0, 2.0),
    S.Scenario("rig", 4000.0, 10.0, 1.5, mode="rig", step_at_s=0.6, step_thrust_n=100.0),
    S.Scenario("thermal", 4500.0, 5.0, 120.0, tether_voltage_v=44.4, threshold_c=12.0, stop_on_protection=True,
               leap={"settle_s": 1.0, "leap_s": 20.0, "burst_s": 0.5}, substeps_from_s=40.0),
]


def _members():
    return [(PidController(P, 80.0), s) for s in (1, 2, 3)] + [(LookupTableController(P, 60.0), s) for s in (1, 2)]


def _same_bits(ra, rb):
    for a, b in zip(ra, rb):
        assert (a.crashed, a.error, a.protection_s) == (b.crashed, b.error, b.protection_s)
        assert list(a.ticks.columns) == list(b.ticks.columns) and len(a.ticks) == len(b.ticks)
        for c in a.ticks.columns:
            assert np.asarray(a.ticks[c]).tobytes() == np.asarray(b.ticks[c]).tobytes(), c
        assert (a.substeps is None) == (b.substeps is None)
        for k in (a.substeps or {}):
            assert np.asarray(a.substeps[k]).tobytes() == np.asarray(b.substeps[k]).tobytes(), k


@pytest.mark.parametrize("sc", FUSED_SCENARIOS, ids=lambda s: s.name)
def test_fused_tick_equals_the_per_step_loop(sc, monkeypatch):
    """The tick's plant steps in one ``_step_kernel.tick_kernel`` call give the bits of one ``plant.step_batch``
    per step (state, truth record, housing lag, tick and burst sums; rig clamp; leaps; members leaving)."""
    monkeypatch.setitem(S._FUSED, "ok", False)
    ref = S.run_batch(sc, _members(), P, model_params=P)
    calls = []
    kernel = _step_kernel.tick_kernel

    def counted(*args):
        calls.append(1)
        return kernel(*args)
    monkeypatch.setattr(_step_kernel, "tick_kernel", counted)
    monkeypatch.setitem(S._FUSED, "ok", True)
    got = S.run_batch(sc, _members(), P, model_params=P)
    assert len(calls) > 20                                 # the fused path did run
    _same_bits(ref, got)
    if sc.name == "thermal":
        assert None not in {r.protection_s for r in got} and any(len(r.substeps["tick"]) for r in got)


def test_fused_tick_is_checked_once_and_a_disagreeing_kernel_is_not_used(monkeypatch):
    sc = FUSED_SCENARIOS[0]
    monkeypatch.setitem(S._FUSED, "ok", False)
    ref = S.run_batch(sc, _members(), P, model_params=P)
    kernel = _step_kernel.tick_kernel

    def broken(*args):
        kernel(*args)
        args[19][0] += 1e-9                                # a thrust sum the per-step loop does not have
    monkeypatch.setattr(_step_kernel, "tick_kernel", broken)
    monkeypatch.setitem(S._FUSED, "ok", None)
    with pytest.warns(RuntimeWarning, match="fused tick kernel"):
        got = S.run_batch(sc, _members(), P, model_params=P)
    assert S._FUSED["ok"] is False
    _same_bits(ref, got)
    monkeypatch.setattr(_step_kernel, "tick_kernel", kernel)
    monkeypatch.setitem(S._FUSED, "ok", None)
    S.run_batch(sc, _members(), P, model_params=P)
    assert S._FUSED["ok"] is True


def _reference_reading(bt, sens, t, air_p):
    """The readings member by member with the per-member APIs (OnlineSensors.latest, _BatchTruth.at)."""
    tr, su, out = bt.truth, bt.su, np.empty((S._N_SENSED, len(bt.rows)))
    for r, j in enumerate(bt.rows.tolist()):
        s, st = sens[j], sens[j].streams
        ib, ig, ie, ia, im = (s.latest(k, t) for k in ("baro", "gps", "esc", "ambient", "motor_temp"))
        dp = st["baro"]["dp"][ib] if ib >= 0 else 0.0
        p = tr.at("pressure_pa", j, st["baro"]["t"][ib]) + dp if ib >= 0 else air_p[r]
        out[0, r] = p if np.isfinite(p) else air_p[r] + dp
        out[1, r] = bt.sc.temp_c + (st["baro"]["dtemp"][ib] if ib >= 0 else 6.0)
        g, gi = st["gps"], max(ig, 0)
        out[2:4, r] = np.nan
        if ig >= 0 and g["keep"][gi] and g["fix"][gi] == 3 and np.isfinite(g["hdop"][gi]) and ig != bt.gps_used[j]:
            ta = tr.at("alt_m", j, g["t"][gi])
            out[2, r] = (ta if np.isfinite(ta) else bt.state.alt_m[r]) + g["dalt"][gi]
            out[3, r] = g["hdop"][gi]
            bt.gps_used[j] = ig
        e, ei = st["esc"], max(ie, 0)
        w = tr.at("omega_rpm", j, e["t"][ei]) if ie >= 0 else np.nan
        if ie >= 0 and np.isfinite(w):
            out[4:8, r] = (w * e["rpm_ratio"][ei], tr.at("esc_input_current_a", j, e["t"][ei]) * e["cur_ratio"][ei],
                           tr.at("voltage_v", j, e["t"][ei]) + e["dv"][ei], tr.at("motor_phase_current_a", j, e["t"][ei]))
        else:
            out[4:8, r] = (np.add.reduce(bt.state.omega_rpm[r]) / bt.n, su["op0"].bus_current_a, su["v_nom"],
                           su["op0"].current_a)
        out[8, r] = bt.sc.temp_c + (st["ambient"]["dtemp"][ia] if ia >= 0 else 0.0)
        out[9, r] = bt.sc.rh_pct + (st["ambient"]["drh"][ia] if ia >= 0 else 0.0)
        s_max = np.maximum.reduce(bt.surface[r])
        s_true = tr.at("surface_c", j, st["motor_temp"]["t"][im]) if im >= 0 else np.nan
        out[10, r] = ((s_true if np.isfinite(s_true) else s_max) + st["motor_temp"]["dtemp"][im]) if im >= 0 else s_max
    return out


def test_compiled_sensor_reading_equals_the_per_member_apis():
    """``_read_sensors`` (every stream's newest arrived sample, the truth at its instant with the leap fallback,
    the GPS fix rule, the trim's values before the first sample) equals the per-member reading."""
    import copy
    sc = S.Scenario("s", 4000.0, 10.0, 4.0)
    bt = S._Batch(sc, _members(), P, None, None, P)
    rng = np.random.default_rng(8)
    bt.truth.all[...] = rng.normal(1.0, 0.2, bt.truth.all.shape) * np.array([6e4, 4e3, 3e3, 20, 25, 44, 30])[:, None, None]
    bt.truth.all[:, 2, 150:260] = np.nan                      # member 2 in a leap
    bt.truth.all[:, 4, :40] = np.nan                          # member 4: nothing finite before its samples
    bt.truth.all[6, 1, 50:] = np.nan
    sens = [copy.deepcopy(m.sens) for m in bt.M]
    ref_gps_used = bt.gps_used.copy()
    for k, t in enumerate(np.arange(0.0, 4.0, 0.05).tolist()):
        bt.state = plant.replace_state(bt.state, omega_rpm=rng.uniform(2000, 4000, (bt.b, bt.n)))
        bt.surface = rng.uniform(5.0, 60.0, (bt.b, bt.n))
        air_p = rng.uniform(6e4, 6.2e4, bt.b)
        got = np.empty((S._N_SENSED, bt.b))
        saved, bt.gps_used = bt.gps_used, ref_gps_used
        ref = _reference_reading(bt, sens, t, air_p)
        ref_gps_used, bt.gps_used = bt.gps_used, saved
        s = bt._sense(t, np.stack([np.full(bt.b, 0.8), air_p, np.zeros(bt.b)]))
        got[0], got[1], got[2], got[3], got[4:8], got[8], got[9], got[10] = (
            s["p_meas"], s["baro_temp"], s["gps_alt"], s["hdop"], s["esc"], s["amb_t"], s["rh"], s["surf"])
        assert got.tobytes() == ref.tobytes(), t
        assert (bt.gps_used == ref_gps_used).all()


def test_compiled_ou_recursion_equals_the_python_loop():
    rng = np.random.default_rng(9)
    phi, kick = np.exp(-rng.uniform(0, 2, 5000)), rng.normal(size=5000) * 10.0 ** rng.uniform(-6, 6, 5000)
    acc, ref = 0.0, []
    for p, k in zip(phi.tolist(), kick.tolist()):
        acc = p * acc + k
        ref.append(acc)
    assert sensors._ou_recursion(phi, kick).tobytes() == np.array(ref).tobytes()


def test_compiled_tick_row_equals_the_array_formulas():
    rng = np.random.default_rng(10)
    B, n, k = 7, 6, 5
    omega, i_m, v_m, loss = (rng.uniform(0.0, 4000.0, (B, n)) for _ in range(4))
    t_m, surf = rng.uniform(0, 90, (B, n)), rng.uniform(0, 90, (B, n))
    omega[2, 3], t_m[3, 1], surf[4, 0], i_m[5, 5] = np.nan, np.nan, np.nan, np.inf
    v_bus, alt = rng.uniform(0.0, 50.0, B), rng.uniform(0, 5000, B)
    v_bus[1], alt[6] = 0.0, np.nan
    t_req, t_dem, alt_est, rho, meas = (rng.normal(size=B) for _ in range(5))
    cmd, sums = rng.normal(size=(4, B)), rng.normal(size=(5, B))
    vals, crash = np.empty((B, len(S._COLUMNS) - 2)), np.empty(B, dtype=bool)
    S._tick_row(12.34, t_req, t_dem, n, k, sums, omega, i_m, v_m, loss, v_bus, t_m, surf, meas, alt, alt_est, cmd,
                rho, 5.0, vals, crash)
    S_ = dict(zip(S._SUM_KEYS, sums))
    e_in = (v_m * i_m + loss) / np.maximum(v_bus, 1e-9)[:, None]
    ref = np.column_stack([np.full(B, 12.34), t_req * n, t_dem * n, S_["thrust"] / k, S_["p"] / k, S._mean1(omega),
                           S._mean1(i_m), S._mean1(e_in), S_["pitch"] / k, S._max1(t_m), S._mean1(t_m), S._max1(surf),
                           meas, alt, alt_est, cmd[0], cmd[1], cmd[2], cmd[3], rho, np.full(B, 5.0), S_["climb"] / k,
                           S_["v"] / k])
    assert vals.tobytes() == ref.tobytes()
    assert crash.tolist() == (~np.isfinite(alt) | ~np.all(np.isfinite(omega), axis=1)).tolist()


def test_compiled_isa_pressure_equals_the_scalar_pow():
    import math
    rng = np.random.default_rng(11)
    h = np.concatenate([rng.uniform(-1000.0, atmosphere.TROPOPAUSE_M, 20000), [-1000.0, 0.0, 4000.0, 11000.0]])
    p = np.empty(len(h))
    assert air_batch.isa_pressure_kernel(h, atmosphere.T0_K, atmosphere.LAPSE_K_PER_M, atmosphere.P0_PA,
                                         atmosphere.PRESSURE_EXPONENT, -1000.0, atmosphere.TROPOPAUSE_M, p)
    ratio = (atmosphere.T0_K - atmosphere.LAPSE_K_PER_M * h) / atmosphere.T0_K
    ref = atmosphere.P0_PA * np.array([math.pow(x, atmosphere.PRESSURE_EXPONENT) for x in ratio.tolist()])
    assert p.tobytes() == ref.tobytes()
    assert air_batch.isa_air(np.array([4000.0, np.nan]), 10.0, 40.0) == (None, None)
    assert air_batch.isa_air(np.array([4000.0, 12000.0]), 10.0, 40.0) == (None, None)
    assert air_batch.isa_air(np.array([-1000.5]), 10.0, 40.0) == (None, None)


def test_batch_air_is_the_numpy_isa_per_vehicle():
    """physics.air_batch.isa_air is atmosphere.isa + air_density called per vehicle (a scalar each, the
    single-vehicle environment's path), bit for bit; and the numpy ISA on the whole array to the last bit."""
    rng = np.random.default_rng(12)
    h = np.concatenate([rng.uniform(-1000.0, atmosphere.TROPOPAUSE_M, 3000), [-1000.0, 0.0, 4500.0, 11000.0]])
    for temp_c, rh in ((-17.5, 0.0), (5.0, 40.0), (30.0, 90.0)):
        p, rho = air_batch.isa_air(h, temp_c, rh)
        p_ref = np.array([float(atmosphere.isa(float(x)).pressure_pa) for x in h])
        rho_ref = np.array([float(atmosphere.air_density(float(x), temp_c, rh)) for x in p_ref])
        assert p.tobytes() == p_ref.tobytes() and rho.tobytes() == rho_ref.tobytes()
        np.testing.assert_allclose(p, atmosphere.isa(h).pressure_pa, rtol=4e-16, atol=0.0)
        # and the harness's environment is this air (the member's own, no gust)
        env = S._environment(float(h[7]), S.Scenario("s", float(h[7]), temp_c, 1.0, rh_pct=rh), 0.0)
        assert (env.pressure_pa, env.density_kgm3) == (p[7], rho[7])
