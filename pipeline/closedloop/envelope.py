"""The flight envelope of each controller (issue 11, item 7): where variable pitch can honestly pay.

Four figures per controller, closed loop and static (steady state):

* ``ceiling_m_at_50kg``        highest altitude (ISA air) at which 50 kg hovers;
* ``mtom_kg_at_4000m`` / ``mtom_kg_at_4500m``   largest take-off mass that hovers at that altitude (ISA air);
* ``thermal_mass_kg_4500m_5c`` largest mass that hovers 30 min at 4500 m / 5 °C without the thermal protection
  (PT1000 reading ≥ ``evaluate.table3.threshold_c``).

*Hovers* in closed loop: not crashed, and |mean climb rate| < ``climb_tol_mps`` (0.05 m/s) over the steady
window of every seed (the common-random-number seeds of the stage), with the same altitude-hold and speed loops
as every table. Found by bisection on the mass (altitude for the ceiling) inside a bracket around the static
figure; the result is the largest value that passed (resolution ``mass_tol_kg`` / ``alt_tol_m``).

*Static* (the steady-state bound of each pitch policy on the TRUE plant, tether voltage, static current limit):
fixed-pitch controllers (pid, lookup, autopilot) at the fixed collective, variable-pitch ones (haarn*, oracle)
over the whole collective range: the largest mass whose hover thrust a feasible steady point delivers; the
thermal figure also needs some such point whose winding after 30 min (one-node thermal model from the ambient
start, motor losses at the end temperature) keeps the housing reading below the threshold.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..physics import atmosphere, plant, thermal, vehicle
from ..physics.params import G0_MPS2, PlantParams

FIXED_PITCH = ("pid", "lookup", "autopilot")
KEYS = ("ceiling_m_at_50kg", "mtom_kg_at_4000m", "mtom_kg_at_4500m", "thermal_mass_kg_4500m_5c")


@dataclass(frozen=True)
class EnvelopeConfig:
    hover_s: float = 45.0            # closed-loop hover per test point (from the neutral trim) ...
    steady_from_s: float = 25.0      # ... climb rate averaged from here (the altitude transient has settled)
    climb_tol_mps: float = 0.05
    mass_tol_kg: float = 0.5
    alt_tol_m: float = 100.0
    seeds: int = 2                   # the first seeds of the stage's common random numbers
    ceiling_mass_kg: float = 50.0
    thermal_alt_m: float = 4500.0
    thermal_temp_c: float = 5.0
    thermal_duration_s: float = 1800.0


def _air(alt_m: float, temp_c: float | None = None):
    isa = atmosphere.isa(float(alt_m))
    t = float(isa.temp_k) - 273.15 if temp_c is None else float(temp_c)
    env = plant.Environment.from_pressure(float(isa.pressure_pa), t, 40.0)
    return env, t


def static_max_thrust_n(alt_m: float, params: PlantParams, pitch_deg=None, current_limit_a: float = 80.0,
                        voltage_v: float = 44.4, temp_c: float | None = None) -> float:
    """Largest feasible steady thrust per rotor (ω grid × collective grid, or at ``pitch_deg``)."""
    env, t = _air(alt_m, temp_c)
    w = np.linspace(500.0, 7000.0, 261)[:, None]
    r = params.rotor
    d = (np.arange(r.pitch_min_deg, r.pitch_max_deg + 1e-9, 0.5) if pitch_deg is None
         else np.array([float(pitch_deg)]))[None, :]
    op = plant.steady_state(w, d, env.density_kgm3, t, t, voltage_v, params, current_limit_a=current_limit_a)
    return float(np.max(np.where(op.feasible, op.thrust_n, 0.0)))


def static_envelope(controller: str, params: PlantParams, cfg: EnvelopeConfig, threshold_c: float,
                    current_limit_a: float = 80.0) -> dict:
    pitch = params.vehicle.fixed_pitch_deg if controller in FIXED_PITCH else None
    n = params.vehicle.n_rotors
    mass = lambda t_rotor: float(t_rotor * n / G0_MPS2)
    out = {"mtom_kg_at_4000m": mass(static_max_thrust_n(4000.0, params, pitch, current_limit_a)),
           "mtom_kg_at_4500m": mass(static_max_thrust_n(4500.0, params, pitch, current_limit_a))}
    need = cfg.ceiling_mass_kg * G0_MPS2 / n
    lo, hi = 0.0, 11000.0
    while hi - lo > 50.0:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if static_max_thrust_n(mid, params, pitch, current_limit_a) >= need else (lo, mid)
    out["ceiling_m_at_50kg"] = lo
    out["thermal_mass_kg_4500m_5c"] = _static_thermal_mass(params, pitch, cfg, threshold_c, current_limit_a)
    return out


def _static_thermal_mass(params: PlantParams, pitch, cfg: EnvelopeConfig, threshold_c: float,
                         current_limit_a: float) -> float:
    from ..sim.sensors import sensor_specs

    f_surf = sensor_specs(None)["motor_temp"].surface_fraction
    env, t = _air(cfg.thermal_alt_m, cfg.thermal_temp_c)
    n = params.vehicle.n_rotors
    r = params.rotor
    grid = np.arange(r.pitch_min_deg, r.pitch_max_deg + 1e-9, 0.5) if pitch is None else np.array([float(pitch)])

    def ok(m):
        """Some feasible collective of the policy keeps the 30-min housing reading below the threshold."""
        t_rotor = m * G0_MPS2 / n
        tm = np.full(len(grid), t)
        for _ in range(3):            # the loss at the end temperature (resistance rises with temperature)
            w = plant.solve_omega_for_thrust(t_rotor, grid, env.density_kgm3, t, r)
            op = plant.steady_state(np.nan_to_num(w, nan=0.0), grid, env.density_kgm3, t, tm, 44.4, params,
                                    current_limit_a=current_limit_a)
            v_dw = vehicle.downwash_mps(op.thrust_n, env.density_kgm3, r)
            r_th = thermal.thermal_resistance(env.density_kgm3, v_dw, params.thermal)
            tm = np.asarray(thermal.temperature_after(t, op.p_loss_w, t, r_th, params.thermal.c_th_j_per_k,
                                                      cfg.thermal_duration_s), float)
        good = np.isfinite(w) & np.asarray(op.feasible, bool)
        return bool(np.any(good & (t + f_surf * (tm - t) < threshold_c)))

    lo, hi = 20.0, 140.0
    if not ok(lo):
        return float("nan")
    while hi - lo > 0.25:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


# ------------------------------------------------------------------------------------------- closed loop
def _hover_ok(results, steady_from_s: float, tol: float) -> bool:
    from ..evaluate import _climb_rate

    for r in results:
        if r.crashed or r.protection_s is not None:
            return False
        d = r.ticks[(r.ticks.t_s >= steady_from_s) & ~r.ticks.leap]
        c = _climb_rate(d)
        if not np.isfinite(c) or abs(c) >= tol:
            return False
    return True


def closed_loop_envelope(controllers, static: dict, run_units, ecfg: EnvelopeConfig, stage_cfg: dict,
                         seeds: list[int], rounds: int = 5) -> dict:
    """Bisection of the four figures for every controller at once: each round is one batch of work units
    (scenario, [(controller, seed)...]) given to ``run_units`` (the stage's worker pool), one per
    (controller, figure). Brackets: masses [static − 24 kg, static + 1 kg], ceiling [2000 m, static + 200 m]."""
    from ..scenarios import Scenario

    t3 = stage_cfg["table3"]
    common = {"dt_plant_s": stage_cfg["dt_plant_s"], "gust_sigma_mps": stage_cfg["gust_sigma_mps"],
              "tether_voltage_v": 44.4}

    def scenario(key, value):
        if key == "ceiling_m_at_50kg":
            isa_t = float(atmosphere.isa(value).temp_k) - 273.15
            return Scenario(f"env_ceiling_{value:.0f}", value, isa_t, ecfg.hover_s, mass_kg=ecfg.ceiling_mass_kg,
                            table="envelope", **common)
        if key == "thermal_mass_kg_4500m_5c":
            return Scenario(f"env_thermal_{value:.2f}", ecfg.thermal_alt_m, ecfg.thermal_temp_c,
                            ecfg.thermal_duration_s, mass_kg=value, leap=t3["leap"], threshold_c=t3["threshold_c"],
                            stop_on_protection=True, table="envelope", **common)
        alt = 4000.0 if key == "mtom_kg_at_4000m" else 4500.0
        isa_t = float(atmosphere.isa(alt).temp_k) - 273.15
        return Scenario(f"env_mtom_{alt:.0f}_{value:.2f}", alt, isa_t, ecfg.hover_s, mass_kg=value, table="envelope",
                        **common)

    br = {}
    for c in controllers:
        for k in KEYS:
            s0 = static[c][k]
            if not np.isfinite(s0):
                br[(c, k)] = [np.nan, np.nan]
            elif k == "ceiling_m_at_50kg":
                br[(c, k)] = [2000.0, min(s0 + 200.0, 10500.0)]
            else:
                br[(c, k)] = [max(s0 - 24.0, 20.0), s0 + 1.0]
    passed = {ck: None for ck in br}
    for _ in range(rounds):
        todo = [(ck, 0.5 * (lo + hi)) for ck, (lo, hi) in br.items() if np.isfinite(lo)]
        units = [(scenario(k, v), [(c, s) for s in seeds]) for (c, k), v in todo]
        for ((c, k), v), res in zip(todo, run_units(units)):
            frm = ecfg.steady_from_s if k != "thermal_mass_kg_4500m_5c" else float(t3["leap"]["settle_s"]) / 2
            if _hover_ok(res, frm, ecfg.climb_tol_mps):
                br[(c, k)][0] = v
                passed[(c, k)] = v
            else:
                br[(c, k)][1] = v
    out = {c: {} for c in controllers}
    for (c, k), v in passed.items():
        # the bracket's lower end is reported only if some test point passed (else: below the bracket)
        out[c][k] = float(v) if v is not None else float("nan")
    return out
