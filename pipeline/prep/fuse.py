"""Stage ``fuse``: aligned 20 Hz frame -> the paper's EKF (``pipeline.prep.fusion``) -> H_fusion.

``python -m pipeline.stages.fuse --campaign ID`` reads ``data/interim/<id>/aligned.parquet`` and writes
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

from pathlib import Path
from typing import Any

import pandas as pd

from schemas.frames import FusedFrame
from schemas.report import SchemaValidationError, validate

from .. import atomicio
from ..config import Paths, campaign_section, load_params
from .filters import FilterParams, soc_filter
from .fusion import FusionError, FusionParams, run_ekf
from ..ledger import Ledger
from ..reports.quality import write_report     # the report may read truth; the fusion never does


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


def run_stage(cid: str, root: Path | None = None) -> dict[str, Any]:
    """The stage ``fuse@<cid>``: aligned.parquet -> the EKF over every tick -> the SOC window; writes
    ``fused.parquet`` (validated against ``schemas.frames.FusedFrame`` first: nothing is written when it fails),
    ``fuse/metrics.json``, ``fuse/ledger.json`` and the quality report. Returns the report's metrics with the
    tick counts (``ticks_fused``, ``ticks_kept``) and the filter's ``counts``."""
    paths = Paths(root)
    params = load_params(paths.root / "params.yaml")
    if cid not in (params.get("campaigns") or {}):
        raise FuseError(f"campaign {cid!r} is not under 'campaigns' in params.yaml")
    interim = paths.interim(cid)
    src = interim / "aligned.parquet"
    if not src.is_file():
        raise FuseError(f"{src} missing (run `python -m pipeline.stages.prepare --campaign {cid}`)")
    try:
        fused_all, counts = fuse_frame(pd.read_parquet(src), params, cid)
        fused, ledger = select_soc_window(fused_all, params, cid)
    except (FusionError, ValueError) as exc:
        raise FuseError(f"{src}: {exc}") from exc
    try:
        validate(FusedFrame, fused, source=str(interim / "fused.parquet"))
    except SchemaValidationError as exc:
        raise FuseError(f"the fused frame fails its schema, nothing written:\n{exc}") from exc
    atomicio.write_parquet(interim / "fused.parquet", fused)
    metrics = write_report(cid, fused_all, counts, fusion_params(params, cid), paths, fuse_ledger=ledger.to_dict())
    atomicio.write_json(interim / "fuse" / "metrics.json", metrics)
    atomicio.write_json(interim / "fuse" / "ledger.json", ledger.to_dict())
    return {**metrics, "ticks_fused": len(fused_all), "ticks_kept": len(fused), "counts": counts}
