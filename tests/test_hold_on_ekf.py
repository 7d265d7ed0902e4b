"""Every controller's altitude hold is fed the vehicle's EKF estimate — the truth-fed oracle's too (issue 11, product
owner's decision): the tables compare set-point policies under equal navigation; only the oracle's set-point search
sees the truth (pipeline/control/oracle.py)."""
import numpy as np
import pytest

from pipeline.closedloop import harness as S
from pipeline.control.oracle import OracleController
from pipeline.control.lookup import LookupTableController
from pipeline.control.pid import AltitudeHold

from .test_control_haarn import P, _makers


def test_every_controllers_hold_is_fed_exactly_its_own_ekf_estimate(monkeypatch):
    """A batch of all seven controller kinds (PID, lookup, autopilot, HAARN through actuation and through the batched
    model call, HAARN with the rotor-map head, oracle) × 2 seeds, hover: at every tick the altitude and climb the hold
    receives are, bit for bit and per member, the EKF's outputs of that tick — never the plant's truth."""
    est, fed = [], []
    real_estimate, real_hold = S._Batch._estimate, AltitudeHold.thrust_demand_batch

    def estimate(self, s):
        h, v = real_estimate(self, s)
        est.append((self.rows.copy(), h.copy(), v.copy(), self.state.alt_m.copy(), self.state.vz_mps.copy()))
        return h, v

    def hold(self, alt_m, vz_mps, integral, dt_s):
        fed.append((np.array(alt_m, float), np.array(vz_mps, float)))
        return real_hold(self, alt_m, vz_mps, integral, dt_s)

    monkeypatch.setattr(S._Batch, "_estimate", estimate)
    monkeypatch.setattr(AltitudeHold, "thrust_demand_batch", hold)
    members = [(make(), s) for make in _makers() for s in (3, 4)]
    assert any(isinstance(c, OracleController) for c, _ in members)
    res = S.run_batch(S.Scenario("hover", 4000.0, 10.0, 3.0), members, P, model_params=P)
    assert not any(r.crashed for r in res), [r.error for r in res]
    assert len(fed) == len(est) == 60                       # one hold call per tick, for every member at once
    differs_from_truth = 0
    for (rows, h, v, alt_true, vz_true), (alt_fed, vz_fed) in zip(est, fed):
        assert len(rows) == len(members)
        np.testing.assert_array_equal(alt_fed, h)
        np.testing.assert_array_equal(vz_fed, v)
        differs_from_truth += int(np.sum(alt_fed != alt_true))
    # the check can fail: the estimate is not the truth (else a truth-fed hold would pass it too)
    assert differs_from_truth > 0.9 * 60 * len(members), differs_from_truth


@pytest.mark.parametrize("make", [lambda: OracleController(P, 80), lambda: LookupTableController(P, 80)],
                         ids=["oracle", "lookup"])
def test_a_hold_follows_an_offset_ekf_estimate(monkeypatch, make):
    """The EKF's altitude estimate reported 6 m high: the hold flies the vehicle to reference − 6 m — the oracle as
    the lookup table (a fixed-pitch baseline that settles at 4000 m within the run). Against the same seed without the
    offset (common random numbers) the true altitude of the last 10 s is 6 m lower, and in both runs the hold has
    brought the ESTIMATE to the reference; a truth-fed hold would keep the truth there and not move."""
    offset_m, sc = 6.0, S.Scenario("offset", 4000.0, 10.0, 30.0)
    base = S.run(sc, make(), P, 3, model_params=P)
    real_estimate = S._Batch._estimate

    def offset_estimate(self, s):
        h, v = real_estimate(self, s)
        return h + offset_m, v

    monkeypatch.setattr(S._Batch, "_estimate", offset_estimate)
    off = S.run(sc, make(), P, 3, model_params=P)
    assert not base.crashed and not off.crashed, (base.error, off.error)
    last = lambda r, col: float(r.ticks[r.ticks.t_s >= 20.0][col].mean())
    for r in (base, off):
        assert abs(last(r, "alt_est_m") - 4000.0) < 0.5, last(r, "alt_est_m")
    assert last(off, "alt_m") - last(base, "alt_m") == pytest.approx(-offset_m, abs=1.0), \
        (last(base, "alt_m"), last(off, "alt_m"))
