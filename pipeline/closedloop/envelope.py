"""The flight envelope of each controller (issue 11, item 7): where variable pitch can honestly pay.

Four figures per controller, closed loop and static (steady state), ISA air, tether voltage 44.4 V:

* ``ceiling_m_at_50kg``        highest altitude at which 50 kg hovers;
* ``mtom_kg_at_4000m`` / ``mtom_kg_at_4500m``   largest take-off mass that hovers at that altitude;
* ``thermal_mass_kg_4500m_5c`` largest mass that hovers 30 min at 4500 m / 5 °C without the thermal protection
  (PT1000 reading ≥ ``evaluate.table3.threshold_c``).

**Closed loop: thrust capacity at the saturated altitude-hold demand.** At the edge of the envelope the
altitude hold (``pipeline.control.pid.AltitudeHold``) sits on its upper clamp: it demands T_sat = m (g + a_max)/n
per rotor and the controller delivers what its limits (speed, current, collective, guard fall-back) allow; the
vehicle holds altitude iff that thrust covers the weight. Each test point is that situation without the climb
transient: the harness's ``rig`` mode (vehicle clamped, v_z = 0: no descent inflow to flatter the rotor) with the
demand stepped to T_sat at t = 0, the full loop otherwise (sensors, EKF, the controller built for mass m, speed
loop, TRUE plant). The capacity is the mean delivered thrust over [``rig_steady_from_s``, ``rig_s``] (mean over the
seeds, common random numbers), the margin ``n T̄ / (m g) − 1``. A free-hover bisection on |mean climb| is dominated
by the approach: near the edge the vehicle sinks off the neutral trim and climbs back at a few cm/s for minutes,
or limit-cycles on the clamp (tried: a 60 s hover of the oracle at 88 kg, within its capacity, swings ±6 m);
the clamped capacity is a steady state reached in ~2 s and its margin is smooth in mass and altitude.
Navigation is the same for every controller: the rig points have no altitude hold (the demand is the profile), and
the thermal hovers' hold is fed each vehicle's own EKF — the oracle's too (``pipeline.closedloop.harness._Batch._demand``);
only the oracle's set-point search sees the truth (``pipeline.control.oracle``).

Every candidate of every controller is ONE pool of batches (one per test point, all controllers × seeds as one
batch of vehicles); no sequential bisection. The figure is the zero of the margin, linearly interpolated between
the two grid points that bracket it (grid: ``mass_step_kg`` from ``min(static) − mass_below_kg`` to
``max(static) + mass_above_kg``; altitudes every ``alt_step_m`` from ``alt_min_m`` to 11 000 m, the ISA
tropopause); ``*_bracketed`` says whether it was bracketed (else: the grid's end, a censored value, or NaN below
the grid). Gusts are off in these runs (``gust_sigma_mps``, default 0): the question is capacity, and a 3-s
average of the Gauss–Markov gust moves the rotor's thrust by ~1 %.

**Thermal mass, closed loop**: free hover (altitude hold) for ``thermal_duration_s`` at each grid mass with
quasi-static leaps (``leap``, :func:`pipeline.physics.quasistatic.leap`), not stopped on protection; the peak
PT1000 reading (max over the run) is interpolated linearly to the threshold. A run that crashes or cannot hover
(ends more than ``thermal_alt_band_m`` below its start) counts as over the limit.

**Static** (the steady-state bound of each pitch policy on the TRUE plant, static current limit; no sensing, the
same truth for every controller, so no navigation asymmetry): fixed-pitch
controllers (pid, lookup, autopilot) at the fixed collective, variable-pitch ones (haarn*, oracle) over the whole
collective range: the largest mass whose hover thrust a feasible steady point delivers (refined to 1 rpm /
0.05°); the thermal figure also needs some such point whose winding after 30 min (one-node thermal model from
the ambient start, motor losses at the end temperature) keeps the housing reading below the threshold.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..physics import atmosphere, plant, quasistatic, thermal, vehicle
from ..physics.params import G0_MPS2, NOMINAL_BUS_V, PlantParams
from ..config import reject_unknown_keys, unknown_key_sentence
from ..control.pid import AltitudeHoldGains

FIXED_PITCH = ("pid", "lookup", "autopilot")
KEYS = ("ceiling_m_at_50kg", "mtom_kg_at_4000m", "mtom_kg_at_4500m", "thermal_mass_kg_4500m_5c")
MTOM_ALTS = {"mtom_kg_at_4000m": 4000.0, "mtom_kg_at_4500m": 4500.0}
ALT_MAX_M = 11000.0


@dataclass(frozen=True)
class EnvelopeConfig:
    closed_loop: bool = True         # the closed-loop figures (the static ones are always computed)
    seeds: int = 5                   # the first seeds of the stage's common random numbers
    gust_sigma_mps: float = 0.0      # capacity, not gust rejection (see the module docstring)
    rig_s: float = 6.0               # each capacity test point: demand stepped to T_sat at t = 0 ...
    rig_steady_from_s: float = 3.0   # ... thrust averaged from here (the speed loop has settled)
    mass_step_kg: float = 2.0
    mass_below_kg: float = 3.0
    mass_above_kg: float = 1.0
    alt_min_m: float = 2000.0
    alt_step_m: float = 1000.0
    ceiling_mass_kg: float = 50.0
    thermal_alt_m: float = 4500.0
    thermal_temp_c: float = 5.0
    thermal_duration_s: float = 1800.0
    thermal_seeds: int = 5
    thermal_mass_step_kg: float = 4.0
    thermal_mass_span_kg: float = 6.0   # grid from min(static) − span to max(static) + span
    leap: dict = field(default_factory=lambda: {"settle_s": 10.0, "leap_s": 120.0, "burst_s": 1.0})
    thermal_alt_band_m: float = 5.0   # a thermal hover that ends lower than this below its start fails

    @classmethod
    def from_dict(cls, d: dict | None, where: str = "params.yaml evaluate.envelope") -> "EnvelopeConfig":
        d = dict(d or {})
        reject_unknown_keys(d, cls, where)
        if "leap" in d:
            leap = dict(d["leap"] or {})
            known = ("settle_s", "leap_s", "burst_s")
            bad = [k for k in leap if k not in known]
            if bad:
                raise ValueError("; ".join(unknown_key_sentence(f"{where}.leap", k, known) for k in bad))
            d["leap"] = {**cls().leap, **leap}
        return cls(**d)


# ------------------------------------------------------------------------------------------- static
def _air(alt_m: float, temp_c: float | None = None):
    env = quasistatic.isa_environment(alt_m, temp_c)
    return env, float(env.temp_c)


def static_max_thrust_n(alt_m: float, params: PlantParams, pitch_deg=None, current_limit_a: float = 80.0,
                        voltage_v: float = NOMINAL_BUS_V, temp_c: float | None = None) -> float:
    """Largest feasible steady thrust per rotor (refined ω × collective grid, or at ``pitch_deg``)."""
    env, _ = _air(alt_m, temp_c)
    return quasistatic.max_thrust_per_rotor_n(env, params, current_limit_a, voltage_v, pitch_deg=pitch_deg)


def static_envelope(controller: str, params: PlantParams, cfg: EnvelopeConfig, threshold_c: float,
                    current_limit_a: float = 80.0) -> dict:
    pitch = params.vehicle.fixed_pitch_deg if controller in FIXED_PITCH else None
    n = params.vehicle.n_rotors
    mass = lambda t_rotor: float(t_rotor * n / G0_MPS2)
    out = {k: mass(static_max_thrust_n(a, params, pitch, current_limit_a)) for k, a in MTOM_ALTS.items()}
    need = cfg.ceiling_mass_kg * G0_MPS2 / n
    lo, hi = 0.0, ALT_MAX_M
    if static_max_thrust_n(hi, params, pitch, current_limit_a) >= need:
        lo = hi                                   # censored at the tropopause
    while hi - lo > 10.0:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if static_max_thrust_n(mid, params, pitch, current_limit_a) >= need else (lo, mid)
    out["ceiling_m_at_50kg"] = lo
    out["thermal_mass_kg_4500m_5c"] = _static_thermal_mass(params, pitch, cfg, threshold_c, current_limit_a)
    return out


def _static_thermal_mass(params: PlantParams, pitch, cfg: EnvelopeConfig, threshold_c: float,
                         current_limit_a: float) -> float:
    from ..sim.sensors import sensor_specs  # lazy: sim.sensors pulls scipy at import; only this path needs it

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
            op = plant.steady_state(np.nan_to_num(w, nan=0.0), grid, env.density_kgm3, t, tm, NOMINAL_BUS_V, params,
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
def last_zero(x, y) -> tuple[float, bool]:
    """The largest x at which ``y`` (sampled at increasing ``x``, ≥ 0 = passes) crosses from ≥ 0 to < 0 for the
    first time from the start, linearly interpolated; (x[-1], False) if it never fails (censored at the grid's
    end), (NaN, False) if the first point fails already (below the grid). Non-finite y counts as failing."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(y) & (y >= 0.0)
    if not len(x) or not ok[0]:
        return float("nan"), False
    if ok.all():
        return float(x[-1]), False
    j = int(np.argmin(ok))                   # first failing point; j − 1 passes
    y0, y1 = y[j - 1], y[j]
    if not np.isfinite(y1):
        return float(x[j - 1]), True
    return float(x[j - 1] + (x[j] - x[j - 1]) * y0 / (y0 - y1)), True


def _grid(lo: float, hi: float, step: float) -> np.ndarray:
    a = np.floor(lo / step) * step
    return np.arange(a, hi + step * 0.5 + 1e-9, step)


def envelope_points(static: dict, ecfg: EnvelopeConfig, stage_cfg: dict) -> list:
    """[(figure, x, Scenario)]: the capacity test points (rig) and the thermal hovers, one grid for every
    controller (built from the static figures of all of them)."""
    from .harness import Scenario  # lazy: the harness pulls pandas, scipy at import; only this path needs it

    common = {"dt_plant_s": stage_cfg["dt_plant_s"], "gust_sigma_mps": ecfg.gust_sigma_mps,
              "tether_voltage_v": NOMINAL_BUS_V, "table": "envelope"}
    P = PlantParams()
    n = P.vehicle.n_rotors
    a_max = _a_max_mps2()
    pts = []

    def rig(name, alt, mass):
        isa_t = float(atmosphere.isa(alt).temp_k) - 273.15
        return Scenario(name, float(alt), isa_t, ecfg.rig_s, mode="rig", mass_kg=float(mass), step_at_s=0.0,
                        step_thrust_n=float(mass) * (G0_MPS2 + a_max) / n, **common)

    for key, alt in MTOM_ALTS.items():
        vals = [s[key] for s in static.values() if np.isfinite(s[key])]
        for m in _grid(min(vals) - ecfg.mass_below_kg, max(vals) + ecfg.mass_above_kg, ecfg.mass_step_kg):
            pts.append((key, float(m), rig(f"env_mtom_{alt:.0f}_{m:.1f}", alt, m)))
    alts = np.arange(ecfg.alt_min_m, ALT_MAX_M + 1e-9, ecfg.alt_step_m)
    if alts[-1] < ALT_MAX_M:
        alts = np.append(alts, ALT_MAX_M)
    for a in alts:
        pts.append(("ceiling_m_at_50kg", float(a), rig(f"env_ceiling_{a:.0f}", a, ecfg.ceiling_mass_kg)))
    vals = [s["thermal_mass_kg_4500m_5c"] for s in static.values() if np.isfinite(s["thermal_mass_kg_4500m_5c"])]
    thr = float(stage_cfg["table3"]["threshold_c"])
    lo, hi = (min(vals), max(vals)) if vals else (40.0, 70.0)
    for m in _grid(lo - ecfg.thermal_mass_span_kg, hi + ecfg.thermal_mass_span_kg, ecfg.thermal_mass_step_kg):
        pts.append(("thermal_mass_kg_4500m_5c", float(m),
                    Scenario(f"env_thermal_{m:.1f}", ecfg.thermal_alt_m, ecfg.thermal_temp_c, ecfg.thermal_duration_s,
                             mass_kg=float(m), leap=dict(ecfg.leap), threshold_c=thr, stop_on_protection=False,
                             **common)))
    return pts


def _a_max_mps2() -> float:
    return float(AltitudeHoldGains().a_max_mps2)


def capacity_margin(results, mass_kg: float, from_s: float) -> float:
    """n·T̄/(m g) − 1 over the rig window, T̄ the mean over the seeds' window means (NaN if a run crashed)."""
    means = []
    for r in results:
        if r.crashed:
            return float("nan")
        d = r.ticks[r.ticks.t_s >= from_s]
        means.append(float(d.thrust_n.mean()))
    return float(np.mean(means) / (mass_kg * G0_MPS2) - 1.0)


def thermal_margin(results, threshold_c: float, alt_band_m: float) -> tuple[float, float]:
    """(threshold − peak PT1000 reading (°C; ≥ 0 passes), worst altitude change (m)) over the seeds. A run that
    crashed, or ended more than ``alt_band_m`` below its start (leaps freeze the altitude, so a vehicle that cannot
    hover loses height only in the full-rate windows: ~35 m at 1.4 m/s), fails (−inf). The net change, not a
    climb rate: the bursts after each leap re-equilibrate with small excursions that a rate would count."""
    worst, drop = np.inf, np.inf
    for r in results:
        d = r.ticks[~r.ticks.leap]
        dh = float(d.alt_m.iloc[-1] - d.alt_m.iloc[0]) if len(d) else float("nan")
        drop = min(drop, dh if np.isfinite(dh) else -np.inf)
        if r.crashed or not np.isfinite(dh) or dh < -alt_band_m:
            return -np.inf, drop
        worst = min(worst, threshold_c - float(np.nanmax(r.ticks.surface_meas_c)))
    return float(worst), float(drop)


def closed_loop_envelope(controllers, static: dict, run_units, ecfg: EnvelopeConfig, stage_cfg: dict,
                         seeds: list[int]) -> tuple[dict, dict]:
    """(figures by controller, detail): every test point of every controller in ONE call of ``run_units`` (the
    stage's worker pool) — work units (scenario, [(controller, seed)...]), one batch of vehicles per point."""
    pts = envelope_points(static, ecfg, stage_cfg)
    th_seeds = seeds[:max(1, min(ecfg.thermal_seeds, len(seeds)))]
    units = [(sc, [(c, s) for c in controllers for s in (th_seeds if k == "thermal_mass_kg_4500m_5c" else seeds)])
             for k, _, sc in pts]
    done = run_units(units)
    thr = float(stage_cfg["table3"]["threshold_c"])
    margins: dict = {(c, k): [] for c in controllers for k in KEYS}
    steer: dict = {(c, k): [] for c in controllers for k in KEYS}
    for (k, x, sc), res in zip(pts, done):
        for c in controllers:
            rs = [r for r in res if r.controller == c]
            if k == "thermal_mass_kg_4500m_5c":
                m = thermal_margin(rs, thr, ecfg.thermal_alt_band_m)[0]
            else:
                m = capacity_margin(rs, sc.mass_kg, ecfg.rig_steady_from_s)
            margins[(c, k)].append((x, m))
            # haarn's thermal rule (pipeline.control.thermal) acts in the thermal-mass hovers: counted per grid point
            steer[(c, k)].append(int(sum(r.conflicts.get("thermal_steer_ticks", 0) for r in rs)))
    out = {c: {} for c in controllers}
    detail = {c: {} for c in controllers}
    for (c, k), xm in margins.items():
        xs, ms = zip(*xm) if xm else ((), ())
        v, br = last_zero(xs, ms)
        out[c][k] = v
        # the grid points around the crossing: the interpolation assumes a margin linear in between, which a
        # guard hand-over (a jump) is not — the crossing then lies somewhere in this bracket
        ok = [m is not None and np.isfinite(m) and m >= 0 for m in ms]
        j = ok.index(False) if False in ok else None
        bracket = [float(xs[j - 1]), float(xs[j])] if br and j else None
        detail[c][k] = {"bracketed": br, "bracket": bracket, "grid": [float(x) for x in xs],
                        "margin": [float(m) if np.isfinite(m) else None for m in ms],
                        "margin_unit": "°C below threshold" if k.startswith("thermal") else "thrust/weight − 1",
                        "thermal_steer_ticks": steer[(c, k)]}
    return out, detail
