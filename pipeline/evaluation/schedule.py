"""What the evaluation runs: the ``evaluate`` section of params.yaml (a dataclass per level, unknown keys rejected),
the scenarios of each table (Table 1 hover, Table 2 step, Table 3 thermal hover, the Fig. 6 sweep, the fault
cases), the controllers under test and the seeds (common random numbers: every controller meets the same ones).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from ..closedloop.envelope import EnvelopeConfig
from ..config import dataclass_from_dict
from ..control.haarn import CURRENT_LIMIT_MODES, DEMAND_CAPS, OMEGA_SOURCES, GuardConfig
from ..control.thermal import ThermalSteerConfig
from ..physics import atmosphere, quasistatic
from ..physics.params import NOMINAL_BUS_V, PlantParams
from ..closedloop.harness import Fault, Scenario

# haarn_fp32 / haarn_int8: the default learned controller `haarn` (direct set-point, non-looping inputs) in
# FP32 and through the integer INT8 reference; haarn_paper: the paper's 7-input feed-forward (§3.5), measured.
CONTROLLERS = ("pid", "lookup", "autopilot", "haarn_paper", "haarn_fp32", "haarn_int8", "oracle")
HAARN_CONTROLLERS = ("haarn_paper", "haarn_fp32", "haarn_int8")
BOUND_TABLES = ("table1", "sweep")     # tables whose ETE is stated against the per-tick static bound
TABLES = ("table1", "table2", "table3", "sweep", "faults")


# ------------------------------------------------------------------------------------------- setup
# The ``evaluate`` section of params.yaml, read like every other section: a dataclass per level, unknown keys
# rejected at every level with the nearest valid one (``config.dataclass_from_dict``). ``DEFAULTS`` is its dict.
@dataclass(frozen=True)
class LeapConfig:
    settle_s: float = 10.0
    leap_s: float = 60.0
    burst_s: float = 1.0


@dataclass(frozen=True)
class Table1Config:
    alt_m: float = 4000.0
    temp_c: float = 10.0
    duration_s: float = 20.0
    steady_from_s: float = 10.0


@dataclass(frozen=True)
class Table2Config:
    alt_m: float = 4000.0
    temp_c: float = 10.0
    hover_s: float = 1.5
    step_s: float = 4.0
    step_fraction: float = 0.8


@dataclass(frozen=True)
class Table3Config:
    alt_m: float = 4500.0
    temp_c: float = 5.0
    duration_s: float = 1800.0
    threshold_c: float = 90.0
    tether_voltage_v: float = NOMINAL_BUS_V
    leap: LeapConfig = field(default_factory=LeapConfig)


@dataclass(frozen=True)
class SweepConfig:
    altitudes_m: tuple = (0, 1000, 2000, 3000, 4000, 4500, 5000, 5500)
    duration_s: float = 600.0
    tether_voltage_v: float = NOMINAL_BUS_V
    # settle_s > steady_from_s: the engagement transient from the neutral trim (up to ~4 s for the PID at
    # 4000 m, plus the altitude recovery) is outside the window over which ETE and thrust loss are averaged.
    # settle 30 s (20 s before 2026-12-24, second session): the climb is measured over [steady_from_s, settle_s],
    # a continuous 20-s hold, and no longer over the 1-s bursts after the leaps (the oracle's 95 % CI
    # of the figure was ±0.04-0.10 m/s over 5 seeds with the bursts in, against a 0.05 m/s limit; ±0.03 without
    # them over 20 s: docs/evaluation.md "Speed from the network", 2026-12-24 second session; metrics.steady_metrics)
    leap: LeapConfig = field(default_factory=lambda: LeapConfig(30.0, 120.0, 1.0))
    steady_from_s: float = 10.0


@dataclass(frozen=True)
class FaultsConfig:
    alt_m: float = 4000.0
    temp_c: float = 10.0
    duration_s: float = 12.0
    start_s: float = 4.0
    length_s: float = 4.0
    baro_spike_pa: float = 3000.0
    controllers: tuple = ("haarn_fp32",)


@dataclass(frozen=True)
class EvaluateConfig:
    seeds: int = 5
    static_current_limit_a: float = 80.0
    dt_plant_s: float = 0.01
    gust_sigma_mps: float = 0.3
    workers: int = 2
    # all controllers and seeds of a scenario as one batch of vehicles (bit-identical to the per-run loop)
    batched: bool = True
    table1: Table1Config = field(default_factory=Table1Config)
    table2: Table2Config = field(default_factory=Table2Config)
    table3: Table3Config = field(default_factory=Table3Config)
    sweep: SweepConfig = field(default_factory=SweepConfig)
    faults: FaultsConfig = field(default_factory=FaultsConfig)
    lookup_altitudes_m: tuple = (0, 1000, 2000, 3000, 4000, 5000, 6000)
    guard: dict = field(default_factory=dict)        # pipeline.control.haarn.GuardConfig (checked there)
    # where `haarn` (FP32 and INT8, not haarn_paper) takes its speed set-point: "network" = the network's ω output
    # (issue 11 item 2; since 2026-12-24, sixth session, with train.augment), "rotor_map" = the calibrated rotor's
    # speed for the demand at the network's collective (a physics-guided head; the default before)
    haarn_omega_source: str = "network"
    # how `haarn`'s learned I_limit acts (pipeline.control.haarn.CURRENT_LIMIT_MODES): "sustained" = checked against
    # the commanded point's steady need (conflict events), the ESC clamp stays static; "instantaneous" = the ESC clamp
    haarn_current_limit: str = "sustained"
    # what `haarn` does above the vehicle's capacity (pipeline.control.haarn.DEMAND_CAPS): "max_thrust" = the
    # capacity rule of every variable-pitch controller (pipeline.control.capacity: the calibrated plant's max-thrust
    # set-point in the sensed air), "capacity" =
    # min(T_dem, the calibrated plant's max steady thrust in the sensed air), "none" = T_dem as it is
    haarn_demand_cap: str = "max_thrust"
    # `haarn`'s thermal protection by the operating point (pipeline.control.thermal.ThermalSteerConfig, checked there):
    # within margin_c of table3.threshold_c on the PT1000 reading, the calibrated plant's least-motor-loss collective
    # for the demand (hysteresis release_k); trigger "off" = the network's collective always
    haarn_thermal: dict = field(default_factory=dict)
    # the flight envelope (pipeline.closedloop.envelope.EnvelopeConfig, checked there): static always, closed loop
    # (capacity at the saturated altitude-hold demand, one pool of batches) unless closed_loop: false
    envelope: dict = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: dict | None, where: str = "params.yaml evaluate") -> "EvaluateConfig":

        cfg = dataclass_from_dict(cls, d, where)
        GuardConfig.from_dict(cfg.guard)                          # same check, same sentence (evaluate.guard)
        EnvelopeConfig.from_dict(cfg.envelope, f"{where}.envelope")
        ThermalSteerConfig.from_dict(cfg.haarn_thermal, f"{where}.haarn_thermal")
        if cfg.haarn_omega_source not in OMEGA_SOURCES:
            raise ValueError(f"{where}.haarn_omega_source: {cfg.haarn_omega_source!r} is not one of {OMEGA_SOURCES}")
        if cfg.haarn_demand_cap not in DEMAND_CAPS:
            raise ValueError(f"{where}.haarn_demand_cap: {cfg.haarn_demand_cap!r} is not one of {DEMAND_CAPS}")
        if cfg.haarn_current_limit not in CURRENT_LIMIT_MODES:
            raise ValueError(f"{where}.haarn_current_limit: {cfg.haarn_current_limit!r} is not one of "
                             f"{CURRENT_LIMIT_MODES}")
        return cfg

    def to_dict(self) -> dict:
        return asdict(self)


DEFAULTS: dict[str, Any] = EvaluateConfig().to_dict()


def merge(base: dict, over: dict | None) -> dict:
    out = dict(base)
    for k, v in (over or {}).items():
        out[k] = merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


def scenarios(cfg: dict, true_params: PlantParams) -> dict[str, list]:
    """Scenario specs by table (each a list of Scenario; the sweep one per altitude)."""

    base = {"dt_plant_s": cfg["dt_plant_s"], "gust_sigma_mps": cfg["gust_sigma_mps"]}
    common = {**base, "table": "table1"}
    m = true_params.vehicle.mtow_kg
    t1, t2, t3, sw, fa = cfg["table1"], cfg["table2"], cfg["table3"], cfg["sweep"], cfg["faults"]
    out = {"table1": [Scenario("table1", t1["alt_m"], t1["temp_c"], t1["duration_s"], mass_kg=m,
                               substeps_from_s=float(t1["steady_from_s"]), **common)]}
    t_max = quasistatic.max_thrust_at_isa_n(t2["alt_m"], t2["temp_c"], 40.0, true_params, cfg["static_current_limit_a"])
    common = {**base, "table": "table2"}
    out["table2"] = [Scenario("table2", t2["alt_m"], t2["temp_c"], t2["hover_s"] + t2["step_s"], mode="rig", mass_kg=m,
                              step_at_s=t2["hover_s"], step_thrust_n=t2["step_fraction"] * t_max, **common)]
    common = {**base, "table": "table3"}
    out["table3"] = [Scenario("table3", t3["alt_m"], t3["temp_c"], t3["duration_s"], mass_kg=m,
                              tether_voltage_v=t3["tether_voltage_v"], leap=t3["leap"], threshold_c=t3["threshold_c"],
                              stop_on_protection=True, **common)]
    common = {**base, "table": "sweep"}
    out["sweep"] = [Scenario(f"sweep_{int(a)}", float(a), float(atmosphere.isa(float(a)).temp_k) - 273.15,
                             sw["duration_s"], mass_kg=m, tether_voltage_v=sw["tether_voltage_v"], leap=sw["leap"],
                             threshold_c=t3["threshold_c"], substeps_from_s=float(sw["steady_from_s"]), **common)
                    for a in sw["altitudes_m"]]
    kinds = {"gps_outage": 0.0, "baro_spike": fa["baro_spike_pa"], "nan_sensor": 0.0, "stuck_esc": 0.0}
    common = {**base, "table": "faults"}
    out["faults"] = [Scenario(f"fault_{k}", fa["alt_m"], fa["temp_c"], fa["duration_s"], mass_kg=m,
                              faults=[Fault(k, fa["start_s"], fa["length_s"], mag)], **common) for k, mag in kinds.items()]
    out["_t_max_n"] = t_max
    return out


QUICK = {"seeds": 2, "table3": {"duration_s": 300.0}, "sweep": {"duration_s": 120.0}}


def stage_config(params: dict, quick: bool = False, overrides: dict | None = None) -> dict:
    """DEFAULTS ← params.yaml ``evaluate`` ← (``--quick``) ← ``overrides``, read through :class:`EvaluateConfig`
    (a misspelt key at any level fails with the nearest valid key)."""
    EvaluateConfig.from_dict(params.get("evaluate") or {})
    cfg = merge(DEFAULTS, params.get("evaluate") or {})
    if quick:
        cfg = merge(cfg, QUICK)
    cfg = merge(cfg, overrides or {})
    return EvaluateConfig.from_dict(cfg, "evaluate (params.yaml with overrides)").to_dict()




def run_seeds(base_seed: int, n: int) -> list[int]:
    """The seeds of every controller: ``base_seed·1000 + k``, k < n (common random numbers)."""
    return [base_seed * 1000 + k for k in range(n)]


def jobs(cfg: dict, specs: dict, base_seed: int, controllers=CONTROLLERS, tables=TABLES) -> list[tuple]:
    """Every (table, (scenario, controller, seed)) to run, in table, scenario, controller, seed order; the fault
    cases fly ``cfg["faults"]["controllers"]`` only (those of them in ``controllers``)."""
    out = []
    for table in tables:
        names = cfg["faults"]["controllers"] if table == "faults" else controllers
        for sc in specs[table]:
            for name in names:
                if name not in controllers:
                    continue
                for seed in run_seeds(base_seed, int(cfg["seeds"])):
                    out.append((table, (sc, name, seed)))
    return out
