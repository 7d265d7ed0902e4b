"""Stage ``plant_report``: figures and tables of the true plant, ``reports/plant.md``.

``python -m pipeline.stages.plant_report`` evaluates :mod:`pipeline.physics` with ``PlantParams()`` and writes
``reports/plant.md`` and ``reports/figures/plant/*.png``:

* density vs altitude (ISA, the paper's Fig. 1A);
* 50 kg hover: electrical power per rotor and rotor speed vs altitude at the fixed (sea-level-tuned) pitch and at
  the best pitch (vectorised search over pitch, speed solved for thrust at each pitch);
* maximum thrust per rotor within the current/voltage/Mach limits, fixed vs variable pitch;
* steady-state motor temperature vs altitude (self-consistent with R(T)), and the paper's Table 3 condition
  (30 min maximum-load hover at 4500 m, 5 C) as a time series;
* the plant parameters with their sources/assumptions (from the field comments of ``params.py``).
"""
from __future__ import annotations

import inspect
import re
from dataclasses import fields
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pipeline import atomicio, paper  # noqa: E402
from pipeline.physics import atmosphere, plant, thermal, vehicle  # noqa: E402
from pipeline.physics.params import NOMINAL_BUS_V, PlantParams  # noqa: E402

# The paper's figures this report quotes (pipeline/paper_figures.yaml): Table 3's ranges over its controllers.
_T3 = paper.FIGURES["tables"]["table3"].values()
PAPER_T3_PEAKS_C = "-".join(paper.num(f(v["motor_temp_peak_c"] for v in _T3)) for f in (min, max))
PAPER_T3_RISE_C_PER_MIN = "-".join(paper.num(f(v["temp_rise_rate_c_per_min"] for v in _T3)) for f in (min, max))

BUS_V = NOMINAL_BUS_V      # 3.7 V/cell nominal, 12S
MOTOR_TEMP_C = 60.0        # winding temperature assumed for the power curves


def isa_conditions(alt_m):
    s = atmosphere.isa(alt_m)
    return np.asarray(s.density_kgm3), np.asarray(s.temp_k) - 273.15


def hover_curves(params: PlantParams, alt_m: np.ndarray, mass_kg: float = 50.0) -> dict[str, np.ndarray]:
    """Fixed-pitch and best-pitch hover operating points vs altitude (ISA)."""
    rho, tc = isa_conditions(alt_m)
    thrust = float(vehicle.thrust_required_per_rotor_n(mass_kg, 0.0, 0.0, params.vehicle))
    fp = params.vehicle.fixed_pitch_deg
    om_fixed = plant.solve_omega_for_thrust(thrust, fp, rho, tc, params.rotor)
    fixed = plant.steady_state(om_fixed, fp, rho, tc, MOTOR_TEMP_C, BUS_V, params)
    best = plant.best_pitch_for_thrust(thrust, rho, tc, MOTOR_TEMP_C, BUS_V, params,
                                       pitch_grid_deg=np.arange(4.0, 20.0 + 1e-9, 0.05))
    return {"alt_m": alt_m, "thrust_n": thrust, "fixed": fixed, "best": best}


def paper_check_figures(params: PlantParams, mass_kg: float = 50.0, light_kg: float = 20.0) -> dict[str, float]:
    """The plant's side of docs/results.md "Where the paper's figures cannot hold": ISA, fixed pitch, BUS_V.

    Hover of ``mass_kg`` at 4000 m (per rotor: thrust, ideal induced power T^1.5/sqrt(2 rho A), speed, bus
    current, ETE) and of ``light_kg``; the tip Mach of the paper's Table 1 speeds at 4000 m; the whole
    vehicle's hover power at 4500 m against the pack's nominal energy.
    """
    rho, tc = isa_conditions(np.array([4000.0, 4500.0]))
    heavy, light = hover_curves(params, np.array([4000.0, 4500.0]), mass_kg), hover_curves(params, np.array([4000.0]), light_kg)
    fx, thrust = heavy["fixed"], heavy["thrust_n"]
    radius, sound = params.rotor.radius_m, float(atmosphere.speed_of_sound(tc[0] + 273.15))
    rpm = [v["avg_speed_rpm"] for v in paper.FIGURES["tables"]["table1"].values()]
    pack_wh = BUS_V * params.battery.capacity_ah * params.battery.n_parallel
    hover_4500_w = params.vehicle.n_rotors * float(fx.p_elec_w[1])
    return {"hover_mass_kg": mass_kg, "hover_thrust_per_rotor_n": thrust, "bus_v": BUS_V,
            "hover_4000_ideal_induced_w": float(thrust ** 1.5 / np.sqrt(2 * rho[0] * params.rotor.disk_area_m2)),
            "hover_4000_rpm_fixed": float(fx.omega_rpm[0]), "hover_4000_esc_input_current_a": float(fx.bus_current_a[0]),
            "hover_4000_ete_g_per_w": float(fx.ete_g_per_w[0]),
            "light_hover_kg": light_kg, "light_hover_4000_ete_g_per_w": float(light["fixed"].ete_g_per_w[0]),
            "light_hover_4000_fm": float(light["fixed"].figure_of_merit[0]),
            "tip_mach_4000_paper_rpm_min": min(rpm) * 2 * np.pi / 60 * radius / sound,
            "tip_mach_4000_paper_rpm_max": max(rpm) * 2 * np.pi / 60 * radius / sound,
            "hover_4500_vehicle_p_elec_w": hover_4500_w, "pack_energy_wh": pack_wh,
            "pack_minutes_hover_4500": 60.0 * pack_wh / hover_4500_w}


def max_thrust(params: PlantParams, alt_m: np.ndarray, bus_v: float = BUS_V):
    """Largest feasible thrust per rotor (current, voltage, Mach, pitch, stall limits), fixed vs variable pitch."""
    rho, tc = isa_conditions(alt_m)
    om = np.linspace(500, 6500, 241)
    pitch = np.arange(params.rotor.pitch_min_deg, params.rotor.pitch_max_deg + 1e-9, 0.5)
    op = plant.steady_state(om[None, :, None], pitch[None, None, :], rho[:, None, None], tc[:, None, None],
                            MOTOR_TEMP_C, bus_v, params)
    t_ok = np.where(op.feasible, op.thrust_n, 0.0)
    variable = t_ok.max(axis=(1, 2))
    fp = params.vehicle.fixed_pitch_deg
    opf = plant.steady_state(om[None, :], fp, rho[:, None], tc[:, None], MOTOR_TEMP_C, bus_v, params)
    fixed = np.where(opf.feasible, opf.thrust_n, 0.0).max(axis=1)
    return fixed, variable


def steady_motor_temperature(params: PlantParams, alt_m, t_env_c, pitch_deg=None, mass_kg=50.0, n_iter=60):
    """Self-consistent steady winding temperature T = T_env + P_loss(T) R_th in hover (fixed pitch)."""
    rho_isa, _ = isa_conditions(alt_m)
    pressure = np.asarray(atmosphere.isa(alt_m).pressure_pa)
    rho = atmosphere.air_density(pressure, t_env_c, 0.0)
    pitch = params.vehicle.fixed_pitch_deg if pitch_deg is None else pitch_deg
    thrust = float(vehicle.thrust_required_per_rotor_n(mass_kg, 0.0, 0.0, params.vehicle))
    om = plant.solve_omega_for_thrust(thrust, pitch, rho, t_env_c, params.rotor)
    r_th = thermal.thermal_resistance(rho, vehicle.downwash_mps(thrust, rho, params.rotor), params.thermal)
    temp = np.broadcast_to(np.asarray(t_env_c, dtype=float), rho.shape).copy()
    for _ in range(n_iter):
        op = plant.steady_state(om, pitch, rho, t_env_c, temp, BUS_V, params)
        temp = thermal.steady_temperature_c(op.p_loss_w, t_env_c, r_th)
    return temp, r_th


def hover_temperature_series(params: PlantParams, alt_m, t_env_c, pitch_deg, minutes=30.0, dt_s=5.0,
                             mass_kg=50.0):
    """Motor temperature in a constant hover (rotor at its steady point each thermal step)."""
    pressure = float(atmosphere.isa(alt_m).pressure_pa)
    rho = float(atmosphere.air_density(pressure, t_env_c, 0.0))
    thrust = float(vehicle.thrust_required_per_rotor_n(mass_kg, 0.0, 0.0, params.vehicle))
    om = plant.solve_omega_for_thrust(thrust, pitch_deg, rho, t_env_c, params.rotor)
    r_th = thermal.thermal_resistance(rho, vehicle.downwash_mps(thrust, rho, params.rotor), params.thermal)
    times = np.arange(0.0, minutes * 60 + 1e-9, dt_s)
    temps = np.empty_like(times)
    temp = t_env_c
    for i in range(len(times)):
        temps[i] = temp
        op = plant.steady_state(om, pitch_deg, rho, t_env_c, temp, BUS_V, params)
        temp = float(thermal.temperature_after(temp, op.p_loss_w, t_env_c, r_th, params.thermal.c_th_j_per_k, dt_s))
    return times / 60.0, temps


_FIELD_RE = re.compile(r"^\s+(\w+):\s*[^=]+=\s*([^#]+?)\s*(?:#\s*(.*))?$")


def parameter_table(params: PlantParams) -> str:
    """Markdown table of every parameter with the comment (source or assumption) from params.py."""
    rows = ["| part | parameter | value | source / note |", "|---|---|---|---|"]
    for part in fields(params):
        obj = getattr(params, part.name)
        src = inspect.getsource(type(obj)).splitlines()
        notes: dict[str, str] = {}
        last = None
        for line in src:
            m = _FIELD_RE.match(line)
            if m:
                last = m.group(1)
                notes[last] = (m.group(3) or "").strip()
            elif last and line.strip().startswith("#"):
                notes[last] += " " + line.strip().lstrip("#").strip()
            elif line.strip():
                last = None
        for f in fields(obj):
            value = getattr(obj, f.name)
            if isinstance(value, tuple):
                value = ", ".join(f"{v:g}" for v in value)
            elif isinstance(value, float):
                value = f"{value:g}"
            rows.append(f"| {part.name} | `{f.name}` | {value} | {notes.get(f.name, '').replace('|', '/')} |")
    return "\n".join(rows)


def _plot_density(fig_dir: Path) -> Path:
    """Fig 1A: ISA density vs altitude."""
    alt = np.linspace(0, 5500, 111)
    isa = atmosphere.isa(alt)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(alt, isa.density_kgm3, color="C0")
    ax.set_xlabel("altitude H (m)"); ax.set_ylabel("density ρ (kg/m³)"); ax.grid(alpha=0.3)
    ax2 = ax.twinx(); ax2.plot(alt, isa.density_kgm3 / atmosphere.RHO0_KGM3, alpha=0); ax2.set_ylabel("ρ/ρ0")
    ax.set_title("ISA density vs altitude (paper Fig. 1A)")
    return atomicio.save_figure(fig_dir / "density_vs_altitude.png", fig)


def _plot_hover(params: PlantParams, alt_h: np.ndarray, hc: dict, fig_dir: Path) -> Path:
    """Hover power and speed vs altitude, fixed vs best pitch."""
    fixed, best = hc["fixed"], hc["best"]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    axes[0].plot(alt_h, fixed.p_elec_w, label=f"fixed pitch {params.vehicle.fixed_pitch_deg:g}°")
    axes[0].plot(alt_h, best.p_elec_w, "--", label="best pitch")
    axes[0].set_ylabel("electrical power per rotor (W)")
    axes[1].plot(alt_h, fixed.omega_rpm, label="fixed pitch"); axes[1].plot(alt_h, best.omega_rpm, "--", label="best pitch")
    axes[1].plot(alt_h, fixed.omega_rpm[0] * np.sqrt(atmosphere.RHO0_KGM3 / isa_conditions(alt_h)[0]), ":",
                 color="grey", label="paper Eq. (3): ω0 √(ρ0/ρ)")
    axes[1].set_ylabel("rotor speed (rpm)")
    axes[2].plot(alt_h, 100 * (fixed.p_elec_w / best.p_elec_w - 1), color="C2")
    axes[2].set_ylabel("power saved by best pitch (%)")
    ax2 = axes[2].twinx(); ax2.plot(alt_h, best.pitch_deg, color="C3", alpha=0.6); ax2.set_ylabel("best pitch (°)", color="C3")
    for a in axes:
        a.set_xlabel("altitude (m, ISA)"); a.grid(alpha=0.3)
    axes[0].legend(); axes[1].legend()
    fig.suptitle(f"50 kg hover ({hc['thrust_n']:.1f} N per rotor), winding {MOTOR_TEMP_C:g} °C, bus {BUS_V:g} V")
    return atomicio.save_figure(fig_dir / "hover_power_speed_vs_altitude.png", fig)


def _plot_max_thrust(alt_m: np.ndarray, t_fixed, t_var, hover_thrust_n: float, fig_dir: Path) -> Path:
    """Max thrust per rotor within the limits vs altitude."""
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(alt_m, t_fixed, label="fixed pitch"); ax.plot(alt_m, t_var, "--", label="variable pitch")
    ax.axhline(hover_thrust_n, color="grey", ls=":", label="50 kg hover")
    ax.set_xlabel("altitude (m, ISA)"); ax.set_ylabel("max feasible thrust per rotor (N)"); ax.grid(alpha=0.3)
    ax.legend(); ax.set_title(f"Max thrust per rotor vs altitude\n(current, {BUS_V:g} V bus voltage, Mach and stall limits)",
                              fontsize=10)
    return atomicio.save_figure(fig_dir / "max_thrust_vs_altitude.png", fig)


def _plot_steady_temperature(alt_h: np.ndarray, t_ss_isa, t_ss_5, fig_dir: Path) -> Path:
    """Steady motor temperature of a fixed-pitch hover, ISA and 5 °C ambient."""
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(alt_h, t_ss_isa, label="ISA ambient"); ax.plot(alt_h, t_ss_5, "--", label="5 °C ambient")
    ax.axhline(90, color="red", ls=":", label="paper's 90 °C threshold")
    ax.set_xlabel("altitude (m)"); ax.set_ylabel("steady winding temperature (°C)"); ax.grid(alpha=0.3)
    ax.legend(); ax.set_title("50 kg hover, fixed pitch: steady motor temperature")
    return atomicio.save_figure(fig_dir / "motor_temperature_vs_altitude.png", fig)


def _plot_table3(params: PlantParams, minutes, temps_fixed, fig_dir: Path) -> Path:
    """The paper's Table 3 condition: winding temperature of a 4500 m, 5 °C hover over time."""
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(minutes, temps_fixed, label=f"fixed pitch {params.vehicle.fixed_pitch_deg:g}°, no current limit")
    ax.axhline(90, color="red", ls=":", label="90 °C threshold")
    lo, hi = ax.get_ylim()
    ax.set_ylim(lo, max(hi, 90.0 + 0.08 * (max(hi, 90.0) - lo)))   # the threshold inside the frame, not on its edge
    ax.set_xlabel("time (min)"); ax.set_ylabel("winding temperature (°C)"); ax.grid(alpha=0.3); ax.legend()
    ax.set_title("50 kg hover at 4500 m, 5 °C (paper Table 3 condition)")
    return atomicio.save_figure(fig_dir / "table3_hover_temperature.png", fig)


def _summary(params: PlantParams, alt_h, hc: dict, t_fixed, t_var, t_ss_5, temps_fixed) -> dict:
    """The report's headline numbers (reports/metrics/plant_report.json)."""
    fixed, best = hc["fixed"], hc["best"]
    i4000 = int(np.argmin(np.abs(alt_h - 4000)))
    thrust_loss_fixed_speed = 1 - float(plant.steady_state(fixed.omega_rpm[0], params.vehicle.fixed_pitch_deg,
                                                           *isa_conditions(4000.0), MOTOR_TEMP_C, BUS_V, params).thrust_n) / hc["thrust_n"]
    rate_first_10 = (temps_fixed[int(600 / 5)] - temps_fixed[0]) / 10.0
    return {
        "hover_sl_p_elec_w": float(fixed.p_elec_w[0]), "hover_sl_rpm": float(fixed.omega_rpm[0]),
        "hover_sl_fm": float(fixed.figure_of_merit[0]), "hover_sl_motor_phase_current_a": float(fixed.current_a[0]),
        "hover_4000_p_elec_fixed_w": float(fixed.p_elec_w[i4000]), "hover_4000_p_elec_best_w": float(best.p_elec_w[i4000]),
        "hover_5500_p_elec_fixed_w": float(fixed.p_elec_w[-1]), "hover_5500_p_elec_best_w": float(best.p_elec_w[-1]),
        "best_pitch_sl_deg": float(best.pitch_deg[0]), "best_pitch_5500_deg": float(best.pitch_deg[-1]),
        "thrust_loss_4000_fixed_speed_pitch": thrust_loss_fixed_speed,
        "table3_temp_30min_c": float(temps_fixed[-1]), "table3_rise_first_10min_c_per_min": float(rate_first_10),
        "max_thrust_5500_fixed_n": float(t_fixed[-1]), "max_thrust_5500_variable_n": float(t_var[-1]),
        "max_thrust_0_fixed_n": float(t_fixed[0]), "max_thrust_0_variable_n": float(t_var[0]),
        "torque_sl_nm": float(fixed.torque_nm[0]), "torque_5500_nm": float(fixed.torque_nm[-1]),
        "steady_temp_4500_5c": float(np.interp(4500, alt_h, t_ss_5)),
    }


def _hover_rows(alt_h: np.ndarray, hc: dict) -> list[str]:
    """The hover table (every other altitude of ``alt_h``)."""
    fixed, best = hc["fixed"], hc["best"]
    hover_rows = ["| altitude (m) | ρ (kg/m³) | fixed: rpm | fixed: P_elec (W) | fixed: I_phase (A) | FM | "
                  "best pitch (°) | best: rpm | best: P_elec (W) | saving (%) |", "|---|---|---|---|---|---|---|---|---|---|"]
    rho_h, _ = isa_conditions(alt_h)
    for i in range(0, len(alt_h), 2):
        hover_rows.append(f"| {alt_h[i]:.0f} | {rho_h[i]:.4f} | {fixed.omega_rpm[i]:.0f} | {fixed.p_elec_w[i]:.0f} | "
                          f"{fixed.current_a[i]:.1f} | {fixed.figure_of_merit[i]:.3f} | {best.pitch_deg[i]:.2f} | "
                          f"{best.omega_rpm[i]:.0f} | {best.p_elec_w[i]:.0f} | {100 * (fixed.p_elec_w[i] / best.p_elec_w[i] - 1):.2f} |")
    return hover_rows


def build_report(params: PlantParams, out_md: Path, fig_dir: Path) -> dict:
    """reports/plant.md and its figures from ``params``; returns the headline numbers."""
    fig_dir.mkdir(parents=True, exist_ok=True)
    figs = {"density": _plot_density(fig_dir)}
    alt_h = np.linspace(0, 5500, 23)
    hc = hover_curves(params, alt_h)
    figs["hover"] = _plot_hover(params, alt_h, hc, fig_dir)
    alt_m = np.linspace(0, 5500, 12)
    t_fixed, t_var = max_thrust(params, alt_m)
    figs["max_thrust"] = _plot_max_thrust(alt_m, t_fixed, t_var, hc["thrust_n"], fig_dir)
    _, tc_isa = isa_conditions(alt_h)
    t_ss_isa, r_isa = steady_motor_temperature(params, alt_h, tc_isa)
    t_ss_5, _ = steady_motor_temperature(params, alt_h, np.full_like(alt_h, 5.0))
    figs["temp"] = _plot_steady_temperature(alt_h, t_ss_isa, t_ss_5, fig_dir)
    minutes, temps_fixed = hover_temperature_series(params, 4500.0, 5.0, params.vehicle.fixed_pitch_deg)
    figs["table3"] = _plot_table3(params, minutes, temps_fixed, fig_dir)
    summary = _summary(params, alt_h, hc, t_fixed, t_var, t_ss_5, temps_fixed)
    rel = {k: Path(v).relative_to(out_md.parent).as_posix() for k, v in figs.items()}
    atomicio.write_text(out_md, _report_text(params, summary, hc["thrust_n"], rel, _hover_rows(alt_h, hc)))
    return summary


def _report_text(params: PlantParams, s: dict, hover_thrust_n: float, figs: dict[str, str],
                 hover_rows: list[str]) -> str:
    """The markdown of reports/plant.md (``figs``: figure paths relative to it)."""
    return f"""# The plant (`PlantParams()`: the datasheet of the default vehicle `haarn-hex-50kg`)

Generated by `python -m pipeline.stages.plant_report` from `pipeline/physics` (equations in each module's docstring).
These are the datasheet values (`vehicles/haarn-hex-50kg.yaml`); the simulator flies one production unit drawn
around them (`pipeline/sim/true_plant.py`, docs/vehicles.md), within a few per cent.
Hexacopter, 50 kg MTOW (20-50 kg), six 32-inch two-blade variable-pitch rotors, KV120 motors, 12S 22 Ah LiPo.

## Atmosphere (paper Fig. 1A)

![density]({figs['density']})

ISA troposphere (US Standard Atmosphere 1976); the test suite checks it against the 1976 table at 0-5500 m
to 0.01 %. Humid-air density by virtual temperature and Tetens.

## Hover: power and speed vs altitude, fixed vs best pitch

![hover]({figs['hover']})

{chr(10).join(hover_rows)}

* A 50 kg sea-level hover needs {s['hover_sl_p_elec_w']:.0f} W electrical per rotor at {s['hover_sl_rpm']:.0f} rpm
  (figure of merit {s['hover_sl_fm']:.3f}, motor phase current {s['hover_sl_motor_phase_current_a']:.1f} A).
* At constant thrust the fixed-pitch rotor needs nearly the same torque at every altitude
  ({s['torque_sl_nm']:.2f} N m at sea level, {s['torque_5500_nm']:.2f} N m at 5500 m): the motor current is nearly
  altitude-independent and the power rises as ρ^-1/2 (physics.md invariant). Its speed follows the paper's
  Eq. (3), ω_comp = ω_req √(ρ0/ρ), which is exactly this fixed-pitch case.
* **What the physics says about the paper.** The paper states that thrust falls with ρ ("thrust loss typically
  exceeds {paper.FIGURES['thrust_loss_4000m_pct']} % at 4000 m"): that is true only at *fixed speed and pitch* (here {100 * s['thrust_loss_4000_fixed_speed_pitch']:.1f} %
  at 4000 m at the sea-level hover speed). With speed or pitch free the thrust is recovered, and in *hover* the
  best pitch saves little over a well-chosen fixed pitch: at the same thrust a fixed-pitch rotor keeps C_T and
  the blade's angles of attack, so only non-similar effects move the optimum (the Reynolds-number drag rise, the
  tip-Mach drag rise, iron losses rising with speed). Here the saving is
  {100 * (s['hover_4000_p_elec_fixed_w'] / s['hover_4000_p_elec_best_w'] - 1):.2f} % at 4000 m and
  {100 * (s['hover_5500_p_elec_fixed_w'] / s['hover_5500_p_elec_best_w'] - 1):.2f} % at 5500 m, the best pitch moving from
  {s['best_pitch_sl_deg']:.2f}° (sea level) to {s['best_pitch_5500_deg']:.2f}° (5500 m). The paper's {paper.num(paper.FIGURES['ete_gain_4000m_pct']['vs_lookup'])} % ETE gain at
  4000 m therefore cannot come from hover aerodynamics alone in this plant; where variable pitch does matter
  is the thrust envelope (below) and the thermal/current limits.

## Thrust envelope within limits

![max thrust]({figs['max_thrust']})

Largest thrust per rotor with motor current ≤ {params.motor.i_max_a:g} A, back-EMF + IR ≤ {params.esc.max_duty:g} × {BUS_V:g} V,
tip Mach ≤ {params.rotor.tip_mach_max:g}, no stall: sea level {s['max_thrust_0_fixed_n']:.0f} N fixed pitch vs
{s['max_thrust_0_variable_n']:.0f} N variable pitch; 5500 m {s['max_thrust_5500_fixed_n']:.0f} N vs {s['max_thrust_5500_variable_n']:.0f} N
(hover needs {hover_thrust_n:.1f} N).

## Motor temperature

![steady temperature]({figs['temp']})

![Table 3 condition]({figs['table3']})

Steady winding temperature of a 50 kg fixed-pitch hover (self-consistent with R(T)); at 4500 m and 5 °C it is
{s['steady_temp_4500_5c']:.1f} °C. The paper's Table 3 condition (30 min maximum-load hover at 4500 m, 5 °C, fixed
pitch, no current limit) ends at {s['table3_temp_30min_c']:.1f} °C after 30 min (paper: peaks {PAPER_T3_PEAKS_C} °C), rising
{s['table3_rise_first_10min_c_per_min']:.1f} °C/min over the first 10 min (paper: {PAPER_T3_RISE_C_PER_MIN} °C/min averages). One
22 Ah pack cannot supply this hover for 30 min (the paper's Fig. 5d shows a tether):
`BatteryParams.tether_voltage_v` models a tethered supply.

## Plant parameters and their sources

`CALIBRATE` marks parameters the calibration stage fits from chamber data; `[physics.md]` values come from
`../shared/reference/physics.md`; `[assumption]` values are ours.

{parameter_table(params)}
"""
