"""Stage ``dataset``: data/labeled/* -> data/processed/dataset/{train,val,test}.parquet, reports/dataset.md."""
from __future__ import annotations

import argparse
import json

from ..learn.dataset import DatasetError, run_stage
from ._entry import run_stage_call


def main(argv=None) -> int:
    argparse.ArgumentParser(description="build train/val/test from all labeled campaigns").parse_args(argv)
    return run_stage_call("dataset", run_stage, DatasetError, lambda m: json.dumps(m["rows"]))


if __name__ == "__main__":
    raise SystemExit(main())
