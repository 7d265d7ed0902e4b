"""The aligned 20 Hz frame and the fused frame (docs/CONTRACTS.md section 6).

Permissive by design: chamber-only columns (``thrust_n``, ``torque_nm``) are optional, value columns are
nullable where a gap is allowed (``gap`` marks such ticks), and ``coerce=True`` lets integer-like columns
arrive as float after resampling. Fatal: missing required columns, null ``t_ns``/``session``, rows not
sorted by (session, t_ns) or duplicated ticks. Physical ranges are checks too; callers choose whether a
range failure is fatal (``schemas.report.validate(..., fatal_ranges=...)``).
"""
from __future__ import annotations

import numpy as np
import pandas as pd
import pandera.pandas as pa
from pandera.typing import Series

from .streams import ordered_per_session


def _v(lo, hi, desc, nullable=True, required=True):
    return pa.Field(in_range={"min_value": lo, "max_value": hi}, nullable=nullable,
                    required=required, description=desc)


class AlignedFrame(pa.DataFrameModel):
    """One row per 20 Hz tick; motor values are the mean over motors, ``motor_temp_c`` the max."""

    session: Series[str] = pa.Field(nullable=False, description="flight or run")
    t_ns: Series[np.int64] = pa.Field(nullable=False, description="tick time, flight computer clock [ns]")
    pressure_pa: Series[float] = _v(1e4, 1.2e5, "static pressure [Pa]")
    baro_temp_c: Series[float] = _v(-60.0, 200.0, "barometer temperature [degC]")
    gps_alt_m: Series[float] = _v(-500.0, 9000.0, "GPS altitude MSL [m]")
    hdop: Series[float] = _v(0.0, 100.0, "HDOP [1]")
    fix: Series[float] = _v(0, 8, "GPS fix type [1]")
    sats: Series[float] = _v(0, 64, "satellites used [1]")
    gps_ok: Series[bool] = pa.Field(nullable=False, description="GPS passes fix/HDOP gates")
    amb_temp_c: Series[float] = _v(-60.0, 80.0, "ambient temperature [degC]")
    rh_pct: Series[float] = _v(0.0, 100.0, "relative humidity [%]")
    battery_voltage_v: Series[float] = _v(0.0, 100.0, "pack voltage [V]")
    battery_current_a: Series[float] = _v(-50.0, 1000.0, "pack current [A]")
    soc_pct: Series[float] = _v(0.0, 100.0, "state of charge [%]")
    omega_rpm: Series[float] = _v(0.0, 30000.0, "mean rotor speed [rpm]")
    esc_input_current_a: Series[float] = _v(-10.0, 300.0, "mean ESC input (bus-side) current per motor: ESC "
                                            "telemetry in flight, the supply current on a stand [A]")
    voltage_v: Series[float] = _v(0.0, 100.0, "mean ESC voltage [V]")
    motor_temp_c: Series[float] = _v(-60.0, 200.0, "hottest motor temperature [degC]")
    pitch_deg: Series[float] = _v(-30.0, 60.0, "mean blade pitch [deg]")
    thrust_n: Series[float] = _v(-50.0, 5000.0, "stand thrust (chamber) [N]", required=False)
    torque_nm: Series[float] = _v(-50.0, 500.0, "stand torque (chamber) [N·m]", required=False)
    gap: Series[bool] = pa.Field(nullable=False, description="tick inside a gap of a required stream")

    class Config:
        strict = False
        coerce = True

    @pa.dataframe_check
    def sorted_unique_ticks_per_session(cls, df: pd.DataFrame) -> pd.Series:
        return ordered_per_session(df, strict=True)


class FusedFrame(AlignedFrame):
    """Aligned frame plus the EKF outputs (H_fusion and its derivatives)."""

    alt_baro_m: Series[float] = _v(-500.0, 9000.0, "barometric altitude [m]")
    alt_fused_m: Series[float] = _v(-500.0, 9000.0, "fused altitude H_fusion [m]")
    vz_mps: Series[float] = _v(-50.0, 50.0, "vertical speed, up positive [m/s]")
    az_mps2: Series[float] = _v(-50.0, 50.0, "vertical acceleration, up positive [m/s^2]")
