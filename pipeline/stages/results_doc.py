"""Stage ``results_doc``: reports/metrics/*.json + reports/benchmarks.json -> docs/results.md.

The numbers in docs/results.md are rendered from the committed metrics (``pipeline.reports.results``), so they
cannot drift from them; ``reports/metrics/results_doc.json`` counts the figures that were missing (``n/a``).
"""
from __future__ import annotations

import argparse
import sys

from ..config import Paths
from ..reports import results


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(prog="python -m pipeline.stages.results_doc", description=__doc__).parse_args(argv)
    summary = results.write(Paths())
    print(f"results_doc: wrote {summary['output']} ({summary['bytes']:,} B, {summary['na_cells']} n/a cells; "
          f"missing metrics: {', '.join(summary['metrics_missing']) or 'none'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
