"""Labelled frames and the training dataset (docs/CONTRACTS.md section 6).

``LabeledFrame`` = fused frame + optimal-operating-point labels (nullable where the label is infeasible,
``label_feasible`` says which). ``DatasetFrame`` is what training reads: no nulls in inputs or targets
(fatal), physical ranges as checks.
"""
from __future__ import annotations

import numpy as np
import pandera.pandas as pa
from pandera.typing import Series

from .frames import FusedFrame, _v

DATASET_INPUTS = ("alt_fused_m", "amb_temp_c", "pressure_pa", "rh_pct", "esc_input_current_a", "omega_rpm",
                  "motor_temp_c")
DATASET_TARGETS = ("omega_opt_rpm", "pitch_opt_deg", "current_limit_a")


class LabeledFrame(FusedFrame):
    thrust_req_n: Series[float] = _v(0.0, 5000.0, "thrust required per rotor [N]")
    omega_opt_rpm: Series[float] = _v(0.0, 30000.0, "optimal rotor speed [rpm]")
    pitch_opt_deg: Series[float] = _v(-30.0, 60.0, "optimal blade pitch [deg]")
    current_limit_a: Series[float] = _v(0.0, 500.0, "current limit label, motor (phase) current [A]")
    current_safe_a: Series[float] = _v(0.0, 500.0, "thermally safe motor (phase) current [A]")
    label_feasible: Series[bool] = pa.Field(nullable=False, description="a feasible optimum exists")
    ete_opt_g_per_w: Series[float] = _v(0.0, 100.0, "thrust per electrical power at the optimum [g/W]",
                                        required=False)


class DatasetFrame(pa.DataFrameModel):
    alt_fused_m: Series[float] = _v(-500.0, 9000.0, "H_fusion [m]", nullable=False)
    amb_temp_c: Series[float] = _v(-60.0, 80.0, "T_env [degC]", nullable=False)
    pressure_pa: Series[float] = _v(1e4, 1.2e5, "P_abs [Pa]", nullable=False)
    rh_pct: Series[float] = _v(0.0, 100.0, "RH [%]", nullable=False)
    esc_input_current_a: Series[float] = _v(-10.0, 300.0, "I_motor as the paper's data measure it: the ESC input "
                                            "(bus-side) current [A]", nullable=False)
    omega_rpm: Series[float] = _v(0.0, 30000.0, "omega_motor [rpm]", nullable=False)
    motor_temp_c: Series[float] = _v(-60.0, 200.0, "T_surface [degC]", nullable=False)
    omega_opt_rpm: Series[float] = _v(0.0, 30000.0, "target rotor speed [rpm]", nullable=False)
    pitch_opt_deg: Series[float] = _v(-30.0, 60.0, "target pitch [deg]", nullable=False)
    current_limit_a: Series[float] = _v(0.0, 500.0, "target current limit, motor (phase) current [A]", nullable=False)
    current_safe_a: Series[float] = _v(0.0, 500.0, "thermally safe motor (phase) current [A]", nullable=True)
    bus_voltage_v: Series[float] = _v(0.0, 1000.0, "bus voltage the labels were made at [V]", nullable=True,
                                      required=False)
    campaign: Series[str] = pa.Field(nullable=False, description="campaign id")
    session: Series[str] = pa.Field(nullable=False, description="flight or run")
    t_ns: Series[np.int64] = pa.Field(nullable=False, description="tick time [ns]")

    class Config:
        strict = False
        coerce = True
