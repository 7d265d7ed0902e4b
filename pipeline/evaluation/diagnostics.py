"""Diagnostics of the learned controllers: the static loop gain at the Table 1 hover point (issue 11)."""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..control import Observation
from ..physics import atmosphere, plant
from ..physics.params import G0_MPS2, NOMINAL_BUS_V, PlantParams


def loop_gain(model, controller, calibrated: PlantParams, cfg: dict, d_omega_rpm: float = 50.0) -> dict:
    """The static loop gain of a learned controller at the Table 1 hover point, measured on the model itself.

    Along the fixed-pitch steady states of the calibrated plant around the hover trim, speed ω and the ESC input
    current I(ω) move together; the controller's commanded speed is read at ω ± Δω with the telemetry those
    steady states produce (everything else held), and

        G = Δω_sp / Δω          (0 if no input sees ω or I; G → 1 means the set-point follows the measured speed)

    A gain near 1 makes the measured-speed loop marginal: the network reads the thrust it is producing and
    answers the speed that produces it (issue 11). Reported with ∂ω_opt/∂ω and ∂ω_opt/∂I separately."""

    t1 = cfg["table1"]
    m = calibrated.vehicle.mtow_kg
    env = plant.Environment.from_pressure(float(atmosphere.isa(t1["alt_m"]).pressure_pa), t1["temp_c"], 40.0)
    t_rotor = m * G0_MPS2 / calibrated.vehicle.n_rotors
    pitch = calibrated.vehicle.fixed_pitch_deg
    w0 = float(plant.solve_omega_for_thrust(t_rotor, pitch, env.density_kgm3, env.temp_c, calibrated.rotor))

    def obs_at(w):
        op = plant.steady_state(w, pitch, env.density_kgm3, env.temp_c, t1["temp_c"], NOMINAL_BUS_V, calibrated)
        return Observation(1.0, t1["alt_m"], 0.0, env.pressure_pa, t1["temp_c"] + 6.0, t1["temp_c"], 40.0, w,
                           float(op.bus_current_a), NOMINAL_BUS_V, t1["temp_c"], t_rotor,
                           motor_phase_current_a=float(op.current_a))

    def y_of(o):
        return np.asarray(model(controller.inputs(o)[None, :]), float)[0]

    o0, op_, om_ = obs_at(w0), obs_at(w0 + d_omega_rpm), obs_at(w0 - d_omega_rpm)
    y0 = y_of(o0)
    gain = float((y_of(op_)[0] - y_of(om_)[0]) / (2 * d_omega_rpm))
    out = {"mode": controller.mode, "inputs": list(controller.input_quantities), "omega_hover_rpm": w0,
           "x_hover": controller.inputs(o0).tolist(), "y_hover": y0.tolist(), "static_loop_gain": gain}
    for field_, key, h in (("omega_rpm", "domega_opt_domega", d_omega_rpm),
                           ("esc_input_current_a", "domega_opt_dcurrent_rpm_per_a", 2.0)):
        a_, b_ = copy_obs(o0, **{field_: getattr(o0, field_) + h}), copy_obs(o0, **{field_: getattr(o0, field_) - h})
        out[key] = float((y_of(a_)[0] - y_of(b_)[0]) / (2 * h))
    return out


def copy_obs(o, **changes):
    return replace(o, **changes)
