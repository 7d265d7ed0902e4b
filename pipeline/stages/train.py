"""Stage ``train``: params.yaml ``seed``, ``train`` + the dataset -> models/haarn_fp32.pt, haarn_run.json, train.json."""
from __future__ import annotations

import argparse
import sys
import time

from ..config import load_params, repo_root
from ..progress import done
from ..learn.train import run_stage
from ._entry import run_stage_call


def _summary(metrics: dict) -> str:
    t = metrics["test"]
    return (f"HAARN trained: {metrics['epochs_run']} epochs, test ω RMSE {t['omega_rmse_rpm']:.1f} rpm, "
            f"δ RMSE {t['pitch_rmse_deg']:.2f} deg, I_limit RMSE {t['current_limit_rmse_a']:.2f} A, "
            f"violations {100 * t['thermal_violation_rate']:.2f} %")


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(prog="python -m pipeline.stages.train", description=__doc__).parse_args(argv)
    root = repo_root()
    t0 = time.perf_counter()
    # missing inputs and bad params: a sentence, not a traceback
    code = run_stage_call("train", lambda: run_stage(root, load_params(root / "params.yaml")),
                          (FileNotFoundError, ValueError), _summary)
    if code == 0:
        done("train", t0)
    return code


if __name__ == "__main__":
    sys.exit(main())
