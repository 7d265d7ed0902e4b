"""``campaign.yaml`` manifests for simulated campaigns, in exactly the form of docs/CONTRACTS.md §4.

A data engineer writes the same file by hand for a real campaign; the simulator writes it from the
topics and columns its writers actually produce, so the manifest and the files cannot disagree.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from .. import atomicio

SCHEMA_VERSION = 1

#: MCAP topics of a simulated flight: canonical stream -> (topic, {canonical column: (field, unit)}).
FLIGHT_STREAMS: dict[str, tuple[str, dict[str, tuple[str, str | None]]]] = {
    "baro": ("/sensors/baro", {"pressure_pa": ("pressure", "Pa"), "temp_c": ("temperature", "degC")}),
    "gps": ("/sensors/gps", {"alt_m": ("alt", "m"), "hdop": ("hdop", None), "fix": ("fix_type", None),
                             "sats": ("satellites_used", None)}),
    "esc": ("/esc/{motor}", {"omega_rpm": ("rpm", "rpm"), "esc_input_current_a": ("current", "A"),
                             "voltage_v": ("voltage", "V")}),
    "battery": ("/battery", {"voltage_v": ("voltage", "V"), "battery_current_a": ("current", "A"),
                             "soc_pct": ("remaining", "frac")}),
    "ambient": ("/sensors/ambient", {"temp_c": ("temperature", "degC"), "rh_pct": ("humidity", "%")}),
    "motor_temp": ("/motor_temp/{motor}", {"temp_c": ("temperature", "degC")}),
    "pitch": ("/pitch/{motor}", {"pitch_deg": ("angle", "deg")}),
    "command": ("/cmd/{motor}", {"duty": ("duty", None), "pitch_cmd_deg": ("pitch_cmd", "deg"),
                                 "current_limit_a": ("current_limit", "A")}),
}

#: Test-stand CSV columns: canonical stream -> {canonical column: header name without its unit}.
#: Units are not repeated here: the reader takes them from the headers (CONTRACTS.md §4).
CHAMBER_STREAMS: dict[str, dict[str, str | dict]] = {
    "stand": {"thrust_n": "Thrust", "torque_nm": "Torque", "voltage_v": "Voltage", "esc_input_current_a": "Current",
              "omega_rpm": "Motor Electrical Speed", "pitch_deg": "Pitch"},
    "ambient": {"temp_c": "Chamber Temperature", "rh_pct": "Relative Humidity",
                "pressure_pa": "Chamber Pressure"},
    "motor_temp": {"motor": {"value": 0}, "temp_c": "Motor Temperature"},
}


def _field(name: str, unit: str | None) -> dict[str, Any]:
    return {"field": name} if unit is None else {"field": name, "unit": unit}


def flight_manifest(campaign_id: str, description: str, site: dict, mass_kg: float, n_rotors: int,
                    file_glob: str = "flight_*.mcap") -> dict[str, Any]:
    streams = {}
    for stream, (topic, cols) in FLIGHT_STREAMS.items():
        streams[stream] = {"source": topic, "sensor_time": "publish_time",
                           "fields": {col: _field(f, u) for col, (f, u) in cols.items()}}
    return {
        "schema_version": SCHEMA_VERSION,
        "id": campaign_id,
        "kind": "flight",
        "description": description,
        "site": dict(site),
        "vehicle": {"mass_kg": float(mass_kg), "n_rotors": int(n_rotors)},
        "rig": {},
        "files": [{"path": file_glob, "format": "mcap"}],
        "streams": streams,
    }


def chamber_manifest(campaign_id: str, description: str, site: dict, rig: dict,
                     file_glob: str = "runs/run_*.csv") -> dict[str, Any]:
    streams = {}
    for stream, cols in CHAMBER_STREAMS.items():
        fields = {col: (dict(spec) if isinstance(spec, dict) else {"field": spec}) for col, spec in cols.items()}
        streams[stream] = {"source": "csv", "sensor_time": "none", "fields": fields}
    return {
        "schema_version": SCHEMA_VERSION,
        "id": campaign_id,
        "kind": "chamber",
        "description": description,
        "site": dict(site),
        "vehicle": {},
        "rig": dict(rig),
        "files": [{"path": file_glob, "format": "stand_csv"}],
        "streams": streams,
    }


def manifest_text(manifest: dict[str, Any]) -> str:
    return yaml.safe_dump(manifest, sort_keys=False, allow_unicode=True, default_flow_style=None, width=110)


def write_manifest(folder: Path, manifest: dict[str, Any]) -> Path:
    return atomicio.write_text(Path(folder) / "campaign.yaml", manifest_text(manifest))
