"""Stage ``label@<id>``: fused.parquet + the calibrated vehicle -> data/labeled/<id>/ (ETE and thermal labels)."""
from __future__ import annotations

import argparse
import json
import sys

from ..labels.problem import LabelError
from ..labels.run import run_stage


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="ETE and thermal-limit labels of one campaign")
    ap.add_argument("--campaign", required=True)
    args = ap.parse_args(argv)
    try:
        m = run_stage(args.campaign)
    except LabelError as exc:
        print(f"labels: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({k: m[k] for k in ("campaign", "samples", "infeasible", "labels_per_s", "skipped")}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
