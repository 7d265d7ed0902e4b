"""Parameters of the plant: one frozen dataclass per part, grouped in :class:`PlantParams`.

``PlantParams()`` is the simulator's *true* plant. The calibration stage fits a subset of these numbers
from environmental-chamber data (thrust, torque, voltage, current, rpm, pitch, chamber pressure,
temperature and humidity, motor temperature) and writes another ``PlantParams`` with
:meth:`PlantParams.to_dict`; every consumer uses the same equations with whichever numbers it is given.

Each field's comment says where its value comes from: ``[physics.md]`` for a value from
``../shared/reference/physics.md`` (the project's shared folder), ``[assumption]`` for our own choice, ``[geometry]`` for the
32-inch propeller and the vehicle as specified by the issue. Fields marked ``CALIBRATE`` are the ones the
calibration stage is meant to fit; they were chosen to be identifiable from chamber data:

* rotor: ``lift_slope_per_rad`` (a), ``alpha_zero_lift_deg`` (alpha_0, equivalently a pitch offset),
  ``cd0``, ``cd2_per_rad2`` (quadratic polar), ``reynolds_exponent`` (k_Re; identifiable because the
  chamber varies density at fixed rpm), ``alpha_stall_deg``, ``mach_drag_coeff`` (Lock's k_M).
  Geometry (diameter, chord, twist, blades) is measured, not fitted: with it the fit has no perfectly
  correlated pair (chord would be collinear with a and cd0).
* motor: ``kv_rpm_per_v`` (hence Kt), ``r20_ohm``, ``k_h_nm`` (speed-independent loss torque:
  bearing friction + hysteresis), ``k_e_nms`` (loss torque per rad/s: eddy currents + windage). The
  no-load current is derived, I0(omega) = (k_h + k_e omega)/Kt, so it is not a separate parameter
  (it would be perfectly correlated with k_h).
* thermal: ``r_nat_k_per_w``, ``r_forced_k_per_w``, ``forced_density_exponent`` (m),
  ``forced_velocity_exponent`` (n), ``c_th_j_per_k``.
* esc and battery: ``esc.r_on_ohm``, ``esc.k_switch``, ``battery.r_internal_ohm`` (optional).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Any

from ..config import reject_unknown_keys

# ISA sea-level density and standard gravity: their home is physics/atmosphere (physics.md); re-exported here
# under the names the plant code uses.
from .atmosphere import G0 as G0_MPS2, RHO0_KGM3  # noqa: F401
#: Nominal bus voltage of the 12S pack (3.7 V/cell): the voltage used wherever none is measured or set (plant
#: tables, the envelope's tether, a controller's fallback). The one home of this figure (tests/test_one_home.py).
NOMINAL_BUS_V = 44.4


@dataclass(frozen=True)
class RotorParams:
    """32-inch variable-pitch propeller (blade-element/momentum model in :mod:`pipeline.physics.rotor`)."""

    diameter_m: float = 0.8128            # 32 in [geometry]
    n_blades: int = 2                     # [geometry] two-blade variable-pitch prop
    chord_m: float = 0.075                # constant chord; sigma = Nb c/(pi R) = 0.117 [assumption]
    root_cutout_frac: float = 0.15        # r/R where the blade starts (hub) [assumption]
    twist_deg_per_r: float = -18.0        # linear twist theta_tw: theta(r) = delta + theta_tw (r - 0.75) [assumption]
    tip_thickness_ratio: float = 0.10     # t/c used in Korn's critical-Mach estimate [assumption]
    n_stations: int = 12                  # radial stations (numerical, not physical)
    lift_slope_per_rad: float = 5.7       # CALIBRATE a, incompressible 2-D slope ~0.9*2pi [assumption]
    alpha_zero_lift_deg: float = -3.0     # CALIBRATE alpha_0 of a cambered section [assumption]
    cd0: float = 0.018                    # CALIBRATE profile drag at Re_ref (gives FM ~0.7) [assumption]
    cd2_per_rad2: float = 1.2             # CALIBRATE quadratic polar cd = cd0_eff + cd2 alpha^2 [assumption]
    reynolds_ref: float = 3.0e5           # Re at which cd0 is quoted (~sea-level hover at 0.75R) [assumption]
    reynolds_exponent: float = 0.5        # CALIBRATE k_Re: cd0_eff = cd0 (Re/Re_ref)^-k_Re; laminar 0.5,
                                          # turbulent 0.2 (flat-plate skin friction); physics.md: not sourced
    alpha_stall_deg: float = 13.0         # CALIBRATE geometric angle where lift saturates [assumption]
    stall_sharpness: float = 12.0         # exponent p of the smooth lift saturation (numerical choice)
    stall_drag_coeff: float = 2.0         # extra cd per rad^2 beyond stall [assumption]
    korn_kappa: float = 0.87              # Korn's technology factor, conventional section (Mason, Config. Aero.)
    mach_drag_coeff: float = 20.0         # CALIBRATE Lock's drag rise cd += k_M (M - M_crit)^4, k_M = 20 (Lock)
    pitch_min_deg: float = 0.0            # collective range of the pitch mechanism [assumption]
    pitch_max_deg: float = 30.0
    tip_mach_max: float = 0.60            # operating limit on tip Mach (noise / drag rise) [assumption]
    inertia_kgm2: float = 0.012           # propeller + pitch hub about the shaft: 2 blades of ~0.1 kg,
                                          # (1/3) m R^2 each, plus hub [assumption]
    pitch_tau_s: float = 0.08             # pitch servo first-order time constant [assumption]
    pitch_rate_deg_s: float = 60.0        # pitch servo rate limit [assumption]

    @property
    def radius_m(self) -> float:
        return 0.5 * self.diameter_m

    @property
    def disk_area_m2(self) -> float:
        return math.pi * self.radius_m ** 2

    @property
    def solidity(self) -> float:
        return self.n_blades * self.chord_m / (math.pi * self.radius_m)


@dataclass(frozen=True)
class MotorParams:
    """Brushless DC motor KV120 (equations in :mod:`pipeline.physics.motor`)."""

    kv_rpm_per_v: float = 120.0           # CALIBRATE Kv [issue]; Kt = 60/(2 pi Kv) = 0.0796 N m/A [physics.md]
    r20_ohm: float = 0.030                # CALIBRATE winding resistance at 20 C, heavy-lift 12S motor [assumption]
    alpha_cu_per_k: float = 0.00393       # copper temperature coefficient [physics.md]
    k_h_nm: float = 0.040                 # CALIBRATE speed-independent loss torque (friction, hysteresis) [assumption]
    k_e_nms: float = 2.0e-4               # CALIBRATE loss torque per rad/s (eddy, windage) [assumption];
                                          # with k_h: I0 = 1.8 A at 5000 rpm, 28 W iron loss at 2750 rpm
    i_max_a: float = 80.0                 # continuous motor current of a heavy-lift KV120 12S motor [assumption]
    rotor_inertia_kgm2: float = 0.003     # motor bell + magnets [assumption]
    friction_omega_rad_s: float = 5.0     # k_h fades in over this speed (keeps the model smooth at 0) [numerical]

    @property
    def kt_nm_per_a(self) -> float:
        return 60.0 / (2.0 * math.pi * self.kv_rpm_per_v)


@dataclass(frozen=True)
class EscParams:
    """Electronic speed controller (equations in :mod:`pipeline.physics.esc`); values are assumptions
    chosen for an efficiency of 0.95-0.97 at hover (physics.md: ESC efficiency not sourced, models 0.90-0.95)."""

    r_on_ohm: float = 0.004               # CALIBRATE conduction: two MOSFETs in series, ~2 mOhm each [assumption]
    k_switch: float = 0.012               # CALIBRATE switching loss P_sw = k_sw V_bus I_motor [assumption]
    p_fixed_w: float = 1.5                # gate drive + MCU [assumption]
    max_duty: float = 0.95                # maximum modulation index [assumption]
    current_limit_a: float = 100.0        # ESC hardware current limit (motor side) [assumption]


@dataclass(frozen=True)
class BatteryParams:
    """12S 22 Ah LiPo pack (equations in :mod:`pipeline.physics.battery`).

    One pack gives roughly 7-10 min of maximum-load hover; the paper's 30-min hover test (Table 3,
    Fig. 5d shows a tether) needs a tethered supply: set ``tether_voltage_v`` for that.
    """

    n_series: int = 12                    # [issue]
    n_parallel: int = 1
    capacity_ah: float = 22.0             # per parallel string [issue]
    r_internal_ohm: float = 0.020         # pack DC resistance incl. wiring [assumption; physics.md: not sourced]
    ocv_soc: tuple[float, ...] = (0.0, 0.05, 0.10, 0.20, 0.30, 0.40, 0.50, 0.60, 0.70, 0.80, 0.90, 1.00)
    ocv_cell_v: tuple[float, ...] = (3.00, 3.45, 3.62, 3.70, 3.74, 3.78, 3.82, 3.87, 3.93, 4.00, 4.08, 4.20)
                                          # typical LiPo rest-voltage curve, 3.0-4.2 V/cell [physics.md range;
                                          # curve shape: assumption]
    cutoff_cell_v: float = 3.5            # recommended UAS cut-off under load [physics.md]
    tether_voltage_v: float | None = None # if set, a stiff supply of this voltage replaces the pack


@dataclass(frozen=True)
class ThermalParams:
    """First-order motor and ESC thermal models (equations in :mod:`pipeline.physics.thermal`).

    1/R_th = (rho/rho0)^m_nat / R_nat + (rho/rho0)^m (v_dw/v_ref)^n / R_forced. Values chosen [assumption]
    so that a 30-min maximum-load (50 kg) hover at 4500 m, 5 C ambient, at the sea-level-tuned fixed pitch
    ends in 80-100 C (the paper's Table 3: 81-98 C); C_th of a ~1.6 kg motor (~500 J/(kg K)).
    """

    r_nat_k_per_w: float = 3.8            # CALIBRATE natural convection + radiation at rho0, still air
    r_forced_k_per_w: float = 0.70        # CALIBRATE forced convection by the downwash at v_ref, rho0
    nat_density_exponent: float = 0.5     # natural convection h ~ rho^0.5 [physics.md]
    forced_density_exponent: float = 0.7  # CALIBRATE m: h ~ rho^m at equal speed, m = 0.5..0.8 [physics.md]
    forced_velocity_exponent: float = 0.7 # CALIBRATE n: h ~ v^n (same Reynolds exponent) [physics.md]
    v_ref_mps: float = 8.0                # downwash of a 50 kg hover at sea level, sqrt(T/(2 rho A))
    c_th_j_per_k: float = 800.0           # CALIBRATE motor heat capacity [assumption: 1.6 kg x 500 J/(kg K)]
    esc_r_nat_k_per_w: float = 6.0        # ESC (on the arm, partly in the downwash) [assumption]
    esc_r_forced_k_per_w: float = 1.2     # [assumption]
    esc_c_th_j_per_k: float = 150.0       # [assumption: 0.2 kg heatsink]


@dataclass(frozen=True)
class VehicleParams:
    """Hexacopter, 20-50 kg (equations in :mod:`pipeline.physics.vehicle`)."""

    n_rotors: int = 6                     # [issue]
    mass_kg: float = 50.0                 # current take-off mass [issue: 20-50 kg]
    mass_min_kg: float = 20.0
    mtow_kg: float = 50.0
    drag_area_m2: float = 0.8             # C_D A for vertical motion (frame, arms, payload) [assumption]
    max_tilt_deg: float = 15.0            # [paper: +-15 deg tilt]
    fixed_pitch_deg: float = 10.0         # the collective a sea-level-tuned vehicle uses: the best-ETE pitch
                                          # of a 50 kg sea-level hover, rounded (checked by a test)


def _from_dict(cls, data: dict[str, Any], where: str):
    if not isinstance(data, dict):
        raise TypeError(f"{where}: expected a mapping, got {type(data).__name__}")
    reject_unknown_keys(data, cls, where)
    kwargs = {}
    for name, value in data.items():
        if isinstance(value, list):
            value = tuple(float(v) for v in value)
        kwargs[name] = value
    return cls(**kwargs)


@dataclass(frozen=True)
class PlantParams:
    """All plant parameters. ``PlantParams()`` is the true plant of the simulator."""

    rotor: RotorParams = field(default_factory=RotorParams)
    motor: MotorParams = field(default_factory=MotorParams)
    esc: EscParams = field(default_factory=EscParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    thermal: ThermalParams = field(default_factory=ThermalParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Nested plain dict (tuples become lists): JSON-able, inverse of :meth:`from_dict`."""
        out = {}
        for f in fields(self):
            part = dataclasses.asdict(getattr(self, f.name))
            out[f.name] = {k: list(v) if isinstance(v, tuple) else v for k, v in part.items()}
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "PlantParams":
        """Build from :meth:`to_dict` output; missing parts/fields take their defaults, unknown ones raise."""
        if not isinstance(data, dict):
            raise TypeError(f"PlantParams.from_dict: expected a mapping, got {type(data).__name__}")
        reject_unknown_keys(data, cls, "PlantParams.from_dict")
        types = {"rotor": RotorParams, "motor": MotorParams, "esc": EscParams, "battery": BatteryParams,
                 "thermal": ThermalParams, "vehicle": VehicleParams}
        return cls(**{name: _from_dict(types[name], value, f"PlantParams.{name}") for name, value in data.items()})

    def replace(self, **parts: dict[str, Any]) -> "PlantParams":
        """Copy with some fields changed, e.g. ``p.replace(motor={"r20_ohm": 0.03})``."""
        changed = {name: dataclasses.replace(getattr(self, name), **values) for name, values in parts.items()}
        return dataclasses.replace(self, **changed)
