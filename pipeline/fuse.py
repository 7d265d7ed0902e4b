"""Stage ``fuse``: aligned 20 Hz frame -> the paper's EKF (``pipeline.fusion``) -> H_fusion.

``python -m pipeline.fuse --campaign ID`` reads ``data/interim/<id>/aligned.parquet`` and writes
``data/interim/<id>/fused.parquet`` (one row per tick inside the SOC window: aligned + ``alt_baro_m,
alt_fused_m, vz_mps, az_mps2``, plus ``baro_bias_m, gps_used``), ``data/interim/<id>/fuse/metrics.json``,
``data/interim/<id>/fuse/ledger.json`` (ticks removed by the SOC filter) and the quality report
``reports/quality/<id>.md`` with its figures in ``reports/quality/<id>/``. The fusion itself never sees the
simulator's truth; the report (``pipeline.quality_report``) compares with it where a campaign has one.
Params: ``fusion`` (overridden per campaign by ``campaigns.<id>.fusion``), ``filters`` (the SOC window).

The EKF runs over every tick of a flight and the SOC window (70 ± 5 %) is applied afterwards: the filter's
baro-bias estimate improves with every GPS fix, and the battery's state does not change the altitude. The
altitude errors of the report are therefore those of whole flights.
"""
from __future__ import annotations

import argparse
import sys
from typing import Any

import pandas as pd

from . import atomicio
from .config import Paths, campaign_section, load_params
from .filters import FilterParams, soc_filter
from .fusion import FusionError, FusionParams, run_ekf
from .ledger import Ledger
from .quality_report import write_report     # the report may read truth; the fusion below never does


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.fuse", description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", required=True)
    args = ap.parse_args(argv)
    paths = Paths()
    params = load_params()
    cid = args.campaign
    if cid not in (params.get("campaigns") or {}):
        print(f"fuse: campaign {cid!r} is not under 'campaigns' in params.yaml", file=sys.stderr)
        return 2
    interim = paths.interim(cid)
    src = interim / "aligned.parquet"
    if not src.is_file():
        print(f"fuse {cid}: {src} missing (run `python -m pipeline.prepare --campaign {cid}`)", file=sys.stderr)
        return 1
    try:
        fused_all, counts = fuse_frame(pd.read_parquet(src), params, cid)
        fused, ledger = select_soc_window(fused_all, params, cid)
    except (FusionError, ValueError) as exc:
        print(f"fuse {cid}: {src}: {exc}", file=sys.stderr)
        return 1
    from schemas.frames import FusedFrame
    from schemas.report import SchemaValidationError, validate

    try:
        validate(FusedFrame, fused, source=str(interim / "fused.parquet"))
    except SchemaValidationError as exc:
        print(f"fuse {cid}: the fused frame fails its schema, nothing written:\n{exc}", file=sys.stderr)
        return 1
    atomicio.write_parquet(interim / "fused.parquet", fused)
    metrics = write_report(cid, fused_all, counts, fusion_params(params, cid), paths, fuse_ledger=ledger.to_dict())
    atomicio.write_json(interim / "fuse" / "metrics.json", metrics)
    atomicio.write_json(interim / "fuse" / "ledger.json", ledger.to_dict())
    print(f"fuse {cid}: {len(fused_all)} ticks fused, {len(fused)} kept in the SOC window, GPS used {counts['gps_used_ticks']}, gated {counts['gps_gated_ticks']}; "
          f"RMSE fused {metrics.get('rmse_fused_m')} m, GPS {metrics.get('rmse_gps_m')} m, "
          f"baro {metrics.get('rmse_baro_m')} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
