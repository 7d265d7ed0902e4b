"""Stage ``fuse@<id>``: aligned.parquet -> fused.parquet, fuse/{metrics,ledger}.json, reports/quality/<id>.md."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import pandas as pd

from schemas.frames import FusedFrame
from schemas.report import SchemaValidationError, validate

from .. import atomicio
from ..config import Paths, load_params
from ..prep.fuse import FuseError, fuse_frame, fusion_params, select_soc_window
from ..prep.fusion import FusionError
from ..reports.quality import write_report     # the report may read truth; the fusion never does
from ._entry import run_campaign_stage


def _summary(cid: str, m: dict) -> str:
    c = m["counts"]
    return (f"fuse {cid}: {m['ticks_fused']} ticks fused, {m['ticks_kept']} kept in the SOC window, GPS used "
            f"{c['gps_used_ticks']}, gated {c['gps_gated_ticks']}; " + (
                f"RMSE fused {m['rmse_fused_m']} m, GPS {m.get('rmse_gps_m')} m, baro {m.get('rmse_baro_m')} m"
                if m.get("rmse_fused_m") is not None else "altitude RMSE n/a (no truth for this campaign)"))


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


def main(argv: list[str] | None = None) -> int:
    return run_campaign_stage(argv, "fuse", __doc__, run_stage, FuseError, _summary)


if __name__ == "__main__":
    sys.exit(main())
