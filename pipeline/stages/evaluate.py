"""Stage ``evaluate``: the controllers in closed loop over the scenarios -> reports/evaluation*, evaluate.json.

The baseline controllers' runs come from ``evaluate_baselines`` (data/evaluation/baselines.pkl): only the
HAARN controllers are flown here, so a new model does not refly the baselines (docs/scaling.md)."""
from __future__ import annotations

import argparse
import time

import torch

from ..config import load_params, repo_root
from ..evaluation.baselines import baselines_path
from ..evaluation.run import run_stage
from ._entry import run_stage_call


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 seeds, short durations (smoke run)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)       # before any inference and before the pool forks
    t0 = time.perf_counter()
    return run_stage_call(
        "evaluate", lambda: run_stage(repo_root(), load_params(), quick=args.quick,
                                      reuse=baselines_path(repo_root())), (FileNotFoundError, ValueError),
        lambda m: f"evaluate: {m['runs']} runs, simulation {m['wall_s']:.1f} s, stage "
                  f"{time.perf_counter() - t0:.1f} s, crashed {m['crashed_runs']}, baseline members reused "
                  f"{m['reuse']['members_reused']}, flown {m['reuse']['members_flown']}")


if __name__ == "__main__":
    raise SystemExit(main())
