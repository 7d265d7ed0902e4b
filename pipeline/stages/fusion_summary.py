"""Stage ``fusion_summary``: every campaign's fuse/metrics.json -> reports/metrics/fusion.json."""
from __future__ import annotations

import argparse
import sys

from ..config import load_params
from ..reports.fusion_summary import run_stage
from ._entry import run_stage_call


def _summary(out: dict) -> str:
    o = out["overall"]
    return (f"fusion_summary: {len(out['campaigns'])} campaigns; RMSE fused {o['rmse_fused_m']} m, GPS "
            f"{o['rmse_gps_m']} m, baro {o['rmse_baro_m']} m; alignment p99 {o['alignment_p99_ms']}")


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(prog="python -m pipeline.stages.fusion_summary", description=__doc__).parse_args(argv)
    return run_stage_call("fusion_summary", lambda: run_stage(load_params()), FileNotFoundError, _summary)


if __name__ == "__main__":
    sys.exit(main())
