"""The thermal fit's forward model (:func:`pipeline.calibration.fit.simulate_thermal`) with its
winding-independent parts computed for all steps at once gives the same bits as the step-by-step loop over
``motor.motor_point`` and ``thermal.temperature_after`` it replaced (issue 15, item 5: calibrate's CPU time), on
the shapes a chamber campaign has and on the edge cases (no housing lag, a sensor on the winding)."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.calibration import fit
from pipeline.calibration.fit import SENSOR_DEFAULT, simulate_thermal
from pipeline.physics import atmosphere, motor, thermal, vehicle
from pipeline.physics.params import PlantParams


def _reference(sess: dict, params: PlantParams, dt_s: float, sensor: dict | None = None) -> np.ndarray:
    """The loop as it was before (one motor_point and one temperature_after per step)."""
    sensor = {**SENSOR_DEFAULT, **(sensor or {})}
    f, tau = sensor["surface_fraction"], sensor["housing_tau_s"]
    rho = np.asarray(atmosphere.air_density(sess["pressure_pa"], sess["amb_temp_c"], sess["rh_pct"]), float)
    v_dw = vehicle.downwash_mps(sess["thrust_n"], rho, params.rotor)
    r_th = thermal.thermal_resistance(rho, v_dw, params.thermal)
    meas = sess["motor_temp_c"]
    env = sess["amb_temp_c"]
    out = np.empty_like(meas)
    s_read = meas[:, 0].copy()
    w = env[:, 0] + (s_read - env[:, 0]) / f
    lag = 1.0 - np.exp(-dt_s / tau) if tau > 0 else 1.0
    for k in range(meas.shape[1]):
        out[:, k] = s_read if tau > 0 else env[:, k] + f * (w - env[:, k])
        p_loss = motor.motor_point(sess["omega_rpm"][:, k], sess["torque_nm"][:, k], w, params.motor).p_loss_w
        w = thermal.temperature_after(w, p_loss, env[:, k], r_th[:, k], params.thermal.c_th_j_per_k, dt_s)
        s_read = s_read + lag * (env[:, k] + f * (w - env[:, k]) - s_read)
    return out


def _sessions(n_sess: int, n_steps: int, seed: int) -> dict:
    """Heating/cooling runs of a chamber campaign's shape: speed, torque and thrust steps, air of 50-100 kPa."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_steps)[None, :]
    heat = (t < rng.integers(n_steps // 3, n_steps, size=(n_sess, 1))).astype(float)
    omega = 2000.0 + 1500.0 * heat + rng.normal(0.0, 20.0, (n_sess, n_steps))
    torque = 2.0 + 6.0 * heat + rng.normal(0.0, 0.05, (n_sess, n_steps))
    amb = rng.uniform(-25.0, 20.0, (n_sess, 1)) + rng.normal(0.0, 0.1, (n_sess, n_steps))
    temp = amb + 40.0 * (1.0 - np.exp(-t / 80.0)) * heat + rng.normal(0.0, 0.3, (n_sess, n_steps))
    return {"omega_rpm": omega, "torque_nm": torque, "thrust_n": 60.0 + 80.0 * heat,
            "motor_temp_c": temp, "amb_temp_c": amb,
            "pressure_pa": np.broadcast_to(rng.uniform(5e4, 1e5, (n_sess, 1)), (n_sess, n_steps)).copy(),
            "rh_pct": np.full((n_sess, n_steps), 40.0)}


@pytest.mark.parametrize("n_sess,n_steps,seed", [(18, 1064, 0), (1, 50, 1), (7, 333, 2), (40, 200, 3)])
@pytest.mark.parametrize("sensor", [None, {"surface_fraction": 0.8, "housing_tau_s": 30.0},
                                    {"surface_fraction": 1.0, "housing_tau_s": 0.0}])
def test_simulate_thermal_is_bit_identical_to_the_step_loop(n_sess, n_steps, seed, sensor):
    sess = _sessions(n_sess, n_steps, seed)
    params = PlantParams().replace(thermal={"c_th_j_per_k": 650.0 + 50.0 * seed},
                                   motor={"r20_ohm": 0.03 + 0.002 * seed})
    for dt in (1.0, 0.5):
        new = simulate_thermal(sess, params, dt, sensor)
        ref = _reference(sess, params, dt, sensor)
        assert new.shape == ref.shape
        assert np.array_equal(new, ref), f"max |diff| {np.nanmax(np.abs(new - ref))}"


def test_the_reference_loop_is_what_fit_thermal_calls():
    """The fit calls :func:`simulate_thermal` (so the equality above is the fit's forward model)."""
    assert fit.simulate_thermal is simulate_thermal
