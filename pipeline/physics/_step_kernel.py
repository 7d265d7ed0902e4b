"""Compiled kernel of :func:`pipeline.physics.plant.step`: the whole closed-loop step for a batch of vehicles.

The equations are those of the :mod:`pipeline.physics.plant` docstring, written out for scalars in the
same order of operations as the numpy reference ``plant._step_reference`` (which calls the part modules
:mod:`.motor`, :mod:`.esc`, :mod:`.battery`, :mod:`.thermal`, :mod:`.vehicle`). The rotor loads come from
the one BEMT kernel, :func:`pipeline.physics.rotor._bemt_kernel`, called from here (not copied).

Per vehicle m (rotors j = 1..n; I_bus^- is the previous step's bus current, used only as the seed):

    R_w,j = R20 (1 + alpha_cu (T_m,j - 20)),   E_j = Kt omega_j,   d_j = clip(duty_j, 0, d_max)
    V_bus: Newton on g(V) = V - OCV(SOC) + R_pack I_bus(V) = 0 from max(OCV - R_pack I_bus^-, OCV/2)
           (at most 4 iterations, stop when |dV| < 1e-9; a tether fixes V_bus)
    I_j = clip((d_j V_bus - E_j)/R_w,j, 0, I_lim,j),   V_m,j = E_j + I_j R_w,j (0 when I_j = 0)
    omega_j' = max(omega_j + dt a_j/(1 - dt da_j/domega), 0)     (linearised backward Euler)
    pitch, motor/ESC temperatures, SOC, v_z, altitude: as in the plant docstring.

Why the part formulas are repeated here: the numpy part functions cannot be called from compiled code.
The equality with the reference is guarded twice: tests/test_physics_step_fast.py (random states and
1000-step trajectories, <= 1e-9 relative) and a once-per-process self-check in ``plant`` that falls back
to a freshly compiled kernel (numba's on-disk cache does not notice edits to rotor.py) or raises.

Identical rotors: a vehicle whose n rotors have the same inputs (every ``R_*`` row, bit for bit: the closed
loop sends one command to all six) gets one BEMT point (:func:`bemt_points`, speed and collective equal suffice)
and one rotor's motor/ESC/thermal computation, copied to the others, with every sum over rotors still adding its
n (equal) terms in rotor order: the same bits as n evaluations (tests/test_physics_step_fast.py). Any rotor
different (a motor fault, a hotter winding, another current limit) and the vehicle is computed rotor by rotor.
:func:`tick_kernel` runs the plant steps of one closed-loop control tick (harness._Batch) in one call.

Layouts (all float64, C order): ``rot_in`` (N_ROT_IN, M*n) per-rotor inputs, ``rot_out`` (N_ROT_OUT, M*n),
``flag_out`` (2, M*n) bool, with rotor j of vehicle m in column m*n + j; ``veh_in`` (N_VEH_IN*M,) and
``veh_out`` (N_VEH_OUT*M,) per-vehicle fields, field f of vehicle m at f*M + m (flat, so that one vehicle
needs no reshape); the field indices are the module constants below. ``prm`` is the flat parameter vector of
:func:`flat_params` (indices ``P_*``).
"""
from __future__ import annotations

import math

import numba
import numpy as np

from . import rotor
from .params import G0_MPS2, RHO0_KGM3, PlantParams

# per-rotor inputs
R_OMEGA_RPM, R_PITCH_DEG, R_MOTOR_TEMP_C, R_ESC_TEMP_C, R_DUTY, R_PITCH_CMD_DEG, R_CURRENT_LIMIT_A = range(7)
N_ROT_IN = 7
# per-vehicle inputs
(V_SOC, V_ALT_M, V_VZ_MPS, V_BUS_CURRENT_A, V_GROUND_ALT_M, V_DENSITY, V_TEMP_C, V_GUST_MPS,
 V_TILT_DEG) = range(9)
N_VEH_IN = 9
# per-rotor outputs (float); the bool flags are (current_limited, stalled)
(O_OMEGA_RPM, O_PITCH_DEG, O_MOTOR_TEMP_C, O_ESC_TEMP_C, O_THRUST_N, O_TORQUE_NM, O_CURRENT_A, O_VOLTAGE_V,
 O_DUTY, O_P_SHAFT_W, O_MOTOR_LOSS_W, O_ESC_LOSS_W, O_TIP_MACH) = range(13)
N_ROT_OUT = 13
F_LIMITED, F_STALLED = range(2)
# per-vehicle outputs
(W_BUS_VOLTAGE_V, W_BUS_CURRENT_A, W_P_ELEC_W, W_TOTAL_THRUST_N, W_AZ_MPS2, W_SOC, W_ALT_M,
 W_VZ_MPS) = range(8)
N_VEH_OUT = 8

# flat parameter vector
(P_KT, P_R20, P_ALPHA_CU, P_K_H, P_K_E, P_OMEGA_S, P_INERTIA, P_PITCH_MIN, P_PITCH_MAX, P_PITCH_TAU,
 P_PITCH_RATE, P_ALPHA_STALL_DEG, P_DISK_AREA, P_R_ON, P_K_SWITCH, P_P_FIXED, P_MAX_DUTY, P_ESC_I_LIMIT,
 P_TETHERED, P_TETHER_V, P_N_SERIES, P_R_PACK, P_CHARGE_AS, P_R_NAT, P_R_FORCED, P_M_NAT, P_M_FORCED,
 P_N_FORCED, P_V_REF, P_C_TH, P_ESC_R_NAT, P_ESC_R_FORCED, P_ESC_C_TH, P_MASS, P_DRAG_AREA) = range(35)
N_PRM = 35


class KernelConstants:
    """Everything the kernel needs from one ``PlantParams``, extracted once (see :func:`constants_for`)."""

    __slots__ = ("params", "prm", "ocv_soc", "ocv_cell_v", "stations", "bemt", "n_rotors")

    def __init__(self, params: PlantParams):
        self.params = params
        self.prm = flat_params(params)
        bp = params.battery
        self.ocv_soc = np.ascontiguousarray(bp.ocv_soc, dtype=float)
        self.ocv_cell_v = np.ascontiguousarray(bp.ocv_cell_v, dtype=float)
        consts = rotor._kernel_constants(params.rotor)
        if len(consts) != 21 or np.ndim(consts[3]) != 1:
            raise RuntimeError("rotor._kernel_constants changed its layout; update the _bemt_kernel call in "
                               "pipeline/physics/_step_kernel.py")
        # (radius, chord, n_blades, r, dr, i75, w75, twist, ..., n_iter): the station array apart, the rest
        # as floats (i75 and n_iter are cast back to int in the kernel)
        self.stations = np.ascontiguousarray(consts[3], dtype=float)
        self.bemt = np.array([float(c) for i, c in enumerate(consts) if i != 3], dtype=float)
        self.n_rotors = int(params.vehicle.n_rotors)


def flat_params(params: PlantParams) -> np.ndarray:
    """The scalar parameters in the ``P_*`` order, each computed exactly as the reference computes it."""
    mp, rp, ep, bp, tp, vp = params.motor, params.rotor, params.esc, params.battery, params.thermal, params.vehicle
    prm = np.empty(N_PRM)
    prm[P_KT] = mp.kt_nm_per_a
    prm[P_R20] = mp.r20_ohm
    prm[P_ALPHA_CU] = mp.alpha_cu_per_k
    prm[P_K_H] = mp.k_h_nm
    prm[P_K_E] = mp.k_e_nms
    prm[P_OMEGA_S] = mp.friction_omega_rad_s
    prm[P_INERTIA] = rp.inertia_kgm2 + mp.rotor_inertia_kgm2
    prm[P_PITCH_MIN] = rp.pitch_min_deg
    prm[P_PITCH_MAX] = rp.pitch_max_deg
    prm[P_PITCH_TAU] = rp.pitch_tau_s
    prm[P_PITCH_RATE] = rp.pitch_rate_deg_s
    prm[P_ALPHA_STALL_DEG] = rp.alpha_stall_deg
    prm[P_DISK_AREA] = rp.disk_area_m2
    prm[P_R_ON] = ep.r_on_ohm
    prm[P_K_SWITCH] = ep.k_switch
    prm[P_P_FIXED] = ep.p_fixed_w
    prm[P_MAX_DUTY] = ep.max_duty
    prm[P_ESC_I_LIMIT] = ep.current_limit_a
    prm[P_TETHERED] = 0.0 if bp.tether_voltage_v is None else 1.0
    prm[P_TETHER_V] = 0.0 if bp.tether_voltage_v is None else float(bp.tether_voltage_v)
    prm[P_N_SERIES] = bp.n_series
    prm[P_R_PACK] = bp.r_internal_ohm / bp.n_parallel
    prm[P_CHARGE_AS] = 3600.0 * bp.capacity_ah * bp.n_parallel
    prm[P_R_NAT] = tp.r_nat_k_per_w
    prm[P_R_FORCED] = tp.r_forced_k_per_w
    prm[P_M_NAT] = tp.nat_density_exponent
    prm[P_M_FORCED] = tp.forced_density_exponent
    prm[P_N_FORCED] = tp.forced_velocity_exponent
    prm[P_V_REF] = tp.v_ref_mps
    prm[P_C_TH] = tp.c_th_j_per_k
    prm[P_ESC_R_NAT] = tp.esc_r_nat_k_per_w
    prm[P_ESC_R_FORCED] = tp.esc_r_forced_k_per_w
    prm[P_ESC_C_TH] = tp.esc_c_th_j_per_k
    prm[P_MASS] = vp.mass_kg
    prm[P_DRAG_AREA] = vp.drag_area_m2
    prm.flags.writeable = False
    return prm


_CONSTANTS: dict[int, KernelConstants] = {}
_CONSTANTS_MAX = 256


def constants_for(params: PlantParams) -> KernelConstants:
    """Cached :class:`KernelConstants` of ``params``.

    Keyed by ``id`` with an identity check (hashing a nested dataclass costs microseconds; the entry holds a
    reference, so an id cannot be reused while cached). Parameters are frozen, so an entry never goes stale.
    """
    hit = _CONSTANTS.get(id(params))
    if hit is not None and hit.params is params:
        return hit
    if not isinstance(params, PlantParams):
        raise TypeError(f"plant.step: params must be a PlantParams, got {type(params).__name__}")
    if len(_CONSTANTS) >= _CONSTANTS_MAX:
        _CONSTANTS.clear()
    consts = KernelConstants(params)
    _CONSTANTS[id(params)] = consts
    return consts


@numba.njit(cache=True, nogil=True, inline="always")
def _thermal_resistance(rho_ratio, v_ratio, m_nat, m_forced, n_forced, r_nat, r_forced):
    """1/R_th = (rho/rho0)^m_nat / R_nat + (rho/rho0)^m (v/v_ref)^n / R_forced (thermal._resistance)."""
    return 1.0 / (rho_ratio ** m_nat / r_nat + rho_ratio ** m_forced * v_ratio ** n_forced / r_forced)


@numba.njit(cache=True, nogil=True, inline="always")
def _same_bits(a, b):
    """a and b are the same float, sign of zero included (``==`` would equate -0.0 and 0.0)."""
    return a == b and (a != 0.0 or math.copysign(1.0, a) == math.copysign(1.0, b))


@numba.njit(cache=True, nogil=True)
def bemt_points(rot_in, m_veh, n, share_identical):
    """The BEMT evaluation points of a step: (point_of, n_points), ``point_of[k]`` the point of rotor column k.
    One point per vehicle whose n rotors have the same speed and collective (bit for bit) when
    ``share_identical``, else one per rotor."""
    point_of = np.empty(m_veh * n, dtype=np.int64)
    n_pt = 0
    for m in range(m_veh):
        base = m * n
        shared = share_identical
        if shared:
            for j in range(1, n):
                if not (_same_bits(rot_in[R_OMEGA_RPM, base + j], rot_in[R_OMEGA_RPM, base])
                        and _same_bits(rot_in[R_PITCH_DEG, base + j], rot_in[R_PITCH_DEG, base])):
                    shared = False
                    break
        for j in range(n):
            point_of[base + j] = n_pt if shared else n_pt + j
        n_pt += 1 if shared else n
    return point_of, n_pt


@numba.njit(cache=True, nogil=True, inline="always")
def rotors_identical(rot_in, base, n):
    """Rotors base..base+n-1 have the same inputs (every R_* row), bit for bit."""
    for j in range(1, n):
        for f in range(N_ROT_IN):
            if not _same_bits(rot_in[f, base + j], rot_in[f, base]):
                return False
    return True


def _step_core(rot_in, veh_in, dt, n, prm, ocv_soc, ocv_cell_v, r_st, bc, rot_out, flag_out, veh_out,
               share_identical=True):
    """The step of the module docstring for M = veh_in.shape[0] // N_VEH_IN vehicles of n rotors each.

    ``share_identical``: the rotor loads (the BEMT, most of the step's cost) are computed once per vehicle
    whose rotors all have the same speed and collective (bit for bit) and copied to its other rotors. The
    BEMT is a pure function of (speed, collective, and the vehicle's air and climb), evaluated point by
    point, so the copies are exactly what the other rotors' own evaluations give (tested against
    ``share_identical=False``); a vehicle with any rotor different has every rotor evaluated.

    One function, not split (longer than the 80 lines of the rest of ``pipeline/``): it is the numba kernel,
    written out in the order of operations of the numpy reference so the two read side by side and stay
    bit-comparable, and the once-per-process self-check in ``plant`` compares it against the reference as one
    unit."""
    m_veh = veh_in.shape[0] // N_VEH_IN
    total = m_veh * n
    kt = prm[P_KT]
    omega_s = prm[P_OMEGA_S]
    k_h = prm[P_K_H]
    k_e = prm[P_K_E]
    inertia = prm[P_INERTIA]
    r_pack = prm[P_R_PACK]
    r_on = prm[P_R_ON]
    k_sw = prm[P_K_SWITCH]
    p_fixed = prm[P_P_FIXED]

    # rotor loads of all rotors at the start-of-step state, by the rotor module's BEMT kernel
    omega_b = np.empty(total)
    for k in range(total):
        omega_b[k] = rot_in[R_OMEGA_RPM, k] * (np.pi / 30.0)
    point_of, n_pt = bemt_points(rot_in, m_veh, n, share_identical)
    omega_p = np.empty(n_pt)
    pitch_p = np.empty(n_pt)
    rho_p = np.empty(n_pt)
    tk_p = np.empty(n_pt)
    climb_p = np.empty(n_pt)
    for m in range(m_veh):
        rho = veh_in[V_DENSITY * m_veh + m]
        tk = veh_in[V_TEMP_C * m_veh + m] + 273.15
        climb = veh_in[V_VZ_MPS * m_veh + m] - veh_in[V_GUST_MPS * m_veh + m]
        for j in range(n):
            k = m * n + j
            i = point_of[k]
            omega_p[i] = omega_b[k]
            pitch_p[i] = rot_in[R_PITCH_DEG, k] * (np.pi / 180.0)
            rho_p[i] = rho
            tk_p[i] = tk
            climb_p[i] = climb
    thrust_p = np.empty(n_pt)
    torque_p = np.empty(n_pt)
    tip_mach_p = np.empty(n_pt)
    power = np.empty(n_pt)
    ct = np.empty(n_pt)
    cp = np.empty(n_pt)
    re75 = np.empty(n_pt)
    alpha75_p = np.empty(n_pt)
    rotor._bemt_kernel(omega_p, pitch_p, rho_p, tk_p, climb_p, bc[0], bc[1], bc[2], r_st, bc[3], int(bc[4]),
                       bc[5], bc[6], bc[7], bc[8], bc[9], bc[10], bc[11], bc[12], bc[13], bc[14], bc[15], bc[16],
                       bc[17], bc[18], int(bc[19]), thrust_p, torque_p, power, ct, cp, tip_mach_p, re75,
                       alpha75_p)
    thrust = rot_out[O_THRUST_N]
    torque = rot_out[O_TORQUE_NM]
    tip_mach = rot_out[O_TIP_MACH]
    alpha75 = np.empty(total)
    for k in range(total):
        i = point_of[k]
        thrust[k] = thrust_p[i]
        torque[k] = torque_p[i]
        tip_mach[k] = tip_mach_p[i]
        alpha75[k] = alpha75_p[i]

    duty = np.empty(n)
    i_lim = np.empty(n)
    r_w = np.empty(n)
    bemf = np.empty(n)
    decay_pitch = 1.0 - np.exp(-dt / prm[P_PITCH_TAU])
    max_dp = prm[P_PITCH_RATE] * dt
    for m in range(m_veh):
        base = m * n
        rho = veh_in[V_DENSITY * m_veh + m]
        t_env = veh_in[V_TEMP_C * m_veh + m]
        # one rotor's motor/ESC/thermal work when all n rotors have the same inputs (bit for bit): the other
        # rotors' values are the same operations on the same bits; every sum still adds n terms in rotor order
        same = share_identical and rotors_identical(rot_in, base, n)
        n_eval = 1 if same else n
        reps = n if same else 1
        for j in range(n_eval):
            k = base + j
            duty[j] = min(max(rot_in[R_DUTY, k], 0.0), prm[P_MAX_DUTY])
            i_lim[j] = min(rot_in[R_CURRENT_LIMIT_A, k], prm[P_ESC_I_LIMIT])
            r_w[j] = prm[P_R20] * (1.0 + prm[P_ALPHA_CU] * (rot_in[R_MOTOR_TEMP_C, k] - 20.0))
            bemf[j] = kt * omega_b[k]

        # bus voltage: Newton on V - OCV + R_pack I_bus(V) (plant._solve_bus_voltage)
        if prm[P_TETHERED] != 0.0:
            v_bus = prm[P_TETHER_V]
        else:
            soc = min(max(veh_in[V_SOC * m_veh + m], 0.0), 1.0)
            ocv = prm[P_N_SERIES] * np.interp(soc, ocv_soc, ocv_cell_v)
            v_bus = max(ocv - r_pack * veh_in[V_BUS_CURRENT_A * m_veh + m], 0.5 * ocv)
            for _ in range(4):
                p_sum = 0.0
                g_sum = 0.0
                for j in range(n_eval):
                    drive = duty[j] * v_bus - bemf[j]
                    cur = min(max(drive / r_w[j], 0.0), i_lim[j])
                    vm = bemf[j] + cur * r_w[j] if cur > 0.0 else 0.0
                    ic = max(cur, 0.0)
                    p_term = vm * cur + (ic * ic * r_on + k_sw * v_bus * ic + p_fixed)
                    g_on = drive > 0.0 and drive < i_lim[j] * r_w[j]
                    g_term = duty[j] * duty[j] / r_w[j]
                    for _r in range(reps):
                        p_sum += p_term
                        if g_on:
                            g_sum += g_term
                i_bus = p_sum / v_bus
                slope = 1.0 + r_pack * g_sum
                v_next = max(v_bus - (v_bus - ocv + r_pack * i_bus) / slope, 0.05 * ocv)
                converged = abs(v_next - v_bus) < 1e-9
                v_bus = v_next
                if converged:
                    break

        p_elec = 0.0
        total_thrust = 0.0
        for j in range(n_eval):
            k = base + j
            omega = omega_b[k]
            i_free = (duty[j] * v_bus - bemf[j]) / r_w[j]
            cur = min(max(i_free, 0.0), i_lim[j])
            limited = i_free > i_lim[j]
            conducting = (i_free > 0.0) and not limited
            vm = bemf[j] + cur * r_w[j] if cur > 0.0 else 0.0

            q = torque[k]
            q_loss = k_h * np.tanh(omega / omega_s) + k_e * omega
            accel = (kt * cur - q_loss - q) / inertia
            sech2 = 1.0 / np.cosh(omega / omega_s) ** 2
            g_el = kt * kt / r_w[j] if conducting else 0.0
            d_accel = -(g_el + k_e + k_h * sech2 / omega_s + 2.0 * q / max(omega, 1.0)) / inertia
            omega_new = max(omega + dt * accel / (1.0 - dt * d_accel), 0.0)

            pitch = rot_in[R_PITCH_DEG, k]
            pitch_cmd = min(max(rot_in[R_PITCH_CMD_DEG, k], prm[P_PITCH_MIN]), prm[P_PITCH_MAX])
            dp = (pitch_cmd - pitch) * decay_pitch
            pitch_new = pitch + min(max(dp, -max_dp), max_dp)

            p_copper = cur * cur * r_w[j]
            p_iron = q_loss * omega
            p_motor_loss = p_copper + p_iron
            ic = max(cur, 0.0)
            esc_loss = ic * ic * r_on + k_sw * v_bus * ic + p_fixed

            v_dw = np.sqrt(max(thrust[k], 0.0) / (2.0 * rho * prm[P_DISK_AREA]))
            rho_ratio = max(rho, 1e-6) / RHO0_KGM3
            v_ratio = max(v_dw, 0.0) / prm[P_V_REF]
            r_th = _thermal_resistance(rho_ratio, v_ratio, prm[P_M_NAT], prm[P_M_FORCED], prm[P_N_FORCED],
                                       prm[P_R_NAT], prm[P_R_FORCED])
            t_ss = t_env + p_motor_loss * r_th
            t_m = rot_in[R_MOTOR_TEMP_C, k]
            motor_temp_new = t_ss + (t_m - t_ss) * np.exp(-dt / (r_th * prm[P_C_TH]))
            r_esc = _thermal_resistance(rho_ratio, v_ratio, prm[P_M_NAT], prm[P_M_FORCED], prm[P_N_FORCED],
                                        prm[P_ESC_R_NAT], prm[P_ESC_R_FORCED])
            t_ss_e = t_env + esc_loss * r_esc
            t_e = rot_in[R_ESC_TEMP_C, k]
            esc_temp_new = t_ss_e + (t_e - t_ss_e) * np.exp(-dt / (r_esc * prm[P_ESC_C_TH]))
            stalled = alpha75[k] * (180.0 / np.pi) > prm[P_ALPHA_STALL_DEG]

            for r in range(reps):
                kk = k + r
                p_elec += vm * cur + esc_loss
                total_thrust += thrust[kk]

                rot_out[O_OMEGA_RPM, kk] = omega_new * (30.0 / np.pi)
                rot_out[O_PITCH_DEG, kk] = pitch_new
                rot_out[O_MOTOR_TEMP_C, kk] = motor_temp_new
                rot_out[O_ESC_TEMP_C, kk] = esc_temp_new
                rot_out[O_CURRENT_A, kk] = cur
                rot_out[O_VOLTAGE_V, kk] = vm
                rot_out[O_DUTY, kk] = vm / v_bus
                rot_out[O_P_SHAFT_W, kk] = q * omega
                rot_out[O_MOTOR_LOSS_W, kk] = p_motor_loss
                rot_out[O_ESC_LOSS_W, kk] = esc_loss
                flag_out[F_LIMITED, kk] = limited
                flag_out[F_STALLED, kk] = stalled

        bus_current = p_elec / v_bus
        soc = veh_in[V_SOC * m_veh + m]
        if prm[P_TETHERED] != 0.0:
            soc_new = soc
        else:
            soc_new = min(max(soc - bus_current * dt / prm[P_CHARGE_AS], 0.0), 1.0)
        vz = veh_in[V_VZ_MPS * m_veh + m]
        v_air = vz - veh_in[V_GUST_MPS * m_veh + m]
        lift = total_thrust * np.cos(veh_in[V_TILT_DEG * m_veh + m] * (np.pi / 180.0))
        drag = 0.5 * rho * prm[P_DRAG_AREA] * v_air * abs(v_air)
        az = (lift - drag) / prm[P_MASS] - G0_MPS2
        vz_new = vz + az * dt
        alt_new = veh_in[V_ALT_M * m_veh + m] + vz_new * dt
        ground = veh_in[V_GROUND_ALT_M * m_veh + m]
        if alt_new <= ground:
            alt_new = ground
            vz_new = max(vz_new, 0.0)
        veh_out[W_BUS_VOLTAGE_V * m_veh + m] = v_bus
        veh_out[W_BUS_CURRENT_A * m_veh + m] = bus_current
        veh_out[W_P_ELEC_W * m_veh + m] = p_elec
        veh_out[W_TOTAL_THRUST_N * m_veh + m] = total_thrust
        veh_out[W_AZ_MPS2 * m_veh + m] = az
        veh_out[W_SOC * m_veh + m] = soc_new
        veh_out[W_ALT_M * m_veh + m] = alt_new
        veh_out[W_VZ_MPS * m_veh + m] = vz_new


step_kernel = numba.njit(cache=True, nogil=True)(_step_core)


def fresh_kernel():
    """The same kernel compiled without the on-disk cache (used when the cached one is stale)."""
    return numba.njit(cache=False, nogil=True)(_step_core)


# rows of ``tick_kernel``'s per-step truth record (harness._BatchTruth columns, in its order)
(T_PRESSURE, T_ALT, T_OMEGA, T_ESC_IN_CURRENT, T_MOTOR_CURRENT, T_VOLTAGE, T_SURFACE) = range(7)
N_TRUTH = 7


@numba.njit(cache=True, nogil=True, inline="always")
def _row_mean(a, row, base, n):
    """``a[row, base:base+n].mean()`` as numpy's axis-1 reduction of a (B, n) array adds it: in rotor order."""
    s = a[row, base]
    for j in range(1, n):
        s += a[row, base + j]
    return s / n


@numba.njit(cache=True, nogil=True)
def _record_step(rot_in, veh_in, rot_out, veh_out, n, m_veh, surface, rows, step_idx, truth, sums, acc_rot,
                 acc_veh, with_acc, f_surf, temp_c, decay, pressure):
    """The harness's per-step bookkeeping after one plant step (harness._Batch._advance, same operations):
    the housing-surface lag, the truth record at ``step_idx``, the tick sums and the window's burst sums."""
    for m in range(m_veh):
        row = rows[m]
        base = m * n
        s_max = 0.0
        e_sum = 0.0
        for j in range(n):
            k = base + j
            target = temp_c + f_surf * (rot_in[R_MOTOR_TEMP_C, k] - temp_c)
            surf = target - (target - surface[k]) * decay
            surface[k] = surf
            if j == 0 or not (s_max >= surf or s_max != s_max):      # np.maximum's choice (NaN propagates)
                s_max = surf
            v_bus = veh_out[W_BUS_VOLTAGE_V * m_veh + m]
            if not (v_bus >= 1e-9 or v_bus != v_bus):                   # np.maximum(v, 1e-9)
                v_bus = 1e-9
            e = (rot_out[O_VOLTAGE_V, k] * rot_out[O_CURRENT_A, k] + rot_out[O_ESC_LOSS_W, k]) / v_bus
            e_sum = e if j == 0 else e_sum + e
            if with_acc:
                acc_rot[0, row, j] += rot_out[O_MOTOR_LOSS_W, k]
                acc_rot[1, row, j] += rot_out[O_ESC_LOSS_W, k]
                acc_rot[2, row, j] += rot_out[O_THRUST_N, k]
        climb = veh_in[V_VZ_MPS * m_veh + m] - veh_in[V_GUST_MPS * m_veh + m]
        truth[T_PRESSURE, row, step_idx] = pressure[m]
        truth[T_ALT, row, step_idx] = veh_in[V_ALT_M * m_veh + m]
        truth[T_OMEGA, row, step_idx] = _row_mean(rot_in, R_OMEGA_RPM, base, n)
        truth[T_ESC_IN_CURRENT, row, step_idx] = e_sum / n
        truth[T_MOTOR_CURRENT, row, step_idx] = _row_mean(rot_out, O_CURRENT_A, base, n)
        truth[T_VOLTAGE, row, step_idx] = veh_out[W_BUS_VOLTAGE_V * m_veh + m]
        truth[T_SURFACE, row, step_idx] = s_max
        if with_acc:
            acc_veh[0, row] += veh_out[W_BUS_CURRENT_A * m_veh + m]
            acc_veh[1, row] += climb
            acc_veh[2, row] += 1.0
        sums[0, m] = sums[0, m] + veh_out[W_TOTAL_THRUST_N * m_veh + m]
        sums[1, m] = sums[1, m] + veh_out[W_P_ELEC_W * m_veh + m]
        sums[2, m] = sums[2, m] + climb
        sums[3, m] = sums[3, m] + veh_out[W_BUS_VOLTAGE_V * m_veh + m]
        sums[4, m] = sums[4, m] + _row_mean(rot_in, R_PITCH_DEG, base, n)


@numba.njit(cache=True, nogil=True)
def tick_kernel(rot_in, veh_in, dt, n_steps, n, prm, ocv_soc, ocv_cell_v, r_st, bc, rot_out, flag_out, veh_out,
                rig, rig_alt, pressure, surface, rows, step_idx, truth, sums, acc_rot, acc_veh, with_acc, f_surf,
                temp_c, decay):
    """``n_steps`` plant steps of one control tick of the closed-loop harness (harness._Batch._advance) in one
    call: :func:`step_kernel` per step (commands held), the new state fed back into ``rot_in``/``veh_in`` (in the
    rig, v_z = 0 and the altitude clamped after every step), then :func:`_record_step`. ``rot_out``/``flag_out``/
    ``veh_out`` hold the last step's outputs; ``rot_in``/``veh_in`` the tick's end state. ``pressure`` (M,) the
    held air's pressure (truth record); ``surface`` is the
    (M*n,) housing-surface temperature, updated in place; ``truth`` (N_TRUTH, members, steps) the harness's truth
    record, written at column ``step_idx[s]`` of member ``rows[m]``; ``sums`` (5, M) the tick sums (thrust,
    p_elec, climb, bus voltage, mean pitch); ``acc_rot`` (3, members, n) / ``acc_veh`` (3, members) the window's
    burst sums (motor loss, ESC loss, thrust / bus current, climb, steps), added when ``with_acc``."""
    m_veh = veh_in.shape[0] // N_VEH_IN
    for s in range(n_steps):
        step_kernel(rot_in, veh_in, dt, n, prm, ocv_soc, ocv_cell_v, r_st, bc, rot_out, flag_out, veh_out)
        for f in range(4):          # O_OMEGA_RPM..O_ESC_TEMP_C are R_OMEGA_RPM..R_ESC_TEMP_C
            for k in range(m_veh * n):
                rot_in[f, k] = rot_out[f, k]
        for m in range(m_veh):
            veh_in[V_SOC * m_veh + m] = veh_out[W_SOC * m_veh + m]
            veh_in[V_BUS_CURRENT_A * m_veh + m] = veh_out[W_BUS_CURRENT_A * m_veh + m]
            if rig:
                veh_in[V_ALT_M * m_veh + m] = rig_alt
                veh_in[V_VZ_MPS * m_veh + m] = 0.0
            else:
                veh_in[V_ALT_M * m_veh + m] = veh_out[W_ALT_M * m_veh + m]
                veh_in[V_VZ_MPS * m_veh + m] = veh_out[W_VZ_MPS * m_veh + m]
        _record_step(rot_in, veh_in, rot_out, veh_out, n, m_veh, surface, rows, step_idx[s], truth, sums, acc_rot,
                     acc_veh, with_acc, f_surf, temp_c, decay, pressure)
