"""The rotor table of the grid search (paper §3.2, the surrogate): C_T, C_P and α_75 of the calibrated rotor on
(δ, M_tip, log κ) at hover inflow, κ = ρ a c/μ so that Re_tip = κ M_tip; built from
:func:`pipeline.physics.rotor.rotor_loads`, saved once per vehicle by the label_table@<vehicle> stage, and
interpolated bilinearly in (M_tip, log κ) at fixed pitch rows."""
from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from .. import atomicio
from ..config import Paths
from ..physics import atmosphere, rotor
from ..physics.params import PlantParams
from .thermal_limit import ThermalLimitConfig
from ..vehicles import validate_name as validate_vehicle_name
from .problem import LabelConfig, LabelInputs


@dataclass(frozen=True)
class RotorTable:
    """C_T, C_P and alpha_75 of the calibrated rotor on (delta, M_tip, log kappa), hover inflow."""

    pitch_deg: np.ndarray
    mach: np.ndarray
    log_kappa: np.ndarray
    ct: np.ndarray           # flattened (pitch, mach, kappa)
    cp: np.ndarray
    alpha_75_deg: np.ndarray

    @property
    def shape(self):
        return len(self.pitch_deg), len(self.mach), len(self.log_kappa)


def kappa_of(density_kgm3, temp_c, chord_m):
    """kappa = rho a c/mu, so that Re_tip = kappa M_tip."""
    temp_k = np.asarray(temp_c, dtype=float) + 273.15
    return (np.asarray(density_kgm3, dtype=float) * atmosphere.speed_of_sound(temp_k) * chord_m
            / atmosphere.dynamic_viscosity(temp_k))


def build_rotor_table(rotor_params, config: LabelConfig, threads: int = 1) -> RotorTable:
    """The table of :class:`RotorTable`; ``threads`` > 1 computes the pitch rows in that many threads (the
    BEMT kernel releases the GIL; each row is the same computation, so the table does not depend on it)."""
    p = rotor_params
    pitch = np.round(np.arange(p.pitch_min_deg, p.pitch_max_deg + 1e-9, config.pitch_step_deg), 9)
    mach = np.arange(config.mach_min, p.tip_mach_max + 0.02 + 1e-12, config.mach_step)
    rho_lo, rho_hi = config.density_range_kgm3
    t_lo, t_hi = config.temp_range_c
    corners = kappa_of(np.array([rho_lo, rho_lo, rho_hi, rho_hi]), np.array([t_lo, t_hi, t_lo, t_hi]), p.chord_m)
    log_kappa = np.linspace(np.log(corners.min()), np.log(corners.max()), config.n_kappa)
    # Any temperature reproduces (M, kappa); take 15 C and set omega, rho from M and kappa.
    t_ref = 15.0
    temp_k = t_ref + 273.15
    a_ref = float(atmosphere.speed_of_sound(temp_k))
    mu_ref = float(atmosphere.dynamic_viscosity(temp_k))
    omega_rpm = mach[:, None] * a_ref / p.radius_m * (30.0 / np.pi)
    rho = np.exp(log_kappa)[None, :] * mu_ref / (a_ref * p.chord_m)
    ct = np.empty((len(pitch), len(mach), len(log_kappa)))
    cp = np.empty_like(ct)
    alpha = np.empty_like(ct)
    def row(i):                       # one pitch row at a time keeps memory small
        loads = rotor.rotor_loads(omega_rpm, pitch[i], rho, t_ref, p)
        ct[i], cp[i], alpha[i] = loads.ct, loads.cp, loads.alpha_75_deg

    if threads > 1:
        with ThreadPoolExecutor(threads) as pool:
            list(pool.map(row, range(len(pitch))))
    else:
        for i in range(len(pitch)):
            row(i)
    return RotorTable(pitch, mach, log_kappa, ct.ravel(), cp.ravel(), alpha.ravel())


@lru_cache(maxsize=4)
def _cached_table(rotor_params, config_key, threads: int = 1):
    return build_rotor_table(rotor_params, config_key, threads)


def rotor_table(params: PlantParams, config: LabelConfig) -> RotorTable:
    return _cached_table(params.rotor, replace(config, chunk=0, workers=0, thermal=ThermalLimitConfig()),
                         max(1, int(config.workers)))


#: the LabelConfig fields :func:`build_rotor_table` reads (with the rotor's parameters, all the table depends on)
TABLE_FIELDS = ("pitch_step_deg", "mach_step", "n_kappa", "density_range_kgm3", "temp_range_c", "mach_min")
TABLE_ARRAYS = ("pitch_deg", "mach", "log_kappa", "ct", "cp", "alpha_75_deg")


def table_key(rotor_params, config: LabelConfig) -> str:
    """What a table was built from (the rotor's parameters and :data:`TABLE_FIELDS`), as canonical JSON."""
    return json.dumps({"rotor": asdict(rotor_params), "config": {k: getattr(config, k) for k in TABLE_FIELDS}},
                      sort_keys=True)


def label_table_path(paths: Paths, vehicle_name: str) -> Path:
    """The label_table@<vehicle> stage's output (:meth:`Paths.label_table`) of a valid vehicle name."""
    return paths.label_table(validate_vehicle_name(vehicle_name))


def save_rotor_table(path: Path, table: RotorTable, key: str) -> Path:
    """Write ``table`` and the key it was built from (:func:`table_key`) atomically as one .npz."""
    with atomicio.atomic_path(path, suffix=".npz.tmp") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, key=np.array(key), **{f: getattr(table, f) for f in TABLE_ARRAYS})
    return Path(path)


def load_rotor_table(path: Path, rotor_params, config: LabelConfig) -> tuple[RotorTable | None, str]:
    """(the table in ``path``, "file") when it was built from ``rotor_params`` and ``config``'s table fields;
    (None, why not) when the file is missing or was built from other values (the caller builds it then)."""
    if not Path(path).is_file():
        return None, f"{path.name} missing"
    with np.load(path, allow_pickle=False) as z:
        if str(z["key"]) != table_key(rotor_params, config):
            return None, f"{path.name} was built from other rotor parameters or table settings"
        return RotorTable(*(z[f] for f in TABLE_ARRAYS)), "file"


def stage_table(paths: Paths, vehicle_name: str, params: PlantParams, config: LabelConfig) -> tuple[RotorTable, str]:
    """The label stage's table: the vehicle's label_table@ file, else built here (and cached) saying why."""
    table, source = load_rotor_table(label_table_path(paths, vehicle_name), params.rotor, config)
    if table is None:
        return rotor_table(params, config), f"built in the stage ({source})"
    return table, source


def table_lookup(table: RotorTable, flat_row, mach, k_idx, k_w, arrays):
    """Bilinear interpolation in (M, log kappa) at fixed pitch rows; returns one array per table array."""
    n_p, n_m, n_k = table.shape
    pos = (mach - table.mach[0]) / (table.mach[1] - table.mach[0])
    j = np.clip(np.floor(pos).astype(np.int64), 0, n_m - 2)
    f = pos - j
    base = (flat_row * n_m + j) * n_k + k_idx
    out = []
    for arr in arrays:
        v00, v01 = arr[base], arr[base + 1]
        v10, v11 = arr[base + n_k], arr[base + n_k + 1]
        lo = v00 + k_w * (v01 - v00)
        hi = v10 + k_w * (v11 - v10)
        out.append(lo + f * (hi - lo))
    return out


def air_weights(inp: LabelInputs, params: PlantParams, table: RotorTable):
    """(k_idx, k_w, speed of sound) of every sample: its kappa cell on the table."""
    rp = params.rotor
    n_k = table.shape[2]
    a = atmosphere.speed_of_sound(inp.temp_c + 273.15)
    lk = np.log(kappa_of(inp.density_kgm3, inp.temp_c, rp.chord_m))
    kpos = np.clip((lk - table.log_kappa[0]) / (table.log_kappa[1] - table.log_kappa[0]), 0.0, n_k - 1 - 1e-9)
    k_idx = np.floor(kpos).astype(np.int64)[:, None]
    k_w = (kpos - k_idx[:, 0])[:, None]
    return k_idx, k_w, a
