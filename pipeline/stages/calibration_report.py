"""Stage ``calibration_report``: every vehicle's fit vs datasheet (and the simulator's truth) -> reports/calibration.md."""
from __future__ import annotations

import argparse
import sys

from ..reports.calibration import run_stage


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(prog="python -m pipeline.stages.calibration_report", description=__doc__).parse_args(argv)
    run_stage()
    return 0


if __name__ == "__main__":
    sys.exit(main())
