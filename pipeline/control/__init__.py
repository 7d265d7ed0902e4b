"""Closed-loop controllers of the evaluation (paper §5): PID, lookup table, autopilot, HAARN (+ guard), oracle.

Every controller sees the same :class:`Observation` (sensor readings after the online EKF, never truth,
except the oracle's set-point search; every altitude hold, the oracle's too, is fed the EKF) at 20 Hz and
returns an :class:`Actuation`: a rotor-speed set-point, a collective pitch and an ESC current limit. A common
inner speed loop (:class:`pipeline.control.pid.SpeedLoop`) turns the speed set-point into the ESC duty. The
controllers differ only in how they map the thrust demand T_dem (from the altitude-hold loop or a demand
profile) onto (ω_sp, δ, I_lim):

    PID        ω_sp = ω_SL(T_dem)                                (sea-level thrust curve, fixed pitch)
    lookup     ω_sp = ω_SL(T_dem) · f_LT(H),  f_LT = sqrt(ρ0/ρ_ISA(H)) at discrete H, interpolated
    autopilot  ω_sp = ω_SL(T_dem / clamp(ρ_baro/ρ0, 0.5, 1.25))  (ArduPilot's compensation gain)
    haarn_paper ω_sp = ω_opt + [ω_SL(T_dem) − ω_SL(T_mission)],  δ = δ_pitch,  I_lim = I_limit  (paper §3.5)
    haarn      δ = δ_pitch(T_dem, air, T_motor),  ω_sp = ω_opt (the network's own; or the calibrated rotor map's
               ω_cal(T_dem, δ, ρ_sensed) with evaluate.haarn_omega_source: rotor_map),  I_lim = max(I_limit, I_need)
               (issue 11);
               above the calibrated plant's capacity in the sensed air: the capacity rule (control.capacity)
    oracle     (ω*, δ*) = argmax ETE on the TRUE plant delivering T_dem (an in-loop controller with a truth-fed
               set-point search and an EKF-fed altitude hold; not a bound: the bound is the per-step static
               optimum of pipeline.closedloop.bound); above the true plant's capacity: the capacity rule on it

The capacity rule (pipeline.control.capacity) is ONE rule for haarn and the oracle: a demand beyond the capacity flies
the max-thrust set-point of the controller's own plant model in its own air estimate.

ω_SL is built from the *calibrated* plant (models/plant_calibrated.json), never the true one.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..physics import plant as _plant
from ..physics.params import PlantParams, RHO0_KGM3

SEA_LEVEL_TEMP_C = 15.0


@dataclass
class Observation:
    """What the flight computer knows at one 20 Hz tick (all from sensors + the online EKF)."""

    t_s: float
    alt_m: float              # H_fusion (EKF)
    vz_mps: float             # EKF vertical speed
    pressure_pa: float        # barometer
    baro_temp_c: float        # barometer's own (self-heated) temperature
    amb_temp_c: float         # ambient sensor
    rh_pct: float
    omega_rpm: float          # ESC telemetry, mean over motors
    esc_input_current_a: float  # ESC telemetry: the ESC's INPUT (bus-side) current, mean over motors
    voltage_v: float          # ESC bus voltage
    motor_temp_c: float       # PT1000 surface temperature, max over motors
    thrust_demand_n: float    # per rotor, from the altitude-hold loop or the demand profile
    gps_age_s: float = 0.0    # time since the last usable GPS fix reached the EKF
    # The motor PHASE (DC-equivalent winding) current: not in the telemetry of the rigs modelled here; the
    # harness fills it from the plant so that a test can show which one a controller reads (NaN: unknown).
    motor_phase_current_a: float = float("nan")


@dataclass
class Actuation:
    omega_sp_rpm: float
    pitch_deg: float
    current_limit_a: float


class SeaLevelThrustMap:
    """ω_SL(T): the rotor speed that gives thrust T at the fixed pitch in sea-level ISA air, on the given
    (calibrated) plant. Tabulated once (thrust grid) and interpolated: the map a sea-level-tuned vehicle flies."""

    # Tables already built, by (rotor parameters, pitch): every controller of an evaluation builds the same map
    # from the same calibrated plant (a 701-point BEMT sweep each time otherwise). Keyed on the RotorParams
    # value (a frozen dataclass), so a different plant never reuses a table.
    _tables: dict = {}

    def __init__(self, params: PlantParams, pitch_deg: float | None = None, t_max_n: float = 400.0):
        self.pitch_deg = params.vehicle.fixed_pitch_deg if pitch_deg is None else float(pitch_deg)
        try:
            key = (params.rotor, self.pitch_deg)
            hit = self._tables.get(key)
        except TypeError:            # unhashable parameters: no caching
            key, hit = None, None
        if hit is None:
            omega = np.linspace(0.0, 7000.0, 701)
            loads = _plant.rotor.rotor_loads(omega, self.pitch_deg, RHO0_KGM3, SEA_LEVEL_TEMP_C, params.rotor)
            thrust = np.maximum.accumulate(np.maximum(loads.thrust_n, 0.0))
            keep = np.concatenate([[True], np.diff(thrust) > 1e-9])
            hit = (thrust[keep], omega[keep])
            if key is not None and len(self._tables) < 64:
                self._tables[key] = hit
        self._t, self._w = hit

    def omega_rpm(self, thrust_n):
        return np.interp(np.maximum(thrust_n, 0.0), self._t, self._w)


def load_calibrated(path) -> PlantParams:
    """``models/plant_calibrated.json`` -> PlantParams (the file holds ``to_dict()``, possibly under ``params``)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: calibrated plant not found (run `dvc repro calibrate`)")
    data = json.loads(p.read_text())
    if isinstance(data, dict) and "params" in data and isinstance(data["params"], dict):
        data = data["params"]
    elif isinstance(data, dict) and "plant" in data and isinstance(data["plant"], dict):
        data = data["plant"]
    try:
        return PlantParams.from_dict(data)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{p}: not a PlantParams dict: {exc}") from exc
