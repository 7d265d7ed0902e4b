"""Scenario definitions: ``params.yaml`` ``simulation:`` parsed into typed, validated campaign specs.

A campaign spec says *what* is flown or measured (site, grid, holds, repeats, missions); the chamber and
flight modules say *how* it is simulated. Every error names the campaign and the key.
"""
from __future__ import annotations

import datetime as dt
import math
import zlib
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from ..config import Paths
from .clocks import ClockSpec, faults_by_stream

#: Sensor sample rates. Their home is params.yaml ``simulation.rates_hz``, read by :func:`parse_sim_config` into
#: ``SimConfig.rates_hz`` (what code that samples a sensor must read). These figures are only the fallback for a
#: stream that params.yaml omits (a test's minimal params); tests/test_one_home.py keeps them equal to params.yaml.
DEFAULT_RATES_HZ = {"baro": 50.0, "gps": 10.0, "esc": 50.0, "battery": 10.0, "ambient": 5.0,
                    "motor_temp": 10.0, "pitch": 20.0, "command": 20.0}
#: Where a flight site of params.yaml gives no ``lat_deg``/``lon_deg``: the Qinling test area (the GPS model's
#: latitude/longitude origin; the sites of params.yaml are the home of their own coordinates).
DEFAULT_SITE_LAT_DEG, DEFAULT_SITE_LON_DEG = 33.9, 107.8
RATE_LIMITS_HZ = {"baro": (50.0, 100.0), "gps": (5.0, 10.0), "esc": (10.0, 100.0), "battery": (1.0, 50.0),
                  "ambient": (1.0, 10.0), "motor_temp": (1.0, 20.0), "pitch": (5.0, 100.0),
                  "command": (5.0, 100.0)}


class SimConfigError(ValueError):
    """A ``simulation:`` entry of params.yaml is missing or invalid."""


def session_rng(seed: int, campaign_id: str, session_index: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(
        [int(seed), zlib.crc32(campaign_id.encode("utf-8")), int(session_index)]))


def _build(cls, cid: str, raw: dict[str, Any]):
    names = {f.name for f in fields(cls)} - {"id"}
    unknown = sorted(set(raw) - names - {"kind"})
    if unknown:
        raise SimConfigError(f"simulation.campaigns.{cid}: unknown keys {unknown}; known: {sorted(names)}")
    kwargs = {}
    for f in fields(cls):
        if f.name in raw:
            v = raw[f.name]
            kwargs[f.name] = tuple(v) if isinstance(v, list) else v
    try:
        return cls(id=cid, **kwargs)
    except (TypeError, ValueError) as exc:
        raise SimConfigError(f"simulation.campaigns.{cid}: {exc}") from exc


@dataclass(frozen=True)
class ChamberCampaign:
    """Environmental chamber: one motor + propeller on a six-axis load cell, bench supply (no battery).

    ``protocol: sweep`` -- every (temperature, pressure) condition, ``repeats`` runs, each sweeping the
    (pitch × thrust) grid in a shuffled order (speeds solved for the thrusts at each condition), every static point held ``hold_s`` after ``settle_s``, then a
    train of speed steps. ``protocol: thermal`` -- per condition a warm-up at idle, ``heat_s`` at a
    high-current point, then ``cool_s`` at idle (for calibrating R_th and C_th).
    """

    id: str
    description: str = ""
    protocol: str = "sweep"
    site: dict = field(default_factory=lambda: {"name": "env-chamber", "alt_m": 400.0})
    temps_c: tuple = (-10.0, 0.0, 10.0, 20.0)
    pressures_kpa: tuple = (100.0, 90.0, 80.0, 70.0, 60.0, 50.0)
    conditions: tuple = ()                   # thermal protocol: ((temp_c, pressure_kpa), ...)
    thrust_n: tuple = (30.0, 50.0, 70.0, 90.0)   # static points: each pitch at the speeds giving these thrusts
    pitch_deg: tuple = (6.0, 9.0, 12.0, 15.0, 18.0)
    hold_s: float = 10.0
    settle_s: float = 2.0
    repeats: int = 3
    rate_hz: float = 20.0
    rh_pct: tuple = (20.0, 50.0)
    supply_v: float = 48.0
    supply_r_ohm: float = 0.010              # leads + supply droop (V = V_set - R I)
    steps_thrust_n: tuple = (40.0, 80.0)     # speed steps at the end of each sweep run (speeds for these thrusts)
    steps_pitch_deg: float = 12.0
    step_s: float = 3.0
    n_steps: int = 4
    heat_current_a: float = 65.0             # thermal runs: the speed drawing this motor current at heat_pitch_deg
    heat_pitch_deg: float = 14.0
    heat_s: float = 300.0
    cool_s: float = 120.0
    idle_rpm: float = 1200.0
    idle_pitch_deg: float = 4.0
    idle_s: float = 20.0
    speed_tau_s: float = 0.25                # closed-loop response of the stand's speed controller
    control_temp_c: float = 0.5              # chamber control accuracy (paper: +-0.5 C, +-0.5 kPa)
    control_pressure_kpa: float = 0.5

    def __post_init__(self):
        if self.protocol not in ("sweep", "thermal"):
            raise ValueError(f"protocol must be 'sweep' or 'thermal', got {self.protocol!r}")
        if self.protocol == "sweep" and self.repeats < 3:
            raise ValueError(f"repeats must be >= 3 (paper: every static point three times), got {self.repeats}")
        if not 20.0 <= self.rate_hz <= 50.0:
            raise ValueError(f"rate_hz must be within 20..50 Hz (the stand's DAQ), got {self.rate_hz}")
        if self.protocol == "thermal" and not self.conditions:
            raise ValueError("thermal protocol needs 'conditions': [[temp_c, pressure_kpa], ...]")

    @property
    def kind(self) -> str:
        return "chamber"

    def grid_conditions(self) -> list[tuple[float, float]]:
        if self.protocol == "thermal":
            return [(float(t), float(p)) for t, p in self.conditions]
        return [(float(t), float(p)) for t in self.temps_c for p in self.pressures_kpa]


@dataclass(frozen=True)
class FlightCampaign:
    """Plateau flights at one site: ``flights`` sorties of one take-off mass, each flown from a start SOC
    until the SOC falls below ``soc_stop`` (or ``max_duration_s``), repeating a mission of segments."""

    id: str
    description: str = ""
    site: dict = field(default_factory=dict)  # {name, alt_m, lat_deg, lon_deg}
    mass_kg: float = 42.0
    flights: int = 4
    hover_agl_m: float = 20.0
    soc_start: tuple = (0.90, 0.95)        # a charged pack shortly after take-off
    soc_stop: float = 0.55                 # land with a reserve; 70 ± 5 % is crossed mid-flight
    max_duration_s: float = 900.0
    temp_offset_c: tuple = (-5.0, 15.0)       # ambient temperature off ISA at the site
    rh_pct: tuple = (20.0, 80.0)
    pitch_range_deg: tuple = (8.0, 20.0)
    tilt_max_deg: float = 15.0
    climb_mps: float = 2.5
    climb_m: float = 40.0
    gust_sigma_mps: float = 1.2
    current_limit_a: float = 80.0
    mission: tuple = ("hover", "climb", "hover", "descent", "transport", "gusts")
    segment_s: float = 12.0
    clock_faults: dict = field(default_factory=dict)   # stream -> ClockFaults keys (pipeline/sim/clocks.py)

    def __post_init__(self):
        for key in ("name", "alt_m"):
            if key not in self.site:
                raise ValueError(f"site needs {key!r} (got {dict(self.site)})")
        faults_by_stream(self.clock_faults, DEFAULT_RATES_HZ)      # a misspelt fault key fails here
        if not 0.0 < self.soc_stop < min(self.soc_start) <= max(self.soc_start) <= 1.0:
            raise ValueError(f"need 0 < soc_stop < soc_start <= 1, got {self.soc_stop}, {self.soc_start}")
        if self.flights < 1:
            raise ValueError(f"flights must be >= 1, got {self.flights}")
        bad = [m for m in self.mission if m not in SEGMENT_KINDS]
        if bad:
            raise ValueError(f"unknown mission segments {bad}; known: {sorted(SEGMENT_KINDS)}")

    @property
    def kind(self) -> str:
        return "flight"


SEGMENT_KINDS = {"hover", "climb", "descent", "transport", "gusts"}


@dataclass(frozen=True)
class SimConfig:
    seed: int
    scale: float
    sim_rate_hz: float
    truth_rate_hz: float
    epoch_ns: int
    rates_hz: dict
    clocks: ClockSpec
    sensors: dict
    campaigns: dict            # id -> ChamberCampaign | FlightCampaign


def _epoch_ns(text: str) -> int:
    try:
        stamp = dt.datetime.fromisoformat(str(text).replace("Z", "+00:00"))
    except ValueError as exc:
        raise SimConfigError(f"simulation.epoch_utc: not an ISO time ({text!r})") from exc
    if stamp.tzinfo is None:
        stamp = stamp.replace(tzinfo=dt.timezone.utc)
    return int(round(stamp.timestamp())) * 1_000_000_000


def parse_sim_config(params: dict[str, Any]) -> SimConfig:
    """Validate ``params['simulation']`` (and ``params['seed']``)."""
    sim = params.get("simulation")
    if not isinstance(sim, dict):
        raise SimConfigError("params.yaml: section 'simulation' missing")
    scale = float(sim.get("scale", 1.0))
    if not (scale > 0 and math.isfinite(scale)):
        raise SimConfigError(f"simulation.scale must be positive, got {scale}")
    rates = dict(DEFAULT_RATES_HZ)
    for k, v in (sim.get("rates_hz") or {}).items():
        if k not in rates:
            raise SimConfigError(f"simulation.rates_hz: unknown stream {k!r}; known: {sorted(rates)}")
        lo, hi = RATE_LIMITS_HZ[k]
        if not lo <= float(v) <= hi:
            raise SimConfigError(f"simulation.rates_hz.{k} = {v} outside {lo}..{hi} Hz")
        rates[k] = float(v)
    campaigns: dict[str, Any] = {}
    for cid, raw in (sim.get("campaigns") or {}).items():
        if not isinstance(raw, dict) or raw.get("kind") not in ("chamber", "flight"):
            raise SimConfigError(f"simulation.campaigns.{cid}: needs kind: chamber | flight")
        cls = ChamberCampaign if raw["kind"] == "chamber" else FlightCampaign
        campaigns[str(cid)] = _build(cls, str(cid), raw)
    sim_rate = float(sim.get("sim_rate_hz", 100.0))
    if not 100.0 <= sim_rate <= 400.0:
        raise SimConfigError(f"simulation.sim_rate_hz must be within 100..400, got {sim_rate}")
    try:
        clocks = ClockSpec.from_dict(sim.get("clocks"))
    except ValueError as exc:
        raise SimConfigError(str(exc)) from exc
    return SimConfig(seed=int(params.get("seed", 0)), scale=scale, sim_rate_hz=sim_rate,
                     truth_rate_hz=float(sim.get("truth_rate_hz", 50.0)),
                     epoch_ns=_epoch_ns(sim.get("epoch_utc", "2025-06-02T08:00:00Z")),
                     rates_hz=rates, clocks=clocks, sensors=dict(sim.get("sensors") or {}),
                     campaigns=campaigns)


def check_registered(params: dict, cfg: SimConfig) -> list[str]:
    """Simulated campaigns missing from the top-level ``campaigns`` registry (or pointing elsewhere)."""
    reg = params.get("campaigns") or {}
    problems = []
    for cid, spec in cfg.campaigns.items():
        entry = reg.get(cid)
        want = Paths.sim_campaign_raw(cid)
        if not isinstance(entry, dict) or entry.get("raw") != want or entry.get("kind") != spec.kind:
            problems.append(f"campaigns.{cid} should be {{kind: {spec.kind}, raw: {want}}}, got {entry!r}")
    return problems
