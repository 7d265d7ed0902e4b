"""The plant: one rotor's steady operating point, and the closed-loop step function of the vehicle.

Steady state (:func:`steady_state`, one rotor, vectorised): rotor loads at (omega, delta, rho, T)
(:mod:`.rotor`), the motor current and voltage delivering that torque (:mod:`.motor`), the ESC losses
and bus current (:mod:`.esc`), and

    p_elec = V_bus I_bus = V_m I_m + P_esc,   duty = V_m / V_bus,
    ete_g_per_w = (T / g * 1000) / p_elec     (the paper's thrust per unit energy, gram-force per watt)

with the masks
    voltage_ok: E + I R <= max_duty V_bus     current_ok: I_m <= min(I_max, ESC limit, current_limit_a)
    mach_ok:    M_tip <= tip_mach_max          pitch_ok:   pitch_min <= delta <= pitch_max
    feasible = all four and not stalled (alpha at 0.75 R below the stall angle).

Dynamics (:func:`step`, all rotors at once, dt = 0.005-0.01 s):

    V_bus = OCV(SOC) - R_pack I_bus(V_bus)      (solved by Newton, seeded with the previous step's current)
    V_m = duty V_bus;  I = clip((V_m - Kt omega)/R(T_m), 0, I_lim)
        the ESC's current limit I_lim = min(command, ESC hardware) lowers the effective duty; the lower
        clip is a non-regenerative ESC (free-wheeling)
    (J_prop + J_motor) d omega/dt = Kt I - Q_loss(omega) - Q_aero(omega, delta, rho, T, v_z - w_g)
        integrated semi-implicitly (linearised backward Euler, stable for any dt)
    delta: first order tau d delta/dt = delta_cmd - delta with the rate limit |d delta/dt| <= rate
    T_motor, T_esc: exact exponential step of C dT/dt = P_loss - (T - T_env)/R_th(rho, v_dw)
    SOC: coulomb counting of I_bus;  m dv_z/dt = sum T cos(tilt) - m g - drag (vehicle.py)

Outputs of a step are evaluated at the state at the start of the step (the currents that drove it).
:func:`step` runs one compiled kernel (:mod:`._step_kernel`) and accepts leading batch axes (independent
vehicles); ``_step_reference`` is the same step in numpy for one vehicle, against which it is tested.
"""
from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import _step_kernel, atmosphere, battery, esc, motor, rotor, thermal, vehicle
from .params import G0_MPS2, PlantParams, RotorParams


class OperatingPoint(NamedTuple):
    omega_rpm: np.ndarray
    pitch_deg: np.ndarray
    thrust_n: np.ndarray
    torque_nm: np.ndarray
    power_w: np.ndarray          # aerodynamic shaft power
    ct: np.ndarray
    cp: np.ndarray
    tip_mach: np.ndarray
    reynolds_75: np.ndarray
    alpha_75_deg: np.ndarray
    stalled: np.ndarray
    figure_of_merit: np.ndarray
    current_a: np.ndarray        # motor (DC-equivalent) current
    back_emf_v: np.ndarray
    voltage_v: np.ndarray        # motor voltage E + I R
    p_shaft_w: np.ndarray
    p_copper_w: np.ndarray
    p_iron_w: np.ndarray
    p_loss_w: np.ndarray         # motor losses
    p_motor_w: np.ndarray        # motor electrical input V I
    esc_loss_w: np.ndarray
    bus_current_a: np.ndarray
    p_elec_w: np.ndarray         # electrical power at the battery bus
    duty: np.ndarray
    ete_g_per_w: np.ndarray
    voltage_ok: np.ndarray
    current_ok: np.ndarray
    mach_ok: np.ndarray
    pitch_ok: np.ndarray
    feasible: np.ndarray


def steady_state(omega_rpm, pitch_deg, density_kgm3, temp_c, motor_temp_c, bus_voltage_v,
                 params: PlantParams, climb_mps=0.0, current_limit_a=np.inf,
                 loads: rotor.RotorLoads | None = None) -> OperatingPoint:
    """Steady operating point of one rotor + motor + ESC (all arguments broadcast).

    ``loads``: the rotor loads at exactly these arguments when the caller has them already (the label
    search's thrust solve), so that they are not evaluated twice."""
    if loads is None:
        loads = rotor.rotor_loads(omega_rpm, pitch_deg, density_kgm3, temp_c, params.rotor, climb_mps)
    mp = motor.motor_point(omega_rpm, loads.torque_nm, motor_temp_c, params.motor)
    v_bus = np.asarray(bus_voltage_v, dtype=float)
    ep = esc.esc_point(mp.current_a, mp.voltage_v, params.esc, bus_voltage_v=v_bus)
    p_elec = ep.p_in_w
    ete = (loads.thrust_n / G0_MPS2 * 1000.0) / np.maximum(p_elec, 1e-9)
    i_lim = np.minimum(np.minimum(params.motor.i_max_a, params.esc.current_limit_a),
                       np.asarray(current_limit_a, dtype=float))
    pitch = np.asarray(pitch_deg, dtype=float)
    voltage_ok = mp.voltage_v <= params.esc.max_duty * v_bus
    current_ok = mp.current_a <= i_lim
    mach_ok = loads.tip_mach <= params.rotor.tip_mach_max
    pitch_ok = (pitch >= params.rotor.pitch_min_deg) & (pitch <= params.rotor.pitch_max_deg)
    pitch_ok = np.broadcast_to(pitch_ok, loads.thrust_n.shape)
    feasible = voltage_ok & current_ok & mach_ok & pitch_ok & ~loads.stalled
    om = np.broadcast_to(np.asarray(omega_rpm, dtype=float), loads.thrust_n.shape)
    return OperatingPoint(
        om, np.broadcast_to(pitch, loads.thrust_n.shape), loads.thrust_n, loads.torque_nm, loads.power_w,
        loads.ct, loads.cp, loads.tip_mach, loads.reynolds_75, loads.alpha_75_deg, loads.stalled,
        rotor.figure_of_merit(loads, density_kgm3, params.rotor),
        mp.current_a, mp.back_emf_v, mp.voltage_v, mp.p_shaft_w, mp.p_copper_w, mp.p_iron_w, mp.p_loss_w,
        mp.p_elec_w, ep.p_loss_w, ep.bus_current_a, p_elec, mp.voltage_v / np.maximum(v_bus, 1e-9), ete,
        voltage_ok, current_ok, mach_ok, pitch_ok, feasible)


def solve_omega_for_thrust(thrust_n, pitch_deg, density_kgm3, temp_c, params: RotorParams, climb_mps=0.0,
                           n_iter: int = 8):
    """Rotor speed (rpm) giving ``thrust_n`` at collective ``pitch_deg`` (vectorised).

    Fixed point omega <- omega sqrt(T_target/T(omega)): exact if C_T were constant. C_T varies only weakly
    with speed (Reynolds, Mach) near the efficient pitches, so there the error shrinks fast: measured from the
    2500 rpm start, after the default 8 steps, <= 1e-11 relative at the pitch an ETE search picks (5 random
    conditions). Near stall and at far pitches C_T depends more on speed and the error after 8 steps can stay
    near 1e-3 (docs/scaling.md, "evaluate_baselines is mostly the oracle's exhaustive search"). NaN where the
    pitch gives no positive thrust.
    """
    target = np.asarray(thrust_n, dtype=float)
    omega = np.full(np.broadcast(target, np.asarray(pitch_deg), np.asarray(density_kgm3),
                                 np.asarray(temp_c)).shape, 2500.0)
    for _ in range(n_iter):
        t = rotor.rotor_loads(omega, pitch_deg, density_kgm3, temp_c, params, climb_mps).thrust_n
        with np.errstate(divide="ignore", invalid="ignore"):
            omega = omega * np.sqrt(np.clip(target / t, 0.25, 4.0))
        omega = np.where(t > 0, omega, np.nan)
    return omega


def best_pitch_for_thrust(thrust_n, density_kgm3, temp_c, motor_temp_c, bus_voltage_v, params: PlantParams,
                          pitch_grid_deg=None, climb_mps=0.0) -> OperatingPoint:
    """Operating point of highest ETE (least bus power) delivering ``thrust_n``, by a vectorised search.

    The grid (default: pitch range in 0.25 deg steps) is a trailing axis; omega is solved for thrust at each
    pitch. Feasible points are preferred; where none is feasible the least-power point is returned (its
    ``feasible`` mask says so).
    """
    if pitch_grid_deg is None:
        pitch_grid_deg = np.arange(params.rotor.pitch_min_deg, params.rotor.pitch_max_deg + 1e-9, 0.25)
    grid = np.asarray(pitch_grid_deg, dtype=float)
    args = [np.asarray(a, dtype=float)[..., None] for a in (thrust_n, density_kgm3, temp_c, motor_temp_c,
                                                           bus_voltage_v, climb_mps)]
    t, rho, tc, tm, vb, vc = args
    omega = solve_omega_for_thrust(t, grid, rho, tc, params.rotor, vc)
    op = steady_state(np.nan_to_num(omega, nan=0.0), grid, rho, tc, tm, vb, params, climb_mps=vc)
    cost = np.where(np.isfinite(omega), op.p_elec_w, np.inf)
    cost = np.where(op.feasible, cost, cost + 1e12)
    idx = np.argmin(cost, axis=-1)[..., None]
    om_best = np.take_along_axis(np.broadcast_to(omega, cost.shape), idx, -1)[..., 0]
    pitch_best = np.take_along_axis(np.broadcast_to(grid, cost.shape), idx, -1)[..., 0]
    return steady_state(om_best, pitch_best, rho[..., 0], tc[..., 0], tm[..., 0], vb[..., 0], params,
                        climb_mps=vc[..., 0])


# ----------------------------------------------------------------------------------------- dynamics
@dataclass(frozen=True)
class PlantState:
    """Per-rotor arrays (shape (n_rotors,)) and vehicle/battery scalars; for a batch of vehicles in
    :func:`step`, shapes (*B, n_rotors) and B."""

    omega_rpm: np.ndarray
    pitch_deg: np.ndarray
    motor_temp_c: np.ndarray
    esc_temp_c: np.ndarray
    soc_frac: float = 1.0
    alt_m: float = 0.0
    vz_mps: float = 0.0
    time_s: float = 0.0
    bus_current_a: float = 0.0          # total bus current of the previous step (battery sag)
    ground_alt_m: float = -np.inf       # the vehicle cannot descend below this altitude

    @classmethod
    def initial(cls, params: PlantParams, alt_m: float = 0.0, temp_c: float = 15.0, omega_rpm=0.0,
                pitch_deg=None, soc_frac: float = 1.0, ground_alt_m: float = -np.inf) -> "PlantState":
        n = params.vehicle.n_rotors
        pitch = params.vehicle.fixed_pitch_deg if pitch_deg is None else pitch_deg
        full = lambda v: np.full(n, float(v)) if np.ndim(v) == 0 else np.asarray(v, dtype=float).copy()
        return cls(full(omega_rpm), full(pitch), full(temp_c), full(temp_c), float(soc_frac), float(alt_m),
                   0.0, 0.0, 0.0, float(ground_alt_m))


@dataclass(frozen=True)
class Command:
    """Per-rotor commands (scalars broadcast): ESC duty 0..1, collective, ESC current limit (motor side)."""

    duty: np.ndarray | float
    pitch_cmd_deg: np.ndarray | float
    current_limit_a: np.ndarray | float = np.inf
    tilt_deg: float = 0.0               # vehicle tilt; the thrust's vertical share is cos(tilt)


@dataclass(frozen=True)
class Environment:
    density_kgm3: float
    temp_c: float
    pressure_pa: float
    rh_pct: float = 0.0
    gust_mps: float = 0.0               # vertical air velocity, positive up

    @classmethod
    def from_pressure(cls, pressure_pa: float, temp_c: float, rh_pct: float = 0.0, gust_mps: float = 0.0):
        rho = float(atmosphere.air_density(pressure_pa, temp_c, rh_pct))
        return cls(rho, float(temp_c), float(pressure_pa), float(rh_pct), float(gust_mps))

    @classmethod
    def isa(cls, alt_m: float, temp_c: float | None = None, rh_pct: float = 0.0, gust_mps: float = 0.0):
        """ISA pressure at ``alt_m``; temperature the ISA one unless given (density from both)."""
        std = atmosphere.isa(alt_m)
        t = float(std.temp_k) - 273.15 if temp_c is None else float(temp_c)
        return cls.from_pressure(float(std.pressure_pa), t, rh_pct, gust_mps)


class StepOutputs(NamedTuple):
    thrust_n: np.ndarray         # per rotor
    torque_nm: np.ndarray
    motor_current_a: np.ndarray
    motor_voltage_v: np.ndarray  # applied (after the current limit)
    duty: np.ndarray             # effective duty
    current_limited: np.ndarray
    p_shaft_w: np.ndarray
    motor_loss_w: np.ndarray
    esc_loss_w: np.ndarray
    tip_mach: np.ndarray
    stalled: np.ndarray
    bus_voltage_v: float
    bus_current_a: float         # total
    p_elec_w: float              # total at the bus
    total_thrust_n: float
    az_mps2: float


def _bus_current(v_bus, duty, back_emf, r_w, i_lim, esc_params):
    current = np.minimum(np.maximum((duty * v_bus - back_emf) / r_w, 0.0), i_lim)
    v_motor = np.where(current > 0.0, back_emf + current * r_w, 0.0)
    return float(np.sum(v_motor * current + esc.esc_loss_w(current, v_bus, esc_params))) / v_bus


def _solve_bus_voltage(state: PlantState, duty, back_emf, r_w, i_lim, params: PlantParams) -> float:
    """V_bus with V = OCV - R_pack I_bus(V) solved by Newton's method (g(V) is increasing: one root).

    Solving the loop, rather than using last step's current, keeps the step stable: the loop gain
    R_pack sum(d^2/R_w) is ~1 for a 12S pack and six low-resistance motors.
    """
    bp = params.battery
    if bp.tether_voltage_v is not None:
        return float(bp.tether_voltage_v)
    ocv = float(battery.open_circuit_voltage(state.soc_frac, bp))
    r_pack = battery.pack_resistance_ohm(bp)
    v = max(ocv - r_pack * state.bus_current_a, 0.5 * ocv)
    for _ in range(4):
        i_bus = _bus_current(v, duty, back_emf, r_w, i_lim, params.esc)
        conducting = (duty * v - back_emf > 0.0) & (duty * v - back_emf < i_lim * r_w)
        slope = 1.0 + r_pack * float(np.sum(np.where(conducting, duty * duty / r_w, 0.0)))
        v_next = max(v - (v - ocv + r_pack * i_bus) / slope, 0.05 * ocv)
        converged = abs(v_next - v) < 1e-9
        v = v_next
        if converged:     # g is piecewise linear: exact once the set of clamped rotors stops changing
            break
    return v


def _step_reference(state: PlantState, command: Command, environment: Environment, dt_s: float,
                    params: PlantParams) -> tuple[PlantState, StepOutputs]:
    """Numpy reference of :func:`step` for one vehicle (the compiled kernel is tested against it)."""
    mp, rp, ep, tp, vp = params.motor, params.rotor, params.esc, params.thermal, params.vehicle
    n = vp.n_rotors
    omega_rpm = np.asarray(state.omega_rpm, dtype=float)
    omega = omega_rpm * (np.pi / 30.0)
    pitch = np.asarray(state.pitch_deg, dtype=float)
    rho, t_env = environment.density_kgm3, environment.temp_c

    duty_cmd = np.broadcast_to(np.clip(np.asarray(command.duty, dtype=float), 0.0, ep.max_duty), (n,))
    i_lim = np.minimum(np.broadcast_to(np.asarray(command.current_limit_a, dtype=float), (n,)), ep.current_limit_a)
    kt = mp.kt_nm_per_a
    r_w = motor.winding_resistance_ohm(state.motor_temp_c, mp)
    back_emf = kt * omega
    v_bus = _solve_bus_voltage(state, duty_cmd, back_emf, r_w, i_lim, params)
    i_free = (duty_cmd * v_bus - back_emf) / r_w
    current = np.clip(i_free, 0.0, i_lim)
    limited = i_free > i_lim
    conducting = (i_free > 0.0) & ~limited
    v_motor = np.where(current > 0.0, back_emf + current * r_w, 0.0)

    climb = state.vz_mps - environment.gust_mps
    loads = rotor._loads_flat(np.ascontiguousarray(omega_rpm), np.ascontiguousarray(pitch), np.full(n, rho),
                              np.full(n, t_env), np.full(n, climb), rp)
    q_loss = motor.loss_torque_nm(omega, mp)
    inertia = rp.inertia_kgm2 + mp.rotor_inertia_kgm2
    accel = (kt * current - q_loss - loads.torque_nm) / inertia
    sech2 = 1.0 / np.cosh(omega / mp.friction_omega_rad_s) ** 2
    d_accel = -(np.where(conducting, kt * kt / r_w, 0.0) + mp.k_e_nms + mp.k_h_nm * sech2 / mp.friction_omega_rad_s
                + 2.0 * loads.torque_nm / np.maximum(omega, 1.0)) / inertia
    omega_new = np.maximum(omega + dt_s * accel / (1.0 - dt_s * d_accel), 0.0)

    pitch_cmd = np.clip(np.broadcast_to(np.asarray(command.pitch_cmd_deg, dtype=float), (n,)),
                        rp.pitch_min_deg, rp.pitch_max_deg)
    dp = (pitch_cmd - pitch) * (1.0 - np.exp(-dt_s / rp.pitch_tau_s))
    pitch_new = pitch + np.clip(dp, -rp.pitch_rate_deg_s * dt_s, rp.pitch_rate_deg_s * dt_s)

    p_copper = current * current * r_w
    p_iron = q_loss * omega
    p_motor_loss = p_copper + p_iron
    esc_loss = esc.esc_loss_w(current, v_bus, ep)
    v_dw = vehicle.downwash_mps(loads.thrust_n, rho, rp)
    r_th = thermal.thermal_resistance(rho, v_dw, tp)
    motor_temp_new = thermal.temperature_after(state.motor_temp_c, p_motor_loss, t_env, r_th, tp.c_th_j_per_k, dt_s)
    r_esc = thermal.esc_thermal_resistance(rho, v_dw, tp)
    esc_temp_new = thermal.temperature_after(state.esc_temp_c, esc_loss, t_env, r_esc, tp.esc_c_th_j_per_k, dt_s)

    p_in = v_motor * current + esc_loss
    p_elec = float(np.sum(p_in))
    bus_current = p_elec / v_bus
    soc_new = float(battery.soc_after(state.soc_frac, bus_current, dt_s, params.battery))

    total_thrust = float(np.sum(loads.thrust_n))
    az = float(vehicle.vertical_acceleration_mps2(total_thrust, state.vz_mps, environment.gust_mps, rho, vp,
                                                  command.tilt_deg))
    vz_new = state.vz_mps + az * dt_s
    alt_new = state.alt_m + vz_new * dt_s
    if alt_new <= state.ground_alt_m:
        alt_new, vz_new = state.ground_alt_m, max(vz_new, 0.0)

    new_state = PlantState(omega_new * (30.0 / np.pi), pitch_new, motor_temp_new, esc_temp_new, soc_new,
                           float(alt_new), float(vz_new), state.time_s + dt_s, bus_current, state.ground_alt_m)
    out = StepOutputs(loads.thrust_n, loads.torque_nm, current, v_motor, v_motor / v_bus, limited,
                      loads.torque_nm * omega, p_motor_loss, esc_loss, loads.tip_mach, loads.stalled,
                      v_bus, bus_current, p_elec, total_thrust, az)
    return new_state, out


# the kernel's input rows (pipeline/physics/_step_kernel.py R_* and V_* order), named for error messages
_ROTOR_FIELDS = ("state.omega_rpm", "state.pitch_deg", "state.motor_temp_c", "state.esc_temp_c", "command.duty",
                 "command.pitch_cmd_deg", "command.current_limit_a")
_VEHICLE_FIELDS = ("state.soc_frac", "state.alt_m", "state.vz_mps", "state.bus_current_a", "state.ground_alt_m",
                   "environment.density_kgm3", "environment.temp_c", "environment.gust_mps", "command.tilt_deg")
_kernel = None          # the verified compiled kernel (chosen on the first call, see _verified_kernel)


def _fill(dest: np.ndarray, values: list, names: tuple, target: str) -> None:
    """``dest[i] = values[i]`` for each field; a value that does not broadcast is named in the error."""
    for i, value in enumerate(values):
        try:
            dest[i] = value
        except (ValueError, TypeError) as exc:
            raise ValueError(f"plant.step: {names[i]} of shape {np.shape(value)} does not broadcast to "
                             f"{target}: {exc}") from None


def step(state: PlantState, command: Command, environment: Environment, dt_s: float,
         params: PlantParams) -> tuple[PlantState, StepOutputs]:
    """Advance the plant by ``dt_s`` seconds (see the module docstring for the equations).

    Batches: the per-rotor fields (``PlantState.omega_rpm, pitch_deg, motor_temp_c, esc_temp_c`` and
    ``Command.duty, pitch_cmd_deg, current_limit_a``) may carry leading batch axes, shape (*B, n_rotors)
    (scalars and (n_rotors,) arrays broadcast), and the per-vehicle fields (the state's scalars, the
    ``Environment`` fields, ``Command.tilt_deg``) may be arrays of shape B. Each batch element is an
    independent vehicle with the same ``params`` and ``dt_s``. The per-rotor outputs then have shape
    (*B, n_rotors) and the per-vehicle ones shape B; without batch axes they are (n_rotors,) arrays and
    Python floats, as in the reference. ``time_s`` and ``ground_alt_m`` pass through as given.

    Implementation: one compiled kernel (:mod:`._step_kernel`) over all vehicles and rotors, equal to the
    numpy reference ``_step_reference`` within 1e-9 (tested). Its cost is the BEMT, ~6 us per rotor (see
    :mod:`.rotor`) — once per vehicle whose rotors have identical inputs, see :mod:`._step_kernel` — plus ~10 us
    of Python per call, so batching vehicles amortises the per-call part.
    """
    kc = _step_kernel.constants_for(params)
    n = kc.n_rotors
    rotor_vals = [state.omega_rpm, state.pitch_deg, state.motor_temp_c, state.esc_temp_c,
                  command.duty, command.pitch_cmd_deg, command.current_limit_a]
    vehicle_vals = [state.soc_frac, state.alt_m, state.vz_mps, state.bus_current_a, state.ground_alt_m,
                    environment.density_kgm3, environment.temp_c, environment.gust_mps, command.tilt_deg]
    batch = _batch_shape(rotor_vals, vehicle_vals)
    rot_in = np.empty((_step_kernel.N_ROT_IN,) + batch + (n,))
    _fill(rot_in, rotor_vals, _ROTOR_FIELDS, f"the (batch..., n_rotors) shape {batch + (n,)}")
    if batch:
        veh_in = np.empty((_step_kernel.N_VEH_IN,) + batch)
        _fill(veh_in, vehicle_vals, _VEHICLE_FIELDS, f"the batch shape {batch}")
        m_veh = veh_in[0].size
        rot_flat = rot_in.reshape(_step_kernel.N_ROT_IN, m_veh * n)
    else:
        try:
            veh_in = np.array(vehicle_vals, dtype=float)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"plant.step: the vehicle-level fields {_VEHICLE_FIELDS} must be numbers: "
                             f"{exc}") from None
        rot_flat = rot_in
    try:
        dt = float(dt_s)
    except (TypeError, ValueError):
        raise ValueError(f"plant.step: dt_s must be a scalar number of seconds, got {dt_s!r}") from None
    rot_out = np.empty((_step_kernel.N_ROT_OUT,) + batch + (n,))
    flag_out = np.empty((2,) + batch + (n,), dtype=np.bool_)
    veh_out = np.empty((_step_kernel.N_VEH_OUT,) + batch)
    kernel = _kernel if _kernel is not None else _verified_kernel()
    if batch:
        kernel(rot_flat, veh_in.reshape(-1), dt, n, kc.prm, kc.ocv_soc, kc.ocv_cell_v, kc.stations, kc.bemt,
               rot_out.reshape(_step_kernel.N_ROT_OUT, -1), flag_out.reshape(2, -1), veh_out.reshape(-1))
        v_bus, i_bus, p_elec, thrust_total, az, soc, alt, vz = veh_out
    else:
        kernel(rot_flat, veh_in, dt, n, kc.prm, kc.ocv_soc, kc.ocv_cell_v, kc.stations, kc.bemt, rot_out,
               flag_out, veh_out)
        v_bus, i_bus, p_elec, thrust_total, az, soc, alt, vz = veh_out.tolist()
    new_state = PlantState(rot_out[0], rot_out[1], rot_out[2], rot_out[3], soc, alt, vz, state.time_s + dt_s,
                           i_bus, state.ground_alt_m)
    out = StepOutputs(rot_out[4], rot_out[5], rot_out[6], rot_out[7], rot_out[8], flag_out[0], rot_out[9],
                      rot_out[10], rot_out[11], rot_out[12], flag_out[1], v_bus, i_bus, p_elec, thrust_total, az)
    return new_state, out


def step_batch(state: PlantState, command: Command, environment: Environment, dt_s: float,
               params: PlantParams) -> tuple[PlantState, StepOutputs]:
    """:func:`step` for a batch of vehicles whose fields are already arrays of the batch shapes — per-rotor state
    fields (B, n_rotors), per-rotor commands broadcasting to it (e.g. (B, 1)), per-vehicle fields (B,) or scalars
    — with the same kernel and the same inputs, so the same results (tested), without :func:`step`'s shape
    inference and checks (~half of its Python cost per call; the closed-loop harness calls it 100 times per
    simulated second)."""
    kc = _step_kernel.constants_for(params)
    n = kc.n_rotors
    b = np.shape(state.alt_m)[0]
    rot_in = np.empty((_step_kernel.N_ROT_IN, b, n))
    for i, value in enumerate((state.omega_rpm, state.pitch_deg, state.motor_temp_c, state.esc_temp_c,
                               command.duty, command.pitch_cmd_deg, command.current_limit_a)):
        rot_in[i] = value
    veh_in = np.empty((_step_kernel.N_VEH_IN, b))
    for i, value in enumerate((state.soc_frac, state.alt_m, state.vz_mps, state.bus_current_a, state.ground_alt_m,
                               environment.density_kgm3, environment.temp_c, environment.gust_mps, command.tilt_deg)):
        veh_in[i] = value
    rot_out = np.empty((_step_kernel.N_ROT_OUT, b, n))
    flag_out = np.empty((2, b, n), dtype=np.bool_)
    veh_out = np.empty((_step_kernel.N_VEH_OUT, b))
    kernel = _kernel if _kernel is not None else _verified_kernel()
    kernel(rot_in.reshape(_step_kernel.N_ROT_IN, b * n), veh_in.reshape(-1), float(dt_s), n, kc.prm, kc.ocv_soc,
           kc.ocv_cell_v, kc.stations, kc.bemt, rot_out.reshape(_step_kernel.N_ROT_OUT, -1), flag_out.reshape(2, -1),
           veh_out.reshape(-1))
    v_bus, i_bus, p_elec, thrust_total, az, soc, alt, vz = veh_out
    new_state = PlantState(rot_out[0], rot_out[1], rot_out[2], rot_out[3], soc, alt, vz, state.time_s + dt_s,
                           i_bus, state.ground_alt_m)
    out = StepOutputs(rot_out[4], rot_out[5], rot_out[6], rot_out[7], rot_out[8], flag_out[0], rot_out[9],
                      rot_out[10], rot_out[11], rot_out[12], flag_out[1], v_bus, i_bus, p_elec, thrust_total, az)
    return new_state, out


def verified_step_kernel():
    """The compiled step kernel this process uses (checked against the reference on first use; see
    :func:`_verified_kernel`): ``_step_kernel.step_kernel`` unless its on-disk cache was stale."""
    return _kernel if _kernel is not None else _verified_kernel()


def _batch_shape(rotor_vals: list, vehicle_vals: list) -> tuple:
    """Leading batch shape B: the per-rotor fields' shapes without their rotor axis and the per-vehicle
    fields' shapes, broadcast together (() for a single vehicle). Lists and tuples become arrays in place."""
    shapes = []
    for vals, rotor_axis in ((rotor_vals, 1), (vehicle_vals, 0)):
        for i, value in enumerate(vals):
            kind = type(value)
            if kind is float or kind is int:        # the common case, decided without numpy calls
                continue
            if kind is list or kind is tuple:
                value = vals[i] = np.asarray(value, dtype=float)
            ndim = getattr(value, "ndim", 0)
            if ndim > rotor_axis:
                shapes.append(value.shape[:ndim - rotor_axis])
    if not shapes:
        return ()
    try:
        return tuple(np.broadcast_shapes(*shapes))
    except ValueError:
        raise ValueError(f"plant.step: the batch shapes of the state/command/environment fields do not "
                         f"broadcast: {shapes}") from None


def _verified_kernel():
    """The compiled step kernel, checked once per process against the numpy reference.

    numba's on-disk cache of the kernel is keyed on _step_kernel.py only, so an edit of rotor.py's BEMT
    would leave a stale cached kernel; and the kernel repeats the part formulas of motor/esc/battery/
    thermal/vehicle. If the cached kernel disagrees with the reference, a freshly compiled one is tried
    (stale cache: warn and use it); if that disagrees too, the kernel and the part modules have diverged
    and this raises rather than simulate with different physics.
    """
    global _kernel
    cached = _step_kernel.step_kernel
    if _kernel_agrees(cached):
        _kernel = cached
        return _kernel
    fresh = _step_kernel.fresh_kernel()
    if _kernel_agrees(fresh):
        warnings.warn("plant.step: the on-disk numba cache of _step_kernel was stale (a physics module "
                      "changed); using a freshly compiled kernel. Delete pipeline/physics/__pycache__/"
                      "_step_kernel*.nb[ic] to refresh the cache.", RuntimeWarning, stacklevel=3)
        _kernel = fresh
        return _kernel
    raise RuntimeError("plant.step: the compiled kernel (pipeline/physics/_step_kernel.py) disagrees with the "
                       "numpy reference plant._step_reference: the part formulas were changed in one place "
                       "only; update both (tests/test_physics_step_fast.py shows where)")


def _self_check_cases():
    """A few single-vehicle steps covering normal, current-limited, voltage-limited, free-wheeling, stalled,
    tethered and ground-contact operation."""
    p = PlantParams()
    tether = p.replace(battery={"tether_voltage_v": 48.0})
    env = Environment.isa(3000.0, gust_mps=0.7)
    state = PlantState(np.array([2500.0, 3100.0, 800.0, 4200.0, 0.0, 2900.0]),
                       np.array([10.0, 14.0, 3.0, 24.0, 28.0, 8.0]),
                       np.array([40.0, 85.0, 20.0, 120.0, 5.0, 60.0]),
                       np.array([35.0, 50.0, 15.0, 90.0, 5.0, 45.0]),
                       0.62, 3000.5, -0.4, 1.0, 140.0, 3000.0)
    cmd = Command(np.array([0.45, 0.95, 0.0, 1.2, 0.6, 0.5]), np.array([11.0, 30.0, -5.0, 24.0, 10.0, 8.0]),
                  np.array([80.0, 30.0, 80.0, 200.0, 80.0, 60.0]), 7.0)
    return [(state, cmd, env, 0.01, p), (state, cmd, env, 0.005, tether)]


def _kernel_agrees(kernel) -> bool:
    global _kernel
    previous, _kernel = _kernel, kernel
    try:
        for state, cmd, env, dt, p in _self_check_cases():
            fast = step(state, cmd, env, dt, p)
            ref = _step_reference(state, cmd, env, dt, p)
            for a, b in zip(_flatten_step(*fast), _flatten_step(*ref)):
                if not np.allclose(a, b, rtol=1e-9, atol=1e-12, equal_nan=True):
                    return False
        return True
    finally:
        _kernel = previous


def _flatten_step(new_state: PlantState, out: StepOutputs) -> list:
    """The fields of a step's result as float arrays, in a fixed order (used by checks and tests)."""
    fields = [getattr(new_state, f.name) for f in dataclasses.fields(new_state)] + list(out)
    return [np.asarray(v, dtype=float) for v in fields]


def replace_state(state: PlantState, **changes) -> PlantState:
    return dataclasses.replace(state, **changes)
