"""Stage ``holdout``: the current models scored on the held-out campaigns -> reports/metrics/holdout.json."""
from __future__ import annotations

import argparse

from ..learn.holdout import run_stage
from ._entry import run_stage_call


def _summary(m: dict) -> str:
    if not m["campaigns"]:
        return "holdout: no campaign held out (dataset.train_campaigns names every labeled campaign)"
    parts = [f"{c} ({e['rows']} rows): ω RMSE {e['haarn_fp32']['omega_rmse_rpm']:.1f} rpm"
             for c, e in m["campaigns"].items()]
    return "holdout: " + "; ".join(parts)


def main(argv=None) -> int:
    argparse.ArgumentParser(prog="python -m pipeline.stages.holdout", description=__doc__).parse_args(argv)
    return run_stage_call("holdout", run_stage, (FileNotFoundError, ValueError), _summary)


if __name__ == "__main__":
    raise SystemExit(main())
