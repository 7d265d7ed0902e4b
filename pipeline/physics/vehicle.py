"""Hexacopter (20-50 kg) in vertical flight: thrust needed per rotor, downwash, vertical dynamics.

    T_rotor = m (g + a_z) / (n cos(tilt))       hover/climb acceleration a_z, tilt up to +-15 deg (paper)
    v_dw = sqrt(T/(2 rho A))                    momentum-theory induced velocity in hover
    m dv_z/dt = sum T cos(tilt) - m g - (1/2) rho C_D A (v_z - w_g)|v_z - w_g|

w_g is a vertical gust (air velocity, positive up): it changes the airspeed the frame's drag and the
rotors see (the rotors' axial climb rate is v_z - w_g). C_D A is an assumption.
"""
from __future__ import annotations

import numpy as np

from .params import G0_MPS2, RotorParams, VehicleParams


def thrust_required_per_rotor_n(mass_kg, accel_z_mps2, tilt_deg, params: VehicleParams):
    """Thrust per rotor for vertical acceleration ``accel_z_mps2`` at bank/tilt ``tilt_deg``."""
    m = np.asarray(mass_kg, dtype=float)
    a = np.asarray(accel_z_mps2, dtype=float)
    tilt = np.deg2rad(np.asarray(tilt_deg, dtype=float))
    return m * (G0_MPS2 + a) / (params.n_rotors * np.cos(tilt))


def downwash_mps(thrust_n, density_kgm3, params: RotorParams):
    """Induced velocity at the disk, sqrt(T/(2 rho A)) (zero for non-positive thrust)."""
    t = np.maximum(np.asarray(thrust_n, dtype=float), 0.0)
    return np.sqrt(t / (2.0 * np.asarray(density_kgm3, dtype=float) * params.disk_area_m2))


def vertical_drag_n(vz_mps, gust_mps, density_kgm3, params: VehicleParams):
    """Aerodynamic drag on the frame opposing the vertical airspeed v_z - w_g."""
    v_air = np.asarray(vz_mps, dtype=float) - np.asarray(gust_mps, dtype=float)
    return 0.5 * np.asarray(density_kgm3, dtype=float) * params.drag_area_m2 * v_air * np.abs(v_air)


def vertical_acceleration_mps2(total_thrust_n, vz_mps, gust_mps, density_kgm3, params: VehicleParams,
                               tilt_deg=0.0):
    """a_z = (sum T cos(tilt) - m g - drag)/m."""
    lift = np.asarray(total_thrust_n, dtype=float) * np.cos(np.deg2rad(tilt_deg))
    drag = vertical_drag_n(vz_mps, gust_mps, density_kgm3, params)
    return (lift - drag) / params.mass_kg - G0_MPS2
