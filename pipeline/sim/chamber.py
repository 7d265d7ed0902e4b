"""Environmental-chamber campaigns: one motor + propeller on a six-axis load cell, exported as stand CSVs.

The rig (paper §4.3, Fig. 5d): a chamber holding temperature and pressure (control accuracy ±0.5 °C,
±0.5 kPa), a speed-controlled ESC on a bench supply, a load cell (0.1 N, ±0.5 %), a PT1000 on the motor
housing. The plant is :mod:`pipeline.physics` (quasi-steady rotor + motor + ESC at every sample via
``plant.steady_state``; winding temperature by ``thermal.temperature_after``); the rig adds only its own
behaviour:

* speed loop: ``τ_ω dω/dt = ω_cmd - ω`` (the stand controller's closed loop, ``speed_tau_s``);
* pitch mechanism: rate-limited at ``rotor.pitch_rate_deg_s`` toward the commanded pitch;
* supply: ``V = V_set - R_supply · I_bus``;
* chamber climate: set point + a constant control error + a slow Gauss–Markov wander, clipped to the
  control accuracy.

The winding temperature couples back into the losses (copper resistance), so each run is computed in two
passes: losses at the chamber temperature -> temperature trajectory -> losses at that trajectory (the
second-order residual is far below the load-cell noise).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..physics import atmosphere, plant, thermal, vehicle
from ..physics.params import PlantParams
from . import sensors as S
from ..prep.timebase import NS_PER_S
from .campaigns import ChamberCampaign


@dataclass(frozen=True)
class Schedule:
    """Commanded speed and pitch per sample, with a phase label and the static-point index (-1: none)."""

    omega_cmd_rpm: np.ndarray
    pitch_cmd_deg: np.ndarray
    phase: np.ndarray
    point: np.ndarray


def _segment(n: int, rpm: float, pitch: float, phase: str, point: int):
    return (np.full(n, rpm), np.full(n, pitch), np.full(n, phase, dtype=object), np.full(n, point))


def _round_rpm(rpm):
    return np.round(np.asarray(rpm, float) / 10.0) * 10.0        # operators set round speeds


def feasible_points(spec: ChamberCampaign, temp_c: float, pressure_kpa: float, rh_pct: float,
                    params: PlantParams) -> list[tuple[float, float]]:
    """Static (rpm, pitch) points at this condition: for each pitch the speeds giving ``thrust_n``
    (``plant.solve_omega_for_thrust``), kept where ``plant.steady_state(...).feasible`` with a warm motor:
    points beyond the current, voltage, stall or tip-Mach limits are skipped, as on a real stand."""
    thrust, pitch = np.meshgrid(np.asarray(spec.thrust_n, float), np.asarray(spec.pitch_deg, float), indexing="ij")
    rho = atmosphere.air_density(pressure_kpa * 1e3, temp_c, rh_pct)
    rpm = _round_rpm(np.nan_to_num(plant.solve_omega_for_thrust(thrust, pitch, rho, temp_c, params.rotor), nan=0.0))
    op = plant.steady_state(rpm, pitch, rho, temp_c, temp_c + 40.0, spec.supply_v, params)
    ok = np.asarray(op.feasible, dtype=bool) & (rpm > 0)
    return [(float(r), float(p)) for r, p, k in zip(rpm.ravel(), pitch.ravel(), ok.ravel()) if k]


def special_speeds(spec: ChamberCampaign, temp_c: float, pressure_kpa: float, rh_pct: float,
                   params: PlantParams) -> dict[str, object]:
    """Speeds of the step train (``steps_thrust_n`` at ``steps_pitch_deg``) and of the heat point (the
    feasible speed whose motor current is closest to ``heat_current_a`` at ``heat_pitch_deg``)."""
    rho = atmosphere.air_density(pressure_kpa * 1e3, temp_c, rh_pct)
    steps = _round_rpm(plant.solve_omega_for_thrust(np.asarray(spec.steps_thrust_n, float), spec.steps_pitch_deg,
                                                    rho, temp_c, params.rotor))
    grid = np.arange(800.0, 6000.0, 10.0)
    op = plant.steady_state(grid, spec.heat_pitch_deg, rho, temp_c, temp_c + 60.0, spec.supply_v, params)
    cost = np.abs(np.asarray(op.current_a) - spec.heat_current_a) + 1e6 * ~np.asarray(op.feasible, bool)
    return {"steps_rpm": [float(x) for x in np.nan_to_num(steps, nan=spec.idle_rpm)],
            "heat_rpm": float(grid[int(np.argmin(cost))])}


def build_schedule(spec: ChamberCampaign, points: list[tuple[float, float]], speeds: dict, scale: float,
                   rng: np.random.Generator) -> Schedule:
    """Sweep: idle warm-up, the static points in a shuffled order (settle + hold each), speed steps.
    Thermal: idle, heat at the high-current point, cool at idle. Durations (except settling) scale."""
    rate = spec.rate_hz
    n_of = lambda seconds: max(1, int(round(seconds * rate)))
    parts = [_segment(n_of(spec.idle_s), spec.idle_rpm, spec.idle_pitch_deg, "idle", -1)]
    if spec.protocol == "sweep":
        hold = max(1.0, spec.hold_s * scale)
        for k in rng.permutation(len(points)).tolist():
            r, p = points[k]
            parts.append(_segment(n_of(spec.settle_s), r, p, "settle", k))
            parts.append(_segment(n_of(hold), r, p, "hold", k))
        steps = speeds["steps_rpm"]
        for i in range(spec.n_steps):
            parts.append(_segment(n_of(spec.step_s), steps[i % len(steps)], spec.steps_pitch_deg, "step", -1))
    else:
        parts.append(_segment(n_of(max(10.0, spec.heat_s * scale)), speeds["heat_rpm"], spec.heat_pitch_deg,
                              "heat", -1))
        parts.append(_segment(n_of(max(5.0, spec.cool_s * scale)), spec.idle_rpm, spec.idle_pitch_deg, "cool", -1))
    parts.append(_segment(n_of(2.0), spec.idle_rpm, spec.idle_pitch_deg, "idle", -1))
    cols = [np.concatenate([p[i] for p in parts]) for i in range(4)]
    return Schedule(cols[0].astype(float), cols[1].astype(float), cols[2].astype(str), cols[3].astype(np.int64))


def rate_limited(target: np.ndarray, start: float, max_step: float) -> np.ndarray:
    """Follow ``target`` moving at most ``max_step`` per sample (the pitch mechanism's slew limit)."""
    out = np.empty(len(target))
    x = float(start)
    for i, t in enumerate(target.tolist()):
        x += min(max(t - x, -max_step), max_step)
        out[i] = x
    return out


def chamber_climate(n: int, dt_s: float, set_temp_c: float, set_pressure_kpa: float, rh_range, spec, rng):
    """True chamber temperature, pressure and humidity: set point + control error within accuracy."""
    t = np.arange(n) * dt_s
    lim_t, lim_p = spec.control_temp_c, spec.control_pressure_kpa
    temp = set_temp_c + np.clip(rng.uniform(-0.6, 0.6) * lim_t + S.gauss_markov(t, 0.25 * lim_t, 60.0, rng),
                                -lim_t, lim_t)
    pres = set_pressure_kpa + np.clip(rng.uniform(-0.6, 0.6) * lim_p + S.gauss_markov(t, 0.25 * lim_p, 40.0, rng),
                                      -lim_p, lim_p)
    rh = np.clip(rng.uniform(*rh_range) + S.gauss_markov(t, 1.0, 120.0, rng), 1.0, 99.0)
    return temp, pres * 1e3, rh


def simulate_run(spec: ChamberCampaign, set_temp_c: float, set_pressure_kpa: float, schedule: Schedule,
                 params: PlantParams, specs: dict, rng: np.random.Generator) -> tuple[dict, pd.DataFrame]:
    """One chamber run: returns (CSV columns, truth frame with ``t_ns`` from the run start)."""
    n = len(schedule.omega_cmd_rpm)
    dt = 1.0 / spec.rate_hz
    temp_c, pressure_pa, rh_pct = chamber_climate(n, dt, set_temp_c, set_pressure_kpa, spec.rh_pct, spec, rng)
    rho = atmosphere.air_density(pressure_pa, temp_c, rh_pct)
    omega = S.first_order_lag(schedule.omega_cmd_rpm, dt, spec.speed_tau_s)
    pitch = rate_limited(schedule.pitch_cmd_deg, schedule.pitch_cmd_deg[0], params.rotor.pitch_rate_deg_s * dt)

    def losses(winding_c, bus_v):
        return plant.steady_state(omega, pitch, rho, temp_c, winding_c, bus_v, params)

    w_start = float(temp_c[0] + rng.uniform(0.0, 3.0))       # motor at the chamber temperature, a bit warm
    winding = np.full(n, w_start)
    bus_v = np.full(n, spec.supply_v)
    for _pass in range(2):
        op = losses(winding, bus_v)
        p_loss = np.asarray(op.p_loss_w, float) * np.ones(n)
        r_th = thermal.thermal_resistance(rho, vehicle.downwash_mps(op.thrust_n, rho, params.rotor), params.thermal)
        winding = integrate_temperature(w_start, p_loss, temp_c, r_th, params.thermal.c_th_j_per_k, dt)
        bus_v = spec.supply_v - spec.supply_r_ohm * np.asarray(_bus_current(op), float)
    op = losses(winding, bus_v)
    bus_i = np.asarray(_bus_current(op), float) * np.ones(n)

    pt = specs["motor_temp"]
    surface = temp_c + pt.surface_fraction * (winding - temp_c)
    surface = S.first_order_lag(surface, dt, pt.housing_tau_s)
    stand = S.measure_stand(np.asarray(op.thrust_n, float) * np.ones(n), np.asarray(op.torque_nm, float) * np.ones(n),
                            bus_v, bus_i, omega, specs["stand"], rng)
    time_s = np.arange(n) / spec.rate_hz
    no_load_rpm = params.motor.kv_rpm_per_v * spec.supply_v
    columns = {
        "time_s": time_s,
        "esc_us": 1000.0 + 1000.0 * np.clip(schedule.omega_cmd_rpm / no_load_rpm, 0.0, 1.0),
        "thrust": stand["thrust"], "torque": stand["torque"], "voltage": stand["voltage"],
        "current": stand["current"], "rpm": stand["rpm"],
        "pitch": S.quantise(pitch + rng.normal(0.0, 0.03, n), 0.01),
        "pressure_kpa": S.quantise(pressure_pa / 1e3 + rng.normal(0.0, 0.01, n), 0.001),
        "chamber_temp": S.quantise(temp_c + rng.normal(0.0, 0.05, n), 0.01),
        "rh": S.quantise(rh_pct + rng.normal(0.0, 0.3, n), 0.1),
        "motor_temp": S.measure_pt1000(surface, pt, rng)["temperature"],
    }
    truth = pd.DataFrame({
        "t_ns": np.rint(time_s * NS_PER_S).astype(np.int64),
        "alt_m": np.asarray(atmosphere.pressure_altitude(pressure_pa), float),
        "thrust_n": np.asarray(op.thrust_n, float) * np.ones(n),
        "torque_nm": np.asarray(op.torque_nm, float) * np.ones(n),
        "omega_rpm": omega, "omega_cmd_rpm": schedule.omega_cmd_rpm,
        "pitch_deg": pitch, "pitch_cmd_deg": schedule.pitch_cmd_deg,
        "esc_input_current_a": bus_i, "motor_phase_current_a": np.asarray(op.current_a, float) * np.ones(n),
        "voltage_v": bus_v, "motor_temp_c": winding, "surface_temp_c": surface,
        "density_kgm3": np.asarray(rho, float), "pressure_pa": pressure_pa, "temp_c": temp_c, "rh_pct": rh_pct,
        "phase": schedule.phase, "point": schedule.point,
    })
    return columns, truth


def integrate_temperature(t0_c: float, p_loss_w, t_env_c, r_th, c_th: float, dt_s: float) -> np.ndarray:
    """Winding temperature at every sample, T_k = thermal.temperature_after(T_{k-1}, P_{k-1}, ...), T_0 = t0_c.

    ``temperature_after`` is affine in the start temperature, T' = a_k T + b_k, so the whole trajectory is
    the linear recursion T_k = a_{k-1} T_{k-1} + b_{k-1}, solved in closed form with cumulative products
    (a_k = exp(-dt/(R C)) lies in (0, 1]; the products stay far from underflow over one run, checked).
    """
    p_loss_w, t_env_c, r_th = (np.asarray(x, float) for x in (p_loss_w, t_env_c, r_th))
    b = np.asarray(thermal.temperature_after(0.0, p_loss_w, t_env_c, r_th, c_th, dt_s), float)
    a = np.asarray(thermal.temperature_after(1.0, p_loss_w, t_env_c, r_th, c_th, dt_s), float) - b
    log_a = np.concatenate([[0.0], np.cumsum(np.log(a[:-1]))])          # L_k = sum_{j<k} ln a_j
    if log_a[-1] < -300:
        raise FloatingPointError("thermal recursion: run too long for the closed form")
    inv = np.exp(-log_a)
    contrib = np.concatenate([[0.0], np.cumsum(b[:-1] * inv[1:])])    # sum_{j<k} b_j / A_{j+1}
    return np.exp(log_a) * (t0_c + contrib)


def _bus_current(op) -> np.ndarray:
    """Supply current: the ESC input (bus) current of the operating point."""
    for name in ("bus_current_a", "esc_bus_current_a"):
        if hasattr(op, name):
            return getattr(op, name)
    raise AttributeError("plant.steady_state result has no bus current field (bus_current_a)")


def simulate_campaign(spec: ChamberCampaign, scale: float, params: PlantParams, specs: dict,
                      rng_for, conditions: set[int] | None = None) -> list[tuple[str, dict, pd.DataFrame, dict]]:
    """Runs of a chamber campaign: ``[(session, csv columns, truth, session info)]``.

    Runs are numbered condition by condition, repeat by repeat; ``rng_for(i)`` gives run i its generator,
    so simulating a subset of ``conditions`` (indices) yields exactly the same runs as the whole.
    """
    out = []
    i = 0
    for i_cond, (temp, pres) in enumerate(spec.grid_conditions()):
        if conditions is not None and i_cond not in conditions:
            i += spec.repeats
            continue
        rh_mid = float(np.mean(spec.rh_pct))
        points = feasible_points(spec, temp, pres, rh_mid, params) if spec.protocol == "sweep" else []
        speeds = special_speeds(spec, temp, pres, rh_mid, params)
        for rep in range(spec.repeats):
            rng = rng_for(i)
            sched = build_schedule(spec, points, speeds, scale, rng)
            cols, truth = simulate_run(spec, temp, pres, sched, params, specs, rng)
            session = f"run_{i:03d}"
            truth.insert(1, "session", session)
            info = {"set_temp_c": temp, "set_pressure_kpa": pres, "repeat": rep, "protocol": spec.protocol,
                    "n_points": len(points), "duration_s": len(sched.phase) / spec.rate_hz,
                    "points": [list(p) for p in points], **speeds}
            out.append((session, cols, truth, info))
            i += 1
    return out
