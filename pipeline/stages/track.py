"""Stage ``track``: logs the (possibly cached) evaluation onto the model's MLflow runs (idempotent)."""
from __future__ import annotations

import argparse
import sys

from ..config import repo_root
from ..track import run_stage
from ._entry import run_stage_call


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(prog="python -m pipeline.stages.track", description=__doc__).parse_args(argv)
    return run_stage_call("track", lambda: run_stage(repo_root()), (FileNotFoundError, ValueError),
                          lambda written: f"track: evaluation logged onto {written or 'no new run (already logged)'}")


if __name__ == "__main__":
    sys.exit(main())
