"""ROS 2 message types the ROS 2 bag reader (``ros2_bag.py``) understands, and how they map onto the canonical streams.

Message definitions, in the order the reader uses them:

1. the bag's own: rosbag2 MCAP stores each channel's ``ros2msg`` schema, and sqlite3 storage since Iron a
   ``message_definitions`` table; a definition that does not decode its own messages (rosbag2's test bags hold
   stubs such as ``uint8 level`` for ``rcl_interfaces/msg/Log``) is set aside with a note;
2. the library's store: ``rosbags`` ships every standard ROS 2 interface (``std_msgs``, ``sensor_msgs``,
   ``rcl_interfaces`` ...; we use its newest distro, ``Stores.LATEST``);
3. the definitions below, registered from text with ``rosbags.typesys.get_types_from_msg``, for packages
   that are not standard ROS 2 interfaces. Each names where it was transcribed from.

A type that is in none of these is reported by name (ingest report ``info.unknown_types``).

Units and conventions the vocabulary below encodes (each from the message's own comments):

- ``sensor_msgs/FluidPressure.fluid_pressure`` Pa; ``Temperature.temperature`` °C;
  ``RelativeHumidity.relative_humidity`` 0-1 (not %); ``BatteryState.percentage`` 0-1;
  ``BatteryState.current`` A, *negative while discharging* (the reader negates it: canonical ``battery_current_a`` is
  positive out of the pack, as MAVROS publishes ``-current_battery``).
- ``sensor_msgs/NavSatFix.altitude`` is metres above the **WGS-84 ellipsoid**, not MSL; so are
  ``GPSRAW.alt_ellipsoid`` and ``SensorGps.alt_ellipsoid``. The reader converts to MSL as
  ``h_msl = h_ellipsoid - N`` with the geoid undulation ``N`` the manifest states under
  ``site.geoid_undulation_m`` (take it from a geoid model at the site, e.g. EGM2008 via GeographicLib's
  ``GeoidEval``; say which in ``site.geoid_model``); without it the values stay ellipsoidal and every file
  read says so in a warning (the error is N itself, −107 ... +86 m on Earth).
- ``mavros_msgs/GPSRAW.eph``/``epv`` are HDOP/VDOP × 100 (MAVLink ``GPS_RAW_INT``), 65535 = unknown;
  ``alt`` is mm above MSL.
- Time: the bag's receive time (the recorder's clock) is ``t_ns``; a ``header.stamp`` (``builtin_interfaces/Time``,
  exact integer ns) or a px4_msgs ``timestamp_sample`` (µs since the autopilot's boot) is ``t_sensor_ns``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

# ------------------------------------------------------------------ definitions registered from text

#: type -> (.msg text, where it was transcribed from)
EXTRA_DEFINITIONS: dict[str, tuple[str, str]] = {
    "mavros_msgs/msg/ESCTelemetryItem": ("""\
std_msgs/Header header
float32 temperature
float32 voltage
float32 current
float32 totalcurrent
int32 rpm
uint16 count
""", "mavlink/mavros, mavros_msgs/msg/ESCTelemetryItem.msg (APM ESC telemetry as returned by BLHeli)"),
    "mavros_msgs/msg/ESCTelemetry": ("""\
std_msgs/Header header
mavros_msgs/ESCTelemetryItem[] esc_telemetry
""", "mavlink/mavros, mavros_msgs/msg/ESCTelemetry.msg"),
    "mavros_msgs/msg/GPSRAW": ("""\
std_msgs/Header header
uint8 GPS_FIX_TYPE_NO_GPS = 0
uint8 GPS_FIX_TYPE_NO_FIX = 1
uint8 GPS_FIX_TYPE_2D_FIX = 2
uint8 GPS_FIX_TYPE_3D_FIX = 3
uint8 GPS_FIX_TYPE_DGPS = 4
uint8 GPS_FIX_TYPE_RTK_FLOATR = 5
uint8 GPS_FIX_TYPE_RTK_FIXEDR = 6
uint8 GPS_FIX_TYPE_STATIC = 7
uint8 GPS_FIX_TYPE_PPP = 8
uint8 fix_type
int32 lat
int32 lon
int32 alt
uint16 eph
uint16 epv
uint16 vel
uint16 cog
uint8 satellites_visible
int32 alt_ellipsoid
uint32 h_acc
uint32 v_acc
uint32 vel_acc
int32 hdg_acc
uint16 yaw
uint8 dgps_numch
uint32 dgps_age
""", "mavlink/mavros, mavros_msgs/msg/GPSRAW.msg (MAVLink GPS_RAW_INT + GPS2_RAW)"),
    "px4_msgs/msg/SensorBaro": ("""\
uint64 timestamp
uint64 timestamp_sample
uint32 device_id
float32 pressure
float32 temperature
uint32 error_count
uint8 ORB_QUEUE_LENGTH = 4
""", "PX4/PX4-Autopilot msg/SensorBaro.msg (px4_msgs is generated from it)"),
    "px4_msgs/msg/SensorGps": ("""\
uint64 timestamp
uint64 timestamp_sample
uint32 device_id
int32 lat
int32 lon
int32 alt
int32 alt_ellipsoid
float32 s_variance_m_s
float32 c_variance_rad
uint8 fix_type
float32 eph
float32 epv
float32 hdop
float32 vdop
int32 noise_per_ms
uint16 automatic_gain_control
uint8 JAMMING_STATE_UNKNOWN = 0
uint8 JAMMING_STATE_OK = 1
uint8 JAMMING_STATE_WARNING = 2
uint8 JAMMING_STATE_CRITICAL = 3
uint8 jamming_state
int32 jamming_indicator
float32 vel_m_s
float32 vel_n_m_s
float32 vel_e_m_s
float32 vel_d_m_s
float32 cog_rad
bool vel_ned_valid
int32 timestamp_time_relative
uint64 time_utc_usec
uint8 satellites_used
float32 heading
float32 heading_offset
float32 heading_accuracy
float32 rtcm_injection_rate
uint8 selected_rtcm_instance
""", "PX4/px4_msgs msg/SensorGps.msg (PX4 v1.14: topics sensor_gps and vehicle_gps_position)"),
    "px4_msgs/msg/BatteryStatus": ("""\
uint64 timestamp
bool connected
float32 voltage_v
float32 voltage_filtered_v
float32 current_a
float32 current_filtered_a
float32 current_average_a
float32 discharged_mah
float32 remaining
float32 scale
float32 time_remaining_s
float32 temperature
uint8 cell_count
uint8 source
uint8 priority
uint16 capacity
uint16 cycle_count
uint16 average_time_to_empty
uint16 serial_number
uint16 manufacture_date
uint16 state_of_health
uint16 max_error
uint8 id
uint16 interface_error
float32[14] voltage_cell_v
float32 max_cell_voltage_delta
bool is_powering_off
bool is_required
uint16 faults
uint32 custom_faults
uint8 warning
uint8 mode
""", "PX4/PX4-Autopilot msg/BatteryStatus.msg (fields; constants omitted)"),
    "px4_msgs/msg/EscReport": ("""\
uint64 timestamp
uint32 esc_errorcount
int32 esc_rpm
float32 esc_voltage
float32 esc_current
float32 esc_temperature
float32 motor_temperature
uint8 esc_address
uint8 esc_cmdcount
uint8 esc_state
uint8 actuator_function
uint16 failures
int8 esc_power
""", "PX4/PX4-Autopilot msg/EscReport.msg (fields; constants omitted)"),
    "px4_msgs/msg/EscStatus": ("""\
uint64 timestamp
uint8 CONNECTED_ESC_MAX = 8
uint16 counter
uint8 esc_count
uint8 esc_connectiontype
uint8 esc_online_flags
px4_msgs/EscReport[8] esc
""", "PX4/px4_msgs msg/EscStatus.msg (constants other than CONNECTED_ESC_MAX omitted)"),
    # Our own, for what no standard interface carries: the flight computer's rotor commands. A bag written
    # by pipeline/ros2_export.py embeds this definition (as any rosbag2 >= Iron does for its types).
    "haarn_msgs/msg/RotorCommand": ("""\
std_msgs/Header header
float64 duty
float64 pitch_cmd_deg
float64 current_limit_a
""", "this project (pipeline/io/ros2_types.py): duty 0-1, pitch command deg, current limit A"),
}
# px4_msgs/VehicleGpsPosition: PX4 v1.14+ publishes vehicle_gps_position as SensorGps; older px4_msgs had a
# VehicleGpsPosition type with the same alt/hdop/fix_type/satellites_used fields, registered as an alias.
EXTRA_DEFINITIONS["px4_msgs/msg/VehicleGpsPosition"] = (
    EXTRA_DEFINITIONS["px4_msgs/msg/SensorGps"][0],
    "PX4/px4_msgs msg/SensorGps.msg under the older name VehicleGpsPosition (same fields the vocabulary reads)")


# ------------------------------------------------------------------ per-field semantics
#: (type, field) -> (factor applied before unit conversion, why)
FIELD_FACTORS: dict[tuple[str, str], tuple[float, str]] = {
    ("sensor_msgs/msg/BatteryState", "current"): (
        -1.0, "sensor_msgs/BatteryState.current is negative while discharging: negated to current out of the pack"),
    ("mavros_msgs/msg/GPSRAW", "eph"): (0.01, "GPSRAW.eph is HDOP x 100 (MAVLink GPS_RAW_INT): divided by 100"),
    ("mavros_msgs/msg/GPSRAW", "epv"): (0.01, "GPSRAW.epv is VDOP x 100 (MAVLink GPS_RAW_INT): divided by 100"),
}
#: (type, field path) -> ({source value: canonical value}, why): enumerations recoded to the canonical ones
FIELD_MAPS: dict[tuple[str, str], tuple[dict[float, float], str]] = {
    ("sensor_msgs/msg/NavSatFix", "status.status"): (
        {-1.0: 0.0, 0.0: 3.0, 1.0: 4.0, 2.0: 4.0},
        "NavSatStatus -1 no fix / 0 fix / 1 SBAS / 2 GBAS recoded to GPS fix types 0 / 3 / 4 / 4 (NavSatFix "
        "does not tell 2D from 3D: a fix counts as 3D)"),
}
#: (type, field) holding heights above the WGS-84 ellipsoid (converted with site.geoid_undulation_m)
ELLIPSOIDAL: set[tuple[str, str]] = {
    ("sensor_msgs/msg/NavSatFix", "altitude"), ("mavros_msgs/msg/GPSRAW", "alt_ellipsoid"),
    ("px4_msgs/msg/SensorGps", "alt_ellipsoid"), ("px4_msgs/msg/VehicleGpsPosition", "alt_ellipsoid"),
}


# ------------------------------------------------------------------ vocabulary: canonical streams
@dataclass(frozen=True)
class Join:
    """A canonical column carried by another topic (ROS splits one sensor read into single-quantity messages)."""

    msgtype: str
    field: str
    unit: str
    hints: tuple[str, ...] = ()


@dataclass(frozen=True)
class RosCandidate:
    msgtype: str
    fields: dict[str, tuple[str, str]]               # canonical column -> (field path, unit)
    sensor_time: str = "header.stamp"
    sensor_time_unit: str = "ns"
    hints: tuple[str, ...] = ()                      # topic name must contain one of these (when given)
    per_motor_topic: bool = False                    # one topic per motor: /motor_temp/0, /motor_temp/1 ...
    joins: dict[str, Join] = field(default_factory=dict)
    invalid: dict[str, tuple[float, ...]] = field(default_factory=dict)


_GPS_PX4 = {"alt_m": ("alt", "mm"), "hdop": ("hdop", "1"), "fix": ("fix_type", "1"), "sats": ("satellites_used", "1")}

#: canonical stream -> candidates, tried in order (first whose type a bag has wins)
ROS2_VOCABULARY: dict[str, tuple[RosCandidate, ...]] = {
    "baro": (
        RosCandidate("sensor_msgs/msg/FluidPressure", {"pressure_pa": ("fluid_pressure", "Pa")},
                     hints=("baro", "static_pressure", "pressure"),
                     joins={"temp_c": Join("sensor_msgs/msg/Temperature", "temperature", "degC", ("baro",))}),
        RosCandidate("px4_msgs/msg/SensorBaro", {"pressure_pa": ("pressure", "Pa"), "temp_c": ("temperature", "degC")},
                     sensor_time="timestamp_sample", sensor_time_unit="us"),
    ),
    "gps": (
        RosCandidate("mavros_msgs/msg/GPSRAW", {"alt_m": ("alt", "mm"), "hdop": ("eph", "1"), "fix": ("fix_type", "1"),
                                                "sats": ("satellites_visible", "1")},
                     invalid={"hdop": (65535.0,), "sats": (255.0,)}),
        RosCandidate("px4_msgs/msg/SensorGps", _GPS_PX4, sensor_time="timestamp_sample", sensor_time_unit="us"),
        RosCandidate("px4_msgs/msg/VehicleGpsPosition", _GPS_PX4, sensor_time="timestamp_sample",
                     sensor_time_unit="us"),
        RosCandidate("sensor_msgs/msg/NavSatFix", {"alt_m": ("altitude", "m"), "fix": ("status.status", "1")}),
    ),
    "battery": (
        RosCandidate("sensor_msgs/msg/BatteryState", {"voltage_v": ("voltage", "V"),
                                                      "battery_current_a": ("current", "A"),
                                                      "soc_pct": ("percentage", "frac")}),
        RosCandidate("px4_msgs/msg/BatteryStatus", {"voltage_v": ("voltage_v", "V"),
                                                    "battery_current_a": ("current_a", "A"),
                                                    "soc_pct": ("remaining", "frac")},
                     sensor_time="timestamp", sensor_time_unit="us",
                     invalid={"battery_current_a": (-1.0,), "soc_pct": (-1.0,)}),
    ),
    "esc": (
        RosCandidate("mavros_msgs/msg/ESCTelemetry", {"omega_rpm": ("esc_telemetry[{motor}].rpm", "rpm"),
                                                      "esc_input_current_a": ("esc_telemetry[{motor}].current", "A"),
                                                      "voltage_v": ("esc_telemetry[{motor}].voltage", "V")}),
        RosCandidate("px4_msgs/msg/EscStatus", {"omega_rpm": ("esc[{motor}].esc_rpm", "rpm"),
                                                "esc_input_current_a": ("esc[{motor}].esc_current", "A"),
                                                "voltage_v": ("esc[{motor}].esc_voltage", "V")},
                     sensor_time="timestamp", sensor_time_unit="us"),
    ),
    "ambient": (
        RosCandidate("sensor_msgs/msg/Temperature", {"temp_c": ("temperature", "degC")},
                     hints=("ambient", "outside", "outdoor", "air", "env"),
                     joins={"rh_pct": Join("sensor_msgs/msg/RelativeHumidity", "relative_humidity", "frac")}),
    ),
    "motor_temp": (
        RosCandidate("sensor_msgs/msg/Temperature", {"temp_c": ("temperature", "degC")}, hints=("motor",),
                     per_motor_topic=True),
        RosCandidate("px4_msgs/msg/EscStatus", {"temp_c": ("esc[{motor}].motor_temperature", "degC")},
                     sensor_time="timestamp", sensor_time_unit="us"),
    ),
    "pitch": (
        RosCandidate("sensor_msgs/msg/JointState", {"pitch_deg": ("position[{motor}]", "rad")}, hints=("pitch",)),
    ),
    "command": (
        RosCandidate("haarn_msgs/msg/RotorCommand", {"duty": ("duty", "1"), "pitch_cmd_deg": ("pitch_cmd_deg", "deg"),
                                                     "current_limit_a": ("current_limit_a", "A")},
                     per_motor_topic=True),
    ),
}


def understood_types() -> list[str]:
    """Every message type the vocabulary maps (for the format table of docs/campaigns.md and reports)."""
    out = {c.msgtype for cands in ROS2_VOCABULARY.values() for c in cands}
    out |= {j.msgtype for cands in ROS2_VOCABULARY.values() for c in cands for j in c.joins.values()}
    return sorted(out)
