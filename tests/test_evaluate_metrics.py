"""Metric functions on synthetic series with known answers; the oracle bounds the others' ETE; contract keys."""
import numpy as np
import pandas as pd

from pipeline import evaluate as E
from pipeline import scenarios as S
from pipeline.control.oracle import OracleController
from pipeline.control.pid import PidController
from pipeline.physics.params import PlantParams


def test_step_response_known_second_order():
    t = np.arange(0, 6, 0.001)
    zeta, wn = 0.5, 5.0
    wd = wn * np.sqrt(1 - zeta ** 2)
    tt = np.clip(t - 1.0, 0, None)
    y = np.where(t >= 1.0, 1 - np.exp(-zeta * wn * tt) * (np.cos(wd * tt) + zeta / np.sqrt(1 - zeta ** 2) * np.sin(wd * tt)), 0)
    r = E.step_response(t, 10 + 5 * y, 1.0)
    assert abs(r["overshoot_pct"] - 100 * np.exp(-np.pi * zeta / np.sqrt(1 - zeta ** 2))) < 0.2   # 16.3 %
    assert 0.2 < r["rise_time_s"] < 0.4
    assert abs(r["settling_time_s"] - 4 / (zeta * wn)) < 0.6


def test_ci_and_settle():
    m, h = E.ci95([1.0, 2.0, 3.0])
    assert m == 2.0 and abs(h - 4.302653 * 1 / np.sqrt(3)) < 1e-5
    assert E.ci95([4.0]) == (4.0, 0.0)
    t = np.arange(0, 10, 0.1)
    y = np.where(t < 3, 0.5, 1.0)
    assert abs(E.settle_time(t, y, 1.0) - 3.0) < 1e-9


def test_oracle_ete_at_least_pid_in_steady_hover():
    P = PlantParams()
    sc = S.Scenario("t", 4000.0, 10.0, 35.0, gust_sigma_mps=0.0)
    ete = {}
    for c in (PidController(P, 80), OracleController(P, 80)):
        r = S.run(sc, c, P, 11, model_params=P)
        ete[c.name] = E.steady_metrics(r.ticks, 25.0)["ete_g_per_w"]   # both settled
    assert ete["oracle"] >= ete["pid"] * 0.995, ete


def test_summary_has_contract_keys(tmp_path):
    P = PlantParams()
    from tests.test_control_haarn import RANGE, physics_standin
    models = E.Models(physics_standin, physics_standin, RANGE)
    cfg = E.merge(E.DEFAULTS, {"seeds": 1, "gust_sigma_mps": 0.0, "table1": {"duration_s": 4.0, "steady_from_s": 2.0},
                               "table2": {"hover_s": 0.5, "step_s": 1.5}, "table3": {"duration_s": 40.0, "leap": {"settle_s": 3.0, "leap_s": 20.0, "burst_s": 0.5}},
                               "sweep": {"altitudes_m": [0, 4500], "duration_s": 30.0, "leap": {"settle_s": 3.0, "leap_s": 20.0, "burst_s": 0.5}},
                               "faults": {"duration_s": 4.0, "start_s": 1.0, "length_s": 2.5}})
    specs, res = E.run_all(cfg, P, P, models, 1, {}, workers=1)
    m = E.summarise(specs, res, cfg)
    for c in E.CONTROLLERS:
        for a in ("0", "4500"):
            assert {"ete_g_per_w", "thrust_loss_pct", "motor_temp_peak_c"} <= set(m["by_altitude"][c][a])
    for t in ("table1", "table2", "table3", "table4"):
        assert m["scenarios"][t]
    assert "thrust_loss_pct_ci95" in m["scenarios"]["table1"]["pid"]
    assert set(m["guard_fallbacks"]) == {"gps_outage", "baro_spike", "nan_sensor", "stuck_esc"}
    from pipeline.eval_report import write_outputs
    write_outputs(m, specs, res, cfg, tmp_path, mlflow_log=False)
    assert (tmp_path / "reports" / "evaluation.md").is_file()
