"""Stage ``fuse@<id>``: aligned.parquet -> fused.parquet, fuse/{metrics,ledger}.json, reports/quality/<id>.md."""
from __future__ import annotations

import sys

from ..prep.fuse import FuseError, run_stage
from ._entry import run_campaign_stage


def _summary(cid: str, m: dict) -> str:
    c = m["counts"]
    return (f"fuse {cid}: {m['ticks_fused']} ticks fused, {m['ticks_kept']} kept in the SOC window, GPS used "
            f"{c['gps_used_ticks']}, gated {c['gps_gated_ticks']}; RMSE fused {m.get('rmse_fused_m')} m, "
            f"GPS {m.get('rmse_gps_m')} m, baro {m.get('rmse_baro_m')} m")


def main(argv: list[str] | None = None) -> int:
    return run_campaign_stage(argv, "fuse", __doc__, run_stage, FuseError, _summary)


if __name__ == "__main__":
    sys.exit(main())
