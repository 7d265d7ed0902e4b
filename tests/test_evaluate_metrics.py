"""Metric functions on synthetic series with known answers; the per-tick static bound bounds every controller's
ETE with no slack; contract values (not types) of a reduced stage with a real FP32 model and its INT8 integer
reference in closed loop."""
import json
import os

import numpy as np
import pandas as pd
import pytest

from pipeline.evaluation import controllers as EC
from pipeline.evaluation import metrics as EM
from pipeline.evaluation import runner as ER
from pipeline.evaluation import schedule as ES
from pipeline.evaluation.run import run_stage
from pipeline.closedloop import harness as S
from pipeline.control.oracle import OracleController
from pipeline.control.pid import PidController
from pipeline.physics.params import PlantParams


def test_step_response_known_second_order():
    t = np.arange(0, 6, 0.001)
    zeta, wn = 0.5, 5.0
    wd = wn * np.sqrt(1 - zeta ** 2)
    tt = np.clip(t - 1.0, 0, None)
    y = np.where(t >= 1.0, 1 - np.exp(-zeta * wn * tt) * (np.cos(wd * tt) + zeta / np.sqrt(1 - zeta ** 2) * np.sin(wd * tt)), 0)
    r = EM.step_response(t, 10 + 5 * y, 1.0)
    assert abs(r["overshoot_pct"] - 100 * np.exp(-np.pi * zeta / np.sqrt(1 - zeta ** 2))) < 0.2   # 16.3 %
    assert 0.2 < r["rise_time_s"] < 0.4
    assert abs(r["settling_time_s"] - 4 / (zeta * wn)) < 0.6


def test_ci_and_settle():
    m, h = EM.ci95([1.0, 2.0, 3.0])
    assert m == 2.0 and abs(h - 4.302653 * 1 / np.sqrt(3)) < 1e-5
    assert EM.ci95([4.0]) == (4.0, 0.0)
    t = np.arange(0, 10, 0.1)
    y = np.where(t < 3, 0.5, 1.0)
    assert abs(EM.settle_time(t, y, 1.0) - 3.0) < 1e-9


def _all_controllers():
    from pipeline.control.autopilot import AutopilotController
    from pipeline.control.lookup import LookupTableController
    from tests.test_control_haarn import ctrl, direct_ctrl
    P = PlantParams()
    return [PidController(P, 80), LookupTableController(P, 80), AutopilotController(P, 80), ctrl(), direct_ctrl(),
            OracleController(P, 80)]


def _bound_runs(sc, members, P, from_s):
    from pipeline.closedloop.bound import bound_ticks

    out = []
    for r in S.run_batch(sc, members, P, model_params=P):
        assert not r.crashed, r.error
        pb, pt, diag = bound_ticks(r.ticks, r.substeps, P, from_s=from_s)
        r.ticks["p_bound_w"], r.ticks["p_transient_w"] = pb, pt
        out.append((r, diag))
    return out


def _sweep_like(alt_m=4500.0, duration_s=45.0):
    """The sweep's scenario shortened: ISA air, tether, settle 12 s then leaps of 30 s with 1 s bursts."""
    from pipeline.physics import atmosphere

    return S.Scenario("sweep_short", alt_m, float(atmosphere.isa(alt_m).temp_k) - 273.15, duration_s,
                      mass_kg=PlantParams().vehicle.mtow_kg, tether_voltage_v=44.4, threshold_c=90.0,
                      leap={"settle_s": 12.0, "leap_s": 30.0, "burst_s": 1.0}, substeps_from_s=10.0)


@pytest.mark.parametrize("which", ["table1", "sweep"])
def test_static_bound_bounds_every_controller_with_no_slack(which):
    """ETE_controller / ETE_bound <= 1 for every controller of Table 1 and the sweep (gusts on), with no slack at
    all, over the evaluation's steady window; the bound is tight: the in-loop oracle comes within 0.1 % of it
    and the fixed-pitch PID within 1 %. The runs are not all steady: the transient bus power (the rotor's
    acceleration) is reported per run and is not small against the bound's margin (measured: -0.30 % to
    +0.03 % of the power in this Table 1 run), so a bound without it would not hold."""
    P = PlantParams()
    sc = (S.Scenario("table1", 4000.0, 10.0, 20.0, mass_kg=P.vehicle.mtow_kg, substeps_from_s=10.0)
          if which == "table1" else _sweep_like())
    members = [(c, 11) for c in _all_controllers()]
    shares, transient = {}, {}
    for (r, diag), tag in zip(_bound_runs(sc, members, P, 10.0), ["pid", "lookup", "autopilot", "haarn_ff",
                                                                   "haarn_direct", "oracle"]):
        m = EM.steady_metrics(r.ticks, 10.0)
        d = r.ticks[(r.ticks.t_s >= 10.0) & ~r.ticks.leap]
        assert np.isfinite(d.p_bound_w).all() and np.isfinite(d.p_transient_w).all()
        assert (d.p_bound_w <= d.p_elec_w).all()                      # per tick, exactly
        assert diag["steps"] == 5 * len(d) and np.isfinite(diag["transient_pct"])
        shares[tag], transient[tag] = m["ete_share_of_bound_pct"], diag["transient_pct"]
    assert all(v <= 100.0 for v in shares.values()), shares
    assert shares["oracle"] > 99.9 and shares["pid"] > 99.0, shares
    assert max(abs(v) for v in transient.values()) > 100.0 - shares["oracle"], (transient, shares)


def test_bound_holds_through_a_transient_the_static_power_of_the_flown_points_does_not():
    """A rig step down (the rotor decelerates): its kinetic energy pays for part of the thrust, so the bus power
    drawn is below the static power of the very points flown (the old per-tick bound's failure); the per-step
    bound, which adds the transient bus power, still bounds it exactly."""
    from pipeline.physics import plant

    P = PlantParams()
    hover = P.vehicle.mtow_kg * 9.80665 / 6
    sc = S.Scenario("down", 4000.0, 10.0, 3.0, mode="rig", mass_kg=P.vehicle.mtow_kg, step_at_s=1.0,
                    step_thrust_n=0.6 * hover, substeps_from_s=1.0)
    (r, diag), = _bound_runs(sc, [(PidController(P, 80), 4)], P, 1.0)
    d = r.ticks[r.ticks.t_s >= 1.0]
    static_flown = d.p_elec_w - d.p_transient_w
    assert d.p_elec_w.sum() < static_flown.sum()                      # power below the static power flown
    assert diag["transient_pct"] < -0.5 and diag["delta_ke_j"] < -100.0, diag
    assert EM.steady_metrics(r.ticks, 1.0)["ete_share_of_bound_pct"] <= 100.0
    # the transient power is the plant's, independently: a step's bus power minus the static power of its state
    st = r.substeps
    i = np.flatnonzero(st["tick"] == d.index[3])
    op = plant.steady_state(st["omega_rpm"][i], st["pitch_deg"][i], st["density_kgm3"][i][:, None],
                            st["air_temp_c"][i][:, None], st["motor_temp_c"][i], st["bus_voltage_v"][i][:, None], P,
                            climb_mps=st["climb_air_mps"][i][:, None])
    assert np.allclose(op.thrust_n, st["thrust_n"][i], rtol=1e-9)
    want = np.mean(st["p_elec_w"][i] - op.p_elec_w.sum(axis=1))
    assert d.p_transient_w.iloc[3] == pytest.approx(want, rel=1e-9)


def test_bound_is_the_least_static_power_at_each_step():
    """P*: never below the true static optimum at the step's own conditions (every candidate is a real point
    delivering the step's thrust), and within 1e-5 of it (a dense 0.02° scan refined by a bounded scalar minimisation, ω by brentq): the
    bound is tight.
    Where the flown point is the optimum the saving is 0 and the bound is the power drawn."""
    from scipy import optimize

    from pipeline.closedloop import bound as B
    from pipeline.physics import plant, rotor

    P = PlantParams()
    sc = S.Scenario("t", 4000.0, 10.0, 11.0, mass_kg=P.vehicle.mtow_kg, substeps_from_s=10.0)
    r = S.run(sc, PidController(P, 80), P, 3, model_params=P)
    st = r.substeps
    pick = np.linspace(0, len(st["tick"]) - 1, 4).astype(int)
    g = lambda key: np.asarray(st[key], float)[pick]
    T, om, pitch, tm = g("thrust_n")[:, 0], g("omega_rpm")[:, 0], g("pitch_deg")[:, 0], g("motor_temp_c")[:, 0]
    rho, tc, climb, vb = g("density_kgm3"), g("air_temp_c"), g("climb_air_mps"), g("bus_voltage_v")
    p_flown, p_star = B._static_optimum(T, om, pitch, tm, rho, tc, climb, vb, np.arange(4), P)
    assert (p_star <= p_flown).all()
    for k in range(4):
        def power(dd):
            f = lambda w: float(rotor.rotor_loads(w, dd, rho[k], tc[k], P.rotor, climb[k]).thrust_n) - T[k]
            if f(9000.0) < 0:
                return np.inf
            w = optimize.brentq(f, 200.0, 9000.0, xtol=1e-10, rtol=1e-14)
            op = plant.steady_state(w, dd, rho[k], tc[k], tm[k], vb[k], P, climb_mps=climb[k])
            return float(op.p_elec_w) if bool(op.feasible) else np.inf

        grid = np.arange(P.rotor.pitch_min_deg, P.rotor.pitch_max_deg + 1e-9, 0.02)
        costs = np.array([power(dd) for dd in grid])
        d0 = grid[np.argmin(costs)]
        best = min(costs.min(), optimize.minimize_scalar(power, bounds=(d0 - 0.02, d0 + 0.02), method="bounded",
                                                         options={"xatol": 1e-7}).fun)
        assert p_star[k] >= best * (1 - 1e-9), (k, p_star[k], best)
        assert p_star[k] <= best * (1 + 1e-5), (k, p_star[k], best)
    # no search candidate (thrust outside every table): the bound is the power drawn, saving 0
    pf, ps = B._static_optimum(T * 0.0 - 1.0, om, pitch, tm, rho, tc, climb, vb, np.arange(4), P)
    assert np.array_equal(pf, ps)


ALTS = ["0", "1000", "2000", "3000", "4000", "4500", "5000", "5500"]


def tiny_models():
    """A real (small) `haarn` trained on physics labels of the true plant — (T_req, P, T_env, RH, T_motor) ->
    best-ETE (ω, δ) — and its INT8 model through the integer reference: two distinct models with one set of
    inputs, both flown in closed loop. The paper variant is the test stand-in."""
    import pandas as pd
    from pipeline.control.haarn import TrainingRange
    from pipeline.deploy.int8_reference import Int8Reference
    from pipeline.learn.model import HaarnPredictor
    from pipeline.physics import atmosphere, plant
    from pipeline.deploy.quantize import extract_int8_model, quantize_core
    from pipeline.learn.train import TrainConfig, train_haarn
    from tests.test_control_haarn import RANGE, physics_standin

    P = PlantParams()
    rng = np.random.default_rng(5)
    n = 900
    alt = rng.uniform(-200.0, 5800.0, n)
    isa = atmosphere.isa(alt)
    temp = isa.temp_k - 273.15 + rng.uniform(-8.0, 25.0, n)      # covers Table 1's 10 °C at 4000 m (ISA + 21)
    df = pd.DataFrame({"thrust_req_n": rng.uniform(55.0, 115.0, n), "pressure_pa": isa.pressure_pa,
                       "amb_temp_c": temp, "rh_pct": rng.uniform(20.0, 60.0, n),
                       "motor_temp_c": rng.uniform(-20.0, 95.0, n)})
    rho = atmosphere.air_density(df.pressure_pa.to_numpy(), temp, df.rh_pct.to_numpy())
    op = plant.best_pitch_for_thrust(df.thrust_req_n.to_numpy(), rho, temp, df.motor_temp_c.to_numpy(), 44.4, P,
                                     pitch_grid_deg=np.arange(0.0, 30.1, 1.0))
    df["omega_opt_rpm"], df["pitch_opt_deg"] = op.omega_rpm, op.pitch_deg
    df["current_limit_a"], df["current_safe_a"] = 70.0, 75.0
    cfg = TrainConfig(seed=3, epochs=20, batch_size=64, early_stopping_patience=20)
    res = train_haarn(df.iloc[:700].reset_index(drop=True), df.iloc[700:].reset_index(drop=True), cfg,
                      progress=False)
    fp32 = HaarnPredictor(res.model)
    qcore = quantize_core(res.model, df[list(fp32.input_columns)].to_numpy(np.float32), "qnnpack")
    int8 = Int8Reference(extract_int8_model(qcore, res.model))
    return EC.Models(fp32, int8, TrainingRange.from_model(fp32), physics_standin, RANGE)


@pytest.fixture(scope="module")
def tiny():
    return tiny_models()


def test_tiny_fp32_and_int8_are_distinct_models_of_the_same_inputs(tiny):
    m = tiny
    x = np.array([[81.7, 61640.0, -11.0, 40.0, 30.0], [60.0, 101325.0, 15.0, 40.0, 20.0]])
    y32, y8 = m.haarn_fp32(x), m.haarn_int8(x)
    assert not np.array_equal(y32, y8)                        # not one stand-in twice
    assert np.all(np.abs(y32[:, 0] - y8[:, 0]) < 150.0)       # ... but the same model, quantized
    assert type(m.haarn_int8).__name__ == "Int8Reference"


@pytest.fixture(scope="module")
def quick_stage(tmp_path_factory):
    """One reduced stage run (a small real `haarn` FP32 + its INT8 integer reference, the paper variant as the
    stand-in, true plant as the calibrated one, 2 seeds, 2 worker processes), logging onto a run of a temporary
    MLflow store; outputs under a tmp root."""
    import mlflow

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
            # as the stage runs (params.yaml): no wall-clock deadline, so a loaded machine cannot change what
            # the guard decides; the deadline itself is tested with an injected clock (test_control_haarn)
            "guard": {"deadline_ms": float("inf")},
            "table1": {"duration_s": 4.0, "steady_from_s": 2.0}, "table2": {"hover_s": 0.5, "step_s": 1.5},
            "table3": {"duration_s": 30.0, "leap": leap},
            "sweep": {"duration_s": 4.0, "steady_from_s": 2.0, "leap": leap},
            "faults": {"duration_s": 6.0, "start_s": 1.0, "length_s": 4.0},    # > gps_timeout_s
            "envelope": {"rig_s": 2.0, "rig_steady_from_s": 1.0, "mass_step_kg": 4.0, "alt_step_m": 3000.0,
                         "thermal_duration_s": 30.0, "thermal_mass_step_kg": 8.0, "seeds": 1,
                         "leap": {"settle_s": 2.0, "leap_s": 20.0, "burst_s": 0.5}}}}
        P = PlantParams()
        metrics = run_stage(root, params, models=tiny_models(), calibrated=P, true_params=P, out_root=root)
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
    assert set(m["by_altitude"]) == set(ES.CONTROLLERS)
    def finite(v):     # a value, not a type: NaN (written as null) or inf fails
        return isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)

    for c in ES.CONTROLLERS:
        assert set(ALTS) <= set(m["by_altitude"][c]), (c, sorted(m["by_altitude"][c]))
        for a in ALTS:
            v = m["by_altitude"][c][a]
            for f in ("ete_g_per_w", "thrust_loss_pct", "motor_temp_peak_c", "ete_share_of_bound_pct"):
                assert finite(v[f]) and finite(v[f"{f}_ci95"]) and v[f"{f}_ci95"] >= 0, (c, a, f, v.get(f))
            assert 2.0 < v["ete_g_per_w"] < 40.0 and -50.0 < v["motor_temp_peak_c"] < 150.0, (c, a, v)
            assert 50.0 < v["ete_share_of_bound_pct"], (c, a, v)
    for t in ("table1", "table2", "table3"):
        assert set(m["scenarios"][t]) == set(ES.CONTROLLERS), t
    assert set(m["scenarios"]["table4"]) == {"haarn_fp32", "haarn_int8"}
    for t, figs in (("table1", ["thrust_loss_pct", "avg_speed_rpm", "avg_current_a", "rpi_n", "ete_share_of_bound_pct"]),
                    ("table2", ["rise_time_s"]),
                    ("table3", ["motor_temp_peak_c", "time_to_protection_min", "temp_rise_rate_c_per_min"]),
                    ("table4", ["thrust_loss_pct", "ete_g_per_w", "motor_temp_peak_c", "ete_share_of_bound_pct"])):
        for c, vals in m["scenarios"][t].items():
            for f in figs:
                assert finite(vals[f]) and finite(vals[f"{f}_ci95"]), (t, c, f, vals.get(f))
    # FP32 and INT8 are two models: Table 4 does not compare a model with itself
    t4 = m["scenarios"]["table4"]
    assert t4["haarn_fp32"]["ete_g_per_w"] != t4["haarn_int8"]["ete_g_per_w"]
    bc = m["bound_check"]
    assert bc["runs"] > 0 and bc["runs_without_bound"] == 0
    assert bc["runs_above_bound"] == 0 and bc["max_share_pct"] <= 100.0          # every run, no slack
    assert len(bc["per_run"]) == bc["runs"] and all(
        x["share_of_bound_pct"] <= 100.0 and np.isfinite(x["transient_pct"]) and np.isfinite(x["delta_ke_j"])
        for x in bc["per_run"])
    dg = m["haarn_diagnostics"]
    assert dg["haarn_fp32"]["static_loop_gain"] == 0.0 and dg["haarn_fp32"]["mode"] == "direct"
    assert finite(dg["haarn_paper"]["static_loop_gain"]) and dg["haarn_paper"]["mode"] == "feedforward"
    assert set(m["guard_fallbacks"]) == {"gps_outage", "baro_spike", "nan_sensor", "stuck_esc"}
    # every fault of a quantity `haarn` reads trips its guard; a GPS outage does not (`haarn` reads no fused
    # quantity: the GPS-age check guards H_fusion, tests/test_control_haarn.py), and the vehicle still holds altitude
    assert all(isinstance(v, int) and v >= 1 for k, v in m["guard_fallbacks"].items() if k != "gps_outage"), \
        m["guard_fallbacks"]
    assert m["guard_fallbacks"]["gps_outage"] == 0 and m["fault_outcomes"]["gps_outage"]["max_alt_error_m"] < 10.0
    assert all(o["crashed"] == 0 for o in m["fault_outcomes"].values())
    for c in ES.CONTROLLERS:
        for mode in ("closed_loop", "static"):
            assert set(m["envelope"][c][mode]) == {"ceiling_m_at_50kg", "mtom_kg_at_4000m", "mtom_kg_at_4500m",
                                                   "thermal_mass_kg_4500m_5c"}, (c, mode)
        assert all(finite(v) for v in m["envelope"][c]["static"].values()), m["envelope"][c]
    assert m["envelope"]["oracle"]["static"]["mtom_kg_at_4500m"] > m["envelope"]["pid"]["static"]["mtom_kg_at_4500m"]
    md = (root / "reports" / "evaluation.md").read_text()
    assert "share of the bound" in md and "paper" in md and "Loop gain" in md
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
    for c in ES.CONTROLLERS:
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
    # no wall-clock deadline: a loaded machine must not make the two paths differ (the deadline path is tested
    # with an injected clock in tests/test_control_haarn.py)
    cfg = ES.merge(ES.DEFAULTS, {"seeds": 2, "table1": {"duration_s": 1.5, "steady_from_s": 0.5},
                               "table2": {"hover_s": 0.5, "step_s": 0.5},
                               "faults": {"duration_s": 1.5, "start_s": 0.5, "length_s": 0.5},
                               "guard": {"deadline_ms": float("inf")}})
    models = EC.Models(physics_standin, rowwise_standin, RANGE, physics_standin, RANGE)
    kw = dict(controllers=("pid", "haarn_paper", "haarn_fp32", "haarn_int8", "oracle"),
              tables=("table1", "table2", "faults"))
    _, ref = ER.run_all(cfg, P, P, models, 2, workers=1, batched=False, **kw)
    _, bat = ER.run_all(cfg, P, P, models, 2, workers=2, batched=True, **kw)
    assert list(ref) == list(bat)
    for table in ref:
        assert len(ref[table]) == len(bat[table]) > 0
        for a, b in zip(ref[table], bat[table]):
            assert (a.scenario, a.controller, a.seed, a.crashed) == (b.scenario, b.controller, b.seed, b.crashed)
            pd.testing.assert_frame_equal(a.ticks, b.ticks, check_exact=True)
            assert a.fallback_events == b.fallback_events


def test_guard_and_loop_gain_tables_render_line_for_line():
    """The nominal-guard and loop-gain sections of reports/evaluation.md (one table helper), cell for cell."""
    from pipeline.evaluation.report import _md_diagnostics, _md_guard_and_bound

    gn = {"haarn_fp32": {"table1": {"runs": 5, "trips": {}, "pid_ticks": 3, "pid_tick_share": 0.0125,
                                    "conflicts": 29, "conflict_ticks": 161, "demand_saturated_ticks": 2,
                                    "thermal_steer_ticks": 7}}}
    assert _md_guard_and_bound({"guard_nominal": gn}) == [
        "## Guard in the nominal scenarios (no injected fault)", "",
        "| model | scenario | runs | trips by reason | ticks in pure PID (share) | I_limit/thrust conflicts (ticks) "
        "| ticks with the demand above capacity | ticks on the thermal rule |", "|---|---|---|---|---|---|---|---|",
        "| haarn_fp32 | table1 | 5 | — | 3 (1.2 %) | 29 (161) | 2 | 7 |", ""]
    dg = {"haarn_paper": {"mode": "feedforward", "inputs": ["alt_m", "omega_rpm"], "static_loop_gain": 1.1875,
                          "domega_opt_domega": 0.246, "domega_opt_dcurrent_rpm_per_a": float("nan")}}
    lines = _md_diagnostics({"haarn_diagnostics": dg, "scenarios": {"table1": {"haarn_paper": {"omega_sp_std_rpm": 60.2}}}})
    assert lines[0] == "## Loop gain of the learned controllers (Table 1 hover point, 4000 m)" and lines[1] == ""
    assert lines[2].startswith("G = Δω_sp/Δω") and lines[3] == ""
    assert lines[4:] == ["| controller | mode | inputs | G | ∂ω_opt/∂ω | ∂ω_opt/∂I (rpm/A) | ω_sp spread, Table 1 (rpm) |",
                         "|---|---|---|---|---|---|---|",
                         "| haarn_paper | feedforward | alt_m, omega_rpm | 1.188 | 0.246 | — | 60 |", "",
                         "- `haarn_paper`: G = 1.188 > 1 — a statically unstable set-point loop (a speed error comes "
                         "back amplified). What cuts it is the current clamp: its learned I_limit used as the ESC clamp "
                         "(§3.5 deployment) pins the current. The trace of one seed, and why Table 1's climb rate is "
                         "the recovery: docs/evaluation.md.", ""]
    # the sentence follows G: below 1 the loop contracts (no "unstable" claim)
    dg["haarn_paper"]["static_loop_gain"] = 0.7
    low = _md_diagnostics({"haarn_diagnostics": dg, "scenarios": {"table1": {}}})
    assert low[-2] == "- `haarn_paper`: G = 0.700 < 1 — the loop through the plant contracts." and \
        not any("unstable set-point loop (" in x for x in low)


def test_envelope_gain_table_says_whose_set_point_haarn_flies_and_the_oracle_share_is_beside_the_bound():
    """Review of issue 11: the MTOM gain note follows `haarn_demand_cap` (the rule's set-point at "max_thrust", the
    network's at "capacity"), and the sweep's share of the oracle's ETE is computed from by_altitude."""
    from pipeline.evaluation.report import envelope_markdown, ete_share_of_oracle

    env = {"_mtom_gain_4500m": {"closed_loop": {"best_fixed": "pid", "best_fixed_mtom_kg": 80.0,
                                                "gain_kg": {"haarn_fp32": 7.0, "oracle": 8.0},
                                                "share_of_oracle_gain_pct": {"haarn_fp32": 87.5, "oracle": 100.0}}}}
    rule = "\n".join(envelope_markdown(env, {"haarn_demand_cap": "max_thrust"}))
    net = "\n".join(envelope_markdown(env, {"haarn_demand_cap": "capacity"}))
    assert "flies the capacity rule's set-point" in rule and "not the network's" in rule and "docs/evaluation.md" in rule
    assert "flies the capacity rule's set-point" not in net and "its network's collective is flown" in net
    by = {"oracle": {"0": {"ete_g_per_w": 8.0}, "4000": {"ete_g_per_w": 6.0}},
          "haarn_paper": {"0": {"ete_g_per_w": 7.0}, "4000": {"ete_g_per_w": 5.4}}}
    assert ete_share_of_oracle({"by_altitude": by}, "haarn_paper") == pytest.approx({"0": 87.5, "4000": 90.0})


def _leap_ticks(settle_s: float, burst_climb_mps: float, settle_climb_mps: float) -> pd.DataFrame:
    """Synthetic sweep ticks: a 20 Hz settle window climbing at ``settle_climb_mps``, a leap row, a 1-s burst climbing
    at ``burst_climb_mps``, another leap and burst (the altitude frozen during the leaps)."""
    rows, h = [], 0.0
    for t in np.arange(0.0, settle_s + 1e-9, 0.05):
        rows.append((t, h, False))
        h += settle_climb_mps * 0.05
    t0 = settle_s + 120.0
    for k in range(2):
        rows.append((t0 - 0.05, h, True))
        for t in np.arange(t0, t0 + 1.0 + 1e-9, 0.05):
            rows.append((t, h, False))
            h += burst_climb_mps * 0.05
        t0 += 121.0
    d = pd.DataFrame(rows, columns=["t_s", "alt_m", "leap"])
    n = len(d)
    for c in ("thrust_req_n", "thrust_n", "p_elec_w", "omega_rpm", "motor_phase_current_a", "pitch_deg",
              "omega_sp_rpm"):
        d[c] = 1.0
    return d


def test_sweep_climb_is_the_settle_window_and_the_bursts_are_reported_beside_it():
    d = _leap_ticks(30.0, burst_climb_mps=0.4, settle_climb_mps=0.01)
    m = EM.steady_metrics(d, 10.0, climb_until_s=30.0)
    assert m["climb_rate_mps"] == pytest.approx(0.01, abs=1e-9)
    assert m["climb_rate_bursts_mps"] == pytest.approx(0.4, abs=1e-9)
    both = EM.steady_metrics(d, 10.0)            # the figure before: every full-rate tick, bursts included
    assert 0.01 + 1e-3 < both["climb_rate_mps"] < 0.4 and "climb_rate_bursts_mps" not in both
    sw = ES.stage_config({})["sweep"]
    assert sw["leap"]["settle_s"] - sw["steady_from_s"] >= 20.0     # the climb window: a continuous 20-s hold


def test_sweep_by_altitude_reads_the_climb_over_the_settle_window_only():
    sw = ES.stage_config({})["sweep"]
    d = _leap_ticks(sw["leap"]["settle_s"], burst_climb_mps=0.4, settle_climb_mps=-0.02)
    d["thrust_dem_n"], d["motor_temp_c"], d["surface_meas_c"], d["haarn_active"] = 1.0, 20.0, 20.0, False
    d["p_bound_w"] = np.nan

    class R:
        scenario, controller, ticks, protection_s = "sweep_0", "pid", d, None
    sc = ES.scenarios(ES.stage_config({}), PlantParams())["sweep"][0]
    by = EM._by_altitude({"sweep": [sc]}, {"sweep": [R()]}, ES.stage_config({}))
    assert by["pid"]["0"]["climb_rate_mps"] == pytest.approx(-0.02, abs=1e-9)
    assert by["pid"]["0"]["climb_rate_bursts_mps"] == pytest.approx(0.4, abs=1e-9)
