"""A small, contract-conformant raw flight campaign (MCAP + campaign.yaml) for reader tests and the
ingest benchmark, written with the ``mcap`` Writer exactly as docs/CONTRACTS.md section 4 describes:
JSON messages, ``log_time`` = flight computer clock, ``publish_time`` = sensor clock (offset + drift).
Not a simulator: values are plausible numbers only (seeded, deterministic).
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import orjson
import yaml
from mcap.writer import CompressionType, Writer

TOPICS = {  # topic -> (rate Hz, field generator name)
    "/sensors/baro": 50.0, "/sensors/gps": 10.0, "/battery": 10.0, "/sensors/ambient": 5.0,
}


def manifest_dict(campaign_id: str, n_motors: int, file_glob: str = "flight_*.mcap") -> dict:
    return {
        "schema_version": 1, "id": campaign_id, "kind": "flight", "description": "synthetic fixture",
        "site": {"name": "fixture", "alt_m": 4000.0}, "vehicle": {"mass_kg": 42.0, "n_rotors": n_motors},
        "rig": {}, "files": [{"path": file_glob, "format": "mcap"}],
        "streams": {
            "baro": {"source": "/sensors/baro", "sensor_time": "publish_time",
                     "fields": {"pressure_pa": {"field": "pressure", "unit": "Pa"},
                                "temp_c": {"field": "temperature", "unit": "degC"}}},
            "gps": {"source": "/sensors/gps", "sensor_time": "publish_time",
                    "fields": {"alt_m": {"field": "alt", "unit": "m"}, "hdop": {"field": "hdop"},
                               "fix": {"field": "fix_type"}, "sats": {"field": "satellites_used"}}},
            "esc": {"source": "/esc/{motor}", "sensor_time": "publish_time",
                    "fields": {"omega_rpm": {"field": "rpm", "unit": "rpm"},
                               "esc_input_current_a": {"field": "current", "unit": "A"},
                               "voltage_v": {"field": "voltage", "unit": "V"}}},
            "battery": {"source": "/battery", "sensor_time": "publish_time",
                        "fields": {"voltage_v": {"field": "voltage", "unit": "V"},
                                   "battery_current_a": {"field": "current", "unit": "A"},
                                   "soc_pct": {"field": "remaining", "unit": "frac"}}},
            "ambient": {"source": "/sensors/ambient", "sensor_time": "publish_time",
                        "fields": {"temp_c": {"field": "temperature", "unit": "degC"},
                                   "rh_pct": {"field": "humidity", "unit": "%"}}},
            "motor_temp": {"source": "/motor_temp/{motor}", "sensor_time": "publish_time",
                           "fields": {"temp_c": {"field": "temperature", "unit": "degC"}}},
            "pitch": {"source": "/pitch/{motor}", "sensor_time": "publish_time",
                      "fields": {"pitch_deg": {"field": "angle", "unit": "deg"}}},
        },
    }


def flight_messages(duration_s: float, n_motors: int, seed: int, esc_hz: float = 50.0):
    """Yield (topic, log_time_ns, publish_time_ns, payload dict) in log-time order."""
    rng = np.random.default_rng(seed)
    rates = dict(TOPICS)
    for m in range(n_motors):
        rates[f"/esc/{m}"] = esc_hz
        rates[f"/motor_temp/{m}"] = 2.0
        rates[f"/pitch/{m}"] = 10.0
    events = []
    for topic, hz in rates.items():
        n = int(duration_s * hz)
        t = (np.arange(n) / hz * 1e9).astype(np.int64) + int(rng.integers(0, 1_000_000))
        events.append((t, topic))
    t_all = np.concatenate([e[0] for e in events])
    topics = np.concatenate([[e[1]] * len(e[0]) for e in events])
    order = np.argsort(t_all, kind="stable")
    for k in order:
        t = int(t_all[k]) + 5_000_000_000           # flight computer clock starts at 5 s
        topic = str(topics[k])
        pub = int(t * (1 + 20e-6)) - 3_000_000        # sensor clock: drift 20 ppm, offset -3 ms
        s = t / 1e9
        if topic == "/sensors/baro":
            d = {"pressure": 61640.0 - 2.0 * s + rng.normal(0, 3), "temperature": 10.0 + rng.normal(0, 0.1)}
        elif topic == "/sensors/gps":
            d = {"alt": 4000.0 + 0.2 * s + rng.normal(0, 1.5), "hdop": 0.9, "fix_type": 3, "satellites_used": 14}
        elif topic == "/battery":
            d = {"voltage": 48.0 - 0.001 * s, "current": 60.0 + rng.normal(0, 1), "remaining": 0.9 - 1e-4 * s}
        elif topic == "/sensors/ambient":
            d = {"temperature": -2.0 + rng.normal(0, 0.2), "humidity": 40.0 + rng.normal(0, 1)}
        elif topic.startswith("/esc/"):
            d = {"rpm": 3000.0 + rng.normal(0, 20), "current": 10.0 + rng.normal(0, 0.3), "voltage": 47.5}
        elif topic.startswith("/motor_temp/"):
            d = {"temperature": 45.0 + 0.01 * s}
        else:
            d = {"angle": 14.0 + rng.normal(0, 0.05)}
        yield topic, t, pub, d


def mcap_bytes(messages, compression: str = "zstd", chunk_size: int = 256 * 1024) -> bytes:
    buf = io.BytesIO()
    w = Writer(buf, chunk_size=chunk_size,
               compression=CompressionType.ZSTD if compression == "zstd" else CompressionType.NONE)
    w.start(profile="", library="haarn-fixture")
    channels: dict[str, int] = {}
    for topic, t, pub, d in messages:
        if topic not in channels:
            sid = w.register_schema(name=topic.strip("/").replace("/", "_"), encoding="jsonschema",
                                    data=orjson.dumps({"type": "object"}))
            channels[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        w.add_message(channels[topic], log_time=t, data=orjson.dumps(d), publish_time=pub)
    w.finish()
    return buf.getvalue()


def write_flight_campaign(folder: str | Path, campaign_id: str = "fixture", n_sessions: int = 2,
                          duration_s: float = 20.0, n_motors: int = 4, seed: int = 389,
                          compression: str = "zstd") -> Path:
    """Write ``campaign.yaml`` and ``flight_<k>.mcap`` files into ``folder``; return the folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(n_sessions):
        data = mcap_bytes(flight_messages(duration_s, n_motors, seed + k), compression)
        (folder / f"flight_{k:02d}.mcap").write_bytes(data)
    (folder / "campaign.yaml").write_text(yaml.safe_dump(manifest_dict(campaign_id, n_motors), sort_keys=False))
    return folder
