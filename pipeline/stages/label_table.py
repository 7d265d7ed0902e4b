"""Stage ``label_table@<vehicle>``: the vehicle's calibrated rotor -> data/label_tables/<vehicle>.npz, the rotor
table every ``label@<campaign>`` of that vehicle reads (built once per vehicle, not once per campaign)."""
from __future__ import annotations

import argparse
import json
import sys

from ..labels.problem import LabelError
from ..labels.run import run_table_stage


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="The rotor table of one vehicle, which every label stage of its "
                                             "campaigns reads")
    ap.add_argument("--vehicle", required=True)
    args = ap.parse_args(argv)
    try:
        print(json.dumps(run_table_stage(args.vehicle)))
    except LabelError as exc:
        print(f"label_table: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
