"""The member-array pieces of the batched closed loop (scenarios._Batch) give the same bits as the per-member
computations they replace (issue 15: closed loop batched); the whole loop's equality with one-member batches is
tests/test_control_haarn.py::test_batched_runs_equal_the_per_run_loop."""
import numpy as np
import pytest

from pipeline import scenarios as S
from pipeline.control import Observation
from pipeline.control.lookup import LookupTableController
from pipeline.control.pid import AltitudeHold, PidController, SpeedLoop, speed_duty_batch
from pipeline.physics import atmosphere, plant
from pipeline.physics.params import PlantParams

P = PlantParams()


def _obs(thrust, alt=4000.0, v=44.4, w=3000.0):
    return Observation(1.0, alt, 0.0, 61640.0, 16.0, 10.0, 40.0, w, 50.0, v, 40.0, thrust)


def test_pressure_altitude_per_element_equals_the_scalar_call():
    rng = np.random.default_rng(0)
    p = np.concatenate([rng.uniform(20000.0, 110000.0, 5000), [101325.0, 61640.0, np.nan]])
    got = S._pressure_altitude(p)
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
