"""Stage ``evaluate``: the controllers in closed loop over the scenarios -> reports/evaluation*, evaluate.json."""
from __future__ import annotations

import argparse
import sys
import time

import torch

from ..config import load_params, repo_root
from ..evaluation.metrics import run_stage


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 seeds, short durations (smoke run)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)       # before any inference and before the pool forks
    t0 = time.perf_counter()
    try:
        metrics = run_stage(repo_root(), load_params(), quick=args.quick)
    except (FileNotFoundError, ValueError) as exc:
        print(f"evaluate: {exc}", file=sys.stderr)
        return 2
    print(f"evaluate: {metrics['runs']} runs, simulation {metrics['wall_s']:.1f} s, stage "
          f"{time.perf_counter() - t0:.1f} s, crashed {metrics['crashed_runs']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
