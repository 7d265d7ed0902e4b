"""Stage ``evaluate_baselines``: the closed-loop runs of the model-independent controllers (PID, lookup, autopilot,
oracle) over the schedule and the envelope -> data/evaluation/baselines.pkl, which ``evaluate`` reuses."""
from __future__ import annotations

import argparse

from ..config import load_params, repo_root
from ..evaluation.baselines import run_baselines
from ._entry import run_stage_call


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 seeds, short durations (smoke run)")
    args = ap.parse_args(argv)
    return run_stage_call(
        "evaluate_baselines", lambda: run_baselines(repo_root(), load_params(), quick=args.quick),
        (FileNotFoundError, ValueError), lambda m: f"evaluate_baselines: {m['runs']} runs, {m['wall_s']:.1f} s")


if __name__ == "__main__":
    raise SystemExit(main())
