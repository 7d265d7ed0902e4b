"""Stage ``fuse@<id>``: aligned.parquet -> fused.parquet, fuse/{metrics,ledger}.json, reports/quality/<id>.md."""
from __future__ import annotations

import argparse
import sys

from ..fuse import FuseError, run_stage
from ._entry import run_stage_call


def _summary(cid: str, m: dict) -> str:
    c = m["counts"]
    return (f"fuse {cid}: {m['ticks_fused']} ticks fused, {m['ticks_kept']} kept in the SOC window, GPS used "
            f"{c['gps_used_ticks']}, gated {c['gps_gated_ticks']}; RMSE fused {m.get('rmse_fused_m')} m, "
            f"GPS {m.get('rmse_gps_m')} m, baro {m.get('rmse_baro_m')} m")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.stages.fuse", description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", required=True)
    cid = ap.parse_args(argv).campaign
    return run_stage_call(f"fuse {cid}", lambda: run_stage(cid), FuseError, lambda m: _summary(cid, m))


if __name__ == "__main__":
    sys.exit(main())
