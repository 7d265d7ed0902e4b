"""Stage ``prepare@<id>``: data/interim/<id>/streams -> aligned.parquet + prepare/ (ledgers, alignment, stamps)."""
from __future__ import annotations

import argparse
import sys

from schemas.frames import AlignedFrame
from schemas.report import SchemaValidationError, validate

from ..config import Paths, load_params
from ..prepare import PrepareError, load_streams, prepare_campaign, write_outputs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.stages.prepare", description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", required=True)
    args = ap.parse_args(argv)
    paths = Paths()
    params = load_params()
    if args.campaign not in (params.get("campaigns") or {}):
        print(f"prepare: campaign {args.campaign!r} is not under 'campaigns' in params.yaml", file=sys.stderr)
        return 2
    try:
        streams = load_streams(paths.interim(args.campaign) / "streams")
        result = prepare_campaign(streams, params, args.campaign)
    except (PrepareError, ValueError) as exc:
        print(f"prepare {args.campaign}: {exc}", file=sys.stderr)
        return 1
    target = paths.interim(args.campaign) / "aligned.parquet"
    try:
        validate(AlignedFrame, result["frame"], source=str(target))
    except SchemaValidationError as exc:
        print(f"prepare {args.campaign}: the aligned frame fails its schema, nothing written:\n{exc}", file=sys.stderr)
        return 1
    write_outputs(result, paths.interim(args.campaign))
    led = result["ledger"]
    v = result["alignment_verdict"]
    print(f"prepare {args.campaign}: {led.rows_in} ticks -> {led.rows_out} (removed {led.removed}); "
          f"streams {', '.join(sorted(result['alignment']))}; alignment {v['verdict']}")
    for stream, why in v["reasons"].items():
        print(f"prepare {args.campaign}: alignment of {stream} {v['streams'][stream]}: {'; '.join(why)}",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
