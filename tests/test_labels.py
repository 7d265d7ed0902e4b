"""ETE labels are optimal on the model they come from; thermal limits bound the temperature; bad rows counted."""
import json
import os
import threading
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from scipy import integrate

from pipeline.labels import thermal_limit
from pipeline.io.manifest import ManifestError
from pipeline.labels import search
from pipeline.labels.audit import optimality_gaps
from pipeline.labels.frame import label_frame
from pipeline.labels.problem import LABEL_COLUMNS, LabelConfig, LabelError, LabelInputs
from pipeline.labels.run import run_stage
from pipeline.labels.search import label_arrays
from pipeline.ledger import Ledger
from pipeline.physics import atmosphere, motor, plant
from pipeline.physics.params import G0_MPS2, PlantParams

# The labeler works on a *calibrated* plant: use one that differs from the simulator's truth, as a fit would.
CALIBRATED = PlantParams().replace(rotor={"cd0": 0.0118, "lift_slope_per_rad": 5.55},
                                   motor={"r20_ohm": 0.032, "k_e_nms": 2.2e-4},
                                   thermal={"c_th_j_per_k": 760.0, "r_forced_k_per_w": 0.6})
CONFIG = LabelConfig()


def random_states(n, seed, thrust_range=(20.0, 260.0)):
    """Environments 0-5500 m (ISA +-), loads from light hover to beyond the rotor's capability."""
    rng = np.random.default_rng(seed)
    isa = atmosphere.isa(rng.uniform(0.0, 5500.0, n))
    temp = isa.temp_k - 273.15 + rng.uniform(-10.0, 15.0, n)
    rho = atmosphere.air_density(isa.pressure_pa, temp, rng.uniform(10.0, 90.0, n))
    return LabelInputs(rng.uniform(*thrust_range, n), np.asarray(rho), temp,
                       temp + rng.uniform(0.0, 70.0, n), rng.uniform(36.0, 50.0, n),
                       rng.uniform(1500.0, 3500.0, n))


@pytest.fixture(scope="module")
def labelled():
    inp = random_states(220, seed=11)
    out, stats = label_arrays(inp, CALIBRATED, CONFIG)
    return inp, out, stats


def test_labels_are_optimal_against_a_continuous_optimizer(labelled):
    inp, out, _ = labelled
    audit = optimality_gaps(inp, out, CALIBRATED, range(len(inp)))
    gaps = audit["gaps_pct"]
    n_infeasible = int((~out["label_feasible"]).sum())
    assert len(gaps) >= 100 and n_infeasible >= 20      # both regimes are exercised
    assert max(gaps) <= 0.1, f"optimizer beat the label by {max(gaps):.4f} %"
    assert audit["infeasible_disagreements"] == 0       # the optimizer finds no feasible pair either


def test_labels_deliver_the_thrust_and_are_feasible_on_the_plant(labelled):
    inp, out, stats = labelled
    ok = out["label_feasible"]
    op = plant.steady_state(out["omega_opt_rpm"], out["pitch_opt_deg"], inp.density_kgm3, inp.temp_c,
                            inp.motor_temp_c, inp.bus_voltage_v, CALIBRATED)
    assert op.feasible.all()                                       # max-thrust pairs are feasible too
    rel = np.abs(op.thrust_n[ok] - inp.thrust_req_n[ok]) / inp.thrust_req_n[ok]
    assert rel.max() < 1e-4 < CONFIG.thrust_tol_frac
    np.testing.assert_allclose(op.ete_g_per_w, out["ete_opt_g_per_w"], rtol=1e-12)
    assert stats["domega_rpm"] <= 10.0


def test_infeasible_is_flagged_with_the_max_thrust_pair(labelled):
    inp, out, _ = labelled
    bad = ~out["label_feasible"]
    assert bad.sum() > 0
    assert set(out["label_reason"][bad]) == {"thrust_unreachable"}
    assert (out["thrust_opt_n"][bad] < inp.thrust_req_n[bad]).all()
    # No feasible pitch on a coarse check gives more thrust than the returned pair (allowing the table step).
    for k in np.flatnonzero(bad)[:5]:
        best = 0.0
        for d in np.arange(0.0, 30.01, 0.5):
            w = np.linspace(500, 6000, 400)
            op = plant.steady_state(w, d, inp.density_kgm3[k], inp.temp_c[k], inp.motor_temp_c[k],
                                    inp.bus_voltage_v[k], CALIBRATED)
            if op.feasible.any():
                best = max(best, op.thrust_n[op.feasible].max())
        assert out["thrust_opt_n"][k] >= 0.98 * best


def test_loss_power_inverts_the_motor_model():
    om, cur, temp = np.array([1500.0, 3000.0]), np.array([10.0, 60.0]), np.array([20.0, 80.0])
    p = CALIBRATED
    q = cur * p.motor.kt_nm_per_a - motor.loss_torque_nm(om * np.pi / 30, p.motor)
    np.testing.assert_allclose(motor.motor_point(om, q, temp, p.motor).current_a, cur, rtol=1e-12)
    np.testing.assert_allclose(thermal_limit.loss_power_w(cur, om, temp, p),
                               motor.motor_point(om, q, temp, p.motor).p_loss_w)


def _ode_end_temperature(current, omega, t0, tenv, r_th, horizon, params):
    c = params.thermal.c_th_j_per_k
    rhs = lambda t, y: [(thermal_limit.loss_power_w(current, omega, y[0], params) - (y[0] - tenv) / r_th) / c]
    sol = integrate.solve_ivp(rhs, (0.0, horizon), [t0], rtol=1e-10, atol=1e-10)
    return sol.y[0, -1]


def test_thermal_limit_bounds_the_temperature(labelled):
    inp, out, _ = labelled
    cfg = CONFIG.thermal
    limit = cfg.t_max_safe_c - cfg.margin_c
    state = out["current_limit_state"]
    interior = np.flatnonzero(state == thermal_limit.STATE_INTERIOR)
    assert len(interior) >= 50
    r_th = thermal_limit.sample_thermal_resistance(inp.density_kgm3, inp.thrust_req_n, CALIBRATED)
    for k in interior[:40]:
        args = (inp.omega_rpm[k], inp.motor_temp_c[k], inp.temp_c[k], r_th[k], cfg.horizon_s, CALIBRATED)
        i_lim = out["current_limit_a"][k]
        assert _ode_end_temperature(i_lim, *args) <= limit + 1e-3
        assert _ode_end_temperature(1.02 * i_lim, *args) > limit
    # I_safe (no margin) is the looser, hard limit; both stay within [I_min, I_max].
    assert (out["current_safe_a"] >= out["current_limit_a"] - 1e-9).all()
    assert (out["current_limit_a"] >= cfg.i_min_a).all()
    assert (out["current_limit_a"] <= CALIBRATED.motor.i_max_a).all()


def test_thermal_limit_is_lower_when_thinner_air_and_hotter_motor():
    cfg = CONFIG.thermal
    i_sea, _ = thermal_limit.current_limit(3000.0, 40.0, 10.0, 1.225, 80.0, CALIBRATED, cfg)
    i_alt, _ = thermal_limit.current_limit(3000.0, 40.0, 10.0, 0.75, 80.0, CALIBRATED, cfg)
    i_hot, _ = thermal_limit.current_limit(3000.0, 75.0, 10.0, 1.225, 80.0, CALIBRATED, cfg)
    i_over, state = thermal_limit.current_limit(3000.0, 99.0, 10.0, 1.225, 80.0, CALIBRATED, cfg)
    assert i_alt < i_sea and i_hot < i_sea
    assert state[()] == thermal_limit.STATE_FLOOR and i_over == cfg.i_min_a


def _flight_frame(n=300, seed=3):
    rng = np.random.default_rng(seed)
    isa = atmosphere.isa(np.full(n, 4000.0))
    return pd.DataFrame({
        "session": ["f1"] * n, "t_ns": np.arange(n, dtype=np.int64) * 50_000_000,
        "pressure_pa": isa.pressure_pa + rng.normal(0, 10, n), "amb_temp_c": rng.normal(0.0, 1.0, n),
        "rh_pct": rng.uniform(20, 80, n), "motor_temp_c": rng.uniform(20, 70, n),
        "omega_rpm": rng.uniform(2200, 2800, n), "esc_input_current_a": rng.uniform(20, 40, n),
        "battery_voltage_v": rng.uniform(42, 48, n), "voltage_v": rng.uniform(42, 48, n),
        "az_mps2": rng.normal(0, 0.3, n), "vz_mps": rng.normal(0, 0.5, n), "alt_fused_m": np.full(n, 4000.0)})


def test_label_frame_counts_removed_rows_and_computes_flight_thrust():
    df = _flight_frame()
    df.loc[3, "pressure_pa"] = np.nan
    df.loc[5, "az_mps2"] = np.nan
    df.loc[7, "motor_temp_c"] = np.nan
    led = Ledger("f", "label")
    out, stats = label_frame(df, CALIBRATED, CONFIG, "flight", mass_kg=42.0, ledger=led, grid_period_ns=50_000_000)
    assert led.rows_in == 300 and led.rows_out == 297 == len(out)
    assert led.removed["missing_pressure_pa"] == 1 and led.removed["missing_motor_temp_c"] == 1
    assert led.removed["missing_thrust_req"] == 1
    hover = 42.0 * G0_MPS2 / 6
    assert abs(np.median(out["thrust_req_n"]) - hover) / hover < 0.02
    for col in LABEL_COLUMNS:
        assert col in out.columns
    assert stats["bus_voltage_column"] == "battery_voltage_v"


def test_flight_without_mass_is_a_clear_error():
    with pytest.raises(LabelError, match="mass_kg"):
        label_frame(_flight_frame(20), CALIBRATED, CONFIG, "flight", mass_kg=None, grid_period_ns=50_000_000)


def test_chamber_thrust_comes_from_the_load_cell():
    df = _flight_frame(50).drop(columns=["az_mps2"])
    df["thrust_n"] = 90.0
    out, _ = label_frame(df, CALIBRATED, CONFIG, "chamber", grid_period_ns=50_000_000)
    assert np.allclose(out["thrust_req_n"], 90.0)
    assert np.allclose(out["thrust_opt_n"][out["label_feasible"]], 90.0, rtol=1e-4)


def _manifest(cid, vehicle):
    """A valid campaign.yaml (its files need not exist for the label stage) with the given vehicle section."""
    return f"id: {cid}\nkind: flight\nfiles: [{{path: '*.mcap', format: mcap}}]\nstreams: {{}}\nvehicle: {vehicle}\n"


def _ok_alignment(root, cid):
    """The prepare stage's verdict file, ``ok`` (the label gate fails closed without it)."""
    d = root / "data" / "interim" / cid / "prepare"
    d.mkdir(parents=True, exist_ok=True)
    (d / "alignment_verdict.json").write_text(json.dumps({"verdict": "ok", "streams": {"esc": "ok"},
                                                          "labels_allowed": True}))


def test_stage_writes_labels_and_metrics(tmp_path):
    root = tmp_path
    (root / "dvc.yaml").write_text("stages: {}\n")
    (root / "params.yaml").write_text(
        "seed: 1\ncampaigns:\n  f1: {kind: flight, raw: data/raw/f1}\n  f2: {kind: flight, raw: data/raw/f2}\n"
        "labels: {chunk: 100, workers: 2, audit_samples: 5}\n")
    (root / "models" / "vehicles").mkdir(parents=True)
    (root / "models" / "vehicles" / "haarn-hex-50kg.json").write_text(json.dumps(
        {"plant": CALIBRATED.to_dict(), "fit": {"calibrated": True, "campaigns": ["ch"]}}))
    for cid in ("f1", "f2"):
        (root / "data" / "interim" / cid).mkdir(parents=True)
        _flight_frame(250).to_parquet(root / "data" / "interim" / cid / "fused.parquet")
        (root / "data" / "raw" / cid).mkdir(parents=True)
        _ok_alignment(root, cid)
    # the label stage reads the manifest through io.manifest.load_manifest; it needs no raw file (none here)
    (root / "data" / "raw" / "f1" / "campaign.yaml").write_text(_manifest("f1", "{mass_kg: 42.0, n_rotors: 6}"))
    m1 = run_stage("f1", root)
    assert m1["samples"] == 250 and m1["skipped"] is None
    for key in ("samples", "infeasible", "grid_domega_rpm", "grid_ddelta_deg", "labels_per_s",
                "optimality_gap_max_pct"):
        assert key in m1
    m2 = run_stage("f2", root)              # no manifest mass: skipped, recorded, empty output
    assert m2["samples"] == 0 and "mass_kg" in m2["skipped"]
    led = json.loads((root / "data" / "labeled" / "f2" / "ledger" / "label.json").read_text())
    assert led["skipped"] and led["rows_in"] == 250 and led["removed"]["campaign_skipped"] == 250
    assert len(pd.read_parquet(root / "data" / "labeled" / "f1" / "labeled.parquet")) == 250
    lab1 = pd.read_parquet(root / "data" / "labeled" / "f1" / "labeled.parquet")
    assert set(lab1["vehicle"]) == {"haarn-hex-50kg"} and m1["plant_calibrated"] is True
    led1 = json.loads((root / "data" / "labeled" / "f1" / "ledger" / "label.json").read_text())
    assert any("calibrated from chamber campaign(s) ch" in n for n in led1["notes"])


def test_labels_of_an_uncalibrated_vehicle_say_so_in_ledger_metrics_and_campaign_list(tmp_path, monkeypatch):
    root = tmp_path
    (root / "dvc.yaml").write_text("stages: {}\n")
    (root / "params.yaml").write_text(
        "seed: 1\nvehicles:\n  small: {file: vehicles/small.yaml}\n"
        "campaigns:\n  f1: {kind: flight, raw: data/raw/f1, vehicle: small}\nlabels: {chunk: 100, workers: 1}\n")
    (root / "models" / "vehicles").mkdir(parents=True)
    (root / "models" / "vehicles" / "small.json").write_text(json.dumps(
        {"vehicle": "small", "plant": CALIBRATED.to_dict(),
         "fit": {"calibrated": False, "campaigns": [], "reason": "no chamber campaign names vehicle 'small'"}}))
    (root / "data" / "interim" / "f1").mkdir(parents=True)
    _flight_frame(50).to_parquet(root / "data" / "interim" / "f1" / "fused.parquet")
    (root / "data" / "raw" / "f1").mkdir(parents=True)
    (root / "data" / "raw" / "f1" / "campaign.yaml").write_text(_manifest("f1", "{name: small, mass_kg: 42.0}"))
    _ok_alignment(root, "f1")
    m = run_stage("f1", root)
    assert m["samples"] == 50 and m["plant_calibrated"] is False and m["vehicle"] == "small"
    led = json.loads((root / "data" / "labeled" / "f1" / "ledger" / "label.json").read_text())
    assert any("NOT CALIBRATED" in n and "datasheet" in n for n in led["notes"]), led["notes"]
    from pipeline import cli

    status = cli.campaign_status(root, "f1", {"kind": "flight", "raw": "data/raw/f1", "vehicle": "small"})
    assert status["plant_calibrated"] is False and "NOT CALIBRATED" in status["plant"]
    assert "uncalibrated datasheet plant" in status["plant"]
    # The manifest and params.yaml must agree on the vehicle.
    (root / "data" / "raw" / "f1" / "campaign.yaml").write_text(_manifest("f1", "{name: other, mass_kg: 42.0}"))
    with pytest.raises(LabelError, match="vehicle.name 'other'"):
        run_stage("f1", root)
    # A manifest the ingest would refuse is refused here too, with the manifest loader's sentence (not a bare
    # float() error): one reader of campaign.yaml for every stage.
    (root / "data" / "raw" / "f1" / "campaign.yaml").write_text(_manifest("f1", "{name: small, mass_kg: heavy}"))
    with pytest.raises(ManifestError, match=r"campaign.yaml: vehicle.mass_kg: 'heavy' is not a number"):
        run_stage("f1", root)
    (root / "data" / "raw" / "f1" / "campaign.yaml").write_text(_manifest("f1", "{name: small, mass_kg: 42.0, "
                                                                            "wheels: 4}"))
    with pytest.raises(ManifestError, match="vehicle: unknown key .wheels."):
        run_stage("f1", root)


def test_thinning_keeps_every_kth_tick_per_session_and_counts_the_rest():
    from pipeline.labels.frame import thin_ticks

    df = pd.DataFrame({"session": ["a"] * 25 + ["b"] * 7, "t_ns": np.arange(32, dtype=np.int64)})
    led = Ledger("c", "label").start(len(df))
    out = thin_ticks(df, 10, led, 50_000_000)
    assert out["t_ns"].tolist() == [0, 10, 20, 25]          # positions 0, 10, 20 of a; 0 of b
    assert led.removed["thinned"] == 28
    led.finish(len(out))                                      # rows in = rows out + removed, or it raises
    led1 = Ledger("c", "label").start(len(df))
    assert len(thin_ticks(df, 1, led1, 50_000_000)) == len(df) and led1.removed["thinned"] == 0


def test_label_all_runs_in_threads_and_its_labels_do_not_depend_on_workers_or_chunk(monkeypatch):
    """label_all's threads (issue 15): the same labels, bit for bit, as one worker in one chunk, the chunks run
    in the pool's threads, and no process is forked (there is no pool of processes to outlive the stage)."""
    inp = random_states(480, seed=5)
    one, stats_one = search.label_all(inp, CALIBRATED, replace(CONFIG, workers=1, chunk=480), progress=False)
    assert {"ok", "thrust_unreachable"} <= set(one["label_reason"])       # fallback and search paths both run
    threads = set()

    def recording(batch, *args):
        threads.add(threading.current_thread().name)
        return label_arrays(batch, *args)

    def no_fork(*_a, **_k):
        raise AssertionError("label_all forked a process")

    monkeypatch.setattr(search, "label_arrays", recording)
    monkeypatch.setattr(os, "fork", no_fork)
    two, stats_two = search.label_all(inp, CALIBRATED, replace(CONFIG, workers=2, chunk=70), progress=False)
    assert threads and all(t.startswith("labels") for t in threads), threads
    assert set(two) == set(one) and stats_two == stats_one
    for k, v in one.items():
        np.testing.assert_array_equal(two[k], v, err_msg=k)


def _failed_alignment(root, cid, allowed):
    d = root / "data" / "interim" / cid / "prepare"
    d.mkdir(parents=True, exist_ok=True)
    (d / "alignment_verdict.json").write_text(json.dumps(
        {"verdict": "failed", "streams": {"baro": "failed", "esc": "ok"}, "labels_allowed": allowed}))


def test_failed_alignment_is_a_skip_reason_beside_the_others_and_labels_made_anyway_say_so(tmp_path):
    root = tmp_path
    (root / "dvc.yaml").write_text("stages: {}\n")
    (root / "params.yaml").write_text(
        "seed: 1\ncampaigns:\n  f1: {kind: flight, raw: data/raw/f1}\n  f2: {kind: flight, raw: data/raw/f2}\n"
        "labels: {chunk: 100, workers: 1}\n")
    (root / "models" / "vehicles").mkdir(parents=True)
    (root / "models" / "vehicles" / "haarn-hex-50kg.json").write_text(json.dumps(
        {"plant": CALIBRATED.to_dict(), "fit": {"calibrated": True, "campaigns": ["ch"]}}))
    for cid in ("f1", "f2"):
        (root / "data" / "interim" / cid).mkdir(parents=True)
        _flight_frame(60).to_parquet(root / "data" / "interim" / cid / "fused.parquet")
        (root / "data" / "raw" / cid).mkdir(parents=True)
    # f2: no manifest mass AND a failed alignment: both reasons are given (the alignment one used to be dropped)
    _failed_alignment(root, "f2", allowed=False)
    m2 = run_stage("f2", root)
    assert m2["samples"] == 0 and "mass_kg" in m2["skipped"] and "clock alignment verdict failed" in m2["skipped"]
    assert "streams baro" in m2["skipped"]
    # f1: labeled despite the failed alignment (label_if_failed: true): the ledger says so
    (root / "data" / "raw" / "f1" / "campaign.yaml").write_text(_manifest("f1", "{mass_kg: 42.0, n_rotors: 6}"))
    _failed_alignment(root, "f1", allowed=True)
    m1 = run_stage("f1", root)
    assert m1["samples"] == 60 and m1["skipped"] is None
    led = json.loads((root / "data" / "labeled" / "f1" / "ledger" / "label.json").read_text())
    assert any("FAILED clock alignment" in n and "baro" in n and "label_if_failed" in n for n in led["notes"])
    # not allowed: skipped with the alignment reason alone
    _failed_alignment(root, "f1", allowed=False)
    m1 = run_stage("f1", root)
    assert m1["samples"] == 0 and m1["skipped"].startswith("clock alignment verdict failed")


def test_a_missing_alignment_verdict_fails_closed(tmp_path):
    """Without prepare/alignment_verdict.json the gate cannot tell ``ok`` from ``failed``: the campaign is skipped
    with a reason naming the file and the prepare stage (it used to be labeled as if ``ok``)."""
    root = tmp_path
    (root / "dvc.yaml").write_text("stages: {}\n")
    (root / "params.yaml").write_text("seed: 1\ncampaigns:\n  f1: {kind: flight, raw: data/raw/f1}\n"
                                      "labels: {chunk: 100, workers: 1}\n")
    (root / "models" / "vehicles").mkdir(parents=True)
    (root / "models" / "vehicles" / "haarn-hex-50kg.json").write_text(json.dumps(
        {"plant": CALIBRATED.to_dict(), "fit": {"calibrated": True, "campaigns": ["ch"]}}))
    (root / "data" / "interim" / "f1").mkdir(parents=True)
    _flight_frame(60).to_parquet(root / "data" / "interim" / "f1" / "fused.parquet")
    (root / "data" / "raw" / "f1").mkdir(parents=True)
    (root / "data" / "raw" / "f1" / "campaign.yaml").write_text(_manifest("f1", "{mass_kg: 42.0, n_rotors: 6}"))
    m = run_stage("f1", root)
    assert m["samples"] == 0
    assert "(data/interim/f1/prepare/alignment_verdict.json is missing)" in m["skipped"]    # repo-relative
    assert "dvc repro prepare@f1" in m["skipped"] and str(tmp_path) not in m["skipped"]
    (root / "data" / "interim" / "f1" / "prepare").mkdir()
    (root / "data" / "interim" / "f1" / "prepare" / "alignment_verdict.json").write_text('{"verdict": "ok"')
    m = run_stage("f1", root)                          # a truncated file: skipped, saying so, no traceback
    assert m["samples"] == 0 and "alignment_verdict.json is not readable JSON" in m["skipped"]
    _ok_alignment(root, "f1")                         # with an `ok` verdict it labels
    assert run_stage("f1", root)["samples"] == 60
