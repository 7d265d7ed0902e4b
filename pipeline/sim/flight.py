"""Plateau flight campaigns: the plant flown by the pilot, then every sensor sampled on its own clock.

1. Atmosphere at the site: pressure ``p(h) = k_w · p_ISA(h)`` (a weather factor ``k_w`` per flight, so a
   barometer's ISA altitude is biased as in the field), temperature ``T_ISA(h) + ΔT`` (ΔT per flight),
   RH per flight; density from :func:`pipeline.physics.atmosphere.air_density`.
2. Dynamics: :func:`pipeline.physics.plant.step` at ``sim_rate_hz`` with the pilot's commands
   (updated at the command rate, as a flight computer loop would), from a trimmed hover at a start SOC in
   ``soc_start`` until the SOC falls below ``soc_stop`` (so every flight crosses 75 %, 70 % and 65 %).
3. Sensors: each stream samples the true signals (linear interpolation of the simulation grid) at the
   instants its own clock dictates (:mod:`.clocks`), adds its error model (:mod:`.sensors`), and is
   stamped ``publish_time`` (its clock) and ``log_time`` (FC clock at arrival).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ..physics import atmosphere, battery, plant, thermal, vehicle
from ..physics.params import PlantParams
from . import clocks as C
from . import sensors as S
from .campaigns import DEFAULT_SITE_LAT_DEG, DEFAULT_SITE_LON_DEG, FlightCampaign, SimConfig
from .pilot import AltitudeHold, plan_mission
from ..prep.timebase import NS_PER_S
from .writers import Channel
#: Streams and the RNG child each draws from (fixed order: adding a stream never reshuffles the others).
STREAMS = ("baro", "gps", "esc", "battery", "ambient", "motor_temp", "pitch", "command")


@dataclass(frozen=True)
class FlightResult:
    session: str
    channels: list
    truth: pd.DataFrame
    info: dict
    n_messages: int
    stamps: pd.DataFrame | None = None      # true instants of messages with clock faults (validation only)


def _trim(params: PlantParams, mass_kg: float, pitch_deg: float, rho: float, temp_c: float, v_bus: float):
    """Hover trim at a given pitch: rotor speed for the hover thrust, the duty that holds it, and the
    steady motor and ESC temperatures of that hover (``thermal.steady_temperature_c``)."""
    thrust = float(vehicle.thrust_required_per_rotor_n(mass_kg, 0.0, 0.0, params.vehicle))
    omega = float(plant.solve_omega_for_thrust(thrust, pitch_deg, rho, temp_c, params.rotor))
    op = plant.steady_state(omega, pitch_deg, rho, temp_c, temp_c + 30.0, v_bus, params)
    v_dw = vehicle.downwash_mps(thrust, rho, params.rotor)
    t_motor = thermal.steady_temperature_c(op.p_loss_w, temp_c, thermal.thermal_resistance(rho, v_dw, params.thermal))
    t_esc = thermal.steady_temperature_c(op.esc_loss_w, temp_c, thermal.esc_thermal_resistance(rho, v_dw, params.thermal))
    return omega, float(op.duty), float(t_motor), float(t_esc)


def _warm_start(params: PlantParams, mission, t0: float, omega0: float, soc0: float, site_alt: float,
                t_motor: float, t_esc: float, rng: np.random.Generator):
    """The plant state where the log starts: minutes after take-off (the pack is already at soc0), the motors
    part-way to their hover temperature (a few minutes of a thermal time constant of several minutes)."""
    n_rot = params.vehicle.n_rotors
    warm = rng.uniform(0.6, 0.95)
    state = plant.PlantState.initial(params, alt_m=float(mission.alt_ref_m[0]), temp_c=t0,
                                     omega_rpm=omega0, pitch_deg=float(mission.pitch_cmd_deg[0]),
                                     soc_frac=soc0, ground_alt_m=site_alt)
    return plant.replace_state(state, motor_temp_c=np.full(n_rot, t0 + warm * (t_motor - t0)),
                               esc_temp_c=np.full(n_rot, t0 + warm * (t_esc - t0)))


def _record(rec: dict, k: int, prev, out, env, *, duty_cmd, pitch_cmd_deg: float, pressure_pa: float,
            temp_c: float, rh_pct: float, current_limit_a: float) -> None:
    """Row ``k`` of the true signals: the state before the step (``prev``), the step's outputs, the command."""
    for key in ("omega_rpm", "pitch_deg", "motor_temp_c", "alt_m", "vz_mps", "soc_frac"):
        rec[key][k] = getattr(prev, key)
    for key in ("thrust_n", "torque_nm", "motor_current_a", "duty", "bus_voltage_v", "bus_current_a"):
        rec[key][k] = getattr(out, key)
    rec["esc_input_current_a"][k] = (out.motor_voltage_v * out.motor_current_a + out.esc_loss_w) / out.bus_voltage_v
    rec["duty_cmd"][k] = duty_cmd
    rec["pressure_pa"][k] = pressure_pa
    rec["temp_c"][k] = temp_c
    rec["rh_pct"][k] = rh_pct
    rec["density_kgm3"][k] = env.density_kgm3
    rec["pitch_cmd_deg"][k] = pitch_cmd_deg
    rec["current_limit_a"][k] = current_limit_a


def fly(spec: FlightCampaign, cfg: SimConfig, params: PlantParams, rng: np.random.Generator) -> dict:
    """Integrate one flight; returns the true signals on the simulation grid (dict of arrays)."""
    dt = 1.0 / cfg.sim_rate_hz
    n_max = int(spec.max_duration_s * cfg.sim_rate_hz)
    t_s = np.arange(n_max) * dt
    mission = plan_mission(spec, t_s, rng)
    site_alt = float(spec.site["alt_m"])
    weather = rng.uniform(0.992, 1.008)
    temp_off = rng.uniform(*spec.temp_offset_c)
    rh = rng.uniform(*spec.rh_pct)
    rh_series = np.clip(rh + S.gauss_markov(t_s, 2.0, 300.0, rng), 1.0, 99.0)
    temp_wander = S.gauss_markov(t_s, 0.3, 300.0, rng)
    soc0 = rng.uniform(*spec.soc_start)
    n_rot = params.vehicle.n_rotors
    attitude = np.stack([S.gauss_markov(t_s[::5], 0.006, 1.0, rng) for _ in range(n_rot)], axis=1)
    attitude -= attitude.mean(axis=1, keepdims=True)

    def air(alt_m: float, k: int):
        std = atmosphere.isa(alt_m)
        temp = float(std.temp_k) - 273.15 + temp_off + temp_wander[k]
        p = float(std.pressure_pa) * weather
        return p, temp

    p0, t0 = air(mission.alt_ref_m[0], 0)
    env = plant.Environment.from_pressure(p0, t0, rh_series[0], 0.0)
    v_bus0 = float(battery.terminal_voltage(soc0, 0.0, params.battery))
    omega0, duty0, t_motor, t_esc = _trim(params, params.vehicle.mass_kg, mission.pitch_cmd_deg[0],
                                          env.density_kgm3, t0, v_bus0)
    state = _warm_start(params, mission, t0, omega0, soc0, site_alt, t_motor, t_esc, rng)
    pilot = AltitudeHold(trim_duty=duty0)
    cmd_every = max(1, int(round(cfg.sim_rate_hz / cfg.rates_hz["command"])))

    keys_rotor = ("omega_rpm", "pitch_deg", "motor_temp_c", "thrust_n", "torque_nm", "motor_current_a",
                  "esc_input_current_a", "duty", "duty_cmd")
    keys_scalar = ("alt_m", "vz_mps", "soc_frac", "bus_voltage_v", "bus_current_a", "pressure_pa", "temp_c",
                   "rh_pct", "density_kgm3", "pitch_cmd_deg", "current_limit_a")
    rec = {k: np.empty((n_max, n_rot)) for k in keys_rotor}
    rec.update({k: np.empty(n_max) for k in keys_scalar})
    duty_cmd = np.full(n_rot, duty0)
    pitch_cmd = float(mission.pitch_cmd_deg[0])
    n = n_max
    for k in range(n_max):
        if k % cmd_every == 0:    # air data refreshed at the loop rate (the vehicle moves < 0.2 m between)
            p, temp = air(state.alt_m, k)
            calm = plant.Environment.from_pressure(p, temp, rh_series[k], 0.0)
        env = plant.Environment(calm.density_kgm3, calm.temp_c, calm.pressure_pa, calm.rh_pct,
                                float(mission.gust_mps[k]))
        if k % cmd_every == 0:
            u = pilot.duty(mission.alt_ref_m[k], mission.vz_ref_mps[k], state.alt_m, state.vz_mps, dt * cmd_every)
            duty_cmd = np.clip(u + attitude[min(k // 5, len(attitude) - 1)], 0.0, 0.95)
            pitch_cmd = float(mission.pitch_cmd_deg[k])
        command = plant.Command(duty=duty_cmd, pitch_cmd_deg=pitch_cmd, current_limit_a=spec.current_limit_a,
                                tilt_deg=float(mission.tilt_deg[k]))
        prev = state
        state, out = plant.step(state, command, env, dt, params)
        _record(rec, k, prev, out, env, duty_cmd=duty_cmd, pitch_cmd_deg=pitch_cmd, pressure_pa=p, temp_c=temp,
                rh_pct=rh_series[k], current_limit_a=spec.current_limit_a)
        if state.soc_frac < spec.soc_stop:
            n = k + 1
            break
    sig = {k: v[:n] for k, v in rec.items()}
    sig.update(t_s=t_s[:n], tilt_deg=mission.tilt_deg[:n], gust_mps=mission.gust_mps[:n],
               north_m=mission.north_m[:n], east_m=mission.east_m[:n], segment=mission.segment[:n],
               alt_ref_m=mission.alt_ref_m[:n])
    sig["meta"] = {"weather_factor": float(weather), "temp_offset_c": float(temp_off), "rh_pct": float(rh),
                   "soc_start": float(soc0), "soc_end": float(state.soc_frac), "duration_s": n * dt,
                   "mass_kg": float(params.vehicle.mass_kg)}
    return sig


def _interp(t_query_s: np.ndarray, t_s: np.ndarray, y: np.ndarray, tick_every: int | None = None) -> np.ndarray:
    """The true signal at ``t_query_s`` from the simulation grid: linear between grid points, or (``tick_every``:
    a signal the loop's duty update changes in a step, currents and the bus voltage) linear except across a
    control tick (every ``tick_every`` grid steps): there the value steps *at* the tick (the grid value at a
    tick is the one after the new duty), and the interval before it continues its own slope."""
    if y.ndim > 1:
        return np.stack([_interp(t_query_s, t_s, y[:, j], tick_every) for j in range(y.shape[1])], axis=1)
    out = np.interp(t_query_s, t_s, y)
    if not tick_every or tick_every <= 1 or len(t_s) < 3:
        return out
    dt = float(t_s[1] - t_s[0])
    i = np.clip(np.floor((t_query_s - t_s[0]) / dt).astype(np.int64), 1, len(t_s) - 2)
    before_tick = ((i + 1) % tick_every == 0) & (t_query_s >= t_s[i]) & (t_query_s < t_s[i + 1])
    frac = (t_query_s - t_s[i]) / dt
    held = y[i] + frac * (y[i] - y[i - 1])
    return np.where(before_tick, held, out)


def _sense_air(stamps, sig, spec, specs, rngs) -> list[Channel]:
    """Barometer and GNSS."""
    t_s = sig["t_s"]
    site = spec.site
    st, tq = stamps("baro")
    m = S.measure_baro(tq, _interp(tq, t_s, sig["pressure_pa"]), _interp(tq, t_s, sig["temp_c"]),
                       specs["baro"], rngs["baro"])
    out = [Channel("/sensors/baro", "haarn.Barometer",
                   {"pressure": (m["pressure"], "Pa", 2), "temperature": (m["temperature"], "degC", 2)},
                   st.log_time_ns, st.publish_time_ns, "MS5611 barometer")]
    st, tq = stamps("gps")
    m = S.measure_gps(tq, _interp(tq, t_s, sig["alt_m"]), _interp(tq, t_s, sig["north_m"]),
                      _interp(tq, t_s, sig["east_m"]), float(site.get("lat_deg", DEFAULT_SITE_LAT_DEG)),
                      float(site.get("lon_deg", DEFAULT_SITE_LON_DEG)), specs["gps"], rngs["gps"])
    keep = m.pop("keep")
    out.append(Channel("/sensors/gps", "haarn.GnssFix",
                       {"alt": (m["alt"][keep], "m MSL", 3), "lat": (m["lat"][keep], "deg", 7),
                        "lon": (m["lon"][keep], "deg", 7), "hdop": (m["hdop"][keep], "1", 2),
                        "vdop": (m["vdop"][keep], "1", 2), "fix_type": (m["fix_type"][keep], "enum 0-3", None),
                        "satellites_used": (m["satellites_used"][keep], "count", None)},
                       st.log_time_ns[keep], st.publish_time_ns[keep], "u-blox NEO-M8N"))
    return out


def _sense_power(stamps, sig, specs, rngs, tick: int) -> list[Channel]:
    """ESC telemetry (one frame per ESC on one bus: one clock) and the battery monitor; currents and the bus
    voltage step at the control tick (``tick`` grid steps)."""
    t_s = sig["t_s"]
    n_rot = sig["omega_rpm"].shape[1]
    st, tq = stamps("esc")
    omega = _interp(tq, t_s, sig["omega_rpm"])
    cur = _interp(tq, t_s, sig["esc_input_current_a"], tick)
    volt = _interp(tq, t_s, sig["bus_voltage_v"], tick)
    out = []
    for j in range(n_rot):
        m = S.measure_esc(omega[:, j], cur[:, j], volt, specs["esc"], rngs["esc"])
        out.append(Channel(f"/esc/{j}", "haarn.EscTelemetry",
                           {"rpm": (m["rpm"], "rpm", 0), "current": (m["current"], "A", 2),
                            "voltage": (m["voltage"], "V", 2)},
                           st.log_time_ns, st.publish_time_ns, "ESC telemetry (input current)"))
    st, tq = stamps("battery")
    m = S.measure_battery(_interp(tq, t_s, sig["bus_voltage_v"], tick), _interp(tq, t_s, sig["bus_current_a"], tick),
                          _interp(tq, t_s, sig["soc_frac"]), specs["battery"], rngs["battery"])
    out.append(Channel("/battery", "haarn.BatteryStatus",
                       {"voltage": (m["voltage"], "V", 2), "current": (m["current"], "A", 2),
                        "remaining": (m["remaining"], "frac 0-1", 3)},
                       st.log_time_ns, st.publish_time_ns, "battery monitor"))
    return out


def _sense_slow(stamps, sig, specs, rngs) -> list[Channel]:
    """Ambient temperature/humidity, motor housing temperatures, pitch actuator feedback."""
    t_s = sig["t_s"]
    n_rot = sig["omega_rpm"].shape[1]
    st, tq = stamps("ambient")
    dt = float(t_s[1] - t_s[0])
    amb = specs["ambient"]
    m = S.measure_ambient(_interp(tq, t_s, S.first_order_lag(sig["temp_c"], dt, amb.lag_tau_s)),
                          _interp(tq, t_s, S.first_order_lag(sig["rh_pct"], dt, amb.lag_tau_s)), amb, rngs["ambient"])
    out = [Channel("/sensors/ambient", "haarn.Ambient",
                   {"temperature": (m["temperature"], "degC", 2), "humidity": (m["humidity"], "%", 2)},
                   st.log_time_ns, st.publish_time_ns, "ambient temperature / humidity")]
    st, tq = stamps("motor_temp")
    pt = specs["motor_temp"]
    for j in range(n_rot):
        surface = sig["temp_c"] + pt.surface_fraction * (sig["motor_temp_c"][:, j] - sig["temp_c"])
        surface = S.first_order_lag(surface, dt, pt.housing_tau_s)
        m = S.measure_pt1000(np.interp(tq, t_s, surface), pt, rngs["motor_temp"])
        out.append(Channel(f"/motor_temp/{j}", "haarn.MotorTemperature", {"temperature": (m["temperature"], "degC", 2)},
                           st.log_time_ns, st.publish_time_ns, "PT1000 class A on the motor housing"))
    st, tq = stamps("pitch")
    pitch = _interp(tq, t_s, sig["pitch_deg"])
    for j in range(n_rot):
        m = S.measure_pitch(pitch[:, j], specs["pitch"], rngs["pitch"])
        out.append(Channel(f"/pitch/{j}", "haarn.PitchActuator", {"angle": (m["angle"], "deg", 2)},
                           st.log_time_ns, st.publish_time_ns, "pitch actuator feedback"))
    return out


def _sense_command(stamps, sig) -> list[Channel]:
    """The FC's own messages, logged at the loop iteration that applies them (the tick, phase 0: the duty takes
    effect on that grid step), as a flight computer logs its actuator outputs."""
    t_s = sig["t_s"]
    st, tq = stamps("command")
    idx = np.clip(np.searchsorted(t_s, tq + 1e-9, side="right") - 1, 0, len(t_s) - 1)   # 1 ns: float of a tick
    return [Channel(f"/cmd/{j}", "haarn.RotorCommand",
                    {"duty": (sig["duty_cmd"][idx, j], "frac 0-1", 4),
                     "pitch_cmd": (sig["pitch_cmd_deg"][idx], "deg", 2),
                     "current_limit": (sig["current_limit_a"][idx], "A", 1)},
                    st.log_time_ns, st.publish_time_ns, "flight-computer commands")
            for j in range(sig["omega_rpm"].shape[1])]


def sense(sig: dict, spec: FlightCampaign, cfg: SimConfig, specs: dict, t0_ns: int,
          rngs: dict[str, np.random.Generator], clocks: dict[str, C.ClockModel],
          faults: dict | None = None, fault_rngs: dict | None = None,
          stamp_log: dict | None = None) -> list[Channel]:
    """Sample every stream on its own clock and build the MCAP channels.

    ``faults`` (stream -> :class:`.clocks.ClockFaults`) applies clock faults; the true instant of every
    faulted message is then recorded in ``stamp_log`` (stream -> (publish_ns, t_true_ns))."""
    faults = faults or {}
    t_s = sig["t_s"]
    t_end_ns = t0_ns + int(round((t_s[-1] + (t_s[1] - t_s[0])) * NS_PER_S))
    tick = max(1, int(round(cfg.sim_rate_hz / cfg.rates_hz["command"])))    # grid steps per control tick

    def stamps(stream):
        f = faults.get(stream)
        st = C.sample_instants(t0_ns, t_end_ns, cfg.rates_hz[stream], clocks[stream], rngs[stream],
                               f, (fault_rngs or {}).get(stream), 0.0 if stream == "command" else None)
        if f is not None and stamp_log is not None:
            stamp_log[stream] = (st.publish_time_ns, st.t_true_ns)
        return st, (st.t_true_ns - t0_ns) / NS_PER_S

    return [*_sense_air(stamps, sig, spec, specs, rngs), *_sense_power(stamps, sig, specs, rngs, tick),
            *_sense_slow(stamps, sig, specs, rngs), *_sense_command(stamps, sig)]


def truth_frame(sig: dict, t0_ns: int, every: int) -> pd.DataFrame:
    """Truth on the FC clock, decimated from the simulation grid (``every`` steps)."""
    sl = slice(None, None, every)
    t_ns = t0_ns + np.rint(sig["t_s"][sl] * NS_PER_S).astype(np.int64)
    return pd.DataFrame({
        "t_ns": t_ns,
        "alt_m": sig["alt_m"][sl], "alt_ref_m": sig["alt_ref_m"][sl], "vz_mps": sig["vz_mps"][sl],
        "thrust_n": sig["thrust_n"][sl].mean(axis=1), "torque_nm": sig["torque_nm"][sl].mean(axis=1),
        "omega_rpm": sig["omega_rpm"][sl].mean(axis=1), "pitch_deg": sig["pitch_deg"][sl].mean(axis=1),
        "esc_input_current_a": sig["esc_input_current_a"][sl].mean(axis=1),
        "motor_phase_current_a": sig["motor_current_a"][sl].mean(axis=1),
        "motor_temp_c": sig["motor_temp_c"][sl].max(axis=1),
        "duty": sig["duty"][sl].mean(axis=1), "pitch_cmd_deg": sig["pitch_cmd_deg"][sl],
        "density_kgm3": sig["density_kgm3"][sl], "pressure_pa": sig["pressure_pa"][sl],
        "temp_c": sig["temp_c"][sl], "rh_pct": sig["rh_pct"][sl], "soc_frac": sig["soc_frac"][sl],
        "battery_voltage_v": sig["bus_voltage_v"][sl], "battery_current_a": sig["bus_current_a"][sl],
        "tilt_deg": sig["tilt_deg"][sl], "gust_mps": sig["gust_mps"][sl], "segment": sig["segment"][sl],
    })


def simulate_flight(spec: FlightCampaign, index: int, cfg: SimConfig, params: PlantParams, specs: dict,
                    seed_seq: np.random.SeedSequence, t0_ns: int) -> FlightResult:
    """One flight: dynamics, sensors, truth. ``seed_seq`` is this flight's own seed sequence."""
    children = seed_seq.spawn(1 + len(STREAMS) + 1)
    dyn_rng = np.random.default_rng(children[0])
    rngs = {s: np.random.default_rng(children[1 + i]) for i, s in enumerate(STREAMS)}
    clock_rng = np.random.default_rng(children[-1])
    clocks = {s: (C.FC_CLOCK if s == "command" else cfg.clocks.draw(clock_rng)) for s in STREAMS}
    faults = C.faults_by_stream(getattr(spec, "clock_faults", None), STREAMS)
    fault_rngs = {s: np.random.default_rng(c) for s, c in zip(STREAMS, seed_seq.spawn(len(STREAMS)))} \
        if faults else None
    stamp_log: dict = {}
    sig = fly(spec, cfg, params, dyn_rng)
    channels = sense(sig, spec, cfg, specs, t0_ns, rngs, clocks, faults, fault_rngs, stamp_log)
    session = f"flight_{index:03d}"
    truth = truth_frame(sig, t0_ns, max(1, int(round(cfg.sim_rate_hz / cfg.truth_rate_hz))))
    truth.insert(1, "session", session)
    info = dict(sig["meta"])
    info.update(t0_ns=int(t0_ns), clocks={s: {**c.to_dict(), "t_ref_ns": int(t0_ns)} for s, c in clocks.items()},
                n_sim_steps=len(sig["t_s"]))
    if faults:
        info["clock_faults"] = {s: f.to_dict() for s, f in faults.items()}
    stamps = pd.concat([pd.DataFrame({"session": session, "stream": s, "publish_ns": pub, "t_true_ns": tt})
                        for s, (pub, tt) in sorted(stamp_log.items())], ignore_index=True) if stamp_log else None
    return FlightResult(session, channels, truth, info, sum(ch.n for ch in channels), stamps)
