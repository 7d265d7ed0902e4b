"""ETE and thermal-limit labels (paper §3.2): exhaustive search of (omega, delta) on the calibrated plant.

For each 20 Hz sample with environment (rho from P_abs, T_env, RH; motor temperature T_m; bus voltage V)
and required thrust T_req, the label is

    (omega_opt, delta_opt) = argmax ETE = T/(V I)  subject to  T(omega, delta) = T_req,
                             I <= I_max, E + I R <= d_max V, M_tip <= M_max, delta in [delta_min, delta_max],
                             not stalled,

evaluated by :func:`pipeline.physics.plant.steady_state` with the *calibrated* PlantParams. At T = T_req
maximising ETE is minimising the bus power V I, so the search is over one free dimension once the thrust
equality is imposed:

1. *Exhaustive grid (surrogate).* The rotor's coefficients depend only on (delta, M_tip, kappa) where
   kappa = rho a c/mu (the tip Reynolds number per unit tip Mach: Re_tip = kappa M_tip). They are tabulated
   once per stage from :func:`pipeline.physics.rotor.rotor_loads` of the calibrated rotor (collective step
   ``pitch_step_deg``, tip-Mach step ``mach_step``, ``n_kappa`` log-spaced kappa nodes). For every sample and
   *every* delta of the grid the tip Mach with C_T M^2 = T_req/(rho A a^2) is solved on the table
   (fixed point M <- sqrt(tau/C_T(M)), bilinear in (M, log kappa)); motor, ESC and limits are evaluated with
   the physics at those exact-thrust points and the least-power feasible delta is kept. This stage runs in
   the numba kernel :func:`_grid_kernel` (sample by sample, all pitches of a sample per fixed-point sweep,
   the samples in the order of their air cell so that neighbours reuse the same table rows; it keeps only
   what the refinement needs, the least-power pitch and its neighbours' speeds and slopes); its numpy
   form :func:`_grid_stage_reference` is the reference it is tested against (tests/test_label_kernels.py).
2. *Exact local refinement.* At that delta and its two grid neighbours omega is re-solved on the exact
   rotor (Newton on ln T(ln omega) from the table's speed, with the table's slope d ln C_T/d ln M, then
   secant steps; a sample stops once |T/T_req - 1| <= 1e-5, ``EXACT_THRUST_RTOL``, at most ``exact_iter``
   steps), the three exact powers give a parabola whose vertex is evaluated too; if a neighbour is
   infeasible the feasibility boundary between them is bisected (``boundary_iter`` halvings) because
   constrained optima sit on it. The best exact feasible point is the label. This stage runs in the numba
   kernel :func:`_refine_kernel` (sample by sample, each exact point through the rotor's own BEMT kernel,
   stopping per sample); its numpy form :func:`_refine` (all samples at once) is the reference it is tested
   against (tests/test_label_kernels.py: the same points to rounding).

The effective resolutions written to the metrics are the grid's delta step (``grid_ddelta_deg``), the
speed error the labels' final thrust residual implies, omega |T/T_req - 1|/(2 + s) (``grid_domega_rpm``, the
speed resolution the search reached), and the width of the delta bracket left where the optimum sits on a
feasibility boundary (``boundary_bracket_deg``, 0.1°/2^boundary_iter).

Where no delta of the grid delivers T_req feasibly, ``label_feasible`` is False and the label is the
*max-thrust feasible* pair (for each delta the largest feasible tip Mach on the table, then the exact
operating point, backed off in speed until the exact plant says feasible): never a silent clamp.
The thermal-limit labels come from :mod:`pipeline.thermal_limit`.

Required thrust: chamber, the load cell's ``thrust_n``; flight, T_req = (m (g + a_z) + D(v_z))/(n cos tilt)
(:func:`pipeline.physics.vehicle.thrust_required_per_rotor_n` with a_z = ``az_mps2`` of the EKF and the frame
drag D of :func:`pipeline.physics.vehicle.vertical_drag_n` at still air); the logs carry no attitude stream,
so tilt = 0 (stated in the label metrics). Labels use hover inflow (climb 0): the network does not observe
the climb rate, and the label is the quasi-steady optimum for the thrust the sample needs.
"""
from __future__ import annotations

import json
import multiprocessing as mp
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from pathlib import Path
from typing import Any, NamedTuple

import numba
import numpy as np
import pandas as pd
import yaml
from scipy import optimize

from . import atomicio, procutil
from .config import Paths, load_params, reject_unknown_keys
from .ledger import Ledger
from .physics import atmosphere, esc, motor, plant, rotor, vehicle
from .physics.params import G0_MPS2, PlantParams
from .progress import progress as _progress
from .resample import NS_PER_S, SPARSE_PERIODS
from .thermal_limit import ThermalLimitConfig, current_limit
from .vehicles import calibrated_path, campaign_vehicle
from .vehicles import validate_name as validate_vehicle_name

LABEL_COLUMNS = ["thrust_req_n", "omega_opt_rpm", "pitch_opt_deg", "current_limit_a", "current_safe_a",
                 "label_feasible", "ete_opt_g_per_w"]
EXTRA_COLUMNS = ["thrust_opt_n", "p_elec_opt_w", "current_opt_a", "label_reason", "current_limit_state",
                 "density_kgm3"]


class LabelError(ValueError):
    """Bad input to the labeler (missing column, bad values): the message names file, column and row."""


@dataclass(frozen=True)
class LabelConfig:
    pitch_step_deg: float = 0.1      # exhaustive collective grid (Δδ)
    mach_step: float = 0.002         # table step in tip Mach (~4.5 rpm at 15 °C for the 32-in rotor)
    n_kappa: int = 10                # log-spaced nodes of kappa = rho a c/mu
    density_range_kgm3: tuple = (0.45, 1.45)   # table envelope (samples outside: clipped in the table only)
    temp_range_c: tuple = (-40.0, 50.0)
    mach_min: float = 0.04
    table_iter: int = 4              # fixed-point iterations on the table
    exact_iter: int = 3              # exact thrust iterations at each refined delta
    boundary_iter: int = 7           # halvings of the feasibility-boundary bracket (0.1° -> 0.0008°)
    thrust_tol_frac: float = 0.005   # a label must deliver T_req within this relative tolerance
    chunk: int = 1000
    workers: int = 2
    audit_samples: int = 20          # labels per campaign re-checked by a continuous optimizer (metrics)
    thin_chamber: int = 1            # label every k-th tick of chamber sessions (holds: near-duplicate ticks)
    thin_flight: int = 1             # ... and of flights
    thermal: ThermalLimitConfig = field(default_factory=ThermalLimitConfig)

    @classmethod
    def from_params(cls, section: dict | None) -> "LabelConfig":
        section = dict(section or {})
        thermal_section = section.pop("thermal", None)
        reject_unknown_keys(section, cls, "params.yaml labels", exclude=("thermal",))
        for key in ("density_range_kgm3", "temp_range_c"):
            if key in section:
                section[key] = tuple(float(v) for v in section[key])
        for key in ("thin_chamber", "thin_flight"):
            if key in section and int(section[key]) < 1:
                raise ValueError(f"params.yaml labels.{key}: must be a whole number >= 1, got {section[key]}")
        return cls(**section, thermal=ThermalLimitConfig.from_params(thermal_section))


# ----------------------------------------------------------------------------------------- rotor table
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
_TABLE_ARRAYS = ("pitch_deg", "mach", "log_kappa", "ct", "cp", "alpha_75_deg")


def table_key(rotor_params, config: LabelConfig) -> str:
    """What a table was built from (the rotor's parameters and :data:`TABLE_FIELDS`), as canonical JSON."""
    return json.dumps({"rotor": asdict(rotor_params), "config": {k: getattr(config, k) for k in TABLE_FIELDS}},
                      sort_keys=True)


def label_table_path(paths: Paths, vehicle_name: str) -> Path:
    """The label_table@<vehicle> stage's output: ``data/label_tables/<vehicle>.npz`` (not under data/interim,
    which calibrate@ depends on as a whole: that would be a cycle)."""
    return paths.data / "label_tables" / f"{validate_vehicle_name(vehicle_name)}.npz"


def save_rotor_table(path: Path, table: RotorTable, key: str) -> Path:
    """Write ``table`` and the key it was built from (:func:`table_key`) atomically as one .npz."""
    with atomicio.atomic_path(path, suffix=".npz.tmp") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, key=np.array(key), **{f: getattr(table, f) for f in _TABLE_ARRAYS})
    return Path(path)


def load_rotor_table(path: Path, rotor_params, config: LabelConfig) -> tuple[RotorTable | None, str]:
    """(the table in ``path``, "file") when it was built from ``rotor_params`` and ``config``'s table fields;
    (None, why not) when the file is missing or was built from other values (the caller builds it then)."""
    if not Path(path).is_file():
        return None, f"{path.name} missing"
    with np.load(path, allow_pickle=False) as z:
        if str(z["key"]) != table_key(rotor_params, config):
            return None, f"{path.name} was built from other rotor parameters or table settings"
        return RotorTable(*(z[f] for f in _TABLE_ARRAYS)), "file"


def stage_table(paths: Paths, vehicle_name: str, params: PlantParams, config: LabelConfig) -> tuple[RotorTable, str]:
    """The label stage's table: the vehicle's label_table@ file, else built here (and cached) saying why."""
    table, source = load_rotor_table(label_table_path(paths, vehicle_name), params.rotor, config)
    if table is None:
        return rotor_table(params, config), f"built in the stage ({source})"
    return table, source


def _table_lookup(table: RotorTable, flat_row, mach, k_idx, k_w, arrays):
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


# ----------------------------------------------------------------------------------------- the search
@dataclass
class LabelInputs:
    """Per-sample arrays (all the same length)."""

    thrust_req_n: np.ndarray
    density_kgm3: np.ndarray
    temp_c: np.ndarray
    motor_temp_c: np.ndarray
    bus_voltage_v: np.ndarray
    omega_rpm: np.ndarray        # measured speed: the thermal limit's iron loss
    current_cap_a: np.ndarray | None = None   # per-sample motor-current cap of the search (the thermal limit)

    def take(self, idx) -> "LabelInputs":
        return LabelInputs(*(None if getattr(self, f) is None else getattr(self, f)[idx]
                             for f in self.__dataclass_fields__))

    def cap(self):
        """The per-sample current cap for ``steady_state(current_limit_a=...)`` (inf: rating only)."""
        return np.inf if self.current_cap_a is None else self.current_cap_a

    def __len__(self):
        return len(self.thrust_req_n)


#: the exact thrust solve stops once |T/T_req - 1| <= this (~0.01 rpm of speed: the resolution the former
#: fixed three iterations reached; see _exact_solve)
EXACT_THRUST_RTOL = 1e-5


def _exact_solve(thrust_req, pitch, omega0, inp: LabelInputs, params: PlantParams, n_iter: int, slope=None,
                 rtol: float = EXACT_THRUST_RTOL):
    """Exact thrust solve at fixed pitch, then the plant's operating point. Returns (op, speed resolution).

    Newton on ln T(ln omega) = ln T_req: the first step with the slope d ln T/d ln omega = 2 + s, s the table's
    d ln C_T/d ln M there (``slope``; 0 gives the plain fixed point omega <- omega sqrt(T_req/T)), later steps
    with the secant slope of the last two exact points. A sample stops as soon as its thrust is within
    ``rtol`` of T_req; at most ``n_iter`` steps (``1 + n_iter`` rotor evaluations), and the rotor loads of the
    last point are those of the operating point (not evaluated again). The resolution returned is the speed
    error the final thrust residual implies, omega |T/T_req - 1|/(2 + s).
    """
    n = len(inp)
    pitch = np.ascontiguousarray(np.broadcast_to(np.asarray(pitch, dtype=float), (n,)))
    omega = np.array(np.broadcast_to(np.asarray(omega0, dtype=float), (n,)), dtype=float)
    rho, tc = inp.density_kgm3, inp.temp_c
    loads = [np.array(x) for x in rotor.rotor_loads(omega, pitch, rho, tc, params.rotor)]
    g0 = 2.0 + (np.zeros(n) if slope is None else np.clip(np.nan_to_num(np.asarray(slope, dtype=float)), -1.0, 2.0))
    prev_w, prev_t = omega.copy(), loads[0].copy()
    for it in range(n_iter):
        t = loads[0]
        act = np.flatnonzero(~(np.abs(t / thrust_req - 1.0) <= rtol))
        if not act.size:
            break
        w, tt = omega[act], t[act]
        g = g0[act]
        if it:
            with np.errstate(divide="ignore", invalid="ignore"):
                sec = (np.log(np.maximum(tt, 1e-9) / np.maximum(prev_t[act], 1e-9)) / np.log(w / prev_w[act]))
            g = np.where(np.isfinite(sec) & (sec > 1.0) & (sec < 4.0), sec, g)
        new = w * np.clip(thrust_req[act] / np.maximum(tt, 1e-9), 0.25, 4.0) ** (1.0 / g)
        prev_w[act], prev_t[act] = w, tt
        omega[act] = new
        sub = rotor.rotor_loads(new, pitch[act], rho[act], tc[act], params.rotor)
        for arr, v in zip(loads, sub):
            arr[act] = v
    loads = rotor.RotorLoads(*loads)
    op = plant.steady_state(omega, pitch, rho, tc, inp.motor_temp_c, inp.bus_voltage_v, params,
                            current_limit_a=inp.cap(), loads=loads)
    resolution = np.abs(omega) * np.abs(loads.thrust_n / thrust_req - 1.0) / g0
    return op, resolution


def _air_weights(inp: LabelInputs, params: PlantParams, table: RotorTable):
    """(k_idx, k_w, speed of sound) of every sample: its kappa cell on the table."""
    rp = params.rotor
    n_k = table.shape[2]
    a = atmosphere.speed_of_sound(inp.temp_c + 273.15)
    lk = np.log(kappa_of(inp.density_kgm3, inp.temp_c, rp.chord_m))
    kpos = np.clip((lk - table.log_kappa[0]) / (table.log_kappa[1] - table.log_kappa[0]), 0.0, n_k - 1 - 1e-9)
    k_idx = np.floor(kpos).astype(np.int64)[:, None]
    k_w = (kpos - k_idx[:, 0])[:, None]
    return k_idx, k_w, a


def _grid_stage(inp: LabelInputs, params: PlantParams, table: RotorTable, config: LabelConfig):
    """Exact-thrust points for every sample x every grid pitch on the table; returns the guide arrays
    (omega_rpm (n, n_pitch), cost (n, n_pitch) with inf where infeasible, k_idx, k_w, speed of sound)."""
    grid = _run_grid_kernel(inp, params, table, config, full=True)
    return grid.omega_full, grid.cost_full, grid.k_idx, grid.k_w, grid.a


@dataclass
class GridGuide:
    """What the refinement needs of the grid stage, per sample: the least-cost pitch index ``best_i``
    (np.argmin semantics: the first minimum; 0 where none is feasible), ``any_ok``, the table speed
    ``omega3`` and slope s = d ln C_T/d ln M ``slope3`` at the pitch indices best_i - 1, best_i, best_i + 1
    (clipped to the grid), and the samples' kappa cell and speed of sound. ``omega_full``/``cost_full``:
    the (n, n_pitch) arrays, only when asked for (tests, :func:`_grid_stage`)."""

    best_i: np.ndarray
    any_ok: np.ndarray
    omega3: np.ndarray
    slope3: np.ndarray
    k_idx: np.ndarray
    k_w: np.ndarray
    a: np.ndarray
    omega_full: np.ndarray | None = None
    cost_full: np.ndarray | None = None


def _run_grid_kernel(inp: LabelInputs, params: PlantParams, table: RotorTable, config: LabelConfig,
                     full: bool = False) -> GridGuide:
    """:func:`_grid_stage` in the numba kernel :func:`_grid_kernel`: the argmin over the pitches and the
    neighbours' speeds and slopes are taken in the kernel (the (n, n_pitch) arrays are written only if
    ``full``)."""
    rp, mp, ep = params.rotor, params.motor, params.esc
    n = len(inp)
    n_p, n_m, n_k = table.shape
    k_idx, k_w, a = _air_weights(inp, params, table)
    cap = np.full(n, np.inf) if inp.current_cap_a is None else np.asarray(inp.current_cap_a, dtype=float)
    n_full = n if full else 0
    omega_full, cost_full = np.empty((n_full, n_p)), np.empty((n_full, n_p))
    best_i, any_ok = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.bool_)
    omega3, slope3 = np.empty((n, 3)), np.empty((n, 3))
    c = lambda x: np.ascontiguousarray(x, dtype=float)
    _grid_kernel(c(inp.thrust_req_n), c(inp.density_kgm3), c(a), c(inp.motor_temp_c), c(inp.bus_voltage_v), c(cap),
                 np.ascontiguousarray(k_idx[:, 0]), c(k_w[:, 0]), table.ct, table.cp, table.alpha_75_deg,
                 c(table.pitch_deg), n_m, n_k, float(table.mach[0]), float(table.mach[1] - table.mach[0]),
                 float(table.mach[-1]), int(config.table_iter), float(rp.disk_area_m2), float(rp.radius_m),
                 float(mp.kt_nm_per_a), float(mp.r20_ohm), float(mp.alpha_cu_per_k), float(mp.k_h_nm),
                 float(mp.k_e_nms), float(mp.friction_omega_rad_s), float(ep.r_on_ohm), float(ep.k_switch),
                 float(ep.p_fixed_w), float(ep.max_duty), float(min(mp.i_max_a, ep.current_limit_a)),
                 float(rp.tip_mach_max), float(rp.alpha_stall_deg), float(rp.pitch_min_deg), float(rp.pitch_max_deg),
                 np.lexsort((inp.thrust_req_n / inp.density_kgm3, k_idx[:, 0])), omega_full, cost_full,
                 best_i, any_ok, omega3, slope3)
    return GridGuide(best_i, any_ok, omega3, slope3, k_idx, k_w, a, omega_full if full else None,
                     cost_full if full else None)


@numba.njit(cache=True, nogil=True)
def _lookup(arr, base, n_k, k_w, f):
    v00, v01 = arr[base], arr[base + 1]
    v10, v11 = arr[base + n_k], arr[base + n_k + 1]
    lo = v00 + k_w * (v01 - v00)
    hi = v10 + k_w * (v11 - v10)
    return lo + f * (hi - lo), lo, hi


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _table_mach(t_ct, tau, kk, kw, n_p, n_m, n_k, m0, dm, m_last, table_iter, machs):
    """The fixed point M <- sqrt(tau/C_T(M)) at every pitch row, all pitches per sweep (independent: the
    CPU overlaps them). ``error_model="numpy"``: a division raises no Python error (none can divide by
    zero here: dm > 0, ct > 1e-6), which lets LLVM vectorise the sweep."""
    for i in range(n_p):
        machs[i] = 0.3
    for _ in range(table_iter):
        for i in range(n_p):
            pos = (machs[i] - m0) / dm
            j = min(max(int(np.floor(pos)), 0), n_m - 2)
            ct, _lo, _hi = _lookup(t_ct, (i * n_m + j) * n_k + kk, n_k, kw, pos - j)
            mach = np.sqrt(tau / max(ct, 1e-6)) if ct > 1e-6 else np.inf
            machs[i] = min(mach, m_last + 1.0)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _table_slope(t_ct, mach, i, kk, kw, n_m, n_k, m0, dm, m_last):
    """s = d ln C_T/d ln M of the table at pitch row ``i`` and tip Mach ``mach`` (clipped to the table)."""
    mach_c = min(mach, m_last)
    pos = (mach_c - m0) / dm
    j = min(max(int(np.floor(pos)), 0), n_m - 2)
    ct, lo, hi = _lookup(t_ct, (i * n_m + j) * n_k + kk, n_k, kw, pos - j)
    return (hi - lo) / dm * mach_c / ct if ct > 1e-6 else 0.0


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _grid_kernel(treq, rho, a, tm, vb, cap, k_idx, k_w, t_ct, t_cp, t_alpha, pitch, n_m, n_k, m0, dm, m_last,
                 table_iter, area, radius, kt, r20, alpha_cu, k_h, k_e, omega_s, r_on, k_sw, p_fixed, max_duty,
                 i_rating, mach_max, alpha_stall, pitch_min, pitch_max, order, omega_out, cost_out,
                 best_out, any_out, omega3, slope3):
    """Scalar form of :func:`_grid_stage_reference` (same operations, same order) for one sample at a time,
    the samples in the sequence ``order`` (similar air and thrust after one another: the same table cells).
    Per sample the least-cost pitch (first minimum, as np.argmin) and its neighbours' speeds and slopes;
    ``omega_out``/``cost_out`` are written when they have a row per sample (else pass shape (0, n_pitch))."""
    n_p = pitch.shape[0]
    full = omega_out.shape[0] > 0
    machs = np.empty(n_p)
    omegas = np.empty(n_p)
    for q in range(order.shape[0]):
        k = order[q]
        tau = treq[k] / (rho[k] * area * a[k] * a[k])
        r_w = r20 * (1.0 + alpha_cu * (tm[k] - 20.0))
        i_lim = min(i_rating, cap[k])
        kk, kw = k_idx[k], k_w[k]
        _table_mach(t_ct, tau, kk, kw, n_p, n_m, n_k, m0, dm, m_last, table_iter, machs)
        best, best_cost = 0, np.inf
        for i in range(n_p):
            mach = machs[i]
            reachable = mach <= m_last
            mach_c = min(mach, m_last)
            pos = (mach_c - m0) / dm
            j = min(max(int(np.floor(pos)), 0), n_m - 2)
            base = (i * n_m + j) * n_k + kk
            f = pos - j
            v_tip = mach_c * a[k]
            omega_rad = v_tip / radius
            omega_rpm = omega_rad * (30.0 / np.pi)
            omegas[i] = omega_rpm
            cost = np.inf
            # the limits that need no table value first: an infeasible point costs inf whatever its power
            if reachable and mach_c <= mach_max and pitch[i] >= pitch_min and pitch[i] <= pitch_max:
                cp, _lo, _hi = _lookup(t_cp, base, n_k, kw, f)
                alpha, _lo, _hi = _lookup(t_alpha, base, n_k, kw, f)
                torque = cp * rho[k] * area * radius ** 3 * omega_rad ** 2
                # motor.motor_point, esc.esc_point
                omega = omega_rpm * (np.pi / 30.0)
                q_loss = k_h * np.tanh(omega / omega_s) + k_e * omega
                current = (torque + q_loss) / kt
                voltage = kt * omega + current * r_w
                i_pos = max(current, 0.0)
                p_in = voltage * current + (i_pos * i_pos * r_on + k_sw * vb[k] * i_pos + p_fixed)
                if voltage <= max_duty * vb[k] and current <= i_lim and alpha <= alpha_stall:
                    cost = p_in
            if cost < best_cost:
                best, best_cost = i, cost
            if full:
                omega_out[k, i] = omega_rpm
                cost_out[k, i] = cost
        best_out[k] = best
        any_out[k] = best_cost < np.inf
        for t in range(3):
            i = min(max(best + t - 1, 0), n_p - 1)
            omega3[k, t] = omegas[i]
            slope3[k, t] = _table_slope(t_ct, machs[i], i, kk, kw, n_m, n_k, m0, dm, m_last)


def _grid_stage_reference(inp: LabelInputs, params: PlantParams, table: RotorTable, config: LabelConfig):
    """numpy reference of :func:`_grid_stage` (every sample x every grid pitch as 2-D arrays)."""
    rp = params.rotor
    n_p = table.shape[0]
    k_idx, k_w, a = _air_weights(inp, params, table)
    tau = (inp.thrust_req_n / (inp.density_kgm3 * rp.disk_area_m2 * a * a))[:, None]
    rows = np.arange(n_p)[None, :]
    mach = np.full((len(inp), n_p), 0.3)
    for _ in range(config.table_iter):
        (ct,) = _table_lookup(table, rows, mach, k_idx, k_w, (table.ct,))
        mach = np.where(ct > 1e-6, np.sqrt(tau / np.maximum(ct, 1e-6)), np.inf)
        mach = np.minimum(mach, table.mach[-1] + 1.0)
    reachable = mach <= table.mach[-1]
    mach_c = np.minimum(mach, table.mach[-1])
    cp, alpha = _table_lookup(table, rows, mach_c, k_idx, k_w, (table.cp, table.alpha_75_deg))
    rho = inp.density_kgm3[:, None]
    v_tip = mach_c * a[:, None]
    omega_rad = v_tip / rp.radius_m
    torque = cp * rho * rp.disk_area_m2 * rp.radius_m ** 3 * omega_rad ** 2
    omega_rpm = omega_rad * (30.0 / np.pi)
    cost, ok = _electrical_cost(omega_rpm, torque, mach_c, alpha, table.pitch_deg[None, :], inp, params, 1)
    ok &= reachable
    return omega_rpm, np.where(ok, cost, np.inf), k_idx, k_w, a


def _electrical_cost(omega_rpm, torque, mach, alpha, pitch, inp: LabelInputs, params: PlantParams, axis_dims):
    """Bus power and the plant's feasibility masks from motor + ESC physics at given rotor loads.

    The same four masks and stall test as :func:`pipeline.physics.plant.steady_state` (used for the exact
    label); here on table loads, to guide the search only.
    """
    ex = (slice(None),) + (None,) * axis_dims
    tm, vb = inp.motor_temp_c[ex], inp.bus_voltage_v[ex]
    mpt = motor.motor_point(omega_rpm, torque, tm, params.motor)
    ep = esc.esc_point(mpt.current_a, mpt.voltage_v, params.esc, bus_voltage_v=vb)
    i_lim = min(params.motor.i_max_a, params.esc.current_limit_a)
    if inp.current_cap_a is not None:
        i_lim = np.minimum(i_lim, inp.current_cap_a[ex])
    ok = ((mpt.voltage_v <= params.esc.max_duty * vb) & (mpt.current_a <= i_lim)
          & (mach <= params.rotor.tip_mach_max) & (alpha <= params.rotor.alpha_stall_deg)
          & (pitch >= params.rotor.pitch_min_deg) & (pitch <= params.rotor.pitch_max_deg))
    return ep.p_in_w, ok


def _better(op_new, op_best, thrust_req, tol):
    """Mask where the new exact point is feasible, on thrust, and cheaper than the best so far."""
    on_thrust = np.abs(op_new.thrust_n - thrust_req) <= tol * thrust_req
    good = op_new.feasible & on_thrust & np.isfinite(op_new.p_elec_w)
    if op_best is None:
        return good
    best_ok = op_best.feasible & (np.abs(op_best.thrust_n - thrust_req) <= tol * thrust_req)
    return good & (~best_ok | (op_new.p_elec_w < op_best.p_elec_w))


def _merge(mask, new, best):
    return type(new)(*(np.where(mask, n, b) for n, b in zip(new, best)))


def _take(op, sel):
    """The rows ``sel`` of an OperatingPoint."""
    return type(op)(*(np.asarray(x)[sel] for x in op))


def _assign(op, sel, sub):
    """A copy of OperatingPoint ``op`` with rows ``sel`` replaced by those of ``sub``."""
    out = type(op)(*(np.asarray(b).copy() for b in op))
    for b, s in zip(out, sub):
        b[sel] = s
    return out


def _refine(inp: LabelInputs, grid: GridGuide, params: PlantParams, table: RotorTable, config: LabelConfig):
    """Exact refinement around grid index ``grid.best_i``; returns (op, ok, speed resolution, bracket)."""
    n_p = table.shape[0]
    treq, tol = inp.thrust_req_n, config.thrust_tol_frac
    pitch_of = table.pitch_deg
    idx = [np.clip(grid.best_i + k, 0, n_p - 1) for k in (-1, 0, 1)]
    ops, steps = [], []
    for t, ii in enumerate(idx):
        om0 = grid.omega3[:, t]
        om0 = np.where(np.isfinite(om0), om0, grid.omega3[:, 1])
        op, st = _exact_solve(treq, pitch_of[ii], om0, inp, params, config.exact_iter, grid.slope3[:, t])
        ops.append(op)
        steps.append(st)
    best = ops[1]
    for op in (ops[0], ops[2]):
        best = _merge(_better(op, best, treq, tol), op, best)
    best, st_v = _vertex_step(inp, ops, idx, best, grid.slope3[:, 1], params, table, config)
    steps.append(st_v)
    best, bracket = _boundary_step(inp, ops, idx, best, grid.slope3[:, 1], params, table, config)
    best_ok = best.feasible & (np.abs(best.thrust_n - treq) <= tol * treq)
    return best, best_ok, np.maximum.reduce(steps), bracket


def _vertex_step(inp: LabelInputs, ops, idx, best, slope_c, params: PlantParams, table: RotorTable,
                 config: LabelConfig):
    """The vertex of the parabola through the three exact powers (interior points only), solved exactly
    where it exists and kept where it is better; returns (best, speed resolution of the vertex or 0)."""
    treq, tol = inp.thrust_req_n, config.thrust_tol_frac
    p_m, p_0, p_p = (np.where(o.feasible, o.p_elec_w, np.nan) for o in ops)
    denom = p_m - 2.0 * p_0 + p_p
    with np.errstate(invalid="ignore", divide="ignore"):
        shift = 0.5 * (p_m - p_p) / denom
    vertex_ok = np.isfinite(shift) & (denom > 0) & (np.abs(shift) < 1.0) & (idx[0] != idx[1]) & (idx[2] != idx[1])
    steps = np.zeros(len(inp))
    sel = np.flatnonzero(vertex_ok)      # only where a vertex exists: each sample's solve is its own
    if not sel.size:
        return best, steps
    pitch_v = table.pitch_deg[idx[1][sel]] + shift[sel] * config.pitch_step_deg
    sub_best = _take(best, sel)
    op_v, steps[sel] = _exact_solve(treq[sel], pitch_v, sub_best.omega_rpm, inp.take(sel), params,
                                    config.exact_iter, slope_c[sel])
    return _assign(best, sel, _merge(_better(op_v, sub_best, treq[sel], tol), op_v, sub_best)), steps


def _boundary_step(inp: LabelInputs, ops, idx, best, slope_c, params: PlantParams, table: RotorTable,
                   config: LabelConfig):
    """Between the centre (feasible) and an infeasible neighbour, bisect the feasibility boundary
    (constrained optima sit on it); returns (best, width of the bisected bracket, 0 where no boundary)."""
    tol = config.thrust_tol_frac
    pitch_of = table.pitch_deg
    bracket = np.zeros(len(inp))
    for side in (0, 2):
        need = ops[1].feasible & ~ops[side].feasible & (idx[side] != idx[1])
        if not need.any():
            continue
        sel = np.flatnonzero(need)
        sub = inp.take(sel)
        good_p = pitch_of[idx[1][sel]].astype(float)
        bad_p = pitch_of[idx[side][sel]].astype(float)
        om = ops[1].omega_rpm[sel]
        sub_best = _take(best, sel)
        for _ in range(config.boundary_iter):
            mid = 0.5 * (good_p + bad_p)
            op_mid, _st = _exact_solve(sub.thrust_req_n, mid, om, sub, params, config.exact_iter, slope_c[sel])
            feas = op_mid.feasible & (np.abs(op_mid.thrust_n - sub.thrust_req_n) <= tol * sub.thrust_req_n)
            good_p = np.where(feas, mid, good_p)
            bad_p = np.where(feas, bad_p, mid)
            om = np.where(feas, op_mid.omega_rpm, om)
            sub_best = _merge(_better(op_mid, sub_best, sub.thrust_req_n, tol), op_mid, sub_best)
        bracket[sel] = np.maximum(bracket[sel], np.abs(good_p - bad_p))
        best = _assign(best, sel, sub_best)
    return best, bracket


# ----------------------------------------------------------------------------------------- refinement kernel
# One exact point of the refinement, a row of 8 floats: speed, pitch, thrust, bus power, motor current, ETE,
# feasible (1/0) and the speed resolution of its thrust solve.
_OMEGA, _PITCH, _THRUST, _POWER, _CURRENT, _ETE, _FEASIBLE, _STEP = range(8)


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _exact_point(omega_rpm, pitch_deg, rho, temp_c, motor_temp_c, bus_v, i_lim, rc, mc, buf, out):
    """:func:`pipeline.physics.plant.steady_state` of one point (the rotor by the BEMT kernel itself, on the
    one-element rows of ``buf``: the same loads as ``rotor.rotor_loads``) into ``out``; returns the thrust."""
    buf[0, 0], buf[1, 0] = omega_rpm * (np.pi / 30.0), pitch_deg * (np.pi / 180.0)
    buf[2, 0], buf[3, 0], buf[4, 0] = rho, temp_c + 273.15, 0.0
    rotor._bemt_kernel(buf[0], buf[1], buf[2], buf[3], buf[4], rc[0], rc[1], rc[2], rc[3], rc[4], rc[5], rc[6],
                       rc[7], rc[8], rc[9], rc[10], rc[11], rc[12], rc[13], rc[14], rc[15], rc[16], rc[17], rc[18],
                       rc[19], rc[20], buf[5], buf[6], buf[7], buf[8], buf[9], buf[10], buf[11], buf[12])
    thrust, torque, tip_mach, alpha75_deg = buf[5, 0], buf[6, 0], buf[10, 0], buf[12, 0] * (180.0 / np.pi)
    kt, r20, alpha_cu, k_h, k_e, omega_s, r_on, k_sw, p_fixed, max_duty, mach_max, stall_deg, p_min, p_max = mc
    omega = omega_rpm * (np.pi / 30.0)                     # motor.motor_point, esc.esc_point
    r_w = r20 * (1.0 + alpha_cu * (motor_temp_c - 20.0))
    current = (torque + (k_h * np.tanh(omega / omega_s) + k_e * omega)) / kt
    voltage = kt * omega + current * r_w
    i_pos = max(current, 0.0)
    p_in = voltage * current + (i_pos * i_pos * r_on + k_sw * bus_v * i_pos + p_fixed)
    feasible = (voltage <= max_duty * bus_v and current <= i_lim and tip_mach <= mach_max
                and pitch_deg >= p_min and pitch_deg <= p_max and not alpha75_deg > stall_deg)
    out[_OMEGA], out[_PITCH], out[_THRUST], out[_POWER], out[_CURRENT] = omega_rpm, pitch_deg, thrust, p_in, current
    out[_ETE] = (thrust / G0_MPS2 * 1000.0) / max(p_in, 1e-9)
    out[_FEASIBLE] = 1.0 if feasible else 0.0
    return thrust


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _solve_point(treq, pitch_deg, omega0, slope, env, n_iter, rtol, rc, mc, buf, out):
    """:func:`_exact_solve` of one sample (the same Newton/secant steps and stopping rule) into ``out``."""
    rho, temp_c, motor_temp_c, bus_v, i_lim = env
    omega = omega0
    thrust = _exact_point(omega, pitch_deg, rho, temp_c, motor_temp_c, bus_v, i_lim, rc, mc, buf, out)
    g0 = 2.0 + min(max(0.0 if np.isnan(slope) else slope, -1.0), 2.0)
    prev_w, prev_t = omega, thrust
    for it in range(n_iter):
        if abs(thrust / treq - 1.0) <= rtol:
            break
        g = g0
        if it:
            sec = np.log(max(thrust, 1e-9) / max(prev_t, 1e-9)) / np.log(omega / prev_w)
            if np.isfinite(sec) and sec > 1.0 and sec < 4.0:
                g = sec
        new = omega * min(max(treq / max(thrust, 1e-9), 0.25), 4.0) ** (1.0 / g)
        prev_w, prev_t = omega, thrust
        omega = new
        thrust = _exact_point(omega, pitch_deg, rho, temp_c, motor_temp_c, bus_v, i_lim, rc, mc, buf, out)
    out[_STEP] = abs(omega) * abs(thrust / treq - 1.0) / g0


@numba.njit(cache=True, nogil=True)
def _on_thrust(pt, treq, tol):
    return pt[_FEASIBLE] > 0.0 and abs(pt[_THRUST] - treq) <= tol * treq


@numba.njit(cache=True, nogil=True)
def _keep_better(new, best, treq, tol):
    """:func:`_better` and :func:`_merge` of one sample: ``best`` becomes ``new`` where that is better."""
    if _on_thrust(new, treq, tol) and np.isfinite(new[_POWER]) and (
            not _on_thrust(best, treq, tol) or new[_POWER] < best[_POWER]):
        best[:] = new


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _refine_one(treq, env, best_i, omega3, slope3, pitch, step_deg, n_iter, rtol, boundary_iter, tol, rc, mc, buf,
                pts, best):
    """:func:`_refine` of one sample: the exact solves at the best grid pitch and its neighbours (``pts``
    rows 0-2), the parabola vertex (row 3), the bisection of a feasibility boundary (row 4); the best exact
    point into ``best``. Returns the width of the bisected bracket (0: no boundary)."""
    n_p = pitch.shape[0]
    idx = (max(best_i - 1, 0), best_i, min(best_i + 1, n_p - 1))
    for t in (1, 0, 2):
        if t != 1 and idx[t] == idx[1]:     # a neighbour clipped onto the centre: the same solve, its result
            pts[t, :] = pts[1, :]
            continue
        om0 = omega3[t] if np.isfinite(omega3[t]) else omega3[1]
        _solve_point(treq, pitch[idx[t]], om0, slope3[t], env, n_iter, rtol, rc, mc, buf, pts[t])
    best[:] = pts[1]
    _keep_better(pts[0], best, treq, tol)
    _keep_better(pts[2], best, treq, tol)
    p_m = pts[0, _POWER] if pts[0, _FEASIBLE] > 0.0 else np.nan
    p_0 = pts[1, _POWER] if pts[1, _FEASIBLE] > 0.0 else np.nan
    p_p = pts[2, _POWER] if pts[2, _FEASIBLE] > 0.0 else np.nan
    denom = p_m - 2.0 * p_0 + p_p
    shift = 0.5 * (p_m - p_p) / denom
    pts[3, _STEP] = 0.0
    if np.isfinite(shift) and denom > 0 and abs(shift) < 1.0 and idx[0] != idx[1] and idx[2] != idx[1]:
        _solve_point(treq, pitch[idx[1]] + shift * step_deg, best[_OMEGA], slope3[1], env, n_iter, rtol, rc, mc,
                     buf, pts[3])
        _keep_better(pts[3], best, treq, tol)
    bracket = 0.0
    for side in (0, 2):
        if not (pts[1, _FEASIBLE] > 0.0 and not pts[side, _FEASIBLE] > 0.0 and idx[side] != idx[1]):
            continue
        good_p, bad_p, om = pitch[idx[1]], pitch[idx[side]], pts[1, _OMEGA]
        for _ in range(boundary_iter):
            mid = 0.5 * (good_p + bad_p)
            _solve_point(treq, mid, om, slope3[1], env, n_iter, rtol, rc, mc, buf, pts[4])
            if _on_thrust(pts[4], treq, tol):
                good_p, om = mid, pts[4, _OMEGA]
            else:
                bad_p = mid
            _keep_better(pts[4], best, treq, tol)
        bracket = max(bracket, abs(good_p - bad_p))
    return bracket


@numba.njit(cache=True, nogil=True)
def _refine_kernel(treq, rho, temp_c, motor_temp_c, bus_v, i_lim, best_i, omega3, slope3, pitch, step_deg, n_iter,
                   rtol, boundary_iter, tol, rc, mc, best_out, domega_out, bracket_out):
    """:func:`_refine` sample by sample (rows of ``best_out``: the point layout of :func:`_exact_point`)."""
    buf = np.empty((13, 1))
    pts = np.empty((5, 8))
    for k in range(treq.shape[0]):
        env = (rho[k], temp_c[k], motor_temp_c[k], bus_v[k], i_lim[k])
        bracket_out[k] = _refine_one(treq[k], env, best_i[k], omega3[k], slope3[k], pitch, step_deg, n_iter, rtol,
                                     boundary_iter, tol, rc, mc, buf, pts, best_out[k])
        domega_out[k] = max(pts[0, _STEP], pts[1, _STEP], pts[2, _STEP], pts[3, _STEP])


class BestPoint(NamedTuple):
    """The label's exact point (the fields of :class:`pipeline.physics.plant.OperatingPoint` it uses)."""

    omega_rpm: np.ndarray
    pitch_deg: np.ndarray
    thrust_n: np.ndarray
    p_elec_w: np.ndarray
    current_a: np.ndarray
    ete_g_per_w: np.ndarray
    feasible: np.ndarray


def _refine_fast(inp: LabelInputs, grid: GridGuide, params: PlantParams, table: RotorTable, config: LabelConfig):
    """:func:`_refine` in the numba kernel :func:`_refine_kernel` (the same solves, stopping rules and choices,
    sample by sample); returns (BestPoint, ok, speed resolution, bracket)."""
    rp, mp, ep = params.rotor, params.motor, params.esc
    n = len(inp)
    c = lambda x: np.ascontiguousarray(np.broadcast_to(np.asarray(x, dtype=float), (n,)))
    i_lim = np.minimum(min(mp.i_max_a, ep.current_limit_a), c(inp.cap()))
    mc = (float(mp.kt_nm_per_a), float(mp.r20_ohm), float(mp.alpha_cu_per_k), float(mp.k_h_nm), float(mp.k_e_nms),
          float(mp.friction_omega_rad_s), float(ep.r_on_ohm), float(ep.k_switch), float(ep.p_fixed_w),
          float(ep.max_duty), float(rp.tip_mach_max), float(rp.alpha_stall_deg), float(rp.pitch_min_deg),
          float(rp.pitch_max_deg))
    best, domega, bracket = np.empty((n, 8)), np.empty(n), np.empty(n)
    _refine_kernel(c(inp.thrust_req_n), c(inp.density_kgm3), c(inp.temp_c), c(inp.motor_temp_c),
                   c(inp.bus_voltage_v), i_lim, grid.best_i, grid.omega3, grid.slope3,
                   np.ascontiguousarray(table.pitch_deg, dtype=float), float(config.pitch_step_deg),
                   int(config.exact_iter), float(EXACT_THRUST_RTOL), int(config.boundary_iter),
                   float(config.thrust_tol_frac), rotor._kernel_constants(rp), mc, best, domega, bracket)
    point = BestPoint(*(best[:, j] for j in range(_FEASIBLE)), best[:, _FEASIBLE] > 0.0)
    treq, tol = inp.thrust_req_n, config.thrust_tol_frac
    return point, point.feasible & (np.abs(point.thrust_n - treq) <= tol * treq), domega, bracket


def _max_thrust(inp: LabelInputs, params: PlantParams, table: RotorTable, k_idx, k_w, a, config: LabelConfig):
    """The feasible pair of largest thrust (for samples whose T_req no feasible pair delivers)."""
    rp = params.rotor
    n_p, n_m, _ = table.shape
    rows = np.arange(n_p)[None, :]
    n = len(inp)
    # Largest feasible table Mach per pitch (feasibility is monotone in speed at fixed pitch: bisection).
    lo = np.zeros((n, n_p), dtype=np.int64)
    hi = np.full((n, n_p), n_m - 1, dtype=np.int64)

    def feasible_at(j):
        mach = table.mach[j]
        ct, cp, alpha = _table_lookup(table, rows, mach, k_idx, k_w, (table.ct, table.cp, table.alpha_75_deg))
        omega_rad = mach * a[:, None] / rp.radius_m
        torque = cp * inp.density_kgm3[:, None] * rp.disk_area_m2 * rp.radius_m ** 3 * omega_rad ** 2
        _, ok = _electrical_cost(omega_rad * 30.0 / np.pi, torque, mach, alpha, table.pitch_deg[None, :], inp,
                                 params, 1)
        thrust = ct * inp.density_kgm3[:, None] * rp.disk_area_m2 * (mach * a[:, None]) ** 2
        return ok, thrust, omega_rad * 30.0 / np.pi

    ok0, _, _ = feasible_at(lo)
    for _ in range(int(np.ceil(np.log2(n_m))) + 1):
        mid = (lo + hi + 1) // 2
        ok, _, _ = feasible_at(mid)
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid - 1)
    ok, thrust, omega = feasible_at(lo)
    thrust = np.where(ok & ok0, thrust, -np.inf)
    best_i = np.argmax(thrust, axis=1)
    r = np.arange(n)
    pitch = table.pitch_deg[best_i]
    om = omega[r, best_i]
    om = np.where(np.isfinite(thrust[r, best_i]), om, 0.0)
    # Exact plant check: back the speed off until the exact plant calls it feasible.
    op = plant.steady_state(om, pitch, inp.density_kgm3, inp.temp_c, inp.motor_temp_c, inp.bus_voltage_v, params,
                            current_limit_a=inp.cap())
    for _ in range(40):
        bad = ~op.feasible & (om > 0)
        if not bad.any():
            break
        om = np.where(bad, om * 0.995, om)
        op = plant.steady_state(om, pitch, inp.density_kgm3, inp.temp_c, inp.motor_temp_c, inp.bus_voltage_v,
                                params, current_limit_a=inp.cap())
    return op


def label_arrays(inp: LabelInputs, params: PlantParams, config: LabelConfig, table: RotorTable | None = None):
    """Label a batch of samples; returns (dict of label arrays, stats dict).

    The ETE optimum is searched under I ≤ min(I_rating, I_thermal) with I_thermal the sample's own thermal
    limit (``current_limit_a``): first under the rating alone; the samples whose optimum draws more than their
    thermal limit are searched again with the limit as a per-sample cap. Where a capped optimum exists it is the
    label (``label_reason`` "thermal_bound"); where no feasible pair delivers T_req under the thermal limit the
    rating-limited optimum stays the label and the sample is flagged "thermal_conflict" (the thrust the sample
    needs exceeds what the thermal limit allows: the controller reports such a conflict in flight)."""
    table = table or rotor_table(params, config)
    n = len(inp)
    if n and inp.current_cap_a is None:
        thermal = _thermal_labels(inp, params, config)
        i_lim0 = thermal[0]
        out, stats = _label_arrays_capped(inp, params, config, table, thermal)      # the rating only
        over = np.asarray(out["label_feasible"], bool) & (out["current_opt_a"] > i_lim0)
        stats["thermal_bound"] = 0
        stats["thermal_conflict"] = 0
        if over.any():
            sel = np.flatnonzero(over)
            sub = inp.take(sel)
            sub = LabelInputs(*(getattr(sub, f) for f in list(sub.__dataclass_fields__)[:-1]),
                              current_cap_a=np.asarray(i_lim0[sel], float))
            capped, _ = _label_arrays_capped(sub, params, config, table, tuple(x[sel] for x in thermal))
            ok = np.asarray(capped["label_feasible"], bool)
            for k in ("omega_opt_rpm", "pitch_opt_deg", "ete_opt_g_per_w", "thrust_opt_n", "p_elec_opt_w",
                      "current_opt_a"):
                col = np.asarray(out[k], float).copy()
                col[sel[ok]] = np.asarray(capped[k], float)[ok]
                out[k] = col
            reason = np.asarray(out["label_reason"], object).copy()
            reason[sel[ok]] = "thermal_bound"
            reason[sel[~ok]] = "thermal_conflict"
            out["label_reason"] = reason
            stats["thermal_bound"] = int(ok.sum())
            stats["thermal_conflict"] = int((~ok).sum())
        return out, stats
    return _label_arrays_capped(inp, params, config, table)


def _thermal_labels(inp: LabelInputs, params: PlantParams, config: LabelConfig):
    """(I_limit, its state, I_safe) of every sample (:mod:`pipeline.thermal_limit`)."""
    i_lim, state = current_limit(inp.omega_rpm, inp.motor_temp_c, inp.temp_c, inp.density_kgm3,
                                 inp.thrust_req_n, params, config.thermal)
    i_safe, _ = current_limit(inp.omega_rpm, inp.motor_temp_c, inp.temp_c, inp.density_kgm3,
                              inp.thrust_req_n, params, config.thermal, margin_c=0.0)
    return i_lim, state, i_safe


def _label_arrays_capped(inp: LabelInputs, params: PlantParams, config: LabelConfig, table: RotorTable,
                         thermal=None):
    """The search under the rating and ``inp.current_cap_a`` (None: the rating only); ``thermal``: the
    samples' (I_limit, state, I_safe) when already computed."""
    n = len(inp)
    if n == 0:
        return {c: np.array([]) for c in LABEL_COLUMNS + EXTRA_COLUMNS}, {"domega_rpm": 0.0, "bracket_deg": 0.0}
    grid = _run_grid_kernel(inp, params, table, config)
    best, best_ok, domega, bracket = _refine_fast(inp, grid, params, table, config)
    reason = np.where(best_ok, "ok", "thrust_unreachable").astype(object)
    # Samples the grid or the refinement could not serve: the max-thrust feasible pair, flagged.
    bad = ~best_ok
    if bad.any():
        sel = np.flatnonzero(bad)
        op_max = _max_thrust(inp.take(sel), params, table, grid.k_idx[sel], grid.k_w[sel], grid.a[sel], config)
        # A sample whose max thrust exceeds T_req but the search missed would be a bug: say so.
        missed = op_max.feasible & (op_max.thrust_n >= inp.thrust_req_n[sel] * (1 + config.thrust_tol_frac))
        reason[sel[missed]] = "search_missed"
        best = _assign(best, sel, BestPoint(*(getattr(op_max, f) for f in BestPoint._fields)))
    i_lim, state, i_safe = thermal if thermal is not None else _thermal_labels(inp, params, config)
    out = {
        "thrust_req_n": inp.thrust_req_n,
        "omega_opt_rpm": best.omega_rpm.astype(float),
        "pitch_opt_deg": best.pitch_deg.astype(float),
        "current_limit_a": i_lim,
        "current_safe_a": i_safe,
        "label_feasible": best_ok,
        "ete_opt_g_per_w": best.ete_g_per_w.astype(float),
        "thrust_opt_n": best.thrust_n.astype(float),
        "p_elec_opt_w": best.p_elec_w.astype(float),
        "current_opt_a": best.current_a.astype(float),
        "label_reason": reason,
        "current_limit_state": state,
        "density_kgm3": inp.density_kgm3,
    }
    ok_dom = domega[best_ok]
    stats = {"domega_rpm": float(ok_dom.max()) if ok_dom.size else 0.0,
             "bracket_deg": float(bracket[best_ok].max()) if best_ok.any() else 0.0,
             "grid_unreachable": int((~grid.any_ok).sum())}
    return out, stats


# ----------------------------------------------------------------------------------------- audit
def continuous_best_power(k: int, inp: LabelInputs, params: PlantParams, n_starts: int = 6,
                          current_cap_a: float = np.inf) -> float:
    """Least bus power delivering exactly T_req for sample ``k``, by a continuous optimizer independent of the
    grid search: bounded Brent in delta from ``n_starts`` sub-intervals of the pitch range, omega solved by
    ``brentq`` to machine precision at each delta; an infeasible point costs +1e9 (so >= 1e9 means none)."""
    treq, rho, tc = float(inp.thrust_req_n[k]), float(inp.density_kgm3[k]), float(inp.temp_c[k])

    def cost(d):
        f = lambda w: float(rotor.rotor_loads(w, d, rho, tc, params.rotor).thrust_n) - treq
        if f(12000.0) < 0:
            return 2e9
        w = optimize.brentq(f, 100.0, 12000.0, xtol=1e-10, rtol=1e-13)
        op = plant.steady_state(w, d, rho, tc, inp.motor_temp_c[k], inp.bus_voltage_v[k], params,
                                current_limit_a=current_cap_a)
        return float(op.p_elec_w) + (0.0 if bool(op.feasible) else 1e9)

    edges = np.linspace(params.rotor.pitch_min_deg, params.rotor.pitch_max_deg, n_starts + 1)
    return min(optimize.minimize_scalar(cost, bounds=(a, b), method="bounded", options={"xatol": 1e-5}).fun
               for a, b in zip(edges[:-1], edges[1:]))


def optimality_gaps(inp: LabelInputs, out: dict, params: PlantParams, idx) -> dict:
    """ETE gap (%) of the continuous optimizer over the label at samples ``idx`` (positive: label beaten);
    and whether the optimizer agrees with every infeasible flag."""
    gaps, disagree, errors = [], 0, {}
    reasons = out.get("label_reason")
    for k in idx:
        # a label the thermal limit bound is audited under the same cap
        cap = float(out["current_limit_a"][k]) if reasons is not None and reasons[k] == "thermal_bound" else np.inf
        try:
            best = continuous_best_power(int(k), inp, params, current_cap_a=cap)
        except (ValueError, ArithmeticError) as exc:   # e.g. brentq: f(a) and f(b) must have different signs
            reason = f"{type(exc).__name__}: {str(exc)[:80]}"
            errors[reason] = errors.get(reason, 0) + 1
            continue
        if not out["label_feasible"][k]:
            disagree += int(best < 1e9)
            continue
        ete = inp.thrust_req_n[k] / G0_MPS2 * 1000.0 / best
        gaps.append((ete / out["ete_opt_g_per_w"][k] - 1.0) * 100.0)
    return {"checked": len(idx) - sum(errors.values()), "gaps_pct": gaps, "max_pct": max(gaps) if gaps else None,
            "infeasible_disagreements": disagree, "audit_errors": errors}


# ----------------------------------------------------------------------------------------- parallel
_WORKER: dict[str, Any] = {}


def _work(batch: LabelInputs):
    return label_arrays(batch, _WORKER["params"], _WORKER["config"], _WORKER["table"])


def label_all(inp: LabelInputs, params: PlantParams, config: LabelConfig, progress: bool = True,
              table: RotorTable | None = None):
    """Label all samples in chunks, in ``config.workers`` processes when there is more than one chunk
    (``table``: the rotor table, e.g. loaded from the label_table@ stage; None builds it)."""
    table = table or rotor_table(params, config)
    n = len(inp)
    bounds = [(s, min(s + config.chunk, n)) for s in range(0, n, max(config.chunk, 1))]
    batches = [inp.take(slice(s, e)) for s, e in bounds]
    if config.workers > 1 and len(batches) > 1:
        _WORKER.update(params=params, config=config, table=table)
        with mp.get_context("fork").Pool(min(config.workers, len(batches)), initializer=procutil.die_with_parent,
                                         initargs=procutil.pool_initargs()) as pool:
            results = list(_progress(pool.imap(_work, batches), "labels chunk", total=len(batches),
                                     every=max(1, len(batches) // 10), enabled=progress))
        _WORKER.clear()
    else:
        results = [label_arrays(b, params, config, table) for b in
                   _progress(batches, "labels chunk", every=max(1, len(batches) // 10), enabled=progress)]
    if not results:
        return label_arrays(inp, params, config, table)
    out = {k: np.concatenate([r[0][k] for r in results]) for k in results[0][0]}
    stats = {"domega_rpm": max(r[1]["domega_rpm"] for r in results),
             "bracket_deg": max(r[1]["bracket_deg"] for r in results),
             "grid_unreachable": sum(r[1]["grid_unreachable"] for r in results)}
    return out, stats


# ----------------------------------------------------------------------------------------- frames
def _require(df: pd.DataFrame, cols, where: str):
    missing = [c for c in cols if c not in df.columns]
    if missing:
        raise LabelError(f"{where}: column(s) {missing} missing (have {sorted(df.columns)})")


def thrust_required(df: pd.DataFrame, kind: str, mass_kg: float | None, params: PlantParams, where: str):
    """T_req per rotor (N): chamber, the load cell; flight, from mass, EKF vertical acceleration and drag."""
    if kind == "chamber":
        _require(df, ["thrust_n"], where)
        return df["thrust_n"].to_numpy(float)
    _require(df, ["az_mps2", "pressure_pa", "amb_temp_c", "rh_pct"], where)
    if mass_kg is None or not np.isfinite(mass_kg) or mass_kg <= 0:
        raise LabelError(f"{where}: flight labels need the manifest's vehicle.mass_kg (got {mass_kg!r})")
    rho = atmosphere.air_density(df["pressure_pa"].to_numpy(float), df["amb_temp_c"].to_numpy(float),
                                 df["rh_pct"].fillna(0.0).to_numpy(float))
    vz = df["vz_mps"].to_numpy(float) if "vz_mps" in df.columns else np.zeros(len(df))
    drag = vehicle.vertical_drag_n(vz, 0.0, rho, params.vehicle)
    accel = df["az_mps2"].to_numpy(float) + drag / mass_kg
    return vehicle.thrust_required_per_rotor_n(mass_kg, accel, 0.0, params.vehicle)


def thin_ticks(df: pd.DataFrame, every: int, ledger: Ledger) -> pd.DataFrame:
    """Keep every ``every``-th tick of each session (counted in the ledger as ``thinned``).

    A chamber holds each static point for seconds, so its neighbouring 20 Hz ticks are near-duplicates: labelling
    one in ten keeps every operating point and transient at 2 Hz for a tenth of the cost (``labels.thin_chamber``).
    Flights are not thinned by default.
    """
    if every <= 1 or df.empty:
        ledger.remove("thinned", 0)
        return df
    position = df.groupby("session", sort=False).cumcount().to_numpy() if "session" in df.columns \
        else np.arange(len(df))
    keep = position % every == 0
    if "session" in df.columns and "t_ns" in df.columns:
        # A sparse session (a 0.5 Hz step export: each tick is its own operating point) is not thinned.
        period = NS_PER_S / 20.0
        for _s, idx in df.groupby("session", sort=False).indices.items():
            t = df["t_ns"].to_numpy()[idx]
            if len(t) > 1 and float(np.median(np.diff(np.sort(t)))) > SPARSE_PERIODS * period:
                keep[idx] = True
    ledger.remove("thinned", int((~keep).sum()))
    return df.loc[keep].reset_index(drop=True)


def label_frame(df: pd.DataFrame, params: PlantParams, config: LabelConfig, kind: str,
                mass_kg: float | None = None, ledger: Ledger | None = None, where: str = "frame",
                progress: bool = False, table: RotorTable | None = None):
    """Fused (or aligned) frame in, labeled frame out (rows with unusable inputs removed and counted);
    ``table``: the rotor table (None: built here, once per process).

    Returns (labeled frame, stats).
    """
    ledger = ledger or Ledger(where, "label")
    ledger.start(len(df))
    df = thin_ticks(df, config.thin_chamber if kind == "chamber" else config.thin_flight, ledger)
    _require(df, ["pressure_pa", "amb_temp_c", "rh_pct", "motor_temp_c", "omega_rpm"], where)
    bus = "battery_voltage_v" if kind == "flight" and "battery_voltage_v" in df.columns else "voltage_v"
    _require(df, [bus], where)
    df = df.reset_index(drop=True)
    treq = thrust_required(df, kind, mass_kg, params, where)
    needed = {"pressure_pa": df["pressure_pa"], "amb_temp_c": df["amb_temp_c"], "rh_pct": df["rh_pct"],
              "motor_temp_c": df["motor_temp_c"], "omega_rpm": df["omega_rpm"], bus: df[bus],
              "thrust_req": pd.Series(treq)}
    keep = np.ones(len(df), dtype=bool)
    for name, col in needed.items():
        bad = keep & ~np.isfinite(col.to_numpy(float))
        ledger.remove(f"missing_{name}", int(bad.sum()))
        keep &= ~bad
    bad = keep & ~(treq > 0)
    ledger.remove("nonpositive_thrust_req", int(bad.sum()))
    keep &= ~bad
    bad = keep & ~(df["pressure_pa"].to_numpy(float) > 0) | keep & ~(df[bus].to_numpy(float) > 0)
    ledger.remove("nonpositive_pressure_or_voltage", int(bad.sum()))
    keep &= ~bad
    sub = df.loc[keep].reset_index(drop=True)
    rho = atmosphere.air_density(sub["pressure_pa"].to_numpy(float), sub["amb_temp_c"].to_numpy(float),
                                 sub["rh_pct"].to_numpy(float))
    inp = LabelInputs(treq[keep], np.asarray(rho, dtype=float), sub["amb_temp_c"].to_numpy(float),
                      sub["motor_temp_c"].to_numpy(float), sub[bus].to_numpy(float),
                      sub["omega_rpm"].to_numpy(float))
    t0 = time.perf_counter()
    table = table or rotor_table(params, config)   # built once per process (cached); timed apart from the search
    t1 = time.perf_counter()
    labels, stats = label_all(inp, params, config, progress=progress, table=table)
    stats["table_seconds"] = t1 - t0
    stats["label_seconds"] = time.perf_counter() - t1
    for k, v in labels.items():
        sub[k] = v
    sub["label_feasible"] = sub["label_feasible"].astype(bool)
    for k in ("label_reason", "current_limit_state"):
        sub[k] = sub[k].astype(str)
    ledger.finish(len(sub))
    stats["bus_voltage_column"] = bus
    if config.audit_samples and len(sub):
        pick = np.sort(np.random.default_rng(0).choice(len(sub), min(config.audit_samples, len(sub)), replace=False))
        stats["audit"] = optimality_gaps(inp, labels, params, pick)
        stats["audit"].pop("gaps_pct")
    return sub, stats


def label_metrics(labeled: pd.DataFrame, stats: dict, config: LabelConfig, seconds: float, kind: str) -> dict:
    n = len(labeled)
    audit = stats.get("audit") or {}
    return {
        "optimality_gap_max_pct": audit.get("max_pct"),
        "optimality_checked": audit.get("checked", 0),
        "optimality_infeasible_disagreements": audit.get("infeasible_disagreements", 0),
        "samples": n,
        "infeasible": int((~labeled["label_feasible"]).sum()) if n else 0,
        "search_missed": int((labeled["label_reason"] == "search_missed").sum()) if n else 0,
        # labels whose optimum the thermal limit bound (searched under I <= min(I_rating, I_thermal)), and
        # those where no pair delivers T_req under the thermal limit (the rating-limited optimum kept, flagged)
        "thermal_bound": int((labeled["label_reason"] == "thermal_bound").sum()) if n else 0,
        "thermal_conflict": int((labeled["label_reason"] == "thermal_conflict").sum()) if n else 0,
        "grid_ddelta_deg": config.pitch_step_deg,
        "grid_domega_rpm": stats.get("domega_rpm", 0.0),
        "boundary_bracket_deg": stats.get("bracket_deg", 0.0),
        "table_mach_step": config.mach_step,
        "thrust_tol_frac": config.thrust_tol_frac,
        # throughput of the search itself (table built once per stage and the audit are timed apart)
        "labels_per_s": n / stats["label_seconds"] if n and stats.get("label_seconds") else 0.0,
        "label_seconds": stats.get("label_seconds", 0.0),
        "table_seconds": stats.get("table_seconds", 0.0),
        "table_source": stats.get("table_source"),     # "file" (label_table@<vehicle>) or why it was built here
        "seconds": seconds,
        "current_limit_states": ({s: int(c) for s, c in labeled["current_limit_state"].value_counts().items()}
                                 if n else {}),
        "kind": kind,
        "tilt_assumption": "tilt = 0 (no attitude stream)" if kind == "flight" else "n/a (load cell)",
    }


# ----------------------------------------------------------------------------------------- stage
def labeled_dir(paths: Paths, campaign: str) -> Path:
    """data/labeled/<id>/: one DVC output per campaign, outside data/processed so that the dataset stage
    (data/dataset/) can depend on the whole folder without overlapping another stage's output."""
    return paths.root / "data" / "labeled" / campaign


def _manifest_vehicle(campaign: str, paths: Paths, entry: dict) -> tuple[Path, dict]:
    """(path of the campaign's ``campaign.yaml``, its ``vehicle`` section: {} when there is no manifest)."""
    raw = Path(entry.get("raw") or paths.raw(campaign))
    manifest = (raw if raw.is_absolute() else paths.root / raw) / "campaign.yaml"
    if not manifest.is_file():
        return manifest, {}
    return manifest, (yaml.safe_load(manifest.read_text(encoding="utf-8")) or {}).get("vehicle") or {}


def _campaign_mass(campaign: str, paths: Paths, entry: dict) -> float | None:
    mass = _manifest_vehicle(campaign, paths, entry)[1].get("mass_kg")
    return float(mass) if mass is not None else None


def campaign_plant(campaign: str, params: dict, paths: Paths) -> tuple[str, PlantParams, str, bool]:
    """(vehicle name, plant, one sentence for the ledger, calibrated?) of a campaign: its vehicle's
    ``models/vehicles/<name>.json`` (the calibrate@<name> stage), which is the datasheet when no chamber campaign
    names the vehicle. The manifest's ``vehicle.name``, where given, must agree with params.yaml."""
    name = campaign_vehicle(params, campaign)
    entry = (params.get("campaigns") or {}).get(campaign) or {}
    manifest, declared = _manifest_vehicle(campaign, paths, entry)
    declared = declared.get("name")
    if declared is not None and str(declared) != name:
        raise LabelError(f"{manifest}: vehicle.name {declared!r} but params.yaml campaigns.{campaign}.vehicle is "
                         f"{name!r}; make them agree")
    path = calibrated_path(name, paths.root)
    if not path.is_file():
        raise LabelError(f"{path}: missing; run `dvc repro calibrate@{name}` first")
    data = json.loads(path.read_text(encoding="utf-8"))
    fit = data.get("fit") or {}
    calibrated = bool(fit.get("calibrated", True))
    if calibrated:
        note = (f"plant: vehicle {name}, calibrated from chamber campaign(s) {', '.join(fit.get('campaigns', []))} "
                f"({path.relative_to(paths.root) if paths.root in path.parents else path})")
    else:
        note = f"plant: vehicle {name}, NOT CALIBRATED (datasheet values): {fit.get('reason', 'no chamber campaign')}"
    return name, PlantParams.from_dict(data["plant"]), note, calibrated


def _has_values(df: pd.DataFrame, column: str) -> bool:
    return column in df.columns and bool(df[column].notna().any())


# What the label inputs are, where they come from and what a user can do when a campaign lacks them.
LABEL_INPUTS: dict[str, str] = {
    "amb_temp_c": "no ambient temperature: add ambient.temp_c (a constant {value: 21} for a lab at steady conditions)",
    "pressure_pa": "no air pressure: add baro.pressure_pa or ambient.pressure_pa (a constant {value: 101325} for a lab)",
    "rh_pct": "no humidity: add ambient.rh_pct (a constant {value: 40} if unmeasured)",
    "motor_temp_c": "no motor temperature: add motor_temp.temp_c (a constant for a short cold run)",
}


def label_input_gaps(df: pd.DataFrame, kind: str) -> list[str]:
    """One sentence per label input the frame lacks entirely (a column absent or null throughout)."""
    if len(df) == 0:
        return []
    out = [why for col, why in LABEL_INPUTS.items() if not _has_values(df, col)]
    bus = "battery_voltage_v" if kind == "flight" and _has_values(df, "battery_voltage_v") else "voltage_v"
    if not _has_values(df, bus):
        out.append("no bus voltage: add battery.voltage_v (flight) or stand.voltage_v (chamber)")
    return out


def run_stage(campaign: str, root: Path | None = None) -> dict:
    paths = Paths(root)
    params = load_params(paths.root / "params.yaml")
    entry = (params.get("campaigns") or {}).get(campaign)
    if entry is None:
        raise LabelError(f"params.yaml campaigns: no campaign {campaign!r}")
    kind = entry.get("kind", "flight")
    config = LabelConfig.from_params(params.get("labels"))
    out_dir = labeled_dir(paths, campaign)
    ledger = Ledger(campaign, "label")
    src = paths.interim(campaign) / ("fused.parquet" if (paths.interim(campaign) / "fused.parquet").is_file()
                                     else "aligned.parquet")
    vehicle_name, plant_params, plant_note, calibrated = campaign_plant(campaign, params, paths)
    ledger.note(plant_note)
    skip = None
    mass = None
    if not src.is_file():
        skip = f"{src.relative_to(paths.root) if paths.root in src.parents else src} does not exist (no fused frame)"
        df = pd.DataFrame()
    else:
        df = pd.read_parquet(src)
        missing = []                     # every reason, so the user can fix them all at once
        if len(df) == 0:                 # the first cause: nothing reached this stage
            missing.append(f"{src.name} has 0 rows (the ingest report and the prepare and fuse ledgers say why)")
        if kind == "flight":
            mass = _campaign_mass(campaign, paths, entry)
            if mass is None:
                missing.append("no vehicle.mass_kg in the manifest: no thrust source for flight labels")
        elif not _has_values(df, "thrust_n"):
            missing.append("no thrust_n (load cell) values")
        esc = [c for c in ("omega_rpm", "current_a") if not _has_values(df, c)]
        if esc:
            missing.append(f"no ESC stream ({'/'.join(esc)} without values)")
        missing += label_input_gaps(df, kind)
        skip = "; ".join(missing) if missing else None
        # issue 14: a campaign whose clock alignment failed is not labeled unless params allow it
        verdict_file = paths.interim(campaign) / "prepare" / "alignment_verdict.json"
        if skip is None and verdict_file.is_file():
            v = json.loads(verdict_file.read_text(encoding="utf-8"))
            if not v.get("labels_allowed", True):
                bad = [s for s, x in (v.get("streams") or {}).items() if x == "failed"]
                skip = (f"clock alignment verdict failed (streams {', '.join(bad)}); "
                        "set align.label_if_failed: true to label it anyway")
    t0 = time.perf_counter()
    if skip:
        ledger.start(len(df))
        ledger.skip(skip)
        ledger.remove("campaign_skipped", len(df))
        ledger.finish(0)
        labeled = pd.DataFrame(columns=LABEL_COLUMNS + EXTRA_COLUMNS)
        stats = {}
    else:
        try:
            t_table = time.perf_counter()
            table, table_source = stage_table(paths, vehicle_name, plant_params, config)
            t_table = time.perf_counter() - t_table
            labeled, stats = label_frame(df, plant_params, config, kind, mass, ledger, where=str(src),
                                         progress=True, table=table)
            stats.update(table_seconds=t_table, table_source=table_source)
        except (LabelError, ValueError, ArithmeticError) as exc:   # an input the checks did not foresee:
            skip = str(exc).replace(str(paths.root) + "/", "")     # skip with the reason, never crash
            if not isinstance(exc, LabelError):
                skip = f"the label search failed on this campaign's inputs ({type(exc).__name__}: {skip})"
            ledger = Ledger(campaign, "label").start(len(df))
            ledger.note(plant_note)
            ledger.skip(skip)
            ledger.remove("campaign_skipped", len(df))
            ledger.finish(0)
            labeled, stats = pd.DataFrame(columns=LABEL_COLUMNS + EXTRA_COLUMNS), {}
    seconds = time.perf_counter() - t0
    labeled = labeled.copy()
    labeled["vehicle"] = pd.Series([vehicle_name] * len(labeled), index=labeled.index, dtype=object)
    metrics = label_metrics(labeled, stats, config, seconds, kind)
    metrics.update(campaign=campaign, skipped=skip, vehicle=vehicle_name, plant_calibrated=calibrated,
                   plant=plant_note, source=str(src.relative_to(paths.root)) if src.is_absolute()
                   and paths.root in src.parents else str(src))
    atomicio.write_parquet(out_dir / "labeled.parquet", labeled)
    atomicio.write_json(out_dir / "label_metrics.json", metrics)
    ledger.write(out_dir / "ledger")     # inside this stage's own output (DVC: no writes into others' outs)
    return metrics


def run_table_stage(vehicle_name: str, root: Path | None = None) -> dict:
    """label_table@<vehicle>: the rotor table of the vehicle's calibrated rotor, built once for all of its
    campaigns' label stages (it depends on the rotor and :data:`TABLE_FIELDS` only, not on a campaign's data)."""
    paths = Paths(root)
    params = load_params(paths.root / "params.yaml")
    config = LabelConfig.from_params(params.get("labels"))
    path = calibrated_path(vehicle_name, paths.root)
    if not path.is_file():
        raise LabelError(f"{path}: missing; run `dvc repro calibrate@{vehicle_name}` first")
    rotor_params = PlantParams.from_dict(json.loads(path.read_text(encoding="utf-8"))["plant"]).rotor
    t0 = time.perf_counter()
    table = build_rotor_table(rotor_params, config, threads=max(1, int(config.workers)))
    seconds = time.perf_counter() - t0
    out = save_rotor_table(label_table_path(paths, vehicle_name), table, table_key(rotor_params, config))
    return {"vehicle": vehicle_name, "shape": list(table.shape), "table_seconds": seconds,
            "path": str(out.relative_to(paths.root))}

