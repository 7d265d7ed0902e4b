"""Parameter recovery: chamber-like data from the physics with known parameters + noise -> fit -> truth.

The data come from a plant whose free parameters are *not* the simulator's defaults (``TRUE`` below), and
the fit starts from the production initial guess, which lies outside the recovery tolerance of every one of
the 14 parameters (checked by ``test_initial_guess_is_outside_every_tolerance``): a fit that did not move a
parameter, or moved it back to a default, fails.
"""
import json

import numpy as np
import pandas as pd
import pytest

from pipeline.calibration import fit as calibrate
from pipeline.calibration.inputs import write_input as write_calibration_input
from pipeline.physics import atmosphere, plant, thermal, vehicle
from pipeline.physics.params import PlantParams

NOMINAL = PlantParams()
#: The plant the synthetic chamber data come from: every free parameter moved off the defaults (and off the
#: initial guess, beyond its tolerance); forced-convection exponents tied (n = m) as the model ties them.
TRUE = NOMINAL.replace(
    rotor={"lift_slope_per_rad": 6.0, "alpha_zero_lift_deg": -3.4, "cd0": 0.020, "cd2_per_rad2": 1.35,
           "reynolds_exponent": 0.45, "alpha_stall_deg": 13.6},
    motor={"r20_ohm": 0.033, "k_h_nm": 0.044, "k_e_nms": 2.2e-4},
    thermal={"r_nat_k_per_w": 4.2, "r_forced_k_per_w": 0.64, "forced_density_exponent": 0.8,
             "forced_velocity_exponent": 0.8, "c_th_j_per_k": 880.0})


def start_plant():
    """The production initial guess, with the tied exponent set as the fit ties it."""
    start = calibrate.initial_plant()
    m = calibrate.INITIAL_GUESS["thermal"]["forced_density_exponent"]
    return start.replace(thermal={"forced_velocity_exponent": m})
HOUSING_TAU_S = 25.0
TOLERANCE = calibrate.RECOVERY_TOLERANCE   # stated in pipeline/calibration/fit.py, reported in reports/calibration.md


def synthetic_steady(n, rng, params=TRUE):
    """Static chamber points like the sweep protocol: -10..20 C, 100..50 kPa, pitch 6..18 deg, 30..90 N."""
    temp = rng.choice([-10.0, 0.0, 10.0, 20.0], n) + rng.normal(0, 0.2, n)
    pres = rng.choice([100e3, 90e3, 80e3, 70e3, 60e3, 50e3], n) + rng.normal(0, 200, n)
    rh = rng.uniform(20, 50, n)
    rho = atmosphere.air_density(pres, temp, rh)
    pitch = rng.choice([6.0, 9.0, 12.0, 15.0, 18.0], n) + rng.normal(0, 0.03, n)
    omega = plant.solve_omega_for_thrust(rng.uniform(30, 90, n), pitch, rho, temp, params.rotor)
    mtemp = temp + rng.uniform(0, 50, n)
    v_bus = 48.0 - rng.uniform(0, 0.6, n)
    op = plant.steady_state(omega, pitch, rho, temp, mtemp, v_bus, params)
    return pd.DataFrame({
        "session": "s", "t_ns": np.arange(n), "omega_rpm": omega + rng.normal(0, 2, n), "pitch_deg": pitch,
        "pressure_pa": pres, "amb_temp_c": temp, "rh_pct": rh,
        "thrust_n": op.thrust_n + rng.normal(0, 0.15, n), "torque_nm": op.torque_nm + rng.normal(0, 0.004, n),
        "esc_input_current_a": op.bus_current_a + rng.normal(0, 0.15, n), "voltage_v": v_bus + rng.normal(0, 0.02, n),
        "motor_temp_c": mtemp + rng.normal(0, 0.03, n)})


def synthetic_thermal(rng, params=TRUE, rate_hz=20.0, conditions=((20, 100), (10, 80), (0, 70), (-10, 60), (5, 50)) * 2):
    """Thermal protocol: idle, heat at a high-current point, cool at idle; five (T, P) conditions x 2."""
    frames = []
    for i, (tc, pk) in enumerate(conditions):
        rho = float(atmosphere.air_density(pk * 1e3, tc, 30.0))
        heat_rpm = float(plant.solve_omega_for_thrust(90.0 + 10 * (i % 2), 18.0, rho, tc, params.rotor))
        sched = [(60, 1200.0, 4.0), (360, heat_rpm, 18.0), (150, 1200.0, 4.0)]
        om = np.concatenate([np.full(int(d * rate_hz), w) for d, w, _ in sched])
        pitch = np.concatenate([np.full(int(d * rate_hz), p) for d, _, p in sched])
        n = len(om)
        temps = np.empty(n)
        t = tc + 2.0
        op = plant.steady_state(om, pitch, rho, tc, tc + 30.0, 48.0, params)
        r_th = thermal.thermal_resistance(rho, vehicle.downwash_mps(op.thrust_n, rho, params.rotor), params.thermal)
        # P_loss is affine in the winding temperature (copper R(T)); two evaluations give it exactly.
        p20 = plant.steady_state(om, pitch, rho, tc, 20.0, 48.0, params).p_loss_w
        p_slope = (plant.steady_state(om, pitch, rho, tc, 120.0, 48.0, params).p_loss_w - p20) / 100.0
        decay = np.exp(-1 / rate_hz / (r_th * params.thermal.c_th_j_per_k))
        lag = 1.0 - np.exp(-1 / rate_hz / HOUSING_TAU_S)
        reading = t
        for k in range(n):
            temps[k] = reading                                             # PT1000 behind the housing lag
            t_ss = tc + (p20[k] + p_slope[k] * (t - 20.0)) * r_th[k]    # = thermal.steady_temperature_c
            t = t_ss + (t - t_ss) * decay[k]                               # = thermal.temperature_after
            reading += lag * (t - reading)
        frames.append(pd.DataFrame({
            "session": f"th{i}", "t_ns": (np.arange(n) * 1e9 / rate_hz).astype(np.int64),
            "omega_rpm": om, "pitch_deg": pitch, "pressure_pa": pk * 1e3, "amb_temp_c": float(tc), "rh_pct": 30.0,
            "thrust_n": op.thrust_n + rng.normal(0, 0.15, n), "torque_nm": op.torque_nm + rng.normal(0, 0.004, n),
            "esc_input_current_a": op.bus_current_a, "voltage_v": 48.0, "motor_temp_c": temps + rng.normal(0, 0.03, n)}))
    return pd.concat(frames, ignore_index=True)


@pytest.fixture(scope="module")
def recovered():
    rng = np.random.default_rng(7)
    steady, transients = synthetic_steady(3000, rng), synthetic_thermal(rng)
    cfg = calibrate.CalibrateConfig(max_rows=3000)
    return calibrate.calibrate(steady, transients, start_plant(), cfg)


def test_initial_guess_is_outside_every_tolerance():
    start = start_plant()
    assert len(TOLERANCE) == 14
    for key in TOLERANCE:
        part, name = key.split(".")
        got, true = getattr(getattr(start, part), name), getattr(getattr(TRUE, part), name)
        err, ok = calibrate.within_tolerance(key, got, true)
        assert not ok, f"{key}: the initial guess {got} already passes (true {true}, error {err})"
        # and the truth is not the simulator's default either
        assert true != getattr(getattr(NOMINAL, part), name), key


def test_within_tolerance_relative_and_absolute():
    assert calibrate.within_tolerance("rotor.cd0", 0.0189, 0.018) == (pytest.approx(0.05), True)
    assert calibrate.within_tolerance("rotor.cd0", 0.0199, 0.018)[1] is False
    assert calibrate.within_tolerance("rotor.alpha_zero_lift_deg", -3.29, -3.0) == (pytest.approx(0.29), True)
    assert calibrate.within_tolerance("rotor.alpha_zero_lift_deg", -3.31, -3.0)[1] is False


@pytest.mark.parametrize("key", sorted(TOLERANCE))
def test_parameter_recovery_within_tolerance(recovered, key):
    fitted, meta = recovered
    part, name = key.split(".")
    got, true = getattr(getattr(fitted, part), name), getattr(getattr(TRUE, part), name)
    sigma = meta["parts"][part]["parameters"][name]["sigma"]
    assert np.isfinite(sigma) and sigma > 0
    err, ok = calibrate.within_tolerance(key, got, true)
    assert ok, f"{key}: fitted {got}, true {true}, error {err}, tolerance {TOLERANCE[key]}, sigma {sigma}"


def test_sensor_lag_is_recovered(recovered):
    _, meta = recovered
    assert abs(meta["sensor"]["housing_tau_s"] / HOUSING_TAU_S - 1) < 0.10


def test_fit_reports_residuals_near_the_noise(recovered):
    _, meta = recovered
    assert meta["parts"]["rotor"]["residual_rms"]["thrust_n"] < 0.3        # noise 0.15 N
    assert meta["parts"]["rotor"]["residual_rms"]["torque_nm"] < 0.008     # noise 0.004 N m
    assert meta["parts"]["thermal"]["residual_rms"]["motor_temp_c"] < 0.1  # noise 0.03 C


def test_steady_rows_drop_transients():
    df = pd.DataFrame({"session": "a", "t_ns": np.arange(200), "omega_rpm": np.r_[np.full(100, 2000.0),
                       np.linspace(2000, 3000, 100)], "pitch_deg": 10.0})
    for c in calibrate.STEADY_COLUMNS:
        if c not in df.columns:
            df[c] = 1.0
    rows = calibrate.steady_rows(df, calibrate.CalibrateConfig())
    assert 70 <= len(rows) <= 95 and rows["omega_rpm"].max() < 2050


def test_stage_writes_model_and_logs(tmp_path, monkeypatch):
    rng = np.random.default_rng(3)
    root = tmp_path
    (root / "dvc.yaml").write_text("stages: {}\n")
    (root / "params.yaml").write_text("seed: 1\ncampaigns:\n  ch: {kind: chamber}\n  fl: {kind: flight}\n"
                                      "calibrate: {max_rows: 600}\n")
    (root / "data" / "interim" / "ch").mkdir(parents=True)
    steady = synthetic_steady(300, rng)
    steady["t_ns"] = steady["t_ns"] * 50_000_000
    steady["session"] = "sweep"
    # steady points need a steadiness window: repeat each point 25 times
    steady = steady.loc[steady.index.repeat(25)].reset_index(drop=True)
    steady["t_ns"] = np.arange(len(steady)) * 50_000_000
    steady["motor_temp_c"] = 30.0   # a sweep without a temperature swing: not a thermal transient
    th = synthetic_thermal(rng, conditions=((20, 100), (0, 60)))
    pd.concat([steady, th], ignore_index=True).to_parquet(root / "data" / "interim" / "ch" / "aligned.parquet")
    _install_vehicles(root)
    write_calibration_input("ch", root)         # calibration_input@ch: the frame where the fit reads it
    write_calibration_input("fl", root)         # a flight: no frame, only its campaign.json, elsewhere
    assert sorted(p.name for p in (root / "data" / "calibration_input" / "chamber" / "ch").iterdir()) == \
        ["aligned.parquet", "campaign.json"]
    assert [p.name for p in (root / "data" / "calibration_input" / "flight" / "fl").iterdir()] == ["campaign.json"]
    out = calibrate.run_stage(None, root)
    saved = json.loads((root / "models" / "vehicles" / "haarn-hex-50kg.json").read_text())
    assert PlantParams.from_dict(saved["plant"]) == PlantParams.from_dict(out["plant"])
    assert saved["fit"]["campaigns"] == ["ch"] and saved["fit"]["transient_sessions"] == 2
    assert saved["fit"]["calibrated"] is True and saved["vehicle"] == "haarn-hex-50kg"
    assert PlantParams.from_dict(saved["datasheet"]) == PlantParams()    # the start: the vehicle file's datasheet


def _install_vehicles(root):
    import shutil
    from pathlib import Path

    shutil.copytree(Path(__file__).resolve().parents[1] / "vehicles", root / "vehicles")


def test_a_vehicle_without_chamber_campaign_keeps_its_datasheet_and_says_so(tmp_path):
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    (tmp_path / "params.yaml").write_text("campaigns:\n  fl: {kind: flight}\n  ch: {kind: chamber, vehicle: other}\n")
    _install_vehicles(tmp_path)
    out = calibrate.run_stage("haarn-hex-50kg", tmp_path)
    assert out["fit"]["calibrated"] is False and "no chamber campaign" in out["fit"]["reason"]
    assert out["plant"] == out["datasheet"] == PlantParams().to_dict()


def test_missing_aligned_frame_of_a_chamber_campaign_is_a_clear_error(tmp_path):
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    (tmp_path / "params.yaml").write_text("campaigns:\n  ch: {kind: chamber}\n")
    _install_vehicles(tmp_path)
    with pytest.raises(calibrate.CalibrationError, match="aligned.parquet: missing"):
        calibrate.run_stage(None, tmp_path)


def test_stand_fit_recovers_lift_slope_cd0_and_kh_of_a_torqueless_stand():
    """Synthetic RCbenchmark-like points (thrust, voltage, current, speed; no torque) from a unit whose three
    free parameters are off the datasheet: the stand fit recovers them."""
    from pathlib import Path

    from pipeline.vehicles import load_vehicle_file

    sheet = load_vehicle_file(Path(__file__).resolve().parents[1] / "vehicles" / "rcbenchmark-1520.yaml").datasheet
    true = sheet.replace(rotor={"lift_slope_per_rad": 4.4, "cd0": 0.032}, motor={"k_h_nm": 0.003})
    rng = np.random.default_rng(5)
    n = 60
    om = rng.uniform(3000, 18000, n)
    rows = pd.DataFrame({"omega_rpm": om, "pitch_deg": sheet.rotor.pitch_min_deg, "pressure_pa": 101325.0,
                         "amb_temp_c": 21.0, "rh_pct": 40.0, "motor_temp_c": 30.0,
                         "voltage_v": rng.choice([7.4, 11.1], n)})
    t, pw = calibrate.stand_model(rows, true)
    rows["thrust_n"] = t + rng.normal(0, 0.01, n)
    rows["esc_input_current_a"] = pw / rows["voltage_v"] + rng.normal(0, 0.01, n)
    fit = calibrate.fit_stand(rows, sheet, calibrate.CalibrateConfig())
    got = dict(zip(fit.names, fit.values))
    assert got["rotor.lift_slope_per_rad"] == pytest.approx(4.4, rel=0.03)
    assert got["rotor.cd0"] == pytest.approx(0.032, rel=0.15)
    assert got["motor.k_h_nm"] == pytest.approx(0.003, rel=0.15)


def test_calibration_report_table_and_metrics(recovered):
    from pipeline.reports import calibration as calibration_report

    fitted, meta = recovered
    metrics, md = calibration_report.build_report({"plant": fitted.to_dict(), "fit": meta}, TRUE, "synthetic")
    assert set(metrics["parameters"]) == set(TOLERANCE) | {"sensor.housing_tau_s"}
    for v in metrics["parameters"].values():
        assert {"fitted", "sigma", "true", "rel_error"} <= set(v)
    assert "rotor.thrust_n" in metrics["residual_rms"]
    passed = [ln for ln in md.splitlines() if ln.endswith("| pass |") and not ln.startswith("| parameter")]
    assert len(passed) == len(TOLERANCE) and "| FAIL |" not in md
    metrics, md = calibration_report.build_report({"plant": fitted.to_dict(), "fit": meta}, None, None)
    assert all(v["true"] is None for v in metrics["parameters"].values()) and "not available" in md


def test_sensor_side_truth_is_what_a_lagged_surface_fit_recovers():
    """C/f and f·R: the one-node model seen through T_s = T_env + f (T_w - T_env)."""
    from pipeline.reports.calibration import sensor_side
    from pipeline.physics.params import PlantParams

    true = PlantParams()
    side = sensor_side(true, 0.8)
    assert side["thermal.c_th_j_per_k"] == pytest.approx(true.thermal.c_th_j_per_k / 0.8)
    assert side["thermal.r_nat_k_per_w"] == pytest.approx(true.thermal.r_nat_k_per_w * 0.8)
    assert side["thermal.r_forced_k_per_w"] == pytest.approx(true.thermal.r_forced_k_per_w * 0.8)
    assert sensor_side(true, None) == {} and sensor_side(None, 0.9) == {}


def test_a_chamber_campaign_the_fit_cannot_use_is_left_out_with_its_reason(tmp_path):
    """A torque-less stand export without pitch, registered under the variable-pitch default vehicle: left out of
    that vehicle's fit (named, with the reason), not a failure of the vehicle's calibration."""
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    (tmp_path / "params.yaml").write_text("campaigns:\n  stand: {kind: chamber}\n")
    _install_vehicles(tmp_path)
    (tmp_path / "data" / "interim" / "stand").mkdir(parents=True)
    pd.DataFrame({"session": "s", "t_ns": np.arange(5), "thrust_n": 1.0, "omega_rpm": 5000.0, "esc_input_current_a": 1.0,
                  "voltage_v": 11.0}).to_parquet(tmp_path / "data" / "interim" / "stand" / "aligned.parquet")
    write_calibration_input("stand", tmp_path)
    out = calibrate.run_stage(None, tmp_path)
    assert out["fit"]["calibrated"] is False and "pitch_deg" in out["fit"]["skipped_campaigns"]["stand"]
    assert "stand:" in out["fit"]["reason"] and out["plant"] == out["datasheet"]
