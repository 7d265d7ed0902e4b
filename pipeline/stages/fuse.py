"""Stage ``fuse@<id>``: aligned.parquet -> fused.parquet, fuse/{metrics,ledger}.json, reports/quality/<id>.md."""
from __future__ import annotations

import argparse
import sys

import pandas as pd

from schemas.frames import FusedFrame
from schemas.report import SchemaValidationError, validate

from .. import atomicio
from ..config import Paths, load_params
from ..fuse import fuse_frame, fusion_params, select_soc_window
from ..fusion import FusionError
from ..quality_report import write_report     # the report may read truth; the fusion never does


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.stages.fuse", description=__doc__.splitlines()[0])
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
        print(f"fuse {cid}: {src} missing (run `python -m pipeline.stages.prepare --campaign {cid}`)", file=sys.stderr)
        return 1
    try:
        fused_all, counts = fuse_frame(pd.read_parquet(src), params, cid)
        fused, ledger = select_soc_window(fused_all, params, cid)
    except (FusionError, ValueError) as exc:
        print(f"fuse {cid}: {src}: {exc}", file=sys.stderr)
        return 1
    try:
        validate(FusedFrame, fused, source=str(interim / "fused.parquet"))
    except SchemaValidationError as exc:
        print(f"fuse {cid}: the fused frame fails its schema, nothing written:\n{exc}", file=sys.stderr)
        return 1
    atomicio.write_parquet(interim / "fused.parquet", fused)
    metrics = write_report(cid, fused_all, counts, fusion_params(params, cid), paths, fuse_ledger=ledger.to_dict())
    atomicio.write_json(interim / "fuse" / "metrics.json", metrics)
    atomicio.write_json(interim / "fuse" / "ledger.json", ledger.to_dict())
    print(f"fuse {cid}: {len(fused_all)} ticks fused, {len(fused)} kept in the SOC window, GPS used "
          f"{counts['gps_used_ticks']}, gated {counts['gps_gated_ticks']}; RMSE fused {metrics.get('rmse_fused_m')} m, "
          f"GPS {metrics.get('rmse_gps_m')} m, baro {metrics.get('rmse_baro_m')} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
