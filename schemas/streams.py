"""Canonical streams (docs/CONTRACTS.md section 4): one pandera model per stream.

Every stream has ``t_ns`` (int64 ns, flight computer clock), ``t_sensor_ns`` (int64 ns, the sender's own
clock; equal to ``t_ns`` for single-clock sources) and ``session`` (the source file's stem), and is sorted
by (``session``, ``t_ns``). Values are float64 in the unit their name carries; ``motor`` is int64,
``fix`` and ``sats`` nullable Int64.

What is fatal: a missing column, a wrong dtype, a null ``t_ns``/``t_sensor_ns``/``session``/``motor``,
rows not sorted by (session, t_ns). What is *not* fatal at ingest: the physical ranges below (the
``in_range`` checks) and nulls in value columns. Ingest reports them (file, column, check, examples,
count) and keeps the rows; the filter stage removes them with a ledger reason. Duplicate ``t_ns`` are
allowed here (same reason).
"""
from __future__ import annotations

import numpy as np
import pandas as pd
import pandera.pandas as pa
from pandera.typing import Series

# Canonical stream -> its value columns, in order (the manifest and the readers use this table).
STREAM_COLUMNS: dict[str, tuple[str, ...]] = {
    "baro": ("pressure_pa", "temp_c"),
    "gps": ("alt_m", "hdop", "fix", "sats"),
    "esc": ("motor", "omega_rpm", "esc_input_current_a", "voltage_v"),
    "battery": ("voltage_v", "battery_current_a", "soc_pct"),
    "ambient": ("temp_c", "rh_pct", "pressure_pa"),
    "motor_temp": ("motor", "temp_c"),
    "pitch": ("motor", "pitch_deg"),
    "stand": ("thrust_n", "torque_nm", "voltage_v", "esc_input_current_a", "omega_rpm", "pitch_deg"),
    "command": ("motor", "duty", "pitch_cmd_deg", "current_limit_a"),
}
#: Canonical names retired for one that says which current it is: (stream, old column) -> new column. A
#: campaign.yaml that still maps the old name keeps working; the manifest loader says so in one sentence.
DEPRECATED_COLUMNS: dict[tuple[str, str], str] = {
    ("esc", "current_a"): "esc_input_current_a",        # ESC telemetry reports its input (bus-side) current
    ("battery", "current_a"): "battery_current_a",      # pack current
    ("stand", "current_a"): "esc_input_current_a",      # the stand's supply current feeds the ESC
}
TIME_COLUMNS: tuple[str, ...] = ("t_ns", "t_sensor_ns", "session")
INT_COLUMNS: frozenset[str] = frozenset({"motor"})
NULLABLE_INT_COLUMNS: frozenset[str] = frozenset({"fix", "sats"})
# Columns a stream may lack in a source without the stream being useless (filled with nulls).
OPTIONAL_COLUMNS: dict[str, frozenset[str]] = {
    "ambient": frozenset({"pressure_pa", "rh_pct"}),
    "command": frozenset({"current_limit_a", "pitch_cmd_deg"}),
    "stand": frozenset({"torque_nm", "pitch_deg", "omega_rpm"}),
}


def _p(lo, hi, desc, nullable=True):
    return pa.Field(in_range={"min_value": lo, "max_value": hi}, nullable=nullable, description=desc)



def ordered_per_session(df: pd.DataFrame, strict: bool) -> pd.Series:
    """Row-wise check for a frame of several sessions: sessions in ascending order, and within a session
    ``t_ns`` increasing (``strict``: no two rows at one instant) or non-decreasing."""
    s = df["session"].to_numpy()
    t = df["t_ns"].to_numpy()
    ok = np.ones(len(df), dtype=bool)
    if len(df) > 1:
        same = s[1:] == s[:-1]
        ok[1:] = np.where(same, t[1:] > t[:-1] if strict else t[1:] >= t[:-1], s[1:] > s[:-1])
    return pd.Series(ok, index=df.index)


class StreamBase(pa.DataFrameModel):
    """Columns and ordering shared by every canonical stream."""

    t_ns: Series[np.int64] = pa.Field(nullable=False, description="flight computer clock [ns]")
    t_sensor_ns: Series[np.int64] = pa.Field(nullable=False, description="sender's own clock [ns]")
    session: Series[str] = pa.Field(nullable=False, description="source file stem (one flight or run)")

    class Config:
        strict = False
        coerce = False

    @pa.dataframe_check
    def sorted_by_session_then_t_ns(cls, df: pd.DataFrame) -> pd.Series:
        return ordered_per_session(df, strict=False)


class BaroStream(StreamBase):
    pressure_pa: Series[np.float64] = _p(1e4, 1.2e5, "static pressure [Pa]")
    temp_c: Series[np.float64] = _p(-60.0, 200.0, "sensor (board) temperature [degC]")


class GpsStream(StreamBase):
    alt_m: Series[np.float64] = _p(-500.0, 9000.0, "altitude above mean sea level [m]")
    hdop: Series[np.float64] = _p(0.0, 100.0, "horizontal dilution of precision [1]")
    fix: Series[pd.Int64Dtype] = _p(0, 8, "fix type, MAVLink GPS_FIX_TYPE numbering (3 = 3D) [1]")
    sats: Series[pd.Int64Dtype] = _p(0, 64, "satellites used [1]")


class EscStream(StreamBase):
    motor: Series[np.int64] = pa.Field(ge=0, le=63, nullable=False, description="motor index [1]")
    omega_rpm: Series[np.float64] = _p(0.0, 30000.0, "rotor speed [rpm]")
    esc_input_current_a: Series[np.float64] = _p(-10.0, 300.0, "ESC input (bus-side) current, as ESC telemetry "
                                                              "reports it; not the motor phase current [A]")
    voltage_v: Series[np.float64] = _p(0.0, 100.0, "ESC supply voltage [V]")


class BatteryStream(StreamBase):
    voltage_v: Series[np.float64] = _p(0.0, 100.0, "pack voltage [V]")
    battery_current_a: Series[np.float64] = _p(-50.0, 1000.0, "pack current, discharge positive [A]")
    soc_pct: Series[np.float64] = _p(0.0, 100.0, "state of charge [%]")


class AmbientStream(StreamBase):
    temp_c: Series[np.float64] = _p(-60.0, 80.0, "ambient air temperature [degC]")
    rh_pct: Series[np.float64] = _p(0.0, 100.0, "relative humidity [%]")
    pressure_pa: Series[np.float64] = _p(1e4, 1.2e5, "ambient (chamber) pressure [Pa]")


class MotorTempStream(StreamBase):
    motor: Series[np.int64] = pa.Field(ge=0, le=63, nullable=False, description="motor index [1]")
    temp_c: Series[np.float64] = _p(-60.0, 200.0, "motor surface temperature [degC]")


class PitchStream(StreamBase):
    motor: Series[np.int64] = pa.Field(ge=0, le=63, nullable=False, description="motor index [1]")
    pitch_deg: Series[np.float64] = _p(-30.0, 60.0, "blade pitch at 75 % radius [deg]")


class StandStream(StreamBase):
    thrust_n: Series[np.float64] = _p(-50.0, 5000.0, "thrust, positive lifting [N]")
    torque_nm: Series[np.float64] = _p(-50.0, 500.0, "shaft torque, positive resisting [N·m]")
    voltage_v: Series[np.float64] = _p(0.0, 100.0, "supply voltage [V]")
    esc_input_current_a: Series[np.float64] = _p(-10.0, 500.0, "supply current into the ESC (the stand's current "
                                                              "sensor sits between supply and ESC) [A]")
    omega_rpm: Series[np.float64] = _p(0.0, 30000.0, "rotor speed [rpm]")
    pitch_deg: Series[np.float64] = _p(-30.0, 60.0, "blade pitch [deg]")


class CommandStream(StreamBase):
    motor: Series[np.int64] = pa.Field(ge=0, le=63, nullable=False, description="motor index [1]")
    duty: Series[np.float64] = _p(0.0, 1.0, "ESC duty command [1]")
    pitch_cmd_deg: Series[np.float64] = _p(-30.0, 60.0, "pitch command [deg]")
    current_limit_a: Series[np.float64] = _p(0.0, 500.0, "current limit command [A]")


STREAM_MODELS: dict[str, type[StreamBase]] = {
    "baro": BaroStream, "gps": GpsStream, "esc": EscStream, "battery": BatteryStream,
    "ambient": AmbientStream, "motor_temp": MotorTempStream, "pitch": PitchStream,
    "stand": StandStream, "command": CommandStream,
}


def column_dtype(column: str) -> str:
    """The pandas dtype a canonical value column is stored with."""
    if column in INT_COLUMNS:
        return "int64"
    if column in NULLABLE_INT_COLUMNS:
        return "Int64"
    return "float64"
