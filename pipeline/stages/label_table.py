"""Stage ``label_table@<vehicle>``: the vehicle's calibrated rotor -> data/label_tables/<vehicle>.npz, the rotor
table every ``label@<campaign>`` of that vehicle reads (built once per vehicle, not once per campaign)."""
from __future__ import annotations

import argparse
import json

from ..labels.problem import LabelError
from ..labels.run import run_table_stage
from ._entry import run_stage_call


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="The rotor table of one vehicle, which every label stage of its "
                                             "campaigns reads")
    ap.add_argument("--vehicle", required=True)
    args = ap.parse_args(argv)
    return run_stage_call("label_table", lambda: run_table_stage(args.vehicle), LabelError, json.dumps)


if __name__ == "__main__":
    raise SystemExit(main())
