"""Known source vocabularies -> canonical streams, as data: one table per source.

Each table maps a canonical stream to candidate sources, tried in order; each candidate maps canonical
columns to alternative ``(field, unit)`` pairs, also tried in order (first present wins). Where one field
name has carried two units over firmware versions (PX4 ``sensor_baro.pressure``: mbar, later Pa), the
alternatives list both and the proposal keeps the unit whose converted values are physically plausible.
``invalid`` lists sentinel values that mean "unknown" (become null). ``{motor}`` marks per-motor topics
or per-ESC array fields.
"""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Candidate:
    source: str
    fields: dict[str, tuple[tuple[str, str], ...]]
    sensor_time: str = "none"
    sensor_time_unit: str = "ns"
    invalid: dict[str, tuple[float, ...]] = field(default_factory=dict)


def _c(source, fields, **kw) -> Candidate:
    return Candidate(source, {k: tuple(v) for k, v in fields.items()}, **kw)


# PX4 ULog (pyulog): topic names and fields of PX4 v1.10 ... v1.15.
PX4_ULOG: dict[str, tuple[Candidate, ...]] = {
    "baro": (
        _c("vehicle_air_data", {"pressure_pa": [("baro_pressure_pa", "Pa")],
                                "temp_c": [("baro_temp_celcius", "degC")]},
           sensor_time="timestamp_sample", sensor_time_unit="us"),
        _c("sensor_baro", {"pressure_pa": [("pressure", "Pa"), ("pressure", "mbar")],
                           "temp_c": [("temperature", "degC")]},
           sensor_time="timestamp_sample", sensor_time_unit="us"),
        # PX4 before v1.7 (2016-2017): no pressure, only the ISA pressure altitude in sensor_combined.
        _c("sensor_combined", {"pressure_pa": [("baro_alt_meter", "m_isa")],
                               "temp_c": [("baro_temp_celcius", "degC")]}),
    ),
    "gps": tuple(
        _c(topic, {"alt_m": [("altitude_msl_m", "m"), ("alt", "mm")], "hdop": [("hdop", "1")],
                   "fix": [("fix_type", "1")], "sats": [("satellites_used", "1")]},
           sensor_time="timestamp_sample", sensor_time_unit="us")
        for topic in ("vehicle_gps_position", "sensor_gps")),
    "battery": (
        _c("battery_status", {"voltage_v": [("voltage_v", "V")], "battery_current_a": [("current_a", "A")],
                              "soc_pct": [("remaining", "frac")]},
           invalid={"battery_current_a": (-1.0,), "soc_pct": (-1.0,)}),
    ),
    "esc": (
        _c("esc_status", {"omega_rpm": [("esc[{motor}].esc_rpm", "rpm")],
                          "esc_input_current_a": [("esc[{motor}].esc_current", "A")],
                          "voltage_v": [("esc[{motor}].esc_voltage", "V")]}),
    ),
}

# ArduPilot DataFlash (pymavlink): message names and columns; FMTU units override these where present.
ARDUPILOT_DATAFLASH: dict[str, tuple[Candidate, ...]] = {
    # First present wins (a second sensor, BAR2/GPS2, is proposed only when the first is absent).
    "baro": tuple(_c(m, {"pressure_pa": [("Press", "Pa")], "temp_c": [("Temp", "degC")]}) for m in ("BARO", "BAR2")),
    "gps": tuple(_c(m, {"alt_m": [("Alt", "m")], "hdop": [("HDop", "1")], "fix": [("Status", "1")],
                        "sats": [("NSats", "1")]}) for m in ("GPS", "GPS2")),
    # Battery: BAT (>= 3.6), BATT (3.4-3.5), CURR (3.x; Volt in V or, in 3.1, cV: the plausible one is kept).
    "battery": (_c("BAT", {"voltage_v": [("Volt", "V")], "battery_current_a": [("Curr", "A")],
                           "soc_pct": [("RemPct", "%")]}),
                _c("BATT", {"voltage_v": [("Volt", "V")], "battery_current_a": [("Curr", "A")]}),
                _c("CURR", {"voltage_v": [("Volt", "V"), ("Volt", "cV")],
                            "battery_current_a": [("Curr", "A"), ("Curr", "cA")]}),
                _c("BAT2", {"voltage_v": [("Volt", "V")], "battery_current_a": [("Curr", "A")]}),
                _c("CURR2", {"voltage_v": [("Volt", "V")], "battery_current_a": [("Curr", "A")]})),
    "esc": (_c("ESC", {"motor": [("Instance", "1")], "omega_rpm": [("RPM", "rpm")],
                       "esc_input_current_a": [("Curr", "A")], "voltage_v": [("Volt", "V")]}),),
    "motor_temp": (_c("ESC", {"motor": [("Instance", "1")], "temp_c": [("MotTemp", "degC")]}),
                   _c("ESCX", {"motor": [("Instance", "1")], "temp_c": [("MotTemp", "degC")]})),
}

# RCbenchmark / Tyto test-stand exports and the simulator's chamber CSV: header names without units
# (units are read from the headers).
STAND_CSV: dict[str, tuple[Candidate, ...]] = {
    "stand": (_c("csv", {"thrust_n": [("Thrust", "")], "torque_nm": [("Torque", "")],
                         "voltage_v": [("Voltage", "")], "esc_input_current_a": [("Current", "")],
                         "omega_rpm": [("Motor Optical Speed", ""), ("Motor Electrical Speed", ""),
                                       ("Rotation speed", "")],
                         "pitch_deg": [("Pitch", "")]}),),
    "ambient": (_c("csv", {"temp_c": [("Chamber Temperature", ""), ("Ambient Temperature", "")],
                           "rh_pct": [("Relative Humidity", ""), ("Humidity", "")],
                           "pressure_pa": [("Chamber Pressure", ""), ("Ambient Pressure", "")]}),),
    "motor_temp": (_c("csv", {"temp_c": [("Motor Temperature", "")]}),),
}

# The simulator's MCAP topics (pipeline/sim writes them; JSON payloads, publish_time = sensor clock).
SIM_MCAP: dict[str, tuple[Candidate, ...]] = {
    "baro": (_c("/sensors/baro", {"pressure_pa": [("pressure", "Pa")], "temp_c": [("temperature", "degC")]},
                sensor_time="publish_time"),),
    "gps": (_c("/sensors/gps", {"alt_m": [("alt", "m")], "hdop": [("hdop", "1")], "fix": [("fix_type", "1")],
                                "sats": [("satellites_used", "1")]}, sensor_time="publish_time"),),
    "esc": (_c("/esc/{motor}", {"omega_rpm": [("rpm", "rpm")], "esc_input_current_a": [("current", "A")],
                                "voltage_v": [("voltage", "V")]}, sensor_time="publish_time"),),
    "battery": (_c("/battery", {"voltage_v": [("voltage", "V")], "battery_current_a": [("current", "A")],
                                "soc_pct": [("remaining", "frac")]}, sensor_time="publish_time"),),
    "ambient": (_c("/sensors/ambient", {"temp_c": [("temperature", "degC")], "rh_pct": [("humidity", "%")],
                                        "pressure_pa": [("pressure", "Pa")]}, sensor_time="publish_time"),),
    "motor_temp": (_c("/motor_temp/{motor}", {"temp_c": [("temperature", "degC")]}, sensor_time="publish_time"),),
    "pitch": (_c("/pitch/{motor}", {"pitch_deg": [("angle", "deg")]}, sensor_time="publish_time"),),
    "command": (_c("/cmd/{motor}", {"duty": [("duty", "1")], "pitch_cmd_deg": [("pitch_cmd", "deg")],
                                    "current_limit_a": [("current_limit", "A")]}, sensor_time="publish_time"),),
}

VOCABULARIES: dict[str, dict[str, tuple[Candidate, ...]]] = {
    "ulog": PX4_ULOG, "dataflash": ARDUPILOT_DATAFLASH, "stand_csv": STAND_CSV, "mcap": SIM_MCAP,
}

# File name endings -> format (for proposals over a folder of foreign files).
EXTENSIONS: dict[str, str] = {".mcap": "mcap", ".ulg": "ulog", ".bin": "dataflash", ".csv": "stand_csv",
                             ".db3": "ros2"}  # a ROS 2 bag's .mcap is told apart by ros2_bag.detect_format
