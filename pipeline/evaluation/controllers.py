"""The controllers under test (paper §5: PID, lookup, autopilot, HAARN FP32 / INT8, the paper's 7-input variant,
the truth-fed oracle) and the learned models they load."""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from ..config import Paths
from ..control.autopilot import AutopilotController
from ..control.haarn import GuardConfig, HaarnController, RowwiseFp32, TrainingRange
from ..control.thermal import ThermalSteerConfig
from ..control.lookup import LookupTableController
from ..control.oracle import OracleController
from ..control.pid import PidController
from ..deploy.int8_reference import load_int8_reference
from ..physics.params import G0_MPS2, PlantParams
from .schedule import CONTROLLERS, HAARN_CONTROLLERS


@dataclass
class Models:
    haarn_fp32: Callable | None            # the default `haarn` (FP32)
    haarn_int8: Callable | None            # the same model through the integer INT8 reference
    training_range: Any                    # of haarn_fp32 (and its INT8), with the guard's support set
    haarn_paper: Callable | None = None    # the paper's 7-input variant (FP32)
    paper_training_range: Any = None
    input_quantities: tuple | None = None        # Observation fields of haarn's inputs (default: the model's)
    paper_input_quantities: tuple | None = None


def build_controller(name: str, cfg: dict, calibrated: PlantParams, true_params: PlantParams, models: Models,
                     mass_kg: float):

    ilim = float(cfg["static_current_limit_a"])
    if name == "pid":
        return PidController(calibrated, ilim)
    if name == "lookup":
        return LookupTableController(calibrated, ilim, cfg["lookup_altitudes_m"])
    if name == "autopilot":
        return AutopilotController(calibrated, ilim)
    if name == "oracle":
        return OracleController(true_params, ilim)
    if name in HAARN_CONTROLLERS:
        model = getattr(models, name)
        if model is None:
            raise FileNotFoundError(f"evaluate: no {name} model loaded")
        paper = name == "haarn_paper"
        rng = models.paper_training_range if paper else models.training_range
        q = models.paper_input_quantities if paper else models.input_quantities
        if q is None:
            q = getattr(models.haarn_paper if paper else models.haarn_fp32, "input_quantities", None)
        return HaarnController(name, model, rng, calibrated, ilim, mass_kg * G0_MPS2 / calibrated.vehicle.n_rotors,
                               GuardConfig.from_dict(cfg["guard"]), mode="feedforward" if paper else "direct",
                               input_quantities=q,
                               omega_source="network" if paper else cfg.get("haarn_omega_source", "network"),
                               current_limit_mode="instantaneous" if paper
                               else cfg.get("haarn_current_limit", "sustained"),
                               demand_cap="none" if paper else cfg.get("haarn_demand_cap", "max_thrust"),
                               # the thermal rule (pipeline.control.thermal) against the one protection threshold
                               # every scenario flies with (evaluate.table3.threshold_c, the sweep's too)
                               thermal=ThermalSteerConfig(trigger="off") if paper
                               else ThermalSteerConfig.from_dict(cfg.get("haarn_thermal")),
                               thermal_threshold_c=float(cfg["table3"]["threshold_c"]))
    raise ValueError(f"evaluate: unknown controller {name!r} (known: {CONTROLLERS})")


def _rowwise(predictor):
    """``RowwiseFp32(predictor)``, or the torch module itself with a warning when RowwiseFp32 cannot reproduce it (a
    layer it does not know): flown then one single-row call per vehicle and tick, as before 2026-12-24."""
    try:
        return RowwiseFp32(predictor)
    except ValueError as exc:
        warnings.warn(f"evaluate: {exc}; flying the torch module (one call per vehicle and tick)", RuntimeWarning,
                      stacklevel=2)
        return predictor


def load_models(root: Path, torch: bool = False):
    """The default ``haarn`` (FP32 and its INT8 integer reference: two distinct models, one set of inputs) and
    the paper's variant; the FP32 ones as :class:`RowwiseFp32` (``torch=True``: the torch modules themselves)."""

    from ..learn.model import load_haarn  # lazy: model pulls torch (~2 s); the baselines fly no network
    models_dir = Paths(root).models
    # the FP32 networks are flown through RowwiseFp32 (the same weights in float32, one fixed summation order per
    # row): a row gives the same bits alone or in a batch, so the closed loop calls each once per tick for all the
    # vehicles of a batch (torch's GEMM rounds a 1-row and an n-row product differently)
    wrap = (lambda m: m) if torch else _rowwise
    fp32 = wrap(load_haarn(models_dir / "haarn_fp32.pt"))
    int8 = load_int8_reference(models_dir / "haarn_int8")
    meta_cols = (getattr(getattr(int8, "model", None), "meta", None) or {}).get("input_columns")
    if meta_cols is not None and tuple(meta_cols) != tuple(fp32.input_columns):
        raise ValueError(f"models/haarn_int8: inputs {meta_cols} differ from models/haarn_fp32.pt's "
                         f"{list(fp32.input_columns)} (run `dvc repro quantize`)")
    paper = wrap(load_haarn(models_dir / "haarn_paper_fp32.pt"))
    return Models(fp32, int8, TrainingRange.from_model(fp32), paper, TrainingRange.from_model(paper),
                  tuple(fp32.input_quantities), tuple(paper.input_quantities))
