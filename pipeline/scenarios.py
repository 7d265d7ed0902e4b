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
RNG stream and its own sensors/EKF/loops, while their plants advance in one batched ``plant.step`` per 10 ms
(vehicles on a leading axis); :func:`run` is a batch of one. A member's result does not depend on the batch it
is in (tests/test_control_haarn.py). After a leap the fusion's GPS age is reset (no fusion_degraded trip). The
members' EKFs advance in one compiled call per tick (``fusion.AltitudeEKFBatch``, each filter bit-identical to its
own ``AltitudeEKF``), and the plant step evaluates the BEMT once per vehicle whose rotors are identical — every
vehicle here, since each gets one command for its six rotors (bit-identical to six evaluations, tested).
Cost (2-core machine, closed-loop bench: 30 PID vehicles, cProfile): the step kernel ~7.5 µs per vehicle-step
(one rotor's BEMT ~6 µs; it was ~45 µs with six) is now ~30 % of the CPU; the per-member Python of a 20 Hz tick
(sensors ~25 µs, controller, speed loop, rows) most of the rest. In an evaluation batch (all 7 controllers), the
oracle's exhaustive pitch search and the HAARN controllers' Python (feature checks, torch call) dominate.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from .control import Observation, SeaLevelThrustMap
from .control.pid import AltitudeHold, SpeedLoop
from .fusion import AltitudeEKFBatch, FusionParams
from .physics import atmosphere, plant, quasistatic
from .physics.params import G0_MPS2, NOMINAL_BUS_V, PlantParams
from .sim import clocks, sensors

RATES_HZ = {"baro": 50.0, "gps": 5.0, "esc": 50.0, "ambient": 10.0, "motor_temp": 10.0}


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
    """Intervals of full-rate simulation (everything for non-thermal scenarios)."""
    if not sc.leap:
        return [(0.0, sc.duration_s)]
    settle, leap, burst = float(sc.leap["settle_s"]), float(sc.leap["leap_s"]), float(sc.leap["burst_s"])
    out, t = [(0.0, min(settle, sc.duration_s))], settle
    while t < sc.duration_s - 1e-9:
        a = t + leap
        if a >= sc.duration_s:
            break
        out.append((a, min(a + burst, sc.duration_s)))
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
                                34.0, 108.0, specs["gps"], rng)
        s["gps"].update(dalt=g["alt"] - nominal["alt_m"], hdop=g["hdop"], fix=g["fix_type"], keep=g["keep"])
        te = s["esc"]["t"]
        n = len(te) * n_rotors
        e = sensors.measure_esc(np.full(n, nominal["omega_rpm"]), np.full(n, nominal["current_a"]),
                                np.full(n, nominal["voltage_v"]), specs["esc"], rng)
        s["esc"]["rpm_ratio"] = (e["rpm"] / nominal["omega_rpm"]).reshape(len(te), n_rotors).mean(1)
        s["esc"]["cur_ratio"] = (e["current"] / max(nominal["current_a"], 1e-6)).reshape(len(te), n_rotors).mean(1)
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
        # the same samples as Python lists (the loop reads them one value at a time: a list item is a float,
        # ~5x cheaper to read than a numpy element, and the same double)
        self.lists = {name: {k: v.tolist() for k, v in d.items()} for name, d in s.items()}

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
    import copy

    memo = {}
    for name in _PROBE_SHARED_ATTRS:
        v = getattr(controller, name, None)
        if v is not None:
            memo[id(v)] = v
    return copy.deepcopy(controller, memo).actuation(obs0, 0.05)


def max_thrust_per_rotor_n(alt_m: float, temp_c: float, rh_pct: float, true_params: PlantParams,
                           current_limit_a: float, voltage_v: float = NOMINAL_BUS_V) -> float:
    """Largest feasible steady thrust of one rotor of the TRUE plant (grid over ω and δ; the motor at the air
    temperature): :func:`pipeline.physics.quasistatic.max_thrust_per_rotor_n` on its 25-rpm grid."""
    env = quasistatic.isa_environment(alt_m, temp_c, rh_pct)
    return quasistatic.max_thrust_per_rotor_n(env, true_params, current_limit_a, voltage_v, refine=False)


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
        op_ff = plant.steady_state(act0.omega_sp_rpm, act0.pitch_deg, env0.density_kgm3, env0.temp_c, sc.temp_c,
                                   v_nom, P)
        self.ff_deficit = 100.0 * (t_req_rotor - float(op_ff.thrust_n)) / t_req_rotor
        self.sens = OnlineSensors(sc, setup["nominal"], rng, sensors.sensor_specs(sensor_overrides), n)
        gust_t = np.arange(0.0, sc.duration_s + sc.dt_ctrl_s, sc.dt_ctrl_s)
        self.gust = sensors.gauss_markov(gust_t, sc.gust_sigma_mps, sc.gust_tau_s, rng)
        self.fusion = FusionParams.from_dict(fusion_params)   # its filter: row j of run_batch's EKF batch
        self.hold = AltitudeHold(sc.mass_kg, n, sc.alt_m)
        self.speed = SpeedLoop(P if self.truth_ctrl or model_params is None else model_params)
        controller.reset()
        self.guard_flag = getattr(controller, "guard", None) is not None
        self.rows: list[tuple] = []
        self.protection_s = None
        self.last_gps_t = 0.0
        self.bias_set = False
        self.stuck: dict | None = None
        self.crashed, self.error = False, None
        self.done = False
        self.surf_meas = np.nan
        self.act = self.duty = self.env = None
        self.sub: list[tuple] = []       # (row of the batch step record, tick index) per logged plant step

    def result(self, sc: Scenario, steps: list | None = None) -> RunResult:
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
        return RunResult(sc.name, c.name, self.seed, pd.DataFrame(self.rows, columns=_COLUMNS), self.protection_s,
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
        self.cols = {k: np.full((b, n), np.nan) for k in
                     ("pressure_pa", "alt_m", "omega_rpm", "esc_input_current_a", "motor_phase_current_a",
                      "voltage_v", "surface_c")}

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


_BATCH_INVARIANT: dict[int, bool] = {}


def batch_invariant(model, training_range) -> bool:
    """True when ``model`` returns bit-identical rows for a batch and for each row alone (checked once per model
    on rows spread over the training range). Only such a model is called once per tick for all vehicles of a
    batch: batching must not change a single result (the FP32 torch model does not qualify — its GEMM rounds
    differently for different batch sizes; the integer INT8 core does)."""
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
                   omega_rpm=max(float(op_trim.omega_rpm), 100.0), current_a=max(float(op_trim.bus_current_a), 1.0),
                   voltage_v=v_nom, rh_pct=sc.rh_pct, motor_temp_c=sc.temp_c)
    return dict(P=P, n=n, t_req_rotor=t_req_rotor, env0=env0, v_nom=v_nom, w_trim=w_trim, pitch_trim=pitch_trim,
                op0=op_trim, obs0=obs0, nominal=nominal)


def run_batch(sc: Scenario, members: list[tuple[Any, int]], true_params: PlantParams,
              fusion_params: dict | None = None, sensor_overrides: dict | None = None,
              model_params: PlantParams | None = None) -> list[RunResult]:
    """:func:`run` for several (controller, seed) pairs of one scenario at once; returns their RunResults in order.

    Every member is the run :func:`run` would make — its own ``default_rng(seed)`` stream drawn in the same
    order, its own sensors, gusts, EKF, loops and controller instance — and the results are bit-identical to
    :func:`run` (tested). What is shared is the work: the plant of all members advances in ONE batched
    ``plant.step`` call per 10 ms step (vehicles on a leading axis), the per-step truth record, the housing-
    surface lag and the tick's air state are computed on member arrays, and a HAARN model that is
    :func:`batch_invariant` is called once per tick for all members using it (each member's inference time is
    then the batch's wall time divided by the number of rows — the per-vehicle cost of that call). Oracles keep
    their own memo (its entries depend on the first conditions that filled them, so sharing would change
    results). A member that
    crashes or stops on protection leaves the batch; the others go on.
    """
    from .control.haarn import HaarnController

    if not members:
        return []
    su = _scenario_setup(sc, true_params, model_params)
    P, n, t_req_rotor, v_nom, op0 = su["P"], su["n"], su["t_req_rotor"], su["v_nom"], su["op0"]
    M = [_Member(sc, c, seed, P, su, fusion_params, sensor_overrides, model_params) for c, seed in members]
    b = len(M)
    ekf = AltitudeEKFBatch(b, M[0].fusion)         # filter j is member j's (rows never move: no compaction)
    w_trim, pitch_trim = su["w_trim"], su["pitch_trim"]
    ground = sc.alt_m if sc.mode == "rig" else -np.inf
    # batched plant state, one row per ACTIVE member (``act_idx`` maps rows to members)
    omega = np.full((b, n), w_trim)
    pitch = np.full((b, n), pitch_trim)
    mtemp = np.full((b, n), float(sc.temp_c))
    etemp = np.full((b, n), float(sc.temp_c))
    soc = np.full(b, 1.0)
    alt = np.full(b, float(sc.alt_m))
    vz = np.zeros(b)
    ibus = np.zeros(b)
    time_s = 0.0
    state = plant.PlantState(omega, pitch, mtemp, etemp, soc, alt, vz, time_s, ibus, ground)
    act_idx = list(range(b))
    ekf_rows = np.arange(b, dtype=np.int64)     # the EKF rows of the active members (act_idx as an array)
    truth = _BatchTruth(sc.duration_s, sc.dt_plant_s, b, sc.dt_ctrl_s)
    surface = np.full((b, n), sc.temp_c)
    pt = M[0].sens.pt
    f_surf, tau_surf = pt.surface_fraction, pt.housing_tau_s
    n_sub = max(1, int(round(sc.dt_ctrl_s / sc.dt_plant_s)))
    dt = sc.dt_ctrl_s / n_sub
    decay = np.exp(-dt / tau_surf)
    last_out = None
    steps: list[tuple] = []                       # the logged plant steps (Scenario.substeps_from_s), batched
    gusts = np.stack([m.gust for m in M])         # (members, ticks): every member's own gust series
    rows_idx = lambda: np.asarray(act_idx, dtype=int)
    # HAARN members whose model may be called once for all of them
    batchable = {id(m.controller.model) for m in M if isinstance(m.controller, HaarnController)
                 and batch_invariant(m.controller.model, m.controller.training_range)}

    def drop(rows_to_drop: set[int]):
        """Remove batch rows (members that crashed or stopped) from every batched array."""
        nonlocal state, surface, last_out, act_idx, ekf_rows
        keep = [r for r in range(len(act_idx)) if r not in rows_to_drop]
        k = np.asarray(keep, dtype=int)
        state = plant.PlantState(state.omega_rpm[k], state.pitch_deg[k], state.motor_temp_c[k], state.esc_temp_c[k],
                                 state.soc_frac[k], state.alt_m[k], state.vz_mps[k], state.time_s,
                                 state.bus_current_a[k], state.ground_alt_m)
        surface = surface[k]
        if last_out is not None:
            last_out = plant.StepOutputs(*[np.asarray(v)[k] for v in last_out])
        act_idx = [act_idx[r] for r in keep]
        ekf_rows = np.asarray(act_idx, dtype=np.int64)

    for (w0, w1) in _windows(sc):
        if not act_idx:
            break
        if w0 > state.time_s + 1e-9:               # leap (per member, exactly as run())
            span = w0 - state.time_s
            new_mt, new_et, new_soc = state.motor_temp_c.copy(), state.esc_temp_c.copy(), state.soc_frac.copy()
            new_surface = surface.copy()
            rows_state = []
            for r, j in enumerate(act_idx):
                m = M[j]
                st_r = _member_state(state, r)
                out_r = plant.StepOutputs(*[np.asarray(v)[r] for v in last_out])
                # the losses held: steady flight at the held collective and the burst's mean climb (the burst's
                # mean losses where that point is infeasible), never the last step's transient (quasistatic.leap)
                burst = quasistatic.burst_mean({"motor_loss_w": acc["motor_loss_w"][j], "esc_loss_w":
                                                acc["esc_loss_w"][j], "thrust_n": acc["thrust_n"][j],
                                                "bus_current_a": acc["bus_current_a"][j]}, int(acc["steps"][j]))
                climb = float(acc["climb_mps"][j] / max(acc["steps"][j], 1.0))
                held = quasistatic.held_losses(st_r, out_r, m.env, P, span, float(m.act.current_limit_a), burst,
                                               sc.temp_c, climb)
                st_r, surf_r = _leap(st_r, out_r, m.env, P, span, surface[r].copy(), f_surf, tau_surf, sc.temp_c,
                                     held)
                new_mt[r], new_et[r], new_soc[r], new_surface[r] = st_r.motor_temp_c, st_r.esc_temp_c, st_r.soc_frac, surf_r
                rows_state.append((st_r, out_r, surf_r))
            state = plant.PlantState(state.omega_rpm, state.pitch_deg, new_mt, new_et, new_soc, state.alt_m,
                                     state.vz_mps, state.time_s + span, state.bus_current_a, state.ground_alt_m)
            surface = new_surface
            for r, j in enumerate(act_idx):
                m = M[j]
                st_r, out_r, surf_r = rows_state[r]
                m.rows.append(_leap_row(st_r, out_r, t_req_rotor * n, surf_r, m.surf_meas, m.act, m.duty, m.env,
                                        sc.temp_c))
                # After a leap the fusion's GPS age restarts (a leap is not a GPS outage and must not trip the
                # guard); the EKF keeps its state — the altitude did not change during the leap, and restarting
                # it (bias re-fit) kicks every altitude loop.
                m.last_gps_t = state.time_s
        t = state.time_s
        # per member: sums over this window's plant steps (the burst mean a following leap may hold)
        acc = {"motor_loss_w": np.zeros((b, n)), "esc_loss_w": np.zeros((b, n)), "thrust_n": np.zeros((b, n)),
               "bus_current_a": np.zeros(b), "climb_mps": np.zeros(b), "steps": np.zeros(b)}
        while t < w1 - 1e-9 and act_idx:
            k = int(round(t / sc.dt_ctrl_s))
            B = len(act_idx)
            alt_now, vz_now = state.alt_m, state.vz_mps
            omega_mean = state.omega_rpm.mean(axis=1)
            surf_max = surface.max(axis=1)
            envs: list = [None] * B
            obs_l: list = [None] * B
            acts: list = [None] * B
            pending: dict[int, list] = {}
            failed: dict[int, str] = {}
            gust_now = gusts[rows_idx(), min(k, gusts.shape[1] - 1)]
            p_env, rho_env = _air_now(alt_now, sc)
            sensed: list = [None] * B
            zin: list = []                           # the EKF inputs (z_baro, z_gps, hdop) of the sensed members
            for r, j in enumerate(act_idx):          # sensors of every member (the EKF inputs)
                m = M[j]
                try:
                    if p_env is None:                   # an altitude outside the ISA range: raises for this member
                        env = _environment(float(alt_now[r]), sc, float(gust_now[r]))
                    else:
                        env = plant.Environment(float(rho_env[r]), float(sc.temp_c), float(p_env[r]),
                                                float(sc.rh_pct), float(gust_now[r]))
                    envs[r] = env
                    m.env = env
                    sr = sensed[r] = _sense(m, sc, t, env, j, truth, float(alt_now[r]), float(omega_mean[r]),
                                            float(surf_max[r]), op0, v_nom, ekf)
                    zin += sr[:3]
                except Exception as exc:  # recorded, never swallowed silently: the run is marked crashed
                    failed[r] = f"{type(exc).__name__}: {exc}"
            ok_r = [r for r in range(B) if r not in failed] if failed else range(B)
            # every member's EKF in one compiled call (each filter exactly as AltitudeEKF.step would run it)
            hv = ekf.step_packed(np.asarray([act_idx[r] for r in ok_r], dtype=np.int64) if failed else ekf_rows,
                                 zin, sc.dt_ctrl_s)
            for q, r in enumerate(ok_r):
                j = act_idx[r]
                m = M[j]
                env = envs[r]
                try:
                    v = hv[2 * q + 1]
                    if v != v and not ekf.member(j).initialized:
                        v = 0.0                         # no estimate yet: vertical speed 0
                    obs = _estimate(sensed[r], hv[2 * q], v)
                    if sc.mode == "hover":
                        if m.truth_ctrl:
                            t_dem = m.hold.thrust_demand_n(float(alt_now[r]), float(vz_now[r]), sc.dt_ctrl_s)
                        else:
                            t_dem = m.hold.thrust_demand_n(obs[0], obs[1], sc.dt_ctrl_s)
                        t_req_now = t_req_rotor
                    else:
                        t_dem = sc.step_thrust_n if (sc.step_at_s is not None and t >= sc.step_at_s) else t_req_rotor
                        t_req_now = t_dem
                    alt_est, vz_est, p_meas, baro_temp, amb_t, rh, esc, surf_meas = obs
                    o = Observation(t, alt_est, vz_est, p_meas, baro_temp, amb_t, rh, esc[0], esc[1], esc[2],
                                    surf_meas, t_dem, t - m.last_gps_t, motor_phase_current_a=esc[3])
                    obs_l[r] = (o, t_req_now, t_dem, alt_est)
                    c = m.controller
                    if m.truth_ctrl:
                        acts[r] = c.actuation_truth(t_dem, env, _member_state(state, r), float(esc[2]))
                    elif isinstance(c, HaarnController) and id(c.model) in batchable:
                        pid_omega, x, reasons = c.begin(o)
                        if reasons:
                            acts[r] = c.finish(o, pid_omega, None, 0.0, reasons)
                        else:
                            pending.setdefault(id(c.model), []).append((r, pid_omega, x))
                    else:
                        acts[r] = c.actuation(o, sc.dt_ctrl_s)
                except Exception as exc:  # recorded, never swallowed silently: the run is marked crashed
                    failed[r] = f"{type(exc).__name__}: {exc}"
            for key, items in pending.items():          # one model call for the members sharing a model
                first = M[act_idx[items[0][0]]].controller
                model, clock = first.model, first.clock
                xs = np.stack([x for _, _, x in items])
                t0 = clock()
                try:
                    ys = np.asarray(model(xs), dtype=float).reshape(len(items), -1)[:, :3]
                except Exception:      # a crashing model is a fallback, never a crashed loop
                    ys = np.full((len(items), 3), np.nan)
                per_row_ms = (clock() - t0) * 1e3 / len(items)
                for (r, pid_omega, _), y in zip(items, ys):
                    c = M[act_idx[r]].controller
                    try:
                        acts[r] = c.finish(obs_l[r][0], pid_omega, y.copy(), per_row_ms, [])
                    except Exception as exc:
                        failed[r] = f"{type(exc).__name__}: {exc}"
            duty_v = np.zeros(B)
            pitch_v = np.zeros(B)
            ilim_v = np.zeros(B)
            for r, j in enumerate(act_idx):
                if r in failed:
                    continue
                m = M[j]
                try:
                    a = acts[r]
                    m.act = a
                    m.duty = m.speed.duty(a.omega_sp_rpm, obs_l[r][0], sc.dt_ctrl_s)
                    duty_v[r], pitch_v[r], ilim_v[r] = m.duty, a.pitch_deg, a.current_limit_a
                except Exception as exc:
                    failed[r] = f"{type(exc).__name__}: {exc}"
            if failed:                                  # these members end here (no row for this tick, as run())
                for r, err in failed.items():
                    M[act_idx[r]].crashed, M[act_idx[r]].error = True, err
                keep = [r for r in range(B) if r not in failed]
                drop(set(failed))
                envs = [envs[r] for r in keep]
                obs_l = [obs_l[r] for r in keep]
                duty_v, pitch_v, ilim_v = duty_v[keep], pitch_v[keep], ilim_v[keep]
                B = len(act_idx)
                if not B:
                    break
            env_b = plant.Environment(np.array([e.density_kgm3 for e in envs]), float(sc.temp_c),
                                      np.array([e.pressure_pa for e in envs]), float(sc.rh_pct),
                                      np.array([e.gust_mps for e in envs]))
            cmd = plant.Command(duty_v[:, None], pitch_v[:, None], ilim_v[:, None])
            # the truth rows of the active members: a slice while no member has left (cheaper than an index array)
            rows_b = slice(0, B) if B == b else np.asarray(act_idx)
            thrust_acc = np.zeros(B)
            p_acc = np.zeros(B)
            climb_acc = np.zeros(B)
            v_acc = np.zeros(B)
            pitch_acc = np.zeros(B)
            log_sub = sc.substeps_from_s is not None and t + sc.dt_ctrl_s >= sc.substeps_from_s - 1e-9
            for _ in range(n_sub):
                before = state
                state, out = plant.step(state, cmd, env_b, dt, P)
                if log_sub:                      # the step's conditions (its outputs are at its start state)
                    steps.append((before.omega_rpm, before.pitch_deg, before.motor_temp_c, out.thrust_n,
                                  np.asarray(out.p_elec_w, float), np.asarray(out.bus_voltage_v, float),
                                  np.asarray(before.vz_mps - env_b.gust_mps, float), env_b.density_kgm3))
                    for r, j in enumerate(act_idx):
                        M[j].sub.append((len(steps) - 1, r, len(M[j].rows)))
                if sc.mode == "rig":
                    state = plant.replace_state(state, vz_mps=np.zeros(B), alt_m=np.full(B, float(sc.alt_m)))
                target = sc.temp_c + f_surf * (state.motor_temp_c - sc.temp_c)
                surface = target - (target - surface) * decay
                i = truth.index(state.time_s)
                tc = truth.cols
                tc["pressure_pa"][rows_b, i] = env_b.pressure_pa
                tc["alt_m"][rows_b, i] = state.alt_m
                tc["omega_rpm"][rows_b, i] = state.omega_rpm.mean(axis=1)
                tc["esc_input_current_a"][rows_b, i] = esc_input_current_a(out).mean(axis=1)
                tc["motor_phase_current_a"][rows_b, i] = out.motor_current_a.mean(axis=1)
                tc["voltage_v"][rows_b, i] = out.bus_voltage_v
                tc["surface_c"][rows_b, i] = surface.max(axis=1)
                if sc.leap:
                    acc["motor_loss_w"][rows_b] += out.motor_loss_w
                    acc["esc_loss_w"][rows_b] += out.esc_loss_w
                    acc["thrust_n"][rows_b] += out.thrust_n
                    acc["bus_current_a"][rows_b] += out.bus_current_a
                    acc["climb_mps"][rows_b] += state.vz_mps - env_b.gust_mps
                    acc["steps"][rows_b] += 1.0
                thrust_acc = thrust_acc + out.total_thrust_n
                p_acc = p_acc + out.p_elec_w
                climb_acc = climb_acc + (state.vz_mps - env_b.gust_mps)
                v_acc = v_acc + out.bus_voltage_v
                pitch_acc = pitch_acc + state.pitch_deg.mean(axis=1)
            last_out = out
            t = state.time_s
            row_vals = _batch_row_values(state, out, surface)
            esc_in = esc_input_current_a(out).mean(axis=1)
            mt_mean = state.motor_temp_c.mean(axis=1)
            stop: set[int] = set()
            for r, j in enumerate(act_idx):
                m = M[j]
                o, t_req_now, t_dem, alt_est = obs_l[r]
                a = m.act
                haarn = m.guard_flag and m.controller.guard.enabled
                m.rows.append((t, t_req_now * n, t_dem * n, float(thrust_acc[r] / n_sub), float(p_acc[r] / n_sub),
                               row_vals[0][r], row_vals[1][r], float(esc_in[r]), float(pitch_acc[r] / n_sub),
                               row_vals[3][r], float(mt_mean[r]), row_vals[4][r], m.surf_meas, row_vals[5][r],
                               alt_est, a.omega_sp_rpm, a.pitch_deg, a.current_limit_a, m.duty,
                               float(env_b.density_kgm3[r]), float(sc.temp_c), float(climb_acc[r] / n_sub),
                               float(v_acc[r] / n_sub), bool(haarn), False))
                if not np.isfinite(state.alt_m[r]) or not np.all(np.isfinite(state.omega_rpm[r])):
                    m.crashed, m.error = True, "FloatingPointError: plant state became non-finite"
                    stop.add(r)
                elif sc.threshold_c is not None and m.protection_s is None and m.surf_meas >= sc.threshold_c:
                    m.protection_s = t
                    if sc.stop_on_protection:
                        stop.add(r)
            if stop:
                drop(stop)
    return [m.result(sc, steps) for m in M]


def _air_now(alt_m: np.ndarray, sc: Scenario):
    """ISA pressure at each member's altitude and the air density there (scenario temperature and humidity):
    ``_environment`` for all members at once, bit-identical to it — the power of ``atmosphere.isa`` is taken
    per element with the scalar ``pow`` that its scalar path uses (numpy's array power rounds differently in
    the last bit for a few per cent of inputs). (None, None) if an altitude is outside the ISA range."""
    h = np.asarray(alt_m, dtype=float)
    if not (np.all(np.isfinite(h)) and np.all(h >= -1000.0) and np.all(h <= atmosphere.TROPOPAUSE_M)):
        return None, None
    ratio = (atmosphere.T0_K - atmosphere.LAPSE_K_PER_M * h) / atmosphere.T0_K
    e = atmosphere.PRESSURE_EXPONENT
    p = atmosphere.P0_PA * np.array([math.pow(x, e) for x in ratio.tolist()])
    return p, atmosphere.air_density(p, sc.temp_c, sc.rh_pct)


def _member_state(state: plant.PlantState, r: int) -> plant.PlantState:
    """Row ``r`` of a batched plant state as a single-vehicle state (the types :func:`run` would hold)."""
    return plant.PlantState(state.omega_rpm[r].copy(), state.pitch_deg[r].copy(), state.motor_temp_c[r].copy(),
                            state.esc_temp_c[r].copy(), float(state.soc_frac[r]), float(state.alt_m[r]),
                            float(state.vz_mps[r]), state.time_s, float(state.bus_current_a[r]), state.ground_alt_m)


def _batch_row_values(state, out, surface) -> list:
    """The state/output columns of a tick's row, for every member (as :func:`_row` computes them)."""
    return [state.omega_rpm.mean(axis=1).tolist(), out.motor_current_a.mean(axis=1).tolist(),
            state.pitch_deg.mean(axis=1).tolist(), state.motor_temp_c.max(axis=1).tolist(),
            surface.max(axis=1).tolist(), state.alt_m.tolist()]


def _sense(m: _Member, sc: Scenario, t: float, env, j: int, truth: _BatchTruth, alt_true: float,
           omega_mean: float, surface_max: float, op0, v_nom: float, ekf: AltitudeEKFBatch):
    """Sensors (newest arrived sample of each stream) and faults for member ``j``, and the EKF's inputs:
    (z_baro, gps_alt, hdop, p_meas, baro_temp, amb_t, rh, esc, surf_meas). Its filter (row ``j`` of ``ekf``)
    is restarted with the baro bias at the first GPS fix; the step itself is batched (:func:`_estimate`)."""
    sens = m.sens
    ib = sens.latest("baro", t)
    ig = sens.latest("gps", t)
    ie = sens.latest("esc", t)
    ia = sens.latest("ambient", t)
    im = sens.latest("motor_temp", t)
    S = sens.lists
    tb = S["baro"]["t"][ib] if ib >= 0 else t
    p_meas = truth.at("pressure_pa", j, tb) + S["baro"]["dp"][ib] if ib >= 0 else env.pressure_pa
    if not math.isfinite(p_meas):
        p_meas = env.pressure_pa + (S["baro"]["dp"][ib] if ib >= 0 else 0.0)
    baro_temp = sc.temp_c + (S["baro"]["dtemp"][ib] if ib >= 0 else 6.0)
    gps_alt, hdop = np.nan, np.nan
    # Every 3-D fix reaches the EKF with its HDOP, which scales the fix's noise (σ_gps = σ_gps0·HDOP) and gates its
    # innovation. The paper's HDOP < 2.0 is the *training data's* quality filter (params filters.hdop_max); applied
    # online it dropped valid fixes whenever the receiver's HDOP wandered above 2.0 (a Gauss–Markov process with a
    # 45 s correlation time: seconds at a time) and the guard then saw a GPS outage in nominal flight (issue 11).
    # A 2-D fix (fix loss: stale altitude) or a missing message is still no fix.
    if ig >= 0 and S["gps"]["keep"][ig] and S["gps"]["fix"][ig] == 3 and math.isfinite(S["gps"]["hdop"][ig]):
        if ig != getattr(sens, "_last_gps_used", -1):
            ta_ = truth.at("alt_m", j, S["gps"]["t"][ig])
            gps_alt = (ta_ if math.isfinite(ta_) else alt_true) + S["gps"]["dalt"][ig]
            hdop = S["gps"]["hdop"][ig]
            sens._last_gps_used = ig
    if ie >= 0 and math.isfinite(truth.at("omega_rpm", j, S["esc"]["t"][ie])):
        te = S["esc"]["t"][ie]
        esc = (truth.at("omega_rpm", j, te) * S["esc"]["rpm_ratio"][ie],
               truth.at("esc_input_current_a", j, te) * S["esc"]["cur_ratio"][ie],
               truth.at("voltage_v", j, te) + S["esc"]["dv"][ie],
               truth.at("motor_phase_current_a", j, te))
    else:
        esc = (omega_mean, float(op0.bus_current_a), v_nom, float(op0.current_a))
    amb_t = sc.temp_c + (S["ambient"]["dtemp"][ia] if ia >= 0 else 0.0)
    rh = sc.rh_pct + (S["ambient"]["drh"][ia] if ia >= 0 else 0.0)
    if im >= 0:
        s_true = truth.at("surface_c", j, S["motor_temp"]["t"][im])
        surf_meas = (s_true if math.isfinite(s_true) else surface_max) + S["motor_temp"]["dtemp"][im]
    else:
        surf_meas = surface_max
    m.surf_meas = surf_meas
    for f in sc.faults:
        if not f.active(t):
            continue
        if f.kind == "gps_outage":
            gps_alt = np.nan
        elif f.kind == "baro_spike":
            p_meas -= f.magnitude
        elif f.kind == "nan_sensor":
            amb_t = np.nan
        elif f.kind == "stuck_esc":
            m.stuck = m.stuck or {"esc": esc}
            esc = m.stuck["esc"]
        else:
            raise ValueError(f"scenario {sc.name}: unknown fault kind {f.kind!r}")
    z_baro = float(atmosphere.pressure_altitude(p_meas))
    if not m.bias_set and math.isfinite(gps_alt):
        ekf.reset(j, z_baro - gps_alt)
        m.bias_set = True
    if math.isfinite(gps_alt):
        m.last_gps_t = t
    return z_baro, float(gps_alt), float(hdop), p_meas, baro_temp, amb_t, rh, esc, surf_meas


def _estimate(sensed: tuple, ekf_h: float, vz_est: float) -> tuple:
    """The observation tuple (alt_est, vz_est, p_meas, baro_temp, amb_t, rh, esc, surf_meas) from a member's
    sensed values and its EKF's altitude (NaN until initialised: then the barometer's) and vertical speed."""
    alt_est = ekf_h if math.isfinite(ekf_h) else sensed[0]
    return (alt_est, vz_est) + tuple(sensed[3:])
