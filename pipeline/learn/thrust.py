"""Thrust consistency of HAARN's (ω_opt, δ_pitch) pair on the calibrated rotor (issue 11, item 2).

The labels' (ω_opt, δ_pitch) deliver the demanded thrust on the calibrated rotor; the ETE optimum is flat along
the iso-thrust curve T(ω, δ; ρ, T_env) = T_req, so a mean-square fit may err along that curve (cheap in ETE) and,
with nothing tying ω and δ to the thrust, also across it (a thrust the altitude hold must absorb). The training
term of :func:`pipeline.learn.train.thrust_loss` penalises the part of the prediction error that changes the
thrust. It uses, per training row, a second-order Taylor model of the calibrated rotor's thrust about the label
point (ω₀, δ₀) in the row's sensed air (ρ from P_abs, T_env, RH as in the labels; hover inflow):

    T(ω₀+Δω, δ₀+Δδ) − T(ω₀, δ₀) ≈ T_ω Δω + T_δ Δδ + ½ (T_ωω Δω² + 2 T_ωδ Δω Δδ + T_δδ Δδ²)

(the quadratic part on the error clamped to ±``TAYLOR_RADIUS_*``) with the partial derivatives from central
differences of ``physics.rotor.rotor_loads`` (steps ``D_OMEGA_RPM``,
``D_PITCH_DEG``: secants over the size of the network's errors, ~100 rpm and ~0.5°). The quadratic part matters: a
linear term alone, minimised over labels that scatter along a curved iso-thrust line, puts the prediction outside
the curve by as much as the plain mean-square fit puts it inside.

:func:`thrust_columns` returns these as columns (``THRUST_COLUMNS``, physical units) for a dataset split;
:func:`thrust_error_pct` is the statistic of docs/evaluation.md ("Speed from the network"): the relative thrust
error of a (ω, δ) pair against the demand, on the same rotor and air.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from ..physics import atmosphere, rotor
from ..physics.params import PlantParams, RotorParams

D_OMEGA_RPM: float = 50.0
D_PITCH_DEG: float = 0.5
# The radius of the Taylor model in the loss: its quadratic part takes the error clamped to ±(these), so that a
# prediction far from its label (early in training) is pulled by the linear part alone and the quadratic's second
# branch of zeros (e.g. near ω = 0 with another collective) is no minimum of the loss.
TAYLOR_RADIUS_RPM: float = 400.0
TAYLOR_RADIUS_DEG: float = 3.0
# Columns added to a split (physical units; the Taylor model's coefficients about the label point):
THRUST_COLUMNS: tuple[str, ...] = ("thrust_label_n", "dthrust_domega_n_per_rpm", "dthrust_dpitch_n_per_deg",
                                   "d2thrust_domega2_n_per_rpm2", "d2thrust_domega_dpitch_n_per_rpm_deg",
                                   "d2thrust_dpitch2_n_per_deg2")


def load_plant(path: str | Path) -> PlantParams:
    """The calibrated plant of ``models/vehicles/<vehicle>.json`` (the calibrate@<vehicle> stage)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: calibrated vehicle {path.stem!r} missing; the thrust-consistency loss and "
                                f"train.augment's relabelling need it (run `dvc repro calibrate@{path.stem}`)")
    return PlantParams.from_dict(json.loads(path.read_text(encoding="utf-8"))["plant"])


def load_rotor(path: str | Path) -> RotorParams:
    """The calibrated rotor of ``models/vehicles/<vehicle>.json`` (the calibrate@<vehicle> stage)."""
    return load_plant(path).rotor


def air(df: pd.DataFrame) -> tuple[np.ndarray, np.ndarray]:
    """(ρ [kg/m³], T_env [°C]) of each row from its sensed pressure, temperature and humidity."""
    temp = df["amb_temp_c"].to_numpy(np.float64)
    rho = atmosphere.air_density(df["pressure_pa"].to_numpy(np.float64), temp, df["rh_pct"].to_numpy(np.float64))
    return np.asarray(rho, np.float64), temp


def thrust_n(omega_rpm, pitch_deg, density_kgm3, temp_c, params: RotorParams) -> np.ndarray:
    """Hover thrust of one calibrated rotor [N] (broadcast)."""
    return np.asarray(rotor.rotor_loads(omega_rpm, pitch_deg, density_kgm3, temp_c, params, 0.0).thrust_n, np.float64)


def taylor_coefficients(omega_rpm, pitch_deg, density_kgm3, temp_c, params: RotorParams,
                        d_omega: float = D_OMEGA_RPM, d_pitch: float = D_PITCH_DEG) -> np.ndarray:
    """(N, 6): T, T_ω, T_δ, T_ωω, T_ωδ, T_δδ at (ω, δ) from a 9-point central-difference stencil (one call)."""
    w = np.asarray(omega_rpm, np.float64)
    d = np.asarray(pitch_deg, np.float64)
    h, k = float(d_omega), float(d_pitch)
    sw = np.array([0, h, -h, 0, 0, h, h, -h, -h])
    sd = np.array([0, 0, 0, k, -k, k, -k, k, -k])
    t = thrust_n(w[:, None] + sw, d[:, None] + sd, np.asarray(density_kgm3, np.float64)[:, None],
                 np.asarray(temp_c, np.float64)[:, None], params)
    t0 = t[:, 0]
    return np.stack([t0, (t[:, 1] - t[:, 2]) / (2 * h), (t[:, 3] - t[:, 4]) / (2 * k),
                     (t[:, 1] - 2 * t0 + t[:, 2]) / h ** 2, (t[:, 5] - t[:, 6] - t[:, 7] + t[:, 8]) / (4 * h * k),
                     (t[:, 3] - 2 * t0 + t[:, 4]) / k ** 2], axis=1)


def thrust_columns(df: pd.DataFrame, params: RotorParams) -> pd.DataFrame:
    """``THRUST_COLUMNS`` of a split about its labels (ω_opt, δ_pitch) in each row's sensed air."""
    rho, temp = air(df)
    coef = taylor_coefficients(df["omega_opt_rpm"].to_numpy(np.float64), df["pitch_opt_deg"].to_numpy(np.float64),
                               rho, temp, params)
    return pd.DataFrame(coef, columns=list(THRUST_COLUMNS), index=df.index)


def with_thrust_columns(df: pd.DataFrame, params: RotorParams) -> pd.DataFrame:
    """A copy of ``df`` with ``THRUST_COLUMNS`` (recomputed: they belong to this rotor)."""
    out = df.drop(columns=[c for c in THRUST_COLUMNS if c in df.columns])
    return pd.concat([out, thrust_columns(out, params)], axis=1)


def thrust_error_pct(omega_rpm, pitch_deg, df: pd.DataFrame, params: RotorParams) -> np.ndarray:
    """100 (T(ω, δ) − T_req) / T_req per row, on the calibrated rotor in the row's sensed air."""
    rho, temp = air(df)
    demand = df["thrust_req_n"].to_numpy(np.float64)
    return 100.0 * (thrust_n(omega_rpm, pitch_deg, rho, temp, params) - demand) / demand


def consistency_summary(err_pct: np.ndarray) -> dict[str, float]:
    """Median, 5th and 95th percentile and RMS of a thrust error [%]."""
    e = np.asarray(err_pct, np.float64)
    e = e[np.isfinite(e)]
    return {"rows": int(len(e)), "median_pct": float(np.median(e)), "p05_pct": float(np.percentile(e, 5)),
            "p95_pct": float(np.percentile(e, 95)), "rms_pct": float(np.sqrt(np.mean(e ** 2)))}


def _by_vehicle(df: pd.DataFrame, rotors: dict[str, RotorParams], default: str):
    names = df["vehicle"].astype(str).to_numpy() if "vehicle" in df.columns else np.full(len(df), default)
    for name in np.unique(names):
        if name not in rotors:
            raise ValueError(f"no calibrated rotor for vehicle {name!r} (have {sorted(rotors)})")
        yield rotors[name], names == name


def split_with_thrust_columns(df: pd.DataFrame, rotors: dict[str, RotorParams], default: str) -> pd.DataFrame:
    """:func:`with_thrust_columns` with each row's own vehicle's rotor (column ``vehicle``, else ``default``)."""
    out = df.drop(columns=[c for c in THRUST_COLUMNS if c in df.columns]).copy()
    for c in THRUST_COLUMNS:
        out[c] = np.nan
    for params, m in _by_vehicle(out, rotors, default):
        out.loc[m, list(THRUST_COLUMNS)] = thrust_columns(out.loc[m], params).to_numpy()
    return out


# The rows the consistency statistic is taken on (docs/evaluation.md, "Speed from the network"): feasible labels
# in the hover band of the vehicle (60-110 N per rotor; 50 kg / 6 rotors is ~82 N).
CONSISTENCY_BAND_N: tuple[float, float] = (60.0, 110.0)


def consistency(omega_rpm, pitch_deg, df: pd.DataFrame, rotors: dict[str, RotorParams], default: str,
                band_n: tuple[float, float] = CONSISTENCY_BAND_N) -> dict[str, float]:
    """:func:`consistency_summary` of the thrust error of (ω, δ) per row on the band's feasible rows."""
    err = np.full(len(df), np.nan)
    omega_rpm, pitch_deg = np.asarray(omega_rpm, np.float64), np.asarray(pitch_deg, np.float64)
    for params, m in _by_vehicle(df, rotors, default):
        err[m] = thrust_error_pct(omega_rpm[m], pitch_deg[m], df.loc[m], params)
    demand = df["thrust_req_n"].to_numpy(np.float64)
    keep = (demand >= band_n[0]) & (demand <= band_n[1])
    if "label_feasible" in df.columns:
        keep &= df["label_feasible"].astype(bool).to_numpy()
    return {**consistency_summary(err[keep]), "band_n": list(band_n)}
