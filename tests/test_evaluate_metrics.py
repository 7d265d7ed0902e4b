"""Metric functions on synthetic series with known answers; the oracle bounds the others' ETE; contract keys."""
import json
import os

import numpy as np
import pandas as pd
import pytest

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


ALTS = ["0", "1000", "2000", "3000", "4000", "4500", "5000", "5500"]


@pytest.fixture(scope="module")
def quick_stage(tmp_path_factory):
    """One reduced stage run (stand-in HAARN, true plant as the calibrated one, 2 seeds, 2 worker processes),
    logging onto a run of a temporary MLflow store; outputs under a tmp root."""
    import mlflow
    from tests.test_control_haarn import RANGE, physics_standin

    root = tmp_path_factory.mktemp("stage")
    old = os.environ.get("HAARN_MLFLOW_URI")
    os.environ["HAARN_MLFLOW_URI"] = f"sqlite:///{root / 'mlflow.db'}"
    os.environ["MLFLOW_DISABLE_TELEMETRY"] = "true"
    try:
        from pipeline.tracking import setup
        setup(root)
        with mlflow.start_run(run_name="train-standin") as run:
            mlflow.log_metric("val_loss", 1.0)
        (root / "models").mkdir()
        (root / "models" / "haarn_run.json").write_text(json.dumps({"run_id": run.info.run_id}))
        leap = {"settle_s": 2.0, "leap_s": 20.0, "burst_s": 0.5}
        params = {"seed": 1, "evaluate": {
            "seeds": 2, "workers": 2, "gust_sigma_mps": 0.2,
            "table1": {"duration_s": 4.0, "steady_from_s": 2.0}, "table2": {"hover_s": 0.5, "step_s": 1.5},
            "table3": {"duration_s": 30.0, "leap": leap},
            "sweep": {"duration_s": 4.0, "steady_from_s": 2.0, "leap": leap},
            "faults": {"duration_s": 6.0, "start_s": 1.0, "length_s": 4.0}}}   # > gps_timeout_s
        P = PlantParams()
        metrics = E.run_stage(root, params, models=E.Models(physics_standin, physics_standin, RANGE),
                              calibrated=P, true_params=P, out_root=root)
        yield root, metrics, run.info.run_id
    finally:
        if old is None:
            os.environ.pop("HAARN_MLFLOW_URI", None)
        else:
            os.environ["HAARN_MLFLOW_URI"] = old


def test_stage_json_has_contract_keys(quick_stage):
    root, _, _ = quick_stage
    m = json.loads((root / "reports" / "metrics" / "evaluate.json").read_text())
    assert m["crashed_runs"] == 0, m.get("crash_errors")
    assert set(m["by_altitude"]) == set(E.CONTROLLERS)
    for c in E.CONTROLLERS:
        assert set(ALTS) <= set(m["by_altitude"][c]), (c, sorted(m["by_altitude"][c]))
        for a in ALTS:
            for f in ("ete_g_per_w", "thrust_loss_pct", "motor_temp_peak_c"):
                assert isinstance(m["by_altitude"][c][a][f], float), (c, a, f)
                assert f"{f}_ci95" in m["by_altitude"][c][a]
    for t in ("table1", "table2", "table3"):
        assert set(m["scenarios"][t]) == set(E.CONTROLLERS), t
    assert set(m["scenarios"]["table4"]) == {"haarn_fp32", "haarn_int8"}
    for t, figs in (("table1", ["thrust_loss_pct", "avg_speed_rpm", "avg_current_a", "response_time_ms", "rpi_n"]),
                    ("table2", ["overshoot_pct", "rise_time_s", "settling_time_s"]),
                    ("table3", ["motor_temp_peak_c", "time_to_protection_min", "temp_rise_rate_c_per_min"]),
                    ("table4", ["thrust_loss_pct", "ete_g_per_w", "overshoot_pct", "motor_temp_peak_c"])):
        for c, vals in m["scenarios"][t].items():
            for f in figs:
                assert f in vals and f"{f}_ci95" in vals, (t, c, f)
    assert set(m["guard_fallbacks"]) == {"gps_outage", "baro_spike", "nan_sensor", "stuck_esc"}
    assert all(isinstance(v, int) and v >= 1 for v in m["guard_fallbacks"].values()), m["guard_fallbacks"]
    assert all(o["crashed"] == 0 for o in m["fault_outcomes"].values())
    md = (root / "reports" / "evaluation.md").read_text()
    assert "share of the oracle" in md and "paper" in md
    for csv in ("table1", "table2", "table3", "table4", "fig6_by_altitude", "fig5ab_step", "fig5c_thermal"):
        assert (root / "reports" / "evaluation" / f"{csv}.csv").is_file(), csv
    for png in ("fig5a_step", "fig5c_thermal", "fig6_by_altitude"):
        assert (root / "reports" / "figures" / "evaluation" / f"{png}.png").stat().st_size > 1000, png


def test_mlflow_run_has_tables_figures_and_altitude_metrics(quick_stage):
    from mlflow.tracking import MlflowClient

    root, m, run_id = quick_stage
    client = MlflowClient(tracking_uri=f"sqlite:///{root / 'mlflow.db'}")
    run = client.get_run(run_id)
    metrics = run.data.metrics
    assert metrics["val_loss"] == 1.0                      # logged onto the existing model run, not a new one
    # per-altitude metrics with step = altitude: the run's own model, and every controller
    own = {int(h.step): h.value for h in client.get_metric_history(run_id, "by_alt.ete_g_per_w")}
    assert sorted(own) == sorted(int(a) for a in ALTS)
    for a in ALTS:
        assert abs(own[int(a)] - m["by_altitude"]["haarn_fp32"][a]["ete_g_per_w"]) < 1e-3 * abs(own[int(a)])
    for c in E.CONTROLLERS:
        for f in ("ete_g_per_w", "thrust_loss_pct", "motor_temp_peak_c"):
            assert len(client.get_metric_history(run_id, f"by_alt.{c}.{f}")) == len(ALTS), (c, f)
    assert len(client.get_metric_history(run_id, "by_alt.ete_share_of_oracle_pct")) == len(ALTS)
    arts = {f.path for f in client.list_artifacts(run_id, "evaluation")}
    for t in ("table1", "table2", "table3", "table4", "by_altitude"):
        assert f"evaluation/{t}.json" in arts, arts
    assert "evaluation/by_altitude.png" in arts
    figs = {f.path for f in client.list_artifacts(run_id, "evaluation/figures")}
    assert {"evaluation/figures/fig5a_step.png", "evaluation/figures/fig6_by_altitude.png"} <= figs, figs
    table = json.loads(open(client.download_artifacts(run_id, "evaluation/table1.json", str(root / "dl"))).read())
    assert "pid" in [row[table["columns"].index("controller")] for row in table["data"]]


def test_run_all_batched_units_equal_per_run_jobs():
    """The stage's batched work units (one per scenario, all controllers and seeds) return, in the same order,
    exactly the runs of the per-run jobs — through a 2-worker pool, longest unit first."""
    from tests.test_control_haarn import RANGE, physics_standin, rowwise_standin

    P = PlantParams()
    cfg = E.merge(E.DEFAULTS, {"seeds": 2, "table1": {"duration_s": 1.5, "steady_from_s": 0.5},
                               "table2": {"hover_s": 0.5, "step_s": 0.5},
                               "faults": {"duration_s": 1.5, "start_s": 0.5, "length_s": 0.5}})
    models = E.Models(physics_standin, rowwise_standin, RANGE)
    kw = dict(controllers=("pid", "haarn_fp32", "haarn_int8", "oracle"), tables=("table1", "table2", "faults"))
    _, ref = E.run_all(cfg, P, P, models, 2, workers=1, batched=False, **kw)
    _, bat = E.run_all(cfg, P, P, models, 2, workers=2, batched=True, **kw)
    assert list(ref) == list(bat)
    for table in ref:
        assert len(ref[table]) == len(bat[table]) > 0
        for a, b in zip(ref[table], bat[table]):
            assert (a.scenario, a.controller, a.seed, a.crashed) == (b.scenario, b.controller, b.seed, b.crashed)
            pd.testing.assert_frame_equal(a.ticks, b.ticks, check_exact=True)
            assert a.fallback_events == b.fallback_events
