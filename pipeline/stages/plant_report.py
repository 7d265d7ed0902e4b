"""Stage ``plant_report``: the physics with ``PlantParams()`` -> reports/plant.md, figures, plant_report.json."""
from __future__ import annotations

import argparse
import sys

from .. import atomicio
from ..config import Paths
from ..physics.params import PlantParams
from ..reports.plant import build_report, paper_check_figures


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(prog="python -m pipeline.stages.plant_report", description=__doc__).parse_args(argv)
    paths = Paths()
    summary = build_report(PlantParams(), paths.reports / "plant.md", paths.figures / "plant")
    atomicio.write_json(paths.metrics("plant_report"), {**summary, **paper_check_figures(PlantParams())})
    for key, value in summary.items():
        print(f"{key}: {value:.4g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
