"""Calibration stage: fit the plant model (rotor, motor, thermal) to environmental-chamber measurements.

The labels are only as good as this model, so it comes from measurements, as it would on a real rig: the
same equations as :mod:`pipeline.physics` with a subset of :class:`PlantParams` free and every other field at
its documented nominal (datasheet / geometry) value. Three bounded robust least-squares fits
(``scipy.optimize.least_squares``, ``loss='soft_l1'``, ``x_scale='jac'``), each on the rows that carry its
information:

1. *Rotor* (steady rows of the sweep campaigns): residuals (T_model - T_lc)/s_T and (Q_model - Q_lc)/s_Q of
   :func:`pipeline.physics.rotor.rotor_loads` at the measured (omega, delta, rho(P, T, RH), T) against the
   load cell. Free: lift slope a, zero-lift angle alpha_0, cd0, cd2, the Reynolds exponent k_Re (identifiable
   because the chamber changes density at fixed speed) and the stall angle alpha_s. Lock's Mach drag-rise
   coefficient stays at its literature value: chamber tip Mach numbers stay below M_crit, so it has no
   signal. Geometry is measured, not fitted.
2. *Motor + ESC* (the same steady rows): residual (I_bus,model - I_bus)/s_I of
   :func:`pipeline.physics.plant.steady_state` driven by the *measured* torque (motor_point at the load
   cell's Q, then esc_point at the bus voltage). Free: R20, k_h, k_e. Kv stays at the datasheet value: the
   stand measures only the supply side, where K_t omega I_m = omega (Q + Q_loss) does not depend on K_t,
   so K_t is not identifiable from these data (it is only through the copper term, collinear with R20).
   The winding temperature is not measured: the PT1000 surface temperature is used for R(T) (the surface
   runs a few kelvin below the winding under load, which R20 absorbs; stated in the report).
3. *Thermal* (transients of the thermal-protocol campaigns, resampled to ``thermal_dt_s``): the one-node
   model C_th dT/dt = P_loss - (T - T_env)/R_th(rho, v_dw) integrated per session with
   :func:`pipeline.physics.thermal.temperature_after` from the first measured temperature, P_loss from the
   calibrated motor at the measured speed/torque/temperature and v_dw from the measured thrust; residual
   (T_model - T_surface)/s_T. Free: R_nat, R_forced, the forced-convection exponent m and C_th; the
   velocity exponent is tied to it, n = m, because Nu ~ Re^m with Re ~ rho v gives h ~ (rho v)^m (fitted
   separately, n and R_nat are not identifiable from the protocol's two downwash levels, idle and heat).
   The PT1000 on the housing is modelled as a sensor behind a first-order lag tau_h, fitted jointly
   (``fit.sensor`` in the artifact). Its surface fraction f (T_s = T_env + f (T_w - T_env)) is collinear with
   R_th, so f = 1: the node is the winding as the surface sensor sees it (T_surface, where the paper sets its
   90 C threshold), and R_th, C_th are the apparent values f R_th, C_th/f.

Uncertainties: sigma = sqrt(diag((J^T J)^-1) s^2), s^2 = 2 cost/(m - p), J the (loss-weighted) Jacobian at
the solution. Residual scales s_* are set robustly (1.4826 MAD of a first pass) and the fit is repeated.
Output: ``models/plant_calibrated.json`` = {"plant": PlantParams.to_dict(), "fit": metadata}; comparison
against the simulator's truth is :mod:`pipeline.reports.calibration` (this module never sees the truth).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from .. import atomicio, tracking
from ..config import Paths, load_params, reject_unknown_keys
from ..physics import atmosphere, esc, motor, rotor, thermal, vehicle
from ..physics.params import PlantParams
from ..physics.plant import steady_state
from ..vehicles import DEFAULT_VEHICLE, calibrated_path, load_vehicle, chamber_campaigns
from .inputs import chamber_frame


class CalibrationError(ValueError):
    """Unusable calibration input: the message names the file, column or campaign."""


# name, lower bound, upper bound (SI / the field's unit)
ROTOR_FREE = [("lift_slope_per_rad", 3.0, 7.5), ("alpha_zero_lift_deg", -8.0, 3.0), ("cd0", 0.002, 0.05),
              ("cd2_per_rad2", 0.0, 3.0), ("reynolds_exponent", 0.0, 1.0), ("alpha_stall_deg", 8.0, 20.0)]
MOTOR_FREE = [("r20_ohm", 0.002, 0.2), ("k_h_nm", 0.0, 0.5), ("k_e_nms", 0.0, 2e-3)]
THERMAL_FREE = [("r_nat_k_per_w", 0.3, 20.0), ("r_forced_k_per_w", 0.05, 5.0),
                ("forced_density_exponent", 0.0, 1.5), ("c_th_j_per_k", 50.0, 5000.0)]
# The PT1000 sensor model (not plant parameters: the rig's), fitted with the thermal part.
# Only the lag is free: the surface fraction f is collinear with R_th (the data determine f R_th and C_th/f;
# measured on these chamber data: f runs to its bound while R_th follows), so f = 1 and the thermal node is
# the winding as the housing sensor sees it -- the paper's T_surface, on which its 90 C threshold is set.
SENSOR_FREE = [("housing_tau_s", 0.0, 180.0)]
SENSOR_GUESS = {"housing_tau_s": 10.0}
SENSOR_DEFAULT = {"surface_fraction": 1.0, "housing_tau_s": 0.0}
# Forced convection Nu ~ Re^m with Re = rho v L/mu gives h ~ (rho v)^m: one exponent for density and speed.
# (Fitted separately they are not identifiable together with R_nat from two downwash levels, idle and heat.)
TIED = {"forced_velocity_exponent": "forced_density_exponent"}


# Stated recovery tolerances on simulated chamber data generated by the same one-node equations (the test):
# relative error, or ("abs", x) for angles that may be near zero (degrees).
RECOVERY_TOLERANCE = {
    "rotor.lift_slope_per_rad": 0.03, "rotor.alpha_zero_lift_deg": ("abs", 0.3), "rotor.cd0": 0.10,
    "rotor.cd2_per_rad2": 0.15, "rotor.reynolds_exponent": 0.20, "rotor.alpha_stall_deg": ("abs", 0.5),
    "motor.r20_ohm": 0.05, "motor.k_h_nm": 0.15, "motor.k_e_nms": 0.15,
    "thermal.r_nat_k_per_w": 0.10, "thermal.r_forced_k_per_w": 0.10, "thermal.forced_density_exponent": 0.20,
    "thermal.forced_velocity_exponent": 0.20, "thermal.c_th_j_per_k": 0.05,
}


def within_tolerance(key: str, fitted: float, true: float) -> tuple[float, bool]:
    """(error, pass): relative error, or absolute error for ("abs", x) tolerances."""
    tol = RECOVERY_TOLERANCE[key]
    if isinstance(tol, tuple):
        err = abs(fitted - true)
        return err, err <= tol[1]
    err = abs(fitted / true - 1.0) if true != 0 else abs(fitted)
    return err, err <= tol


# Starting values of the free parameters: generic textbook / datasheet-class numbers, deliberately not the
# simulator's (a real rig does not know the answer); the fixed fields keep PlantParams' documented values.
INITIAL_GUESS = {
    "rotor": {"lift_slope_per_rad": 2 * np.pi * 0.9, "alpha_zero_lift_deg": -2.0, "cd0": 0.010,
              "cd2_per_rad2": 1.0, "reynolds_exponent": 0.2, "alpha_stall_deg": 12.0},
    "motor": {"r20_ohm": 0.050, "k_h_nm": 0.020, "k_e_nms": 1.0e-4},
    "thermal": {"r_nat_k_per_w": 2.0, "r_forced_k_per_w": 1.0, "forced_density_exponent": 0.6,
                "c_th_j_per_k": 1000.0},
}


def initial_plant(nominal: PlantParams | None = None) -> PlantParams:
    """Nominal plant with the free parameters at :data:`INITIAL_GUESS`."""
    return (nominal or PlantParams()).replace(**{k: dict(v) for k, v in INITIAL_GUESS.items()})


@dataclass(frozen=True)
class CalibrateConfig:
    max_rows: int = 4000              # steady rows used per fit (seeded subsample)
    steady_window: int = 21           # samples (about 1 s at 20 Hz) of the steadiness test
    steady_rpm_frac: float = 0.01     # omega range within the window below this fraction of its mean
    steady_pitch_deg: float = 0.3
    thermal_dt_s: float = 0.5
    loss: str = "soft_l1"
    seed: int = 0

    @classmethod
    def from_params(cls, section: dict | None, seed: int = 0) -> "CalibrateConfig":
        section = dict(section or {})
        reject_unknown_keys(section, cls, "params.yaml calibrate")
        section.setdefault("seed", seed)
        return cls(**section)


@dataclass
class SubFit:
    part: str
    names: list
    values: np.ndarray
    sigma: np.ndarray
    residual_rms: dict
    n_rows: int
    success: bool
    message: str
    fixed: dict = field(default_factory=dict)

    def table(self) -> dict:
        return {n: {"fitted": float(v), "sigma": float(s)} for n, v, s in zip(self.names, self.values, self.sigma)}


def _least_squares(residual: Callable, x0, lb, ub, loss: str):
    # lazy: scipy.optimize costs ~0.7 s to import; calibration_report imports this module for the stand model
    # and never fits
    from scipy import optimize

    x0 = np.clip(np.asarray(x0, float), lb + 1e-12 * (ub - lb), ub - 1e-12 * (ub - lb))
    res = optimize.least_squares(residual, x0, bounds=(lb, ub), loss=loss, f_scale=1.0, x_scale="jac",
                                 method="trf", max_nfev=200)
    m, p = res.fun.size, res.x.size
    s2 = 2.0 * res.cost / max(m - p, 1)
    jtj = res.jac.T @ res.jac
    try:
        cov = np.linalg.inv(jtj) * s2
        sigma = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        sigma = np.full(p, np.inf)
    return res, sigma


def _robust_scale(r):
    r = r[np.isfinite(r)]
    return float(1.4826 * np.median(np.abs(r - np.median(r)))) if r.size else 1.0


def _density(df):
    return np.asarray(atmosphere.air_density(df["pressure_pa"].to_numpy(float), df["amb_temp_c"].to_numpy(float),
                                             df["rh_pct"].fillna(0.0).to_numpy(float)), float)


# ----------------------------------------------------------------------------------------- rows
STEADY_COLUMNS = ["omega_rpm", "pitch_deg", "pressure_pa", "amb_temp_c", "rh_pct", "thrust_n", "torque_nm",
                  "esc_input_current_a", "voltage_v", "motor_temp_c"]


def steady_rows(df: pd.DataFrame, config: CalibrateConfig) -> pd.DataFrame:
    """Rows inside a static hold: over a centred window, omega and pitch stay within the tolerances."""
    keep = []
    for _, g in df.groupby("session", sort=True):
        g = g.sort_values("t_ns", kind="stable")
        w = config.steady_window
        om = g["omega_rpm"].rolling(w, center=True)
        pi = g["pitch_deg"].rolling(w, center=True)
        ok = ((om.max() - om.min()) <= config.steady_rpm_frac * g["omega_rpm"].abs().clip(lower=1.0)) & \
             ((pi.max() - pi.min()) <= config.steady_pitch_deg) & (g["omega_rpm"] > 300)
        keep.append(g[ok.fillna(False).to_numpy()])
    out = pd.concat(keep) if keep else df.iloc[:0]
    out = out.dropna(subset=[c for c in STEADY_COLUMNS if c in out.columns])
    return out.reset_index(drop=True)


def _subsample(df, n, seed):
    if len(df) <= n:
        return df
    idx = np.sort(np.random.default_rng(seed).choice(len(df), n, replace=False))
    return df.iloc[idx].reset_index(drop=True)


# ----------------------------------------------------------------------------------------- fits
def fit_rotor(rows: pd.DataFrame, nominal: PlantParams, config: CalibrateConfig) -> SubFit:
    om, pitch = rows["omega_rpm"].to_numpy(float), rows["pitch_deg"].to_numpy(float)
    rho, tc = _density(rows), rows["amb_temp_c"].to_numpy(float)
    t_meas, q_meas = rows["thrust_n"].to_numpy(float), rows["torque_nm"].to_numpy(float)
    names = [n for n, _, _ in ROTOR_FREE]
    lb, ub = np.array([b[1] for b in ROTOR_FREE]), np.array([b[2] for b in ROTOR_FREE])

    def model(x):
        rp = nominal.replace(rotor=dict(zip(names, map(float, x)))).rotor
        loads = rotor.rotor_loads(om, pitch, rho, tc, rp)
        return loads.thrust_n, loads.torque_nm

    scales = [max(0.01 * np.median(np.abs(t_meas)), 0.05), max(0.01 * np.median(np.abs(q_meas)), 1e-3)]

    def residual(x):
        t, q = model(x)
        return np.concatenate([(t - t_meas) / scales[0], (q - q_meas) / scales[1]])

    x0 = np.array([getattr(nominal.rotor, n) for n in names])
    res, _ = _least_squares(residual, x0, lb, ub, config.loss)
    t, q = model(res.x)
    scales = [max(_robust_scale(t - t_meas), 1e-3), max(_robust_scale(q - q_meas), 1e-5)]
    res, sigma = _least_squares(residual, res.x, lb, ub, config.loss)
    t, q = model(res.x)
    return SubFit("rotor", names, res.x, sigma,
                  {"thrust_n": float(np.sqrt(np.mean((t - t_meas) ** 2))),
                   "torque_nm": float(np.sqrt(np.mean((q - q_meas) ** 2)))},
                  len(rows), bool(res.success), str(res.message),
                  fixed={"mach_drag_coeff": nominal.rotor.mach_drag_coeff})


def fit_motor(rows: pd.DataFrame, nominal: PlantParams, config: CalibrateConfig) -> SubFit:
    om = rows["omega_rpm"].to_numpy(float)
    q_meas = rows["torque_nm"].to_numpy(float)
    temp = rows["motor_temp_c"].to_numpy(float)
    v_bus = rows["voltage_v"].to_numpy(float)
    i_meas = rows["esc_input_current_a"].to_numpy(float)
    names = [n for n, _, _ in MOTOR_FREE]
    lb, ub = np.array([b[1] for b in MOTOR_FREE]), np.array([b[2] for b in MOTOR_FREE])

    def model(x):
        p = nominal.replace(motor=dict(zip(names, map(float, x))))
        mpt = motor.motor_point(om, q_meas, temp, p.motor)
        return esc.esc_point(mpt.current_a, mpt.voltage_v, p.esc, bus_voltage_v=v_bus).bus_current_a

    scale = [max(0.01 * np.median(np.abs(i_meas)), 0.05)]

    def residual(x):
        return (model(x) - i_meas) / scale[0]

    x0 = np.array([getattr(nominal.motor, n) for n in names])
    res, _ = _least_squares(residual, x0, lb, ub, config.loss)
    scale = [max(_robust_scale(model(res.x) - i_meas), 1e-3)]
    res, sigma = _least_squares(residual, res.x, lb, ub, config.loss)
    i = model(res.x)
    return SubFit("motor", names, res.x, sigma, {"bus_current_a": float(np.sqrt(np.mean((i - i_meas) ** 2)))},
                  len(rows), bool(res.success), str(res.message),
                  fixed={"kv_rpm_per_v": nominal.motor.kv_rpm_per_v, "esc.r_on_ohm": nominal.esc.r_on_ohm,
                         "esc.k_switch": nominal.esc.k_switch})


def thermal_sessions(df: pd.DataFrame, dt_s: float) -> dict:
    """Per session, arrays resampled to steps of ``dt_s`` (inputs: step means; temperature: the first sample
    of the step, i.e. the state at its start), padded to a common length, with a mask."""
    cols = ["omega_rpm", "torque_nm", "thrust_n", "motor_temp_c", "amb_temp_c", "pressure_pa", "rh_pct"]
    per = []
    for s, g in df.groupby("session", sort=True):
        g = g.dropna(subset=cols).sort_values("t_ns", kind="stable")
        if len(g) < 10:
            continue
        b = ((g["t_ns"] - g["t_ns"].iloc[0]) // int(dt_s * 1e9)).to_numpy()
        # forcing: mean over the step; temperature: the state at the step's start. Steps without data (gaps)
        # keep the time axis: inputs held, temperature not compared (NaN -> masked).
        m = g[cols].groupby(b).mean()
        m["motor_temp_c"] = g["motor_temp_c"].groupby(b).first()
        m = m.reindex(np.arange(int(b.max()) + 1))
        temp = m["motor_temp_c"]
        m = m.ffill()
        m["motor_temp_c"] = temp
        per.append((s, m))
    if not per:
        raise CalibrationError("thermal fit: no session with motor temperature transients")
    n = max(len(m) for _, m in per)
    out = {c: np.full((len(per), n), np.nan) for c in cols}
    mask = np.zeros((len(per), n), dtype=bool)
    length = np.zeros((len(per), n), dtype=bool)
    for i, (_, m) in enumerate(per):
        for c in cols:
            out[c][i, :len(m)] = m[c].to_numpy(float)
        length[i, :len(m)] = True
        mask[i, :len(m)] = np.isfinite(m["motor_temp_c"].to_numpy(float))
    for c in cols:     # pad with the last value (masked out of the residual)
        arr = out[c]
        last = np.array([arr[i, length[i]][-1] for i in range(len(per))])
        out[c] = np.where(length, arr, last[:, None])
    # a missing temperature is never a state: carry the previous one for the initial value only
    out["motor_temp_c"] = pd.DataFrame(out["motor_temp_c"].T).ffill().to_numpy().T
    out["mask"] = mask
    out["sessions"] = [s for s, _ in per]
    return out


def simulate_thermal(sess: dict, params: PlantParams, dt_s: float, sensor: dict | None = None) -> np.ndarray:
    """Predicted PT1000 reading for every session at once.

    Winding node: exact exponential steps of ``dt_s`` of the physics' one-node model. Sensor: the PT1000 on
    the housing reads T_s = T_env + f (T_w - T_env) behind a first-order lag tau_h (f = ``surface_fraction``,
    tau_h = ``housing_tau_s``; f = 1, tau_h = 0 is a sensor on the winding). The winding starts at the
    steady-state inverse of the first reading, T_w(0) = T_env + (T_s(0) - T_env)/f.
    """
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
    # The step is motor.motor_point's p_loss and thermal.temperature_after, operation for operation (so the result
    # is bit-identical, tests/test_calibration_speed.py); the parts that do not depend on the winding temperature
    # w (iron loss, current, the exponential decay) are computed for all steps at once, the loop keeps the rest.
    mp = params.motor
    omega = np.asarray(sess["omega_rpm"], dtype=float) * (np.pi / 30.0)
    q_loss = motor.loss_torque_nm(omega, mp)
    current = (np.asarray(sess["torque_nm"], dtype=float) + q_loss) / mp.kt_nm_per_a
    p_iron = q_loss * omega
    i_sq = current * current
    decay = np.exp(-np.asarray(dt_s, dtype=float) / (r_th * np.asarray(params.thermal.c_th_j_per_k, dtype=float)))
    env = np.asarray(env, dtype=float)
    r20, alpha = mp.r20_ohm, mp.alpha_cu_per_k
    for k in range(meas.shape[1]):
        env_k = env[:, k]
        out[:, k] = s_read if tau > 0 else env_k + f * (w - env_k)
        p_loss = p_iron[:, k] + i_sq[:, k] * (r20 * (1.0 + alpha * (w - 20.0)))
        t_ss = env_k + p_loss * r_th[:, k]
        w = t_ss + (w - t_ss) * decay[:, k]
        s_read = s_read + lag * (env_k + f * (w - env_k) - s_read)
    return out


def fit_thermal(df: pd.DataFrame, nominal: PlantParams, config: CalibrateConfig) -> tuple[SubFit, SubFit]:
    """Thermal parameters (winding node) and the PT1000 sensor model, fitted together. Returns (thermal, sensor)."""
    sess = thermal_sessions(df, config.thermal_dt_s)
    free = THERMAL_FREE + SENSOR_FREE
    names = [n for n, _, _ in free]
    n_th = len(THERMAL_FREE)
    lb, ub = np.array([b[1] for b in free]), np.array([b[2] for b in free])
    mask = sess["mask"]
    meas = sess["motor_temp_c"][mask]

    def values(x):
        v = dict(zip(names[:n_th], map(float, x[:n_th])))
        v.update({tied: v[src] for tied, src in TIED.items()})
        return v

    def model(x):
        return simulate_thermal(sess, nominal.replace(thermal=values(x)), config.thermal_dt_s,
                                dict(zip(names[n_th:], map(float, x[n_th:]))))

    scale = [0.2]

    def residual(x):
        return (model(x)[mask] - meas) / scale[0]

    x0 = np.array([getattr(nominal.thermal, n) for n in names[:n_th]] + [SENSOR_GUESS[n] for n in names[n_th:]])
    res, _ = _least_squares(residual, x0, lb, ub, config.loss)
    scale = [max(_robust_scale(model(res.x)[mask] - meas), 1e-3)]
    res, sigma = _least_squares(residual, res.x, lb, ub, config.loss)
    r = model(res.x)[mask] - meas
    idx = {n: i for i, n in enumerate(names)}
    th_names = names[:n_th] + list(TIED)
    th_values = np.r_[res.x[:n_th], [res.x[idx[src]] for src in TIED.values()]]
    th_sigma = np.r_[sigma[:n_th], [sigma[idx[src]] for src in TIED.values()]]
    rms = {"motor_temp_c": float(np.sqrt(np.mean(r ** 2)))}
    fit_th = SubFit("thermal", th_names, th_values, th_sigma, rms, int(mask.sum()), bool(res.success),
                    str(res.message),
                    fixed={"nat_density_exponent": nominal.thermal.nat_density_exponent,
                           "v_ref_mps": nominal.thermal.v_ref_mps,
                           "forced_velocity_exponent": "tied to forced_density_exponent (h ~ (rho v)^m)"})
    fit_sensor = SubFit("sensor", names[n_th:], res.x[n_th:], sigma[n_th:], rms, int(mask.sum()),
                        bool(res.success), "fitted jointly with the thermal part")
    return fit_th, fit_sensor


def calibrate(steady: pd.DataFrame, transients: pd.DataFrame, nominal: PlantParams,
              config: CalibrateConfig) -> tuple[PlantParams, dict]:
    """Fit rotor, then motor (needs only measured torque), then thermal (uses the fitted motor)."""
    if len(steady) < 20:
        raise CalibrationError(f"calibration: only {len(steady)} steady chamber rows (need >= 20)")
    rows = _subsample(steady, config.max_rows, config.seed)
    fr = fit_rotor(rows, nominal, config)
    fm = fit_motor(rows, nominal, config)
    fitted = nominal.replace(rotor=dict(zip(fr.names, map(float, fr.values))),
                             motor=dict(zip(fm.names, map(float, fm.values))))
    ft, fs = fit_thermal(transients, fitted, config)
    fitted = fitted.replace(thermal=dict(zip(ft.names, map(float, ft.values))))
    # No timings in the artifact: it must be byte-stable so that an unchanged fit does not rerun the labels.
    meta = {"parts": {}, "steady_rows": len(steady),
            "steady_rows_used": len(rows), "loss": config.loss}
    meta["sensor"] = {n: float(v) for n, v in zip(fs.names, fs.values)}
    for f in (fr, fm, ft, fs):
        meta["parts"][f.part] = {"parameters": f.table(), "residual_rms": f.residual_rms, "n": f.n_rows,
                                 "success": f.success, "message": f.message, "fixed": f.fixed}
    return fitted, meta


# ----------------------------------------------------------------------------------------- stage
def load_chamber(paths: Paths, campaigns: dict, fill: dict | None = None) -> pd.DataFrame:
    """The aligned frames of the chamber campaigns in ``campaigns``. ``fill``: column -> constant for columns a
    campaign lacks entirely (the fixed pitch of a fixed-pitch vehicle); anything else missing is an error."""
    frames = []
    for cid, entry in sorted(campaigns.items()):
        if (entry or {}).get("kind") != "chamber":
            continue
        path = chamber_frame(paths, cid)
        if not path.is_file():
            raise CalibrationError(f"{path}: missing (chamber campaign {cid!r}); "
                                   f"run `dvc repro calibration_input@{cid}`")
        df = pd.read_parquet(path).copy()
        for col, value in (fill or {}).items():
            if col not in df.columns or df[col].isna().all():
                df[col] = float(value)
        required = STAND_COLUMNS if "torque_nm" not in df.columns or df["torque_nm"].isna().all() else STEADY_COLUMNS
        missing = [c for c in required + ["session", "t_ns"] if c not in df.columns or df[c].isna().all()]
        if missing:
            raise CalibrationError(f"{path}: column(s) {missing} missing or empty (chamber campaign {cid!r})")
        df["campaign"] = cid
        df["session"] = cid + "/" + df["session"].astype(str)
        frames.append(df)
    if not frames:
        raise CalibrationError("params.yaml campaigns: no campaign of kind 'chamber' to calibrate from")
    return pd.concat(frames, ignore_index=True)


def split_for_fits(df: pd.DataFrame, config: CalibrateConfig):
    """(steady rows for rotor/motor, whole sessions with large temperature swings for the thermal fit)."""
    steady = steady_rows(df, config)
    swing = df.groupby("session")["motor_temp_c"].agg(lambda s: s.max() - s.min())
    # A heating run swings tens of kelvin; a short (scaled-down) campaign less: take the sessions that swing
    # at least half the largest swing, 10 K at most and 2 K at least (below that there is no transient to fit).
    threshold = max(2.0, min(10.0, 0.5 * float(swing.max()))) if len(swing) else 10.0
    thermal_sessions_ = swing[swing >= threshold].index
    return steady, df[df["session"].isin(thermal_sessions_)]


# A stand without a torque cell (RCbenchmark 1520: thrust, voltage, current, speed): the rotor's thrust level and
# the shaft-plus-loss power are what the data hold. Free: the lift slope (thrust at the fixed pitch; alpha_0 and
# the slope are collinear at one pitch, alpha_0 stays at its datasheet value), cd0 (profile power) and the motor's
# speed-independent loss torque k_h (the low-speed power). Everything else stays at the vehicle's datasheet.
STAND_COLUMNS = ["omega_rpm", "pitch_deg", "pressure_pa", "amb_temp_c", "rh_pct", "thrust_n",
                 "esc_input_current_a", "voltage_v", "motor_temp_c"]
STAND_FREE = [("rotor", "lift_slope_per_rad", 1.0, 9.0), ("rotor", "cd0", 0.002, 0.2), ("motor", "k_h_nm", 0.0, 0.2)]


def stand_model(rows: pd.DataFrame, plant: PlantParams) -> tuple[np.ndarray, np.ndarray]:
    """(thrust N, bus power W) of ``plant`` at the rows' measured speed, pitch, air and bus voltage."""
    op = steady_state(rows["omega_rpm"].to_numpy(float), rows["pitch_deg"].to_numpy(float), _density(rows),
                      rows["amb_temp_c"].to_numpy(float), rows["motor_temp_c"].to_numpy(float),
                      rows["voltage_v"].to_numpy(float), plant)
    return np.asarray(op.thrust_n, float), np.asarray(op.bus_current_a, float) * rows["voltage_v"].to_numpy(float)


def fit_stand(rows: pd.DataFrame, nominal: PlantParams, config: CalibrateConfig) -> SubFit:
    """Thrust and bus power of a torque-less stand: residuals (T - T_lc)/s_T and (P - V I)/s_P."""
    t_meas = rows["thrust_n"].to_numpy(float)
    p_meas = (rows["voltage_v"] * rows["esc_input_current_a"]).to_numpy(float)
    names = [f"{part}.{n}" for part, n, _, _ in STAND_FREE]
    lb, ub = np.array([b[2] for b in STAND_FREE]), np.array([b[3] for b in STAND_FREE])

    def plant_of(x):
        ch: dict = {}
        for (part, n, _, _), v in zip(STAND_FREE, x):
            ch.setdefault(part, {})[n] = float(v)
        return nominal.replace(**ch)

    scales = [max(0.02 * np.median(np.abs(t_meas)), 0.01), max(0.02 * np.median(np.abs(p_meas)), 0.05)]

    def residual(x):
        t, pw = stand_model(rows, plant_of(x))
        return np.nan_to_num(np.concatenate([(t - t_meas) / scales[0], (pw - p_meas) / scales[1]]), nan=1e3)

    x0 = np.array([getattr(getattr(nominal, part), n) for part, n, _, _ in STAND_FREE])
    res, _ = _least_squares(residual, x0, lb, ub, config.loss)
    t, pw = stand_model(rows, plant_of(res.x))
    scales = [max(_robust_scale(t - t_meas), 1e-3), max(_robust_scale(pw - p_meas), 1e-3)]
    res, sigma = _least_squares(residual, res.x, lb, ub, config.loss)
    t, pw = stand_model(rows, plant_of(res.x))
    return SubFit("stand", names, res.x, sigma,
                  {"thrust_n": float(np.sqrt(np.mean((t - t_meas) ** 2))),
                   "bus_power_w": float(np.sqrt(np.mean((pw - p_meas) ** 2)))},
                  len(rows), bool(res.success), str(res.message),
                  fixed={"note": "no torque cell: rotor drag and motor losses are fitted together through the bus "
                                 "power; every other field keeps the vehicle's datasheet value"})


def stand_steady_rows(df: pd.DataFrame) -> pd.DataFrame:
    """Rows of a stepped stand export (one row per throttle step): spinning (omega > 300 rpm), thrust > 0."""
    rows = df.dropna(subset=STAND_COLUMNS)
    keep = (rows["omega_rpm"] > 300) & (rows["thrust_n"] > 0) & (rows["esc_input_current_a"] > 0)
    return rows[keep].reset_index(drop=True)


def calibrate_vehicle(paths: Paths, params: dict, vehicle, config: CalibrateConfig) -> dict:
    """models/vehicles/<name>.json of one vehicle: the fit from its own chamber campaigns, or its datasheet
    (``calibrated: false`` with the reason) when no chamber campaign names it."""
    chambers = chamber_campaigns(params, vehicle.name)
    base = {"vehicle": vehicle.name, "vehicle_file": str(vehicle.path.relative_to(paths.root))
            if paths.root in vehicle.path.parents else str(vehicle.path),
            "datasheet": vehicle.datasheet.to_dict(), "unchecked_fields": vehicle.unchecked}
    if not chambers:
        fit = {"calibrated": False, "campaigns": [], "parts": {},
               "reason": f"no chamber campaign names vehicle {vehicle.name!r}: the labels use its datasheet values "
                         "(add one with `haarn campaign add FOLDER --kind chamber --vehicle " + vehicle.name + "`)"}
        return {**base, "plant": vehicle.datasheet.to_dict(), "fit": fit}
    fill = {"pitch_deg": vehicle.datasheet.rotor.pitch_min_deg} if vehicle.fixed_pitch else {}
    # A chamber campaign whose frame lacks what a fit needs (e.g. a torque-less stand without pitch for a
    # variable-pitch vehicle) is left out with its reason; a missing frame (its stage did not run) is an error.
    frames, skipped = [], {}
    for cid in chambers:
        path = chamber_frame(paths, cid)
        if not path.is_file():
            raise CalibrationError(f"{path}: missing (chamber campaign {cid!r}); "
                                   f"run `dvc repro calibration_input@{cid}`")
        try:
            frames.append(load_chamber(paths, {cid: params["campaigns"][cid]}, fill))
        except CalibrationError as exc:
            skipped[cid] = str(exc).replace(str(paths.root) + "/", "")
    if not frames:
        fit = {"calibrated": False, "campaigns": [], "parts": {}, "skipped_campaigns": skipped,
               "reason": f"no usable chamber campaign of vehicle {vehicle.name!r} ("
                         + "; ".join(f"{c}: {why}" for c, why in skipped.items()) + "): the labels use its datasheet"}
        return {**base, "plant": vehicle.datasheet.to_dict(), "fit": fit}
    df = pd.concat(frames, ignore_index=True)
    nominal = vehicle.datasheet    # the fit starts from the datasheet; unfitted fields keep it
    if "torque_nm" in df.columns and df["torque_nm"].notna().any():
        steady, transients = split_for_fits(df, config)
        fitted, meta = calibrate(steady, transients, nominal, config)
        meta["method"] = "chamber: rotor (thrust, torque), motor (bus current), thermal (transients)"
        meta["transient_sessions"] = int(transients["session"].nunique())
    else:
        rows = stand_steady_rows(df)
        if len(rows) < 5:
            raise CalibrationError(f"vehicle {vehicle.name!r}: only {len(rows)} spinning stand rows in "
                                   f"{', '.join(chambers)} (need >= 5)")
        fs = fit_stand(rows, nominal, config)
        ch: dict = {}
        for name, v in zip(fs.names, fs.values):
            part, n = name.split(".", 1)
            ch.setdefault(part, {})[n] = float(v)
        fitted = nominal.replace(**ch)
        meta = {"parts": {"stand": {"parameters": fs.table(), "residual_rms": fs.residual_rms, "n": fs.n_rows,
                                    "success": fs.success, "message": fs.message, "fixed": fs.fixed}},
                "steady_rows": len(rows), "steady_rows_used": len(rows), "loss": config.loss,
                "method": "torque-less stand: thrust and bus power at the measured speed and voltage",
                "transient_sessions": 0}
    meta.update(calibrated=True, campaigns=sorted(df["campaign"].unique().tolist()), rows=int(len(df)),
                skipped_campaigns=skipped)
    return {**base, "plant": fitted.to_dict(), "fit": meta}


def run_stage(vehicle_name: str | None = None, root: Path | None = None) -> dict:
    paths = Paths(root)
    params = load_params(paths.root / "params.yaml")
    config = CalibrateConfig.from_params(params.get("calibrate"), int(params.get("seed", 0)))
    vehicle = load_vehicle(vehicle_name or DEFAULT_VEHICLE, params, paths.root)
    out = calibrate_vehicle(paths, params, vehicle, config)
    # No timings in the artifact: it must be byte-stable so that an unchanged fit does not rerun the labels.
    atomicio.write_json(calibrated_path(vehicle.name, paths.root), out)
    atomicio.write_json(paths.metrics(f"calibrate/{vehicle.name}"), {
        "vehicle": vehicle.name, "calibrated": out["fit"]["calibrated"], "campaigns": out["fit"]["campaigns"],
        "residual_rms": {p: v["residual_rms"] for p, v in out["fit"]["parts"].items()}})
    _log_mlflow(paths, out, config)
    return out


def _log_mlflow(paths: Paths, out: dict, config: CalibrateConfig) -> None:
    meta = out["fit"]
    mlflow = tracking.setup(paths.root)
    tags = {**tracking.run_tags("calibrate", paths.root), "vehicle": out["vehicle"],
            "calibrated": str(bool(meta["calibrated"])).lower()}
    with mlflow.start_run(run_name=f"calibrate {out['vehicle']}", tags=tags):
        mlflow.log_params({f"calibrate.{k}": v for k, v in config.__dict__.items()})
        mlflow.log_param("vehicle", out["vehicle"])
        for part, info in meta["parts"].items():
            for name, v in info["parameters"].items():
                mlflow.log_metric(f"{part}.{name}", v["fitted"])
                if np.isfinite(v["sigma"]):
                    mlflow.log_metric(f"{part}.{name}.sigma", v["sigma"])
            for name, v in info["residual_rms"].items():
                mlflow.log_metric(f"{part}.rms.{name}", v)
        mlflow.log_artifact(str(calibrated_path(out["vehicle"], paths.root)))
