"""The fuse stage's logic: aligned 20 Hz frame -> the paper's EKF (``pipeline.prep.fusion``) -> H_fusion.

``python -m pipeline.stages.fuse --campaign ID`` (the stage, which also calls the quality report) reads ``data/interim/<id>/aligned.parquet`` and writes
``data/interim/<id>/fused.parquet`` (one row per tick inside the SOC window: aligned + ``alt_baro_m,
alt_fused_m, vz_mps, az_mps2``, plus ``baro_bias_m, gps_used``), ``data/interim/<id>/fuse/metrics.json``,
``data/interim/<id>/fuse/ledger.json`` (ticks removed by the SOC filter) and the quality report
``reports/quality/<id>.md`` with its figures in ``reports/quality/<id>/``. The fusion itself never sees the
simulator's truth; the report (``pipeline.reports.quality``) compares with it where a campaign has one.
Params: ``fusion`` (overridden per campaign by ``campaigns.<id>.fusion``), ``filters`` (the SOC window).

The EKF runs over every tick of a flight and the SOC window (70 ± 5 %) is applied afterwards: the filter's
baro-bias estimate improves with every GPS fix, and the battery's state does not change the altitude. The
altitude errors of the report are therefore those of whole flights.
"""
from __future__ import annotations

from typing import Any

import pandas as pd

from ..config import campaign_section
from .filters import FilterParams, soc_filter
from .fusion import FusionParams, run_ekf
from ..ledger import Ledger


class FuseError(Exception):
    """The fuse stage cannot run for this campaign (unknown campaign, missing input, a frame that fails)."""


def fusion_params(params: dict[str, Any], campaign: str) -> FusionParams:
    return FusionParams.from_dict(campaign_section(params, campaign, "fusion"))


def fuse_frame(aligned: pd.DataFrame, params: dict[str, Any], campaign: str) -> tuple[pd.DataFrame, dict]:
    """Pure part of the stage: the fused frame and the filter's counts."""
    return run_ekf(aligned, fusion_params(params, campaign))


def select_soc_window(fused: pd.DataFrame, params: dict[str, Any], campaign: str) -> tuple[pd.DataFrame, Ledger]:
    """Remove the ticks outside the SOC window after fusion; the ledger counts them (stage ``fuse``)."""
    fp = FilterParams.from_dict(campaign_section(params, campaign, "filters"))   # campaigns.<id>.filters override
    led = Ledger(campaign, "fuse").start(len(fused))
    has_battery = "soc_pct" in fused.columns and fused["soc_pct"].notna().any()
    out = soc_filter(fused, fp, led, battery_present=has_battery)
    led.finish(len(out))
    return out, led
