"""Write a simulated flight as the ROS 2 bag a companion computer running MAVROS would record (``rosbags`` writer).

``python -m pipeline.ros2_export SRC DEST [--storage mcap|sqlite3] [--geoid-undulation-m N]`` reads the
simulator's JSON-MCAP flight files in ``SRC`` (``flight_*.mcap``, as ``simulate`` writes them) and writes one
rosbag2 bag per file under ``DEST/<session>/`` (``<session>.mcap`` or ``<session>.db3`` + ``metadata.yaml``),
with every message's definition embedded (as rosbag2 >= Iron does). No ``campaign.yaml`` is written:
``haarn campaign add DEST --kind flight`` proposes one, as for any foreign bag.

Same instants and values as the JSON file, in ROS types and conventions (``header.stamp`` = the JSON
``publish_time``, the bag's receive time = its ``log_time``):

=============================  =====================================  ==========================================
JSON topic                     ROS 2 topic                            type (encoding)
=============================  =====================================  ==========================================
/sensors/baro                  /mavros/imu/static_pressure            sensor_msgs/FluidPressure (Pa, float64)
                               /mavros/imu/temperature_baro           sensor_msgs/Temperature (°C, float64)
/sensors/gps                   /mavros/gpsstatus/gps1/raw             mavros_msgs/GPSRAW (alt mm MSL int32,
                                                                      eph = HDOP x 100 uint16)
                               /mavros/global_position/raw/fix        sensor_msgs/NavSatFix (altitude above the
                                                                      WGS-84 ellipsoid = MSL + N)
/battery                       /mavros/battery                        sensor_msgs/BatteryState (float32; current
                                                                      negative while discharging; percentage 0-1)
/esc/{j}                       /mavros/esc_telemetry/telemetry        mavros_msgs/ESCTelemetry (one message per
                                                                      bus frame, rpm int32, float32 V/A)
/sensors/ambient               /ambient/temperature,                  sensor_msgs/Temperature, RelativeHumidity
                               /ambient/relative_humidity             (0-1)
/motor_temp/{j}                /motor_temp/{j}                        sensor_msgs/Temperature
/pitch/{j}                     /pitch/joint_states                    sensor_msgs/JointState (position rad)
/cmd/{j}                       /cmd/{j}                               haarn_msgs/RotorCommand (ros2_types.py)
=============================  =====================================  ==========================================

So the encodings, not the values, differ: float32 battery and ESC voltage/current (~1e-7 relative), integer
millimetres of GPS altitude and hundredths of HDOP (the simulator already rounds to those), rad for pitch.
``N`` (``--geoid-undulation-m``, default -30.0 m) is an illustrative geoid undulation, not a geoid model's
value at the simulated site: it only makes the ellipsoidal NavSatFix differ from MSL as a real one does.
"""
from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer

from .io.mcap_reader import decode_payloads, scan_mcap
from .io.ros2_bag import library_store

DEFAULT_GEOID_UNDULATION_M = -30.0
STORAGES = ("mcap", "sqlite3")


def _json_channels(path: Path) -> dict[str, dict]:
    """topic -> {'log': int64 ns, 'pub': int64 ns, field: values} of a simulator JSON-MCAP file."""
    scan = scan_mcap(path)
    out: dict[str, dict] = {}
    for cid, ch in sorted(scan.channels.items()):
        dicts, ok = decode_payloads(scan.payloads[cid], ch, scan.schemas.get(ch.schema_id))
        if not ok.all():
            raise ValueError(f"{path}: topic {ch.topic}: {int((~ok).sum())} unparseable payload(s)")
        cols: dict = {"log": np.array(scan.log_time[cid], dtype=np.uint64).astype(np.int64),
                      "pub": np.array(scan.publish_time[cid], dtype=np.uint64).astype(np.int64)}
        for k in (dicts[0] if dicts else {}):
            cols[k] = [d[k] for d in dicts]
        out[ch.topic] = cols
    return out


def _per_motor(channels: dict, prefix: str) -> list[dict]:
    js = sorted(int(t[len(prefix):]) for t in channels if t.startswith(prefix) and t[len(prefix):].isdigit())
    return [channels[f"{prefix}{j}"] for j in js]


def _header(T, pub, frame):
    pub = int(pub)
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=pub // 1_000_000_000,
                                                                          nanosec=pub % 1_000_000_000), frame_id=frame)


def _per_sample(T, ch: dict, frame: str, add, messages) -> None:
    """Per sample of channel ``ch``: one message per (order, topic, type, fields(i)), sharing one header."""
    for i in range(len(ch["log"])):
        h = _header(T, ch["pub"][i], frame)
        for order, topic, typ, fields_of in messages:
            add(order, topic, typ, ch["log"][i], T[typ](header=h, **fields_of(i)))


def _baro_gps_messages(T, channels: dict, add, geoid_undulation_m: float) -> None:
    """MAVROS static pressure, baro temperature, GPSRAW and NavSatFix."""
    b = channels["/sensors/baro"]
    _per_sample(T, b, "baro", add, (
        (0, "/mavros/imu/static_pressure", "sensor_msgs/msg/FluidPressure",
         lambda i: {"fluid_pressure": float(b["pressure"][i]), "variance": 0.0}),
        (1, "/mavros/imu/temperature_baro", "sensor_msgs/msg/Temperature",
         lambda i: {"temperature": float(b["temperature"][i]), "variance": 0.0})))
    g = channels["/sensors/gps"]
    for i in range(len(g["log"])):
        h = _header(T, g["pub"][i], "gps")
        alt, hdop, vdop = float(g["alt"][i]), float(g["hdop"][i]), float(g["vdop"][i])
        fix = int(g["fix_type"][i])
        add(2, "/mavros/gpsstatus/gps1/raw", "mavros_msgs/msg/GPSRAW", g["log"][i], T["mavros_msgs/msg/GPSRAW"](
            header=h, fix_type=fix, lat=int(round(float(g["lat"][i]) * 1e7)), lon=int(round(float(g["lon"][i]) * 1e7)),
            alt=int(round(alt * 1000.0)), eph=int(round(hdop * 100.0)), epv=int(round(vdop * 100.0)), vel=65535,
            cog=65535, satellites_visible=int(g["satellites_used"][i]),
            alt_ellipsoid=int(round((alt + geoid_undulation_m) * 1000.0)), h_acc=0, v_acc=0, vel_acc=0, hdg_acc=0,
            yaw=0, dgps_numch=0, dgps_age=0))
        cov = np.zeros(9)
        cov[0] = cov[4] = hdop ** 2
        cov[8] = vdop ** 2
        add(3, "/mavros/global_position/raw/fix", "sensor_msgs/msg/NavSatFix", g["log"][i],
            T["sensor_msgs/msg/NavSatFix"](
                header=h, status=T["sensor_msgs/msg/NavSatStatus"](status=0 if fix >= 2 else -1, service=1),
                latitude=float(g["lat"][i]), longitude=float(g["lon"][i]), altitude=alt + geoid_undulation_m,
                position_covariance=cov, position_covariance_type=1))


def _battery_esc_messages(T, channels: dict, add) -> None:
    """MAVROS BatteryState and ESCTelemetry (every ESC of one bus instant in one message)."""
    bt = channels["/battery"]
    empty32 = np.zeros(0, dtype=np.float32)
    for i in range(len(bt["log"])):
        add(4, "/mavros/battery", "sensor_msgs/msg/BatteryState", bt["log"][i], T["sensor_msgs/msg/BatteryState"](
            header=_header(T, bt["pub"][i], "battery"), voltage=float(bt["voltage"][i]), temperature=float("nan"),
            current=-float(bt["current"][i]), charge=float("nan"), capacity=float("nan"),
            design_capacity=float("nan"), percentage=float(bt["remaining"][i]), power_supply_status=2,
            power_supply_health=0, power_supply_technology=3, present=True, cell_voltage=empty32,
            cell_temperature=empty32, location="", serial_number=""))
    escs = _per_motor(channels, "/esc/")
    if escs:
        n = len(escs[0]["log"])
        if any(len(e["log"]) != n or not np.array_equal(e["log"], escs[0]["log"]) for e in escs):
            raise ValueError("ESC channels are not on one bus clock (different instants): cannot pack them "
                             "into ESCTelemetry messages")
        Item = T["mavros_msgs/msg/ESCTelemetryItem"]
        for i in range(n):
            items = [Item(header=_header(T, e["pub"][i], f"esc{j}"), temperature=float("nan"),
                          voltage=float(e["voltage"][i]), current=float(e["current"][i]), totalcurrent=0.0,
                          rpm=int(round(float(e["rpm"][i]))), count=i % 65536) for j, e in enumerate(escs)]
            add(5, "/mavros/esc_telemetry/telemetry", "mavros_msgs/msg/ESCTelemetry", escs[0]["log"][i],
                T["mavros_msgs/msg/ESCTelemetry"](header=_header(T, escs[0]["pub"][i], "esc"), esc_telemetry=items))


def _ambient_motor_messages(T, channels: dict, add) -> None:
    """Ambient temperature and humidity; one Temperature topic per motor."""
    a = channels["/sensors/ambient"]
    _per_sample(T, a, "ambient", add, (
        (6, "/ambient/temperature", "sensor_msgs/msg/Temperature",
         lambda i: {"temperature": float(a["temperature"][i]), "variance": 0.0}),
        (7, "/ambient/relative_humidity", "sensor_msgs/msg/RelativeHumidity",
         lambda i: {"relative_humidity": float(a["humidity"][i]) / 100.0, "variance": 0.0})))
    for j, m in enumerate(_per_motor(channels, "/motor_temp/")):
        for i in range(len(m["log"])):
            add(8 + j, f"/motor_temp/{j}", "sensor_msgs/msg/Temperature", m["log"][i],
                T["sensor_msgs/msg/Temperature"](header=_header(T, m["pub"][i], f"motor{j}"),
                                                 temperature=float(m["temperature"][i]), variance=0.0))


def _pitch_command_messages(T, channels: dict, add) -> None:
    """Rotor pitch as one JointState per instant; one RotorCommand topic per rotor."""
    pitches = _per_motor(channels, "/pitch/")
    if pitches:
        n = len(pitches[0]["log"])
        if any(len(p["log"]) != n or not np.array_equal(p["log"], pitches[0]["log"]) for p in pitches):
            raise ValueError("pitch channels are not on one clock: cannot pack them into JointState messages")
        names = [f"pitch_{j}" for j in range(len(pitches))]
        for i in range(n):
            add(40, "/pitch/joint_states", "sensor_msgs/msg/JointState", pitches[0]["log"][i],
                T["sensor_msgs/msg/JointState"](
                    header=_header(T, pitches[0]["pub"][i], "rotors"), name=names,
                    position=np.deg2rad(np.array([float(p["angle"][i]) for p in pitches])),
                    velocity=np.zeros(0), effort=np.zeros(0)))
    for j, c in enumerate(_per_motor(channels, "/cmd/")):
        for i in range(len(c["log"])):
            add(50 + j, f"/cmd/{j}", "haarn_msgs/msg/RotorCommand", c["log"][i], T["haarn_msgs/msg/RotorCommand"](
                header=_header(T, c["pub"][i], f"rotor{j}"), duty=float(c["duty"][i]),
                pitch_cmd_deg=float(c["pitch_cmd"][i]), current_limit_a=float(c["current_limit"][i])))


def flight_messages(channels: dict, geoid_undulation_m: float) -> list[tuple[str, str, int, object]]:
    """(topic, type, receive time ns, message) for every ROS message of one flight, in receive order."""
    T = library_store().types
    out: list[tuple[int, int, str, str, object]] = []   # (log, order, topic, type, msg)

    def add(order, topic, typ, log, msg):
        out.append((int(log), order, topic, typ, msg))

    _baro_gps_messages(T, channels, add, geoid_undulation_m)
    _battery_esc_messages(T, channels, add)
    _ambient_motor_messages(T, channels, add)
    _pitch_command_messages(T, channels, add)
    out.sort(key=lambda r: (r[0], r[1]))
    return [(topic, typ, log, msg) for log, _o, topic, typ, msg in out]


def write_bag(dest: Path, messages: list[tuple[str, str, int, object]], storage: str = "mcap") -> Path:
    """Write ``messages`` as a rosbag2 bag at ``dest`` (a new folder) with the rosbags writer; return the storage file."""
    if storage not in STORAGES:
        raise ValueError(f"storage {storage!r} is not one of {', '.join(STORAGES)}")
    ts = library_store()
    tmp = dest.with_name(dest.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(tmp, version=9, storage_plugin=plugin) as w:
        conns = {}
        for topic, typ, _log, _msg in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
        for topic, typ, log, msg in messages:
            w.write(conns[topic], log, ts.serialize_cdr(msg, typ))
    # rosbags names the storage file after the folder: rename both to the final name
    suffix = ".mcap" if storage == "mcap" else ".db3"
    (tmp / f"{tmp.name}{suffix}").rename(tmp / f"{dest.name}{suffix}")
    meta = tmp / "metadata.yaml"
    meta.write_text(meta.read_text(encoding="utf-8").replace(f"{tmp.name}{suffix}", f"{dest.name}{suffix}"),
                    encoding="utf-8")
    if dest.exists():
        shutil.rmtree(dest)
    tmp.rename(dest)
    for p in [dest, *dest.iterdir()]:
        p.chmod(0o755 if p.is_dir() else 0o644)
    return dest / f"{dest.name}{suffix}"


def convert_flight(src: Path, dest_root: Path, storage: str = "mcap",
                   geoid_undulation_m: float = DEFAULT_GEOID_UNDULATION_M) -> Path:
    """One simulator JSON-MCAP flight file -> ``dest_root/<stem>/`` ROS 2 bag; returns the storage file."""
    msgs = flight_messages(_json_channels(src), geoid_undulation_m)
    return write_bag(dest_root / src.stem, msgs, storage)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="write simulated JSON-MCAP flights as ROS 2 bags (MAVROS topics)")
    ap.add_argument("src", help="folder with the simulator's flight_*.mcap files (e.g. data/raw/sim/flight_4000m)")
    ap.add_argument("dest", help="output folder (one bag folder per flight)")
    ap.add_argument("--storage", choices=STORAGES, default="mcap")
    ap.add_argument("--geoid-undulation-m", type=float, default=DEFAULT_GEOID_UNDULATION_M,
                    help="N added to MSL for the ellipsoidal NavSatFix.altitude (illustrative)")
    args = ap.parse_args(argv)
    src, dest = Path(args.src), Path(args.dest)
    files = sorted(src.glob("flight_*.mcap"))
    if not files:
        print(f"ros2: {src}: no flight_*.mcap files", file=sys.stderr)
        return 2
    dest.mkdir(parents=True, exist_ok=True)
    for f in files:
        out = convert_flight(f, dest, args.storage, args.geoid_undulation_m)
        print(f"{f} -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
