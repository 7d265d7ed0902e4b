"""Stage ``dataset``: data/labeled/* -> data/processed/dataset/{train,val,test}.parquet, reports/dataset.md."""
from __future__ import annotations

import argparse
import json
import sys

from ..dataset import DatasetError, run_stage


def main(argv=None) -> int:
    argparse.ArgumentParser(description="build train/val/test from all labeled campaigns").parse_args(argv)
    try:
        m = run_stage()
    except DatasetError as exc:
        print(f"dataset: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(m["rows"]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
