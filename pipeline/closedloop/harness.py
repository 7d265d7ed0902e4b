"""The closed-loop harness: plant at 100 Hz, sensors at their own rates, EKF and controller at 20 Hz.

Loop (per 50 ms tick, zero-order hold of the command between ticks)::

    sensor samples that have *arrived* by t (log_time ≤ t)  →  readings (true value + sensor error)
    → EKF step(H_baro(P), H_gps, HDOP)  →  Observation  →  T_dem  →  controller  →  (ω_sp, δ, I_lim)
    → SpeedLoop → duty  →  plant.step × (50 ms / dt_plant) on the TRUE plant

Sensors. Sample instants, publish/log stamps and transport latency come from ``pipeline.sim.clocks``
(``ClockSpec().draw``), sensor errors from ``pipeline.sim.sensors`` (``measure_baro``, ``measure_gps``,
``measure_esc``, ``measure_ambient``, ``measure_pt1000``), drawn once per run for all its sample instants
with the scenario's nominal true values and applied to the true signal at each sample instant (additive for
pressure, altitude, temperatures and humidity; relative for ESC speed and current). Online alignment: there
is no online clock-fit API, so the loop does what a flight computer does online — it uses each stream's
newest sample by *arrival* time (latency is thereby included, the sensor's own clock stamp is not needed).
The PT1000 sees the housing surface: a first-order lag (``housing_tau_s``) of T_env + f·(T_winding − T_env).

Gusts: a vertical Gauss–Markov air velocity (σ ``gust_sigma_mps``, τ ``gust_tau_s``) per seed.

Modes: ``hover`` (altitude hold at the start altitude; T_req = m g), ``rig`` (the vehicle clamped to the
load cell, paper Fig. 5d: v_z = 0 after every step; T_dem is the demand profile). The thermal scenarios
use quasi-static *leaps*: after ``settle_s`` of full-rate loop, the command is held for ``leap_s`` while
only the slow states advance exactly (``thermal.temperature_after`` with the losses of steady flight at the
held collective and the burst's mean climb — thrust = weight + drag — ``quasistatic.held_losses``; the
burst's mean losses where that point is infeasible; never the last 10 ms step's transient),
then ``burst_s`` of full-rate closed loop re-equilibrates — the fast loop is at equilibrium during a leap,
so this costs little accuracy and ~30x less time (documented in the report).

One harness: :func:`run_batch` runs several (controller, seed) pairs of one scenario together, each with its own
RNG stream and its own sensors/EKF/loops, while their plants advance together, one batched step per 10 ms
(vehicles on a leading axis); :func:`run` is a batch of one. A member's result does not depend on the batch it
is in (tests/test_control_haarn.py). After a leap the fusion's GPS age is reset (no fusion_degraded trip). The
loop's per-member state lives in member arrays (:class:`_Batch`): the sensor streams (:class:`_SensorBank`), the
truth look-ups, the air, the altitude holds and speed loops are computed elementwise over the members with the
operations of the per-member loop in the same order (the same bits: tests/test_closed_loop_batch.py); controllers
with one ``batch_key`` (PID, lookup) act in one ``actuation_batch`` call; the others (autopilot, HAARN, oracle) get
an Observation each; the HAARN members of batch-invariant models (the INT8 reference, the FP32 network as flown:
``control.haarn.RowwiseFp32``) then tick together (``_Batch._haarn_tick``: the guard's support distances in one query,
one model call per model, the rotor speed maps and current needs vectorised; tests/test_closed_loop_haarn_batch.py). The members' EKFs advance in one compiled call per tick (``fusion.AltitudeEKFBatch``, each
filter bit-identical to its own ``AltitudeEKF``). The plant steps of a tick run in one compiled call
(``_step_kernel.tick_kernel``: the steps, the truth record, the housing lag and the sums; the first fused tick of a
process is also run step by step and compared bit for bit, else the step-by-step path is used), and the sensor
reading (every stream's newest arrived sample, the truth at its instant, its error) in another (``_read_sensors``).
The step evaluates the rotor (BEMT) and the motor/ESC/thermal work once per vehicle whose rotors have identical
inputs — every vehicle here, since each gets one command for its six rotors — bit-identical to six evaluations
(tested, and per rotor as soon as one rotor differs: a motor fault, a different temperature).
Cost (2-core machine, closed-loop bench: 30 PID vehicles x 20 s): the step kernel ~7.5-8 µs per vehicle-step, of
which one rotor's BEMT is ~6.6 µs (12 stations x 6 fixed-point iterations, each with exp, arccos and two pow),
~0.45 CPU s of the batch's ~0.7; the rest is member setup (~85 ms: clocks and sensor errors drawn per seed in
``pipeline.sim``), the DataFrames (~30 ms) and ~0.15 s of Python per tick (~10 compiled calls and their glue: the air
``air_batch.isa_air``, the sensor reading ``_read_sensors``, ``air_batch.pressure_altitude``, the EKF
``_estimate_kernel``, the altitude hold and speed loop ``pid._hold_kernel``/``speed_duty_rows``, the PID's thrust
map, the fused tick, the row ``_tick_row``). The kernel alone bounds the batch at ~1,300 simulated s per CPU s.
In an evaluation batch (all 7 controllers), the oracle's exhaustive pitch search and the HAARN controllers'
per-member Python (inputs, guard bookkeeping, the speed map's per-row interpolation) dominate.
"""
from __future__ import annotations

import copy
import dataclasses
import math
import time
import warnings
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np
import pandas as pd

from ..control import Actuation, Observation, SeaLevelThrustMap
from ..control.pid import AltitudeHold, SpeedLoop, speed_duty_rows
from ..prep import fusion as _fusion
from ..prep.fusion import AltitudeEKFBatch, FusionParams
from ..physics import _step_kernel, air_batch, plant, quasistatic
from ..physics.params import G0_MPS2, NOMINAL_BUS_V, PlantParams
from ..sim import clocks, sensors
from ..sim.campaigns import DEFAULT_RATES_HZ, DEFAULT_SITE_LAT_DEG, DEFAULT_SITE_LON_DEG
from ..control.haarn import HaarnController, begin_batch, finish_batch

#: The closed loop's sensors sample at the simulator's default rates (one home: pipeline/sim/campaigns.py;
#: tests/test_one_home.py checks params.yaml's simulation.rates_hz agrees).
RATES_HZ = {k: float(DEFAULT_RATES_HZ[k]) for k in ("baro", "gps", "esc", "ambient", "motor_temp")}


@dataclass
class Fault:
    kind: str                 # gps_outage | baro_spike | nan_sensor | stuck_esc
    start_s: float
    duration_s: float
    magnitude: float = 3000.0  # baro spike in Pa (pressure drops: a false climb of ~300 m at 4000 m)

    def active(self, t: float) -> bool:
        return self.start_s <= t < self.start_s + self.duration_s


@dataclass
class Scenario:
    name: str
    alt_m: float
    temp_c: float
    duration_s: float
    mode: str = "hover"                  # hover | rig
    rh_pct: float = 40.0
    mass_kg: float = 50.0
    step_at_s: float | None = None       # rig: demand steps from hover to step_thrust_n at this time
    step_thrust_n: float | None = None   # per rotor
    tether_voltage_v: float | None = None
    dt_plant_s: float = 0.01
    dt_ctrl_s: float = 0.05
    gust_sigma_mps: float = 0.3
    gust_tau_s: float = 3.0
    leap: dict | None = None             # {"settle_s", "leap_s", "burst_s"}
    threshold_c: float | None = None     # thermal protection (PT1000 reading)
    stop_on_protection: bool = False
    faults: list[Fault] = field(default_factory=list)
    table: str | None = None             # the evaluation table it belongs to (metadata only)
    # log every plant step of the ticks ending at or after this time (RunResult.substeps; None: not logged):
    # the per-step static bound (pipeline.closedloop.bound) needs the exact conditions of each step
    substeps_from_s: float | None = None


@dataclass
class RunResult:
    scenario: str
    controller: str
    seed: int
    ticks: pd.DataFrame
    protection_s: float | None
    fallback_events: dict[str, int]
    fallback_ticks: dict[str, int]
    inference_ms: list[float]
    ff_thrust_deficit_pct: float
    crashed: bool
    error: str | None = None
    conflicts: dict[str, int] = field(default_factory=dict)   # thermal-limit / thrust-need conflicts (haarn)
    # per plant step of the logged ticks (Scenario.substeps_from_s): ``tick`` (row of ``ticks``), per rotor
    # (steps, n): omega_rpm, pitch_deg, motor_temp_c at the step's start and thrust_n (the step's outputs are
    # evaluated there); per step: p_elec_w (bus, total), bus_voltage_v, climb_air_mps, density_kgm3, air_temp_c
    substeps: dict | None = None
    bound: dict | None = None            # the run's bound diagnostics (pipeline.closedloop.bound.bound_ticks)


def _windows(sc: Scenario) -> list[tuple[float, float]]:
    """Intervals of full-rate simulation (everything for non-thermal scenarios).

    Leap scenarios: the settle window, then bursts of ``burst_s`` after leaps of ``leap_s``; the last leap is
    shortened so that its burst ends at ``duration_s`` (a run flies its whole duration; before 2026-12-24 the
    remainder shorter than a leap was dropped: Table 3's "30 min" ended at 1779 s, the sweep's 600 s at 515 s).
    Where the remainder is shorter than one burst, the last window runs on to the duration instead."""
    if not sc.leap:
        return [(0.0, sc.duration_s)]
    settle, leap, burst = float(sc.leap["settle_s"]), float(sc.leap["leap_s"]), float(sc.leap["burst_s"])
    out, t = [(0.0, min(settle, sc.duration_s))], settle
    while t < sc.duration_s - 1e-9:
        a = t + leap
        if a + burst > sc.duration_s:
            a = sc.duration_s - burst
            if a <= t + 1e-9:
                out[-1] = (out[-1][0], sc.duration_s)
                break
        out.append((a, a + burst))
        t = a + burst
    return out


class OnlineSensors:
    """Per-run sensor samples (instants, arrival times, errors) over the full-rate windows."""

    def __init__(self, sc: Scenario, nominal: dict[str, float], rng: np.random.Generator,
                 specs: dict | None = None, n_rotors: int = 6):
        specs = specs or sensors.sensor_specs(None)
        cspec = clocks.ClockSpec()
        self.streams: dict[str, dict[str, np.ndarray]] = {}
        for name, rate in RATES_HZ.items():
            clock = cspec.draw(rng)
            inst = [clocks.sample_instants(int(a * 1e9), int(b * 1e9), rate, clock, rng) for a, b in _windows(sc)]
            t_true = np.concatenate([s.t_true_ns for s in inst]) / 1e9
            t_log = np.concatenate([s.log_time_ns for s in inst]) / 1e9
            self.streams[name] = {"t": t_true, "log": np.maximum.accumulate(t_log) if len(t_log) else t_log}
        s = self.streams
        tb = s["baro"]["t"]
        b = sensors.measure_baro(tb, np.full(len(tb), nominal["pressure_pa"]), np.full(len(tb), nominal["temp_c"]),
                                 specs["baro"], rng)
        s["baro"]["dp"] = b["pressure"] - nominal["pressure_pa"]
        s["baro"]["dtemp"] = b["temperature"] - nominal["temp_c"]
        tg = s["gps"]["t"]
        g = sensors.measure_gps(tg, np.full(len(tg), nominal["alt_m"]), np.zeros(len(tg)), np.zeros(len(tg)),
                                DEFAULT_SITE_LAT_DEG, DEFAULT_SITE_LON_DEG, specs["gps"], rng)
        s["gps"].update(dalt=g["alt"] - nominal["alt_m"], hdop=g["hdop"], fix=g["fix_type"], keep=g["keep"])
        te = s["esc"]["t"]
        n = len(te) * n_rotors
        e = sensors.measure_esc(np.full(n, nominal["omega_rpm"]), np.full(n, nominal["esc_input_current_a"]),
                                np.full(n, nominal["voltage_v"]), specs["esc"], rng)
        s["esc"]["rpm_ratio"] = (e["rpm"] / nominal["omega_rpm"]).reshape(len(te), n_rotors).mean(1)
        s["esc"]["cur_ratio"] = (e["current"] / max(nominal["esc_input_current_a"], 1e-6)
                                 ).reshape(len(te), n_rotors).mean(1)
        s["esc"]["dv"] = (e["voltage"] - nominal["voltage_v"]).reshape(len(te), n_rotors).mean(1)
        ta = s["ambient"]["t"]
        a = sensors.measure_ambient(np.full(len(ta), nominal["temp_c"]), np.full(len(ta), nominal["rh_pct"]),
                                    specs["ambient"], rng)
        s["ambient"]["dtemp"] = a["temperature"] - nominal["temp_c"]
        s["ambient"]["drh"] = a["humidity"] - nominal["rh_pct"]
        tm = s["motor_temp"]["t"]
        m = sensors.measure_pt1000(np.full(len(tm) * n_rotors, nominal["motor_temp_c"]), specs["motor_temp"], rng)
        s["motor_temp"]["dtemp"] = (m["temperature"] - nominal["motor_temp_c"]).reshape(len(tm), n_rotors).max(1)
        self.pt = specs["motor_temp"]
        self.ptr = {k: -1 for k in s}
        self._lists = None

    @property
    def lists(self) -> dict:
        """The samples as Python lists (built on first use: the batched loop reads the arrays, not these)."""
        if self._lists is None:
            self._lists = {name: {k: v.tolist() for k, v in d.items()} for name, d in self.streams.items()}
        return self._lists

    def latest(self, name: str, t: float) -> int:
        """Index of the newest sample of ``name`` that has arrived by ``t`` (-1 if none)."""
        log = self.lists[name]["log"]
        i = self.ptr[name]
        while i + 1 < len(log) and log[i + 1] <= t:
            i += 1
        self.ptr[name] = i
        return i


def _environment(alt_m: float, sc: Scenario, gust: float) -> plant.Environment:
    return quasistatic.isa_environment(alt_m, sc.temp_c, sc.rh_pct, gust)


def run(sc: Scenario, controller, true_params: PlantParams, seed: int, fusion_params: dict | None = None,
        sensor_overrides: dict | None = None, model_params: PlantParams | None = None) -> RunResult:
    """Run one controller through one scenario with one seed (sensor noise, clocks and gusts): a batch of one
    member of :func:`run_batch` — one loop for both (a member's result does not depend on its batch; tested)."""
    return run_batch(sc, [(controller, seed)], true_params, fusion_params, sensor_overrides, model_params)[0]


# Tick columns. Per-tick means over the plant steps: thrust_n, p_elec_w, climb_air_mps (v_z − gust, the rotor's
# axial inflow speed), bus_voltage_v, pitch_deg; at the tick's end: the speeds, currents and temperatures.
# motor_phase_current_a is the motor (DC-equivalent) winding current, esc_input_current_a the ESC's bus-side input
# current (what ESC telemetry reports): two quantities, two names.
_COLUMNS = ["t_s", "thrust_req_n", "thrust_dem_n", "thrust_n", "p_elec_w", "omega_rpm", "motor_phase_current_a",
            "esc_input_current_a", "pitch_deg", "motor_temp_c", "motor_temp_mean_c", "surface_c", "surface_meas_c",
            "alt_m", "alt_est_m", "omega_sp_rpm", "pitch_cmd_deg", "current_limit_a", "duty", "density_kgm3",
            "air_temp_c", "climb_air_mps", "bus_voltage_v", "haarn_active", "leap"]


def esc_input_current_a(out) -> np.ndarray:
    """Per-motor ESC input (bus-side) current of a step's outputs: (V_motor·I_motor + P_ESC,loss)/V_bus, as the
    simulator's ESC telemetry writes it (``pipeline.sim.flight``)."""
    num = np.asarray(out.motor_voltage_v) * np.asarray(out.motor_current_a) + np.asarray(out.esc_loss_w)
    v = np.asarray(out.bus_voltage_v, float)
    if num.ndim > v.ndim:
        v = v[..., None]
    return num / np.maximum(v, 1e-9)


def _leap_row(state, out, t_req_total, surface, surf_meas, act, duty, env, t_air):
    """The row of a leap (the held operating point at the leap's end; excluded from every steady metric)."""
    return (state.time_s, t_req_total, np.nan, float(out.total_thrust_n), float(out.p_elec_w),
            float(np.mean(state.omega_rpm)), float(np.mean(out.motor_current_a)),
            float(np.mean(esc_input_current_a(out))), float(np.mean(state.pitch_deg)),
            float(np.max(state.motor_temp_c)), float(np.mean(state.motor_temp_c)), float(np.max(surface)), surf_meas,
            state.alt_m, np.nan, act.omega_sp_rpm, act.pitch_deg, act.current_limit_a, duty,
            float(env.density_kgm3), float(t_air), float(state.vz_mps - env.gust_mps), float(out.bus_voltage_v),
            False, True)


_leap = quasistatic.leap        # the quasi-static hold of the thermal runs (pipeline.physics.quasistatic)


# Read-only parts of a controller that its probe copy shares instead of copying: the (frozen) plant parameters,
# the training range, the thrust/speed maps and the model. Copying them cost seconds per HAARN member (a torch model,
# and the plant parameters on which the capacity tables are keyed by identity: each copy rebuilt them, ~13 envelope
# grids of 16,000 BEMT points) and changed nothing: they are never written, only read.
_PROBE_SHARED_ATTRS = ("params", "training_range", "map", "speed_map", "model", "clock")


def _probe_actuation(controller, obs0):
    """The controller's open-loop (feed-forward) command for the mission thrust at the neutral trim's
    telemetry, read on a copy (no side effect on the controller's guard or counters)."""
    memo = {}
    for name in _PROBE_SHARED_ATTRS:
        v = getattr(controller, name, None)
        if v is not None:
            memo[id(v)] = v
    return copy.deepcopy(controller, memo).actuation(obs0, 0.05)


# ------------------------------------------------------------------------------------------- batched harness
class _Member:
    """The per-run part of :func:`run_batch`: one (controller, seed) with its own RNG stream, sensors, gusts,
    EKF, altitude hold, speed loop and truth record — the same objects, drawn in the same order, as :func:`run`."""

    def __init__(self, sc: Scenario, controller, seed: int, P: PlantParams, setup: dict, fusion_params,
                 sensor_overrides, model_params):
        n = P.vehicle.n_rotors
        self.controller, self.seed = controller, seed
        self.truth_ctrl = bool(getattr(controller, "uses_truth", False))
        rng = np.random.default_rng(seed)
        env0, t_req_rotor, v_nom = setup["env0"], setup["t_req_rotor"], setup["v_nom"]
        if self.truth_ctrl:
            st0 = plant.PlantState.initial(P, alt_m=sc.alt_m, temp_c=sc.temp_c)
            act0 = controller.actuation_truth(t_req_rotor, env0, st0, v_nom)
        else:
            act0 = _probe_actuation(controller, setup["obs0"])
        # members with the same feed-forward command share its (deterministic) steady state: the same bits
        ff_key = (float(act0.omega_sp_rpm), float(act0.pitch_deg))
        memo = setup.setdefault("ff_memo", {})
        if ff_key not in memo:
            memo[ff_key] = plant.steady_state(act0.omega_sp_rpm, act0.pitch_deg, env0.density_kgm3, env0.temp_c,
                                              sc.temp_c, v_nom, P)
        op_ff = memo[ff_key]
        self.ff_deficit = 100.0 * (t_req_rotor - float(op_ff.thrust_n)) / t_req_rotor
        if "specs" not in setup:          # read-only specs, built once per batch
            setup["specs"] = sensors.sensor_specs(sensor_overrides)
        self.sens = OnlineSensors(sc, setup["nominal"], rng, setup["specs"], n)
        gust_t = np.arange(0.0, sc.duration_s + sc.dt_ctrl_s, sc.dt_ctrl_s)
        self.gust = sensors.gauss_markov(gust_t, sc.gust_sigma_mps, sc.gust_tau_s, rng)
        self.fusion = FusionParams.from_dict(fusion_params)   # its filter: row j of run_batch's EKF batch
        self.hold = AltitudeHold(sc.mass_kg, n, sc.alt_m)
        self.speed = SpeedLoop(P if self.truth_ctrl or model_params is None else model_params)
        controller.reset()
        self.guard_flag = getattr(controller, "guard", None) is not None
        self.protection_s = None
        self.last_gps_t = 0.0
        self.bias_set = False
        self.stuck: dict | None = None
        self.crashed, self.error = False, None
        self.done = False
        self.surf_meas = np.nan
        self.act = self.duty = self.env = None
        self.sub: list[tuple] = []       # (row of the batch step record, tick index) per logged plant step

    def result(self, sc: Scenario, ticks: pd.DataFrame, steps: list | None = None) -> RunResult:
        c = self.controller
        guard = getattr(c, "guard", None)
        sub = None
        if sc.substeps_from_s is not None:
            keys = ("omega_rpm", "pitch_deg", "motor_temp_c", "thrust_n", "p_elec_w", "bus_voltage_v",
                    "climb_air_mps", "density_kgm3")
            sub = {"tick": np.array([k for _, _, k in self.sub], dtype=np.int64)}
            for i, key in enumerate(keys):
                vals = [steps[s][i][r] for s, r, _ in self.sub]
                sub[key] = np.array(vals, float) if vals else np.zeros((0,) if i >= 4 else (0, 1))
            sub["air_temp_c"] = np.full(len(self.sub), float(sc.temp_c))
        return RunResult(sc.name, c.name, self.seed, ticks, self.protection_s,
                         dict(guard.events) if guard else {}, dict(guard.ticks) if guard else {},
                         list(getattr(c, "inference_ms", [])), self.ff_deficit, self.crashed, self.error,
                         dict(getattr(c, "conflicts", {}) or {}), sub)


class _BatchTruth:
    """True signals per plant step, one row per member (written for all members at once), looked up at sensor
    sample instants (step resolution). The last control tick may end up to one tick after the duration (a tick
    that starts before the end runs whole), so the buffer holds ``duration + dt_ctrl`` plus two steps; an index
    beyond it (accumulated rounding of the time) is clamped, never an IndexError."""

    def __init__(self, duration_s: float, dt: float, b: int, dt_ctrl_s: float = 0.05):
        n = int(np.ceil((duration_s + dt_ctrl_s) / dt)) + 3
        self.dt, self.n = dt, n
        # one (7, members, steps) array in _step_kernel's T_* order (the fused tick writes it), the columns views
        self.all = np.full((_step_kernel.N_TRUTH, b, n), np.nan)
        self.cols = {k: self.all[i] for i, k in enumerate(
            ("pressure_pa", "alt_m", "omega_rpm", "esc_input_current_a", "motor_phase_current_a", "voltage_v",
             "surface_c"))}

    def index(self, time_s: float) -> int:
        return min(int(round(time_s / self.dt)), self.n - 1)

    def at(self, key: str, j: int, t: float) -> float:
        i = int(t / self.dt)
        arr = self.cols[key][j]
        i = min(max(i, 0), self.n - 1)
        v = float(arr[i])
        if not math.isfinite(v) and i > 0:      # a sample inside a leap: the last simulated value
            back = np.flatnonzero(np.isfinite(arr[:i]))
            v = float(arr[back[-1]]) if len(back) else float(arr[0])
        return v


    def at_many(self, key: str, rows: np.ndarray, t: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """:meth:`at` for members ``rows`` at times ``t`` (arrays); the fallback of a non-finite value (a sample
        inside a leap) is taken where ``mask`` is True (everywhere without it)."""
        return _truth_at(self.cols[key], np.asarray(rows, dtype=np.int64), np.asarray(t, dtype=float), self.dt,
                         mask if mask is not None else _NO_MASK)


_NO_MASK = np.zeros(0, dtype=bool)


@numba.njit(cache=True, nogil=True)
def _truth_at(col, rows, t, dt, mask):
    """``_BatchTruth.at`` for each (rows[q], t[q]) of the column ``col`` (members, steps), compiled: the step
    int(t/dt) clamped to the record, and where its value is not finite (a sample inside a leap) and ``mask[q]``
    (everywhere for an empty mask), the last finite value before it (``col[row, 0]`` if none)."""
    n = col.shape[1]
    v = np.empty(rows.shape[0])
    for q in range(rows.shape[0]):
        i = min(max(np.int64(t[q] / dt), 0), n - 1)
        x = col[rows[q], i]
        if not np.isfinite(x) and i > 0 and (mask.shape[0] == 0 or mask[q]):
            x = col[rows[q], 0]
            for k in range(i - 1, -1, -1):
                if np.isfinite(col[rows[q], k]):
                    x = col[rows[q], k]
                    break
        v[q] = x
    return v


@numba.njit(cache=True, nogil=True)
def _advance_pointers(log, ptr, rows, t):
    """``_SensorBank.latest`` compiled: each member's pointer moves to its newest sample with ``log <= t`` (the
    arrival times are non-decreasing and padded with +inf); returns the pointers of ``rows``."""
    p = np.empty(rows.shape[0], dtype=np.int64)
    for q in range(rows.shape[0]):
        j = rows[q]
        i = ptr[j]
        while log[j, i + 1] <= t:
            i += 1
        ptr[j] = i
        p[q] = i
    return p


@numba.njit(cache=True, nogil=True, inline="always")
def _latest_one(log, ptr, j, t):
    i = ptr[j]
    while log[j, i + 1] <= t:
        i += 1
    ptr[j] = i
    return i


@numba.njit(cache=True, nogil=True, inline="always")
def _truth_one(truth, key, j, t, dt, fallback):
    """``_BatchTruth.at`` of member j (row ``key`` of the stacked record) at t; the leap fallback if asked."""
    col = truth[key]
    n = col.shape[1]
    i = min(max(np.int64(t / dt), 0), n - 1)
    x = col[j, i]
    if not np.isfinite(x) and i > 0 and fallback:
        x = col[j, 0]
        for k in range(i - 1, -1, -1):
            if np.isfinite(col[j, k]):
                x = col[j, k]
                break
    return x


#: Every member's EKF step and the loop's reading of it, in one compiled call (``fusion._batch_estimate``: each filter
#: exactly as AltitudeEKF.step runs it; the altitude estimate, the barometer's where the filter gives none, and the
#: vertical speed, 0 while the filter is not initialised; returns -1, or the first position whose row is not a
#: filter). It lives in ``prep/fusion.py`` beside the step it inlines: numba's on-disk cache of a function does not
#: notice an edit to another module's function it calls.
_estimate_kernel = _fusion._batch_estimate


_N_SENSED = 11      # rows of _read_sensors' output: p, baro T, gps alt, HDOP, ESC (w, I_in, V, I_phase), T, RH, surface


@numba.njit(cache=True, nogil=True)
def _read_sensors(rows, t, truth, dt, b_log, b_ptr, b_t, b_dp, b_dtemp, g_log, g_ptr, g_t, g_dalt, g_hdop, g_fix,
                  g_keep, gps_used, e_log, e_ptr, e_t, e_rpm, e_cur, e_dv, a_log, a_ptr, a_dtemp, a_drh, m_log, m_ptr,
                  m_t, m_dtemp, air_p, alt, omega, surface, temp_c, rh_pct, i_bus0, v_nom, i_phase0, out):
    """The sensor readings of ``_Batch._sense`` before the faults, member by member in one compiled call: each
    stream's newest arrived sample (``_SensorBank.latest``), the truth at its instant (``_BatchTruth.at``) and
    its error; the GPS fix rule of the per-member loop (a new 3-D fix with a finite HDOP, each fix once). The
    same operations on the same values as the array version it replaces (tests/test_closed_loop_batch.py)."""
    n_rot = omega.shape[1]
    for q in range(rows.shape[0]):
        j = rows[q]
        ib = _latest_one(b_log, b_ptr, j, t)
        ig = _latest_one(g_log, g_ptr, j, t)
        ie = _latest_one(e_log, e_ptr, j, t)
        ia = _latest_one(a_log, a_ptr, j, t)
        im = _latest_one(m_log, m_ptr, j, t)
        if ib >= 0:
            dp = b_dp[j, ib]
            p = _truth_one(truth, 0, j, b_t[j, ib], dt, True) + dp
        else:
            dp = 0.0
            p = air_p[q]
        if not np.isfinite(p):
            p = air_p[q] + dp
        out[0, q] = p
        out[1, q] = temp_c + (b_dtemp[j, ib] if ib >= 0 else 6.0)
        igc = max(ig, 0)
        hd = g_hdop[j, igc]
        out[2, q] = np.nan
        out[3, q] = np.nan
        if ig >= 0 and g_keep[j, igc] and g_fix[j, igc] == 3 and np.isfinite(hd) and ig != gps_used[j]:
            ta = _truth_one(truth, 1, j, g_t[j, igc], dt, True)
            out[2, q] = (ta if np.isfinite(ta) else alt[q]) + g_dalt[j, igc]
            out[3, q] = hd
            gps_used[j] = ig
        iec = max(ie, 0)
        te = e_t[j, iec]
        w_true = _truth_one(truth, 2, j, te, dt, ie >= 0)
        ok = ie >= 0 and np.isfinite(w_true)
        if ok:
            out[4, q] = w_true * e_rpm[j, iec]
            out[5, q] = _truth_one(truth, 3, j, te, dt, True) * e_cur[j, iec]
            out[6, q] = _truth_one(truth, 5, j, te, dt, True) + e_dv[j, iec]
            out[7, q] = _truth_one(truth, 4, j, te, dt, True)
        else:
            w = omega[q, 0]
            for k in range(1, n_rot):
                w += omega[q, k]
            out[4, q] = w / n_rot
            out[5, q] = i_bus0
            out[6, q] = v_nom
            out[7, q] = i_phase0
        out[8, q] = temp_c + (a_dtemp[j, ia] if ia >= 0 else 0.0)
        out[9, q] = rh_pct + (a_drh[j, ia] if ia >= 0 else 0.0)
        s_max = surface[q, 0]
        for k in range(1, n_rot):
            if not (s_max >= surface[q, k] or s_max != s_max):     # np.maximum (NaN propagates)
                s_max = surface[q, k]
        if im >= 0:
            s_true = _truth_one(truth, 6, j, m_t[j, im], dt, True)
            out[10, q] = (s_true if np.isfinite(s_true) else s_max) + m_dtemp[j, im]
        else:
            out[10, q] = s_max


@numba.njit(cache=True, nogil=True)
def _tick_row(time_s, t_req, t_dem, n, k, sums, omega, i_motor, v_motor, esc_loss, v_bus, t_motor, surface, surf_meas,
              alt, alt_est, cmd, rho, temp_c, vals, crash):
    """The tick rows (``_COLUMNS`` without the two flags) of ``_Batch._record``, compiled: the same operations as
    its array version (means added in rotor order as numpy's axis-1 reduction adds them, ``np.maximum``'s
    choice for the maxima, ``esc_input_current_a``), and the crash flag (altitude or a speed not finite)."""
    n_rot = omega.shape[1]
    for r in range(vals.shape[0]):
        w, i_m, t_sum, ok = omega[r, 0], i_motor[r, 0], t_motor[r, 0], np.isfinite(omega[r, 0])
        vb = v_bus[r] if (v_bus[r] >= 1e-9 or v_bus[r] != v_bus[r]) else 1e-9
        e_in = (v_motor[r, 0] * i_motor[r, 0] + esc_loss[r, 0]) / vb
        t_max, s_max = t_motor[r, 0], surface[r, 0]
        for j in range(1, n_rot):
            w += omega[r, j]
            i_m += i_motor[r, j]
            t_sum += t_motor[r, j]
            e_in += (v_motor[r, j] * i_motor[r, j] + esc_loss[r, j]) / vb
            ok = ok and np.isfinite(omega[r, j])
            if not (t_max >= t_motor[r, j] or t_max != t_max):
                t_max = t_motor[r, j]
            if not (s_max >= surface[r, j] or s_max != s_max):
                s_max = surface[r, j]
        row = (time_s, t_req[r] * n, t_dem[r] * n, sums[0, r] / k, sums[1, r] / k, w / n_rot, i_m / n_rot,
               e_in / n_rot, sums[4, r] / k, t_max, t_sum / n_rot, s_max, surf_meas[r], alt[r], alt_est[r], cmd[0, r],
               cmd[1, r], cmd[2, r], cmd[3, r], rho[r], temp_c, sums[2, r] / k, sums[3, r] / k)
        for c in range(len(row)):
            vals[r, c] = row[c]
        crash[r] = not np.isfinite(alt[r]) or not ok


_BATCH_INVARIANT: dict[int, bool] = {}
#: Batched HAARN model calls made by run_batch in this process (tests count them: no silent per-member fallback).
HAARN_MODEL_CALLS = [0]


def batch_invariant(model, training_range) -> bool:
    """True when ``model`` returns bit-identical rows for a batch and for each row alone (checked once per model
    on rows spread over the training range). Only such a model is called once per tick for all vehicles of a
    batch: batching must not change a single result (the FP32 torch model does not qualify — its GEMM rounds
    differently for different batch sizes; the integer INT8 core and ``control.haarn.RowwiseFp32`` do)."""
    key = id(model)
    if key not in _BATCH_INVARIANT:
        rng = np.random.default_rng(0)
        lo, hi = np.asarray(training_range.x_min, float), np.asarray(training_range.x_max, float)
        x = lo + (hi - lo) * rng.random((12, len(lo)))
        try:
            whole = np.asarray(model(x), float)
            ok = all(np.array_equal(np.asarray(model(x[:k]), float), whole[:k]) for k in (2, 5)) and \
                all(np.array_equal(np.asarray(model(x[i:i + 1]), float), whole[i:i + 1]) for i in range(len(x)))
        except Exception:
            ok = False
        _BATCH_INVARIANT[key] = bool(ok)
    return _BATCH_INVARIANT[key]


def _scenario_setup(sc: Scenario, true_params: PlantParams, model_params: PlantParams | None) -> dict:
    """The controller-independent start of a run (the same neutral trim for every controller and seed)."""
    P = true_params
    if sc.tether_voltage_v is not None:
        P = P.replace(battery={"tether_voltage_v": float(sc.tether_voltage_v)})
    P = P.replace(vehicle={"mass_kg": float(sc.mass_kg)})
    n = P.vehicle.n_rotors
    t_req_rotor = sc.mass_kg * G0_MPS2 / n
    env0 = _environment(sc.alt_m, sc, 0.0)
    v_nom = sc.tether_voltage_v or NOMINAL_BUS_V
    trim_params = model_params if model_params is not None else P
    w_trim = float(SeaLevelThrustMap(trim_params).omega_rpm(t_req_rotor))
    pitch_trim = float(trim_params.vehicle.fixed_pitch_deg)
    op_trim = plant.steady_state(w_trim, pitch_trim, env0.density_kgm3, env0.temp_c, sc.temp_c, v_nom, P)
    obs0 = Observation(0.0, sc.alt_m, 0.0, env0.pressure_pa, sc.temp_c + 6.0, sc.temp_c, sc.rh_pct,
                       float(op_trim.omega_rpm), float(op_trim.bus_current_a), v_nom, sc.temp_c, t_req_rotor,
                       motor_phase_current_a=float(op_trim.current_a))
    # ESC telemetry's nominal current: the ESC input current of the trim (relative error model)
    nominal = dict(pressure_pa=env0.pressure_pa, temp_c=sc.temp_c, alt_m=sc.alt_m,
                   omega_rpm=max(float(op_trim.omega_rpm), 100.0),
                   esc_input_current_a=max(float(op_trim.bus_current_a), 1.0),
                   voltage_v=v_nom, rh_pct=sc.rh_pct, motor_temp_c=sc.temp_c)
    return dict(P=P, n=n, t_req_rotor=t_req_rotor, env0=env0, v_nom=v_nom, w_trim=w_trim, pitch_trim=pitch_trim,
                op0=op_trim, obs0=obs0, nominal=nominal)


class _SensorBank:
    """Every member's sensor streams (``OnlineSensors.streams``) as (members, samples + 1) arrays, the arrival
    times padded with +inf, and one read pointer per member and stream: the newest arrived sample of every
    member in a few array operations per tick (``OnlineSensors.latest`` for all members at once)."""

    FIELDS = {"baro": ("t", "dp", "dtemp"), "gps": ("t", "dalt", "hdop", "fix", "keep"),
              "esc": ("t", "rpm_ratio", "cur_ratio", "dv"), "ambient": ("t", "dtemp", "drh"), "motor_temp": ("t", "dtemp")}

    def __init__(self, sens: list):
        b = len(sens)
        self.log, self.f, self.ptr = {}, {}, {}
        for name, fields in self.FIELDS.items():
            length = max(len(s.streams[name]["log"]) for s in sens)
            log = np.full((b, length + 1), np.inf)
            cols = {}
            for k in fields:
                a0 = np.asarray(sens[0].streams[name][k])
                cols[k] = np.zeros((b, length + 1), dtype=bool if k == "keep" else a0.dtype)
            for j, s in enumerate(sens):
                st = s.streams[name]
                m = len(st["log"])
                log[j, :m] = st["log"]
                for k in fields:
                    cols[k][j, :m] = st[k]
            self.log[name], self.f[name], self.ptr[name] = log, cols, np.full(b, -1, dtype=np.int64)

    def latest(self, name: str, rows: np.ndarray, t: float) -> np.ndarray:
        """Per member of ``rows``: the index of the newest sample of ``name`` arrived by ``t`` (-1 if none)."""
        return _advance_pointers(self.log[name], self.ptr[name], np.asarray(rows, dtype=np.int64), float(t))


def _mean1(x: np.ndarray) -> np.ndarray:
    """``x.mean(axis=1)`` of a 2-D float array: the sum over the axis divided by its length, as ``mean`` computes
    it (the same bits), without its Python overhead (it runs several times per plant step)."""
    return np.add.reduce(x, axis=1) / x.shape[1]


def _max1(x: np.ndarray) -> np.ndarray:
    """``x.max(axis=1)`` (the same reduction)."""
    return np.maximum.reduce(x, axis=1)


_SUM_KEYS = ("thrust", "p", "climb", "v", "pitch")
_CMD_ROWS = np.array([3, 1, 2])     # the rows of _Batch.cmd that are _step_kernel's R_DUTY, R_PITCH_CMD_DEG, R_CURRENT_LIMIT_A
_FUSED = {"ok": None}       # the fused tick kernel agrees with the per-step loop (checked on its first tick)


class _Batch:
    """The state of :func:`run_batch`: the batched plant and, per member (index ``j``), the loop's state as arrays
    (altitude-hold and speed-loop integrals, GPS bookkeeping, the last command). ``rows`` (``act_idx``) are the
    active members; every per-tick array is aligned with them."""

    def __init__(self, sc: Scenario, members, true_params, fusion_params, sensor_overrides, model_params):
        su = _scenario_setup(sc, true_params, model_params)
        self.sc, self.su, self.P, self.n = sc, su, su["P"], su["n"]
        P, n = self.P, self.n
        self.M = M = [_Member(sc, c, seed, P, su, fusion_params, sensor_overrides, model_params) for c, seed in members]
        b = self.b = len(M)
        self.ekf = AltitudeEKFBatch(b, M[0].fusion)        # filter j is member j's (rows never move)
        ground = sc.alt_m if sc.mode == "rig" else -np.inf
        self.state = plant.PlantState(np.full((b, n), su["w_trim"]), np.full((b, n), su["pitch_trim"]),
                                      np.full((b, n), float(sc.temp_c)), np.full((b, n), float(sc.temp_c)),
                                      np.full(b, 1.0), np.full(b, float(sc.alt_m)), np.zeros(b), 0.0, np.zeros(b), ground)
        self.rows = np.arange(b, dtype=np.int64)
        self.truth = _BatchTruth(sc.duration_s, sc.dt_plant_s, b, sc.dt_ctrl_s)
        self.surface = np.full((b, n), sc.temp_c)
        pt = M[0].sens.pt
        self.f_surf, self.tau_surf = pt.surface_fraction, pt.housing_tau_s
        self.n_sub = max(1, int(round(sc.dt_ctrl_s / sc.dt_plant_s)))
        self.dt = sc.dt_ctrl_s / self.n_sub
        self.decay = np.exp(-self.dt / self.tau_surf)
        self.last_out = None
        self.steps: list[tuple] = []                # the logged plant steps (Scenario.substeps_from_s), batched
        self.gusts = np.stack([m.gust for m in M])
        self.bank = _SensorBank([m.sens for m in M])
        self.hold = M[0].hold                       # every member's hold has the same mass, reference and gains
        self.hold_i, self.speed_i = np.zeros(b), np.zeros(b)
        self.speed_gains = M[0].speed.g
        self.kt = np.array([m.speed.kt for m in M])
        self.max_duty = np.array([m.speed.max_duty for m in M])
        self.last_gps_t, self.bias_set = np.zeros(b), np.zeros(b, dtype=bool)
        self.gps_used = np.full(b, -1, dtype=np.int64)
        self._sense_args = None                     # _read_sensors' fixed arguments (built on the first tick)
        self._all_biased = False                    # every member's EKF has its barometer bias (set at its first fix)
        self.stuck, self.stuck_set = np.full((b, 4), np.nan), np.zeros(b, dtype=bool)
        self.surf_meas = np.full(b, np.nan)
        self.cmd = np.full((4, b), np.nan)          # per member: ω_sp, δ, I_lim, duty of its last tick
        self.env = np.full((3, b), np.nan)          # per member: density, pressure, gust of its last tick
        self.blocks: list[tuple] = []               # (members, float values, haarn_active, leap) per tick or leap
        self.n_rows = np.zeros(b, dtype=np.int64)
        self.acc: dict = {}
        self.acc_rot = self.acc_veh = None
        self.kc = _step_kernel.constants_for(self.P)      # the fused tick's parameters (self.P is never replaced)
        self._no_acc = (np.zeros((3, 1, n)), np.zeros((3, 1)))   # the burst sums' stand-in when there is no leap
        self._groups()

    def _groups(self):
        """How each member's controller is called: a shared ``actuation_batch`` (equal ``batch_key``), one model
        call per tick for the HAARN members of a batch-invariant model, or one ``actuation`` call each."""
        self.vec: dict = {}
        self.haarn_batch = np.zeros(self.b, dtype=bool)
        for j, m in enumerate(self.M):
            c = m.controller
            key = None if m.truth_ctrl else getattr(c, "batch_key", lambda: None)()
            if key is not None:
                self.vec.setdefault(key, []).append(j)
            elif isinstance(c, HaarnController) and batch_invariant(c.model, c.training_range):
                self.haarn_batch[j] = True
        self.vec_m = np.zeros(self.b, dtype=bool)
        for js in self.vec.values():
            self.vec_m[js] = True
        self.guarded = [j for j, m in enumerate(self.M) if m.guard_flag]
        self._groups_of = None
        self._no_haarn: dict[int, np.ndarray] = {}

    def drop(self, gone: np.ndarray):
        """Remove batch rows (a boolean mask over the active rows: members that crashed or stopped)."""
        keep = np.flatnonzero(~gone)
        s = self.state
        self.state = plant.PlantState(s.omega_rpm[keep], s.pitch_deg[keep], s.motor_temp_c[keep], s.esc_temp_c[keep],
                                      s.soc_frac[keep], s.alt_m[keep], s.vz_mps[keep], s.time_s, s.bus_current_a[keep],
                                      s.ground_alt_m)
        self.surface = self.surface[keep]
        if self.last_out is not None:
            self.last_out = plant.StepOutputs(*[np.asarray(v)[keep] for v in self.last_out])
        self.rows = self.rows[keep]
        return keep

    def fail(self, errors: dict[int, str]):
        """Members (by row) whose tick raised: marked crashed (no row for this tick, as run()) and dropped."""
        gone = np.zeros(len(self.rows), dtype=bool)
        for r, err in errors.items():
            self.M[int(self.rows[r])].crashed, self.M[int(self.rows[r])].error = True, err
            gone[r] = True
        return self.drop(gone)

    def member_env(self, j: int) -> plant.Environment:
        rho, p, g = self.env[:, j].tolist()
        return plant.Environment(rho, float(self.sc.temp_c), p, float(self.sc.rh_pct), g)

    def member_act(self, j: int) -> Actuation:
        w, d, i, _ = self.cmd[:, j].tolist()
        return Actuation(w, d, i)

    # ------------------------------------------------------------------------------------------ leap
    def leap(self, span: float):
        """The quasi-static hold of every active member over ``span`` seconds (exactly as run() holds it)."""
        sc, P, st, acc = self.sc, self.P, self.state, self.acc
        new_mt, new_et, new_soc = st.motor_temp_c.copy(), st.esc_temp_c.copy(), st.soc_frac.copy()
        new_surface = self.surface.copy()
        held_rows = []
        for r, j in enumerate(self.rows.tolist()):
            st_r = _member_state(st, r)
            out_r = plant.StepOutputs(*[np.asarray(v)[r] for v in self.last_out])
            env, act = self.member_env(j), self.member_act(j)
            # the losses held: steady flight at the held collective and the burst's mean climb (the burst's mean
            # losses where that point is infeasible), never the last step's transient (quasistatic.leap)
            burst = quasistatic.burst_mean({"motor_loss_w": acc["motor_loss_w"][j], "esc_loss_w": acc["esc_loss_w"][j],
                                            "thrust_n": acc["thrust_n"][j], "bus_current_a": acc["bus_current_a"][j]},
                                           int(acc["steps"][j]))
            climb = float(acc["climb_mps"][j] / max(acc["steps"][j], 1.0))
            held = quasistatic.held_losses(st_r, out_r, env, P, span, float(act.current_limit_a), burst, sc.temp_c,
                                           climb)
            st_r, surf_r = _leap(st_r, out_r, env, P, span, self.surface[r].copy(), self.f_surf, self.tau_surf,
                                 sc.temp_c, held)
            new_mt[r], new_et[r], new_soc[r], new_surface[r] = st_r.motor_temp_c, st_r.esc_temp_c, st_r.soc_frac, surf_r
            held_rows.append(_leap_row(st_r, out_r, self.su["t_req_rotor"] * self.n, surf_r, float(self.surf_meas[j]),
                                       act, float(self.cmd[3, j]), env, sc.temp_c))
        self.state = plant.PlantState(st.omega_rpm, st.pitch_deg, new_mt, new_et, new_soc, st.alt_m, st.vz_mps,
                                      st.time_s + span, st.bus_current_a, st.ground_alt_m)
        self.surface = new_surface
        vals = np.array([row[:-2] for row in held_rows], dtype=float).reshape(len(held_rows), len(_COLUMNS) - 2)
        self._add_block(vals, np.zeros(len(self.rows), dtype=bool), True)
        # After a leap the fusion's GPS age restarts (a leap is not a GPS outage and must not trip the guard); the
        # EKF keeps its state — the altitude did not change during the leap, and restarting it kicks every loop.
        self.last_gps_t[self.rows] = self.state.time_s

    def _add_block(self, vals: np.ndarray, haarn: np.ndarray, leap: bool):
        self.blocks.append((self.rows.copy(), vals, haarn, leap))
        self.n_rows[self.rows] += 1

    # ------------------------------------------------------------------------------------------ window
    def window(self, w1: float):
        """Full-rate ticks up to ``w1`` (the burst sums restart: what a following leap may hold)."""
        b, n = self.b, self.n
        # stacked (the fused tick adds to them in place), the named sums views of them
        self.acc_rot, self.acc_veh = np.zeros((3, b, n)), np.zeros((3, b))
        self.acc = {"motor_loss_w": self.acc_rot[0], "esc_loss_w": self.acc_rot[1], "thrust_n": self.acc_rot[2],
                    "bus_current_a": self.acc_veh[0], "climb_mps": self.acc_veh[1], "steps": self.acc_veh[2]}
        t = self.state.time_s
        while t < w1 - 1e-9 and len(self.rows):
            self.tick(t)
            t = self.state.time_s

    def tick(self, t: float):
        """One 20 Hz tick of every active member: air, sensors, EKF, demand, controller, speed loop, plant."""
        sc = self.sc
        air = self._air(t)
        if not len(self.rows):
            return
        try:
            s = self._sense(t, air)
        except Exception as exc:       # e.g. an unknown fault kind: every member's tick raised it, as in run()
            self.fail({r: f"{type(exc).__name__}: {exc}" for r in range(len(self.rows))})
            return
        s["alt_est"], s["vz_est"] = self._estimate(s)
        s["t_dem"], s["t_req"] = self._demand(t, s)
        errors = self._control(t, s, air)
        rows = self.rows
        speed_duty_rows(self.speed_gains, self.kt, self.max_duty, self.cmd, rows, s["esc"][2], s["esc"][0],
                        self.speed_i, sc.dt_ctrl_s)
        cmd = self.cmd[:, rows]
        if errors:
            keep = self.fail(errors)
            cmd, air = cmd[:, keep], air[:, keep]
            s = {k: (v[..., keep] if isinstance(v, np.ndarray) else v) for k, v in s.items()}
            if not len(self.rows):
                return
        sums = self._advance(t, cmd, air)
        self._record(s, cmd, sums)

    def _air(self, t: float) -> np.ndarray:
        """(density, pressure, gust) of every active member's air at the tick (``_environment``; a member whose
        altitude is outside the ISA range fails here, as in run())."""
        sc, st = self.sc, self.state
        k = int(round(t / sc.dt_ctrl_s))
        air = np.empty((3, len(self.rows)))
        gust = air[2]
        np.take(self.gusts[:, min(k, self.gusts.shape[1] - 1)], self.rows, out=gust)
        p, rho = air_batch.isa_air(st.alt_m, sc.temp_c, sc.rh_pct, air[1], air[0])
        if p is None:
            p, rho, errors = np.empty(len(self.rows)), np.empty(len(self.rows)), {}
            for r in range(len(self.rows)):
                try:
                    e = _environment(float(st.alt_m[r]), sc, float(gust[r]))
                    p[r], rho[r] = e.pressure_pa, e.density_kgm3
                except Exception as exc:  # recorded, never swallowed silently: the run is marked crashed
                    errors[r] = f"{type(exc).__name__}: {exc}"
            if errors:
                keep = self.fail(errors)
                p, rho, gust = p[keep], rho[keep], gust[keep]
            air = np.stack([rho, p, gust])
        self.env[:, self.rows] = air
        return air

    def _sense(self, t: float, air: np.ndarray) -> dict:
        """Sensors (newest arrived sample of each stream) and faults of every active member, and the EKF's inputs
        — ``_sense`` of the per-member loop, elementwise over the members (the same operations, the same bits)."""
        sc, tr, rows, st = self.sc, self.truth, self.rows, self.state
        out = np.empty((_N_SENSED, len(rows)))
        if self._sense_args is None:
            self._sense_args = self._sensor_arrays()
        streams, consts = self._sense_args
        _read_sensors(np.ascontiguousarray(rows, dtype=np.int64), float(t), tr.all, tr.dt, *streams,
                      np.ascontiguousarray(air[1]), st.alt_m, st.omega_rpm, self.surface, *consts, out)
        p_meas, baro_temp, gps_alt, hdop, amb_t, rh, surf = out[0], out[1], out[2], out[3], out[8], out[9], out[10]
        esc = out[4:8]
        self.surf_meas[rows] = surf
        for f in sc.faults:
            if not f.active(t):
                continue
            if f.kind == "gps_outage":
                gps_alt = np.full(len(rows), np.nan)
            elif f.kind == "baro_spike":
                p_meas = p_meas - f.magnitude
            elif f.kind == "nan_sensor":
                amb_t = np.full(len(rows), np.nan)
            elif f.kind == "stuck_esc":
                new = ~self.stuck_set[rows]
                self.stuck[rows[new]] = esc.T[new]
                self.stuck_set[rows[new]] = True
                esc = self.stuck[rows].T.copy()
            else:
                raise ValueError(f"scenario {sc.name}: unknown fault kind {f.kind!r}")
        z_baro = air_batch.pressure_altitude(p_meas)
        fin = np.isfinite(gps_alt)
        if not self._all_biased:
            for q in np.flatnonzero(fin & ~self.bias_set[rows]):
                self.ekf.reset(int(rows[q]), float(z_baro[q] - gps_alt[q]))
                self.bias_set[rows[q]] = True
            self._all_biased = bool(self.bias_set.all())
        self.last_gps_t[rows[fin]] = t
        return dict(z_baro=z_baro, gps_alt=gps_alt, hdop=hdop, p_meas=p_meas, baro_temp=baro_temp, amb_t=amb_t, rh=rh,
                    esc=esc, surf=surf)

    def _sensor_arrays(self):
        """The arguments of ``_read_sensors`` that are the same arrays every tick (the streams, their read pointers and
        the GPS bookkeeping, updated in place) and its constants: gathered once per batch."""
        bank, sc, op0 = self.bank, self.sc, self.su["op0"]
        F, lg, pt = bank.f, bank.log, bank.ptr
        G, E = F["gps"], F["esc"]
        streams = (lg["baro"], pt["baro"], F["baro"]["t"], F["baro"]["dp"], F["baro"]["dtemp"], lg["gps"], pt["gps"],
                   G["t"], G["dalt"], G["hdop"], G["fix"], G["keep"], self.gps_used, lg["esc"], pt["esc"], E["t"],
                   E["rpm_ratio"], E["cur_ratio"], E["dv"], lg["ambient"], pt["ambient"], F["ambient"]["dtemp"],
                   F["ambient"]["drh"], lg["motor_temp"], pt["motor_temp"], F["motor_temp"]["t"],
                   F["motor_temp"]["dtemp"])
        consts = (float(sc.temp_c), float(sc.rh_pct), float(op0.bus_current_a), float(self.su["v_nom"]),
                  float(op0.current_a))
        return streams, consts

    def _estimate(self, s: dict):
        """Every member's EKF in one compiled call (each filter exactly as AltitudeEKF.step runs it): the altitude
        estimate (the barometer's until the filter is initialised) and the vertical speed (0 until then). The inputs
        go in as ``_sense`` made them (float64 arrays; no copies: the kernel reads any layout), the outputs are new
        arrays (the tick's consumers may keep them). bench/bench_fusion.py times this call
        (``ekf_online_vs_filterpy_ratio``)."""
        rows = self.rows
        h, v = np.empty(len(rows)), np.empty(len(rows))
        bad = _estimate_kernel(self.ekf._bufs, rows, s["z_baro"], s["gps_alt"], s["hdop"], float(self.sc.dt_ctrl_s),
                               h, v)
        if bad >= 0:
            raise IndexError(f"closedloop.harness: row {int(rows[bad])} is not a filter of the batch")
        return h, v

    def _demand(self, t: float, s: dict):
        """Per-rotor thrust demand and request. In hover the altitude hold of EVERY member — the truth-fed oracle's
        included — is fed its own EKF estimate (altitude, climb): the controllers differ in their set-point policy
        only, under equal navigation (tests/test_hold_on_ekf.py)."""
        sc, rows = self.sc, self.rows
        if sc.mode == "hover":
            integral = self.hold_i[rows]
            t_dem = self.hold.thrust_demand_batch(s["alt_est"], s["vz_est"], integral, sc.dt_ctrl_s)
            self.hold_i[rows] = integral
            return t_dem, np.full(len(rows), self.su["t_req_rotor"])
        step = sc.step_thrust_n if (sc.step_at_s is not None and t >= sc.step_at_s) else self.su["t_req_rotor"]
        t_dem = np.full(len(rows), float(step))
        return t_dem, t_dem

    def _control(self, t: float, s: dict, air: np.ndarray) -> dict[int, str]:
        """Every active member's command (ω_sp, δ, I_lim) into ``self.cmd``: one ``actuation_batch`` per group of
        equal controllers, the others one by one (:meth:`_control_each`). Returns the rows whose controller raised."""
        rows, M = self.rows, self.M
        cmd = np.full((3, len(rows)), np.nan)
        errors: dict[int, str] = {}
        groups, single = self._control_groups(rows)
        for js, rr in groups:
            try:
                cmd[0, rr], cmd[1, rr], cmd[2, rr] = M[js[0]].controller.actuation_batch(s["t_dem"][rr],
                                                                                         s["alt_est"][rr])
            except Exception as exc:  # recorded, never swallowed silently: the runs are marked crashed
                errors.update({int(r): f"{type(exc).__name__}: {exc}" for r in rr})
        if len(single):
            errors.update(self._control_each(t, s, single, cmd))
        self.cmd[:3, rows] = cmd
        return errors

    def _control_groups(self, rows: np.ndarray):
        """Per ``actuation_batch`` group, its members and their positions in ``rows``; and the positions of the
        members called one by one — recomputed only when the active rows change (a member left)."""
        hit = self._groups_of
        if hit is not None and hit[0] is rows:
            return hit[1], hit[2]
        pos = {j: r for r, j in enumerate(rows.tolist())}
        groups = []
        for js in self.vec.values():
            rr = np.asarray([pos[j] for j in js if j in pos], dtype=np.int64)
            if len(rr):
                groups.append((js, rr))
        single = np.flatnonzero(~self.vec_m[rows])
        self._groups_of = (rows, groups, single)
        return groups, single

    def _control_each(self, t: float, s: dict, idx: np.ndarray, cmd: np.ndarray) -> dict[int, str]:
        """The members of rows ``idx`` one by one, each with its own Observation: a truth-fed controller on the
        true state, a HAARN controller of a batch-invariant model in two halves around one model call per tick
        for all its members (:meth:`_haarn_calls`), any other through ``actuation``."""
        rows, M, st = self.rows, self.M, self.state
        L = {k: s[k].tolist() for k in ("alt_est", "vz_est", "p_meas", "baro_temp", "amb_t", "rh", "surf", "t_dem")}
        esc = s["esc"].tolist()
        age = (t - self.last_gps_t[rows]).tolist()
        errors: dict[int, str] = {}
        haarn: list = []
        for r in idx.tolist():
            j = int(rows[r])
            m, c = M[j], M[j].controller
            try:
                o = Observation(t, L["alt_est"][r], L["vz_est"][r], L["p_meas"][r], L["baro_temp"][r], L["amb_t"][r],
                                L["rh"][r], esc[0][r], esc[1][r], esc[2][r], L["surf"][r], L["t_dem"][r], age[r],
                                motor_phase_current_a=esc[3][r])
                if m.truth_ctrl:
                    a = c.actuation_truth(L["t_dem"][r], self.member_env(j), _member_state(st, r), esc[2][r])
                elif self.haarn_batch[j]:
                    haarn.append((r, c, o))
                    continue
                else:
                    a = c.actuation(o, self.sc.dt_ctrl_s)
                cmd[:, r] = (a.omega_sp_rpm, a.pitch_deg, a.current_limit_a)
            except Exception as exc:  # recorded, never swallowed silently: the run is marked crashed
                errors[r] = f"{type(exc).__name__}: {exc}"
        if haarn:
            errors.update(self._haarn_tick(haarn, cmd))
        return errors

    def _haarn_tick(self, haarn: list, cmd: np.ndarray) -> dict[int, str]:
        """The HAARN members of batch-invariant models, batched (``control.haarn.begin_batch``: the support distances
        in one query; one model call per model; ``finish_batch``: the speed maps and current needs in one call each),
        each member's result the bits of its own tick. If the input half raises, the tick is redone member by member
        (only the member that raised is marked crashed, as in the per-member loop); a failing output half marks the
        rows it failed (finish_batch)."""
        rs, cs, os_ = [h[0] for h in haarn], [h[1] for h in haarn], [h[2] for h in haarn]
        try:
            pid, xs, reasons = begin_batch(cs, os_)
        except Exception:
            return self._haarn_each(haarn, cmd)
        ys: list = [None] * len(cs)
        ms = [0.0] * len(cs)
        pending: dict[tuple, list[int]] = {}
        for i, (c, x, bad) in enumerate(zip(cs, xs, reasons)):
            if not bad:
                pending.setdefault((id(c.model), len(x)), []).append(i)
        for idx in pending.values():
            self._haarn_model_call(cs[idx[0]], idx, xs, ys, ms)
        errors = {}
        for r, a in zip(rs, finish_batch(cs, os_, pid, ys, ms, reasons)):
            if isinstance(a, Exception):    # recorded, never swallowed silently: the run is marked crashed
                errors[r] = f"{type(a).__name__}: {a}"
            else:
                cmd[:, r] = (a.omega_sp_rpm, a.pitch_deg, a.current_limit_a)
        return errors

    @staticmethod
    def _haarn_model_call(first, idx: list[int], xs: list, ys: list, ms: list) -> None:
        """One model call for the rows ``idx`` sharing a batch-invariant model (HAARN_MODEL_CALLS counts them); each
        row is charged the call's wall time / rows (its amortised per-vehicle inference time)."""
        HAARN_MODEL_CALLS[0] += 1
        t0 = first.clock()
        try:
            out = np.asarray(first.model(np.stack([xs[i] for i in idx])), dtype=float).reshape(len(idx), -1)[:, :3]
        except Exception:      # a crashing model is a fallback, never a crashed loop
            out = np.full((len(idx), 3), np.nan)
        per_row_ms = (first.clock() - t0) * 1e3 / len(idx)
        for i, y in zip(idx, out):
            ys[i], ms[i] = y.copy(), per_row_ms

    def _haarn_each(self, haarn: list, cmd: np.ndarray) -> dict[int, str]:
        """:meth:`_haarn_tick` member by member (each through ``actuation``): a member that raises is the only one
        marked crashed."""
        errors = {}
        for r, c, o in haarn:
            try:
                a = c.actuation(o, self.sc.dt_ctrl_s)
                cmd[:, r] = (a.omega_sp_rpm, a.pitch_deg, a.current_limit_a)
            except Exception as exc:  # recorded, never swallowed silently: the run is marked crashed
                errors[r] = f"{type(exc).__name__}: {exc}"
        return errors

    def _advance(self, t: float, cmd: np.ndarray, air: np.ndarray) -> dict:
        """The plant steps of one tick for all active members, the truth record, the housing-surface lag and the
        sums of the tick's means and of the window's burst: in one compiled call (:meth:`_advance_fused`) unless
        the tick's plant steps are logged or the process's step kernel is not the cached one (then one batched
        ``plant.step_batch`` per step, :meth:`_advance_steps`). The first fused tick of a process runs both ways
        and compares every output bit for bit (:meth:`_advance_checked`)."""
        sc = self.sc
        log_sub = sc.substeps_from_s is not None and t + sc.dt_ctrl_s >= sc.substeps_from_s - 1e-9
        if log_sub or _FUSED["ok"] is False or plant.verified_step_kernel() is not _step_kernel.step_kernel:
            return self._advance_steps(t, cmd, air, log_sub)
        if _FUSED["ok"] is None:
            return self._advance_checked(t, cmd, air)
        return self._advance_fused(cmd, air)

    def _fused_snapshot(self):
        acc = (self.acc_rot.copy(), self.acc_veh.copy()) if self.acc_rot is not None else None
        return self.state, self.surface, self.last_out, self.truth.all.copy(), acc

    def _fused_restore(self, snap):
        self.state, self.surface, self.last_out, truth, acc = snap
        self.truth.all[...] = truth
        if acc is not None:
            self.acc_rot[...], self.acc_veh[...] = acc

    def _advance_checked(self, t: float, cmd: np.ndarray, air: np.ndarray) -> dict:
        """One tick both ways (per-step ``plant.step_batch`` and the fused kernel) from the same start; the fused
        path is used from then on only if every output is the same bits (else a warning and the per-step path)."""
        before = self._fused_snapshot()
        sums_ref = self._advance_steps(t, cmd, air, False)
        ref = self._fused_snapshot()
        self._fused_restore(before)
        sums = self._advance_fused(cmd, air)
        got = self._fused_snapshot()

        def flat(snap, sm):
            st, surf, out, truth, acc = snap
            vals = [getattr(st, f.name) for f in dataclasses.fields(st)] + [surf, truth] + list(out)
            return vals + (list(acc) if acc is not None else []) + [sm[k] for k in _SUM_KEYS]
        same = all(np.shape(a) == np.shape(b) and np.asarray(a).tobytes() == np.asarray(b).tobytes()
                   for a, b in zip(flat(ref, sums_ref), flat(got, sums)))
        _FUSED["ok"] = same
        if same:
            return sums
        warnings.warn("closedloop.harness: the fused tick kernel (_step_kernel.tick_kernel) differs from the per-step loop; "
                      "using the per-step loop", RuntimeWarning, stacklevel=2)
        self._fused_restore(ref)
        return sums_ref

    def _advance_fused(self, cmd: np.ndarray, air: np.ndarray) -> dict:
        """:meth:`_advance_steps` without logging in one ``_step_kernel.tick_kernel`` call (the same operations on
        the same inputs, in the same order)."""
        sc, n, rows, st, K = self.sc, self.n, self.rows, self.state, _step_kernel
        B = len(rows)
        kc = self.kc
        rot_in = np.empty((K.N_ROT_IN, B, n))
        rot_in[K.R_OMEGA_RPM], rot_in[K.R_PITCH_DEG] = st.omega_rpm, st.pitch_deg
        rot_in[K.R_MOTOR_TEMP_C], rot_in[K.R_ESC_TEMP_C] = st.motor_temp_c, st.esc_temp_c
        # duty, pitch command, current limit (K.R_DUTY.. in cmd's rows 3, 1, 2): one copy, broadcast over the rotors
        rot_in[K.R_DUTY:] = cmd[_CMD_ROWS, :, None]
        veh_in = np.empty((K.N_VEH_IN, B))
        veh_in[:K.V_GROUND_ALT_M] = (st.soc_frac, st.alt_m, st.vz_mps, st.bus_current_a)
        veh_in[K.V_GROUND_ALT_M], veh_in[K.V_DENSITY] = st.ground_alt_m, air[0]
        veh_in[K.V_TEMP_C], veh_in[K.V_GUST_MPS], veh_in[K.V_TILT_DEG] = float(sc.temp_c), air[2], 0.0
        rot_out = np.empty((K.N_ROT_OUT, B * n))
        flag_out = np.empty((2, B * n), dtype=np.bool_)
        veh_out = np.empty(K.N_VEH_OUT * B)
        time_s, steps, dt, rec_dt, last = st.time_s, [], self.dt, self.truth.dt, self.truth.n - 1
        for _ in range(self.n_sub):                 # plant.step's time_s + dt_s, step by step (_BatchTruth.index)
            time_s = time_s + dt
            steps.append(min(int(round(time_s / rec_dt)), last))
        idx = np.array(steps, dtype=np.int64)
        surface = np.array(self.surface, dtype=float)
        sums = np.zeros((5, B))
        with_acc = bool(sc.leap)
        acc_rot, acc_veh = (self.acc_rot, self.acc_veh) if with_acc else self._no_acc
        K.tick_kernel(rot_in.reshape(K.N_ROT_IN, B * n), veh_in.reshape(-1), float(self.dt), self.n_sub, n, kc.prm,
                      kc.ocv_soc, kc.ocv_cell_v, kc.stations, kc.bemt, rot_out, flag_out, veh_out, sc.mode == "rig",
                      float(sc.alt_m), np.ascontiguousarray(air[1]), surface.reshape(-1), rows, idx, self.truth.all,
                      sums, acc_rot, acc_veh, with_acc, float(self.f_surf), float(sc.temp_c), float(self.decay))
        rot_out, flag_out, veh_out = rot_out.reshape(K.N_ROT_OUT, B, n), flag_out.reshape(2, B, n), \
            veh_out.reshape(K.N_VEH_OUT, B)
        v_bus, i_bus, p_elec, thrust_total, az, _, _, _ = veh_out
        self.state = plant.PlantState(rot_in[0], rot_in[1], rot_in[2], rot_in[3], veh_in[K.V_SOC],
                                      veh_in[K.V_ALT_M], veh_in[K.V_VZ_MPS], time_s, veh_in[K.V_BUS_CURRENT_A],
                                      st.ground_alt_m)
        out = plant.StepOutputs(rot_out[4], rot_out[5], rot_out[6], rot_out[7], rot_out[8], flag_out[0], rot_out[9],
                                rot_out[10], rot_out[11], rot_out[12], flag_out[1], v_bus, i_bus, p_elec,
                                thrust_total, az)
        self.surface, self.last_out = surface, out
        res = dict(zip(_SUM_KEYS, sums))
        res["out"], res["rho"], res["stacked"] = out, air[0].copy(), sums
        return res

    def _advance_steps(self, t: float, cmd: np.ndarray, air: np.ndarray, log_sub: bool) -> dict:
        """:meth:`_advance` as one batched ``plant.step_batch`` per plant step (and the logged steps)."""
        sc, n, rows, tr, acc = self.sc, self.n, self.rows, self.truth, self.acc
        B = len(rows)
        env_b = plant.Environment(air[0].copy(), float(sc.temp_c), air[1].copy(), float(sc.rh_pct), air[2].copy())
        command = plant.Command(cmd[3][:, None], cmd[1][:, None], cmd[2][:, None])
        rows_b = slice(0, B) if B == self.b else rows    # a slice while no member has left (cheaper)
        sums = {k: np.zeros(B) for k in _SUM_KEYS}
        state, surface = self.state, self.surface
        for _ in range(self.n_sub):
            before = state
            state, out = plant.step_batch(state, command, env_b, self.dt, self.P)
            if log_sub:                          # the step's conditions (its outputs are at its start state)
                self.steps.append((before.omega_rpm, before.pitch_deg, before.motor_temp_c, out.thrust_n,
                                   np.asarray(out.p_elec_w, float), np.asarray(out.bus_voltage_v, float),
                                   np.asarray(before.vz_mps - env_b.gust_mps, float), env_b.density_kgm3))
                for r, j in enumerate(rows.tolist()):
                    self.M[j].sub.append((len(self.steps) - 1, r, int(self.n_rows[j])))
            if sc.mode == "rig":
                state = plant.replace_state(state, vz_mps=np.zeros(B), alt_m=np.full(B, float(sc.alt_m)))
            target = sc.temp_c + self.f_surf * (state.motor_temp_c - sc.temp_c)
            surface = target - (target - surface) * self.decay
            i, tc = tr.index(state.time_s), tr.cols
            tc["pressure_pa"][rows_b, i] = env_b.pressure_pa
            tc["alt_m"][rows_b, i] = state.alt_m
            tc["omega_rpm"][rows_b, i] = _mean1(state.omega_rpm)
            tc["esc_input_current_a"][rows_b, i] = _mean1(esc_input_current_a(out))
            tc["motor_phase_current_a"][rows_b, i] = _mean1(out.motor_current_a)
            tc["voltage_v"][rows_b, i] = out.bus_voltage_v
            tc["surface_c"][rows_b, i] = _max1(surface)
            if sc.leap:
                for key, v in (("motor_loss_w", out.motor_loss_w), ("esc_loss_w", out.esc_loss_w),
                               ("thrust_n", out.thrust_n), ("bus_current_a", out.bus_current_a),
                               ("climb_mps", state.vz_mps - env_b.gust_mps), ("steps", 1.0)):
                    acc[key][rows_b] += v
            sums["thrust"] = sums["thrust"] + out.total_thrust_n
            sums["p"] = sums["p"] + out.p_elec_w
            sums["climb"] = sums["climb"] + (state.vz_mps - env_b.gust_mps)
            sums["v"] = sums["v"] + out.bus_voltage_v
            sums["pitch"] = sums["pitch"] + _mean1(state.pitch_deg)
        self.state, self.surface, self.last_out = state, surface, out
        sums["out"], sums["rho"] = out, env_b.density_kgm3
        return sums

    def _record(self, s: dict, cmd: np.ndarray, sums: dict):
        """The tick's row of every active member; members whose plant became non-finite, or that stop on the
        thermal protection, leave the batch."""
        sc, st, out, k, n, rows = self.sc, self.state, sums["out"], self.n_sub, self.n, self.rows
        B = len(rows)
        vals = np.empty((B, len(_COLUMNS) - 2))
        crash = np.empty(B, dtype=np.bool_)
        f64 = np.ascontiguousarray
        _tick_row(float(st.time_s), f64(s["t_req"], dtype=float), f64(s["t_dem"], dtype=float), n, k,
                  sums["stacked"] if "stacked" in sums else np.stack([sums[key] for key in _SUM_KEYS]),
                  f64(st.omega_rpm), f64(out.motor_current_a),
                  f64(out.motor_voltage_v), f64(out.esc_loss_w), f64(out.bus_voltage_v, dtype=float),
                  f64(st.motor_temp_c), f64(self.surface, dtype=float), self.surf_meas[rows], f64(st.alt_m, dtype=float),
                  f64(s["alt_est"], dtype=float), f64(cmd, dtype=float), f64(sums["rho"], dtype=float),
                  float(sc.temp_c), vals, crash)
        if self.guarded:
            haarn = np.zeros(B, dtype=bool)
            for r, j in enumerate(rows.tolist()):
                m = self.M[j]
                haarn[r] = bool(m.guard_flag and m.controller.guard.enabled)
        else:                       # no guarded member: one read-only all-False column shared by the blocks
            haarn = self._no_haarn.get(B)
            if haarn is None:
                haarn = self._no_haarn[B] = np.zeros(B, dtype=bool)
                haarn.flags.writeable = False
        self._add_block(vals, haarn, False)
        stop = crash.copy()
        if crash.any():
            for r in np.flatnonzero(crash):
                self.M[int(rows[r])].crashed = True
                self.M[int(rows[r])].error = "FloatingPointError: plant state became non-finite"
        if sc.threshold_c is not None:
            for r in np.flatnonzero(~crash & (self.surf_meas[rows] >= sc.threshold_c)):
                m = self.M[int(rows[r])]
                if m.protection_s is None:
                    m.protection_s = st.time_s
                    stop[r] = bool(sc.stop_on_protection)
        if stop.any():
            self.drop(stop)

    def frames(self) -> list[pd.DataFrame]:
        """Every member's ticks (its rows of every block, in order) as the DataFrame the per-run loop built."""
        if not self.blocks:
            return [pd.DataFrame([], columns=_COLUMNS) for _ in self.M]
        ids = np.concatenate([b[0] for b in self.blocks])
        vals = np.concatenate([b[1] for b in self.blocks])
        haarn = np.concatenate([b[2] for b in self.blocks])
        leap = np.concatenate([np.full(len(b[0]), b[3]) for b in self.blocks])
        out = []
        for j in range(self.b):
            sel = np.flatnonzero(ids == j)
            if not len(sel):
                out.append(pd.DataFrame([], columns=_COLUMNS))
                continue
            cols = {c: vals[sel, i] for i, c in enumerate(_COLUMNS[:-2])}
            cols["haarn_active"], cols["leap"] = haarn[sel], leap[sel]
            out.append(pd.DataFrame(cols, columns=_COLUMNS))
        return out


def run_batch(sc: Scenario, members: list[tuple[Any, int]], true_params: PlantParams,
              fusion_params: dict | None = None, sensor_overrides: dict | None = None,
              model_params: PlantParams | None = None) -> list[RunResult]:
    """:func:`run` for several (controller, seed) pairs of one scenario at once; returns their RunResults in order.

    Every member is the run :func:`run` would make — its own ``default_rng(seed)`` stream drawn in the same
    order, its own sensors, gusts, EKF, loops and controller instance — and the results are bit-identical to
    :func:`run` (tested). What is shared is the work (:class:`_Batch`): the plant of all members advances in ONE
    batched ``plant.step`` call per 10 ms step (vehicles on a leading axis); the sensors, the truth record, the
    housing-surface lag, the air, the altitude holds and the speed loops are computed on member arrays (the same
    operations, elementwise); controllers with one ``batch_key`` (PID, lookup) act in one ``actuation_batch``
    call; a HAARN model that is :func:`batch_invariant` is called once per tick for all members using it (each
    member's inference time is then the batch's wall time divided by the number of rows — the per-vehicle cost of
    that call), and those members' guard checks, speed maps and current needs are computed together. Oracles keep their own memo (its entries depend on the first conditions that filled them, so
    sharing would change results). A member that crashes or stops on protection leaves the batch; the others go on.
    """
    if not members:
        return []
    bt = _Batch(sc, members, true_params, fusion_params, sensor_overrides, model_params)
    for (w0, w1) in _windows(sc):
        if not len(bt.rows):
            break
        if w0 > bt.state.time_s + 1e-9:               # leap (per member, exactly as run())
            bt.leap(w0 - bt.state.time_s)
        bt.window(w1)
    return [m.result(sc, ticks, bt.steps) for m, ticks in zip(bt.M, bt.frames())]


def _member_state(state: plant.PlantState, r: int) -> plant.PlantState:
    """Row ``r`` of a batched plant state as a single-vehicle state (the types :func:`run` would hold)."""
    return plant.PlantState(state.omega_rpm[r].copy(), state.pitch_deg[r].copy(), state.motor_temp_c[r].copy(),
                            state.esc_temp_c[r].copy(), float(state.soc_frac[r]), float(state.alt_m[r]),
                            float(state.vz_mps[r]), state.time_s, float(state.bus_current_a[r]), state.ground_alt_m)
