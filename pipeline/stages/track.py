"""Stage ``track``: logs the (possibly cached) evaluation onto the model's MLflow runs (idempotent)."""
from __future__ import annotations

import sys

from ..config import repo_root
from ..track import run_stage


def main() -> int:
    try:
        written = run_stage(repo_root())
    except (FileNotFoundError, ValueError) as exc:
        print(f"track: {exc}", file=sys.stderr)
        return 2
    print(f"track: evaluation logged onto {written or 'no new run (already logged)'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
