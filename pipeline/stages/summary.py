"""Stage ``summary``: reports/metrics/*.json -> headline metrics (``dvc metrics``) and reports/plots/*.csv."""
from __future__ import annotations

import argparse
import sys

from ..config import repo_root
from ..reports.summary import run_stage


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(prog="python -m pipeline.stages.summary", description=__doc__).parse_args(argv)
    out = run_stage(repo_root())
    n = sum(len(v) for v in out["headline"].values())
    print(f"summary: {n} headline metrics in {len(out['headline'])} files, plots {out['plots']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
