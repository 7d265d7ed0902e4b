"""Stage ``prepare@<id>``: data/interim/<id>/streams -> aligned.parquet + prepare/ (ledgers, alignment, stamps)."""
from __future__ import annotations

import sys

from schemas.frames import AlignedFrame
from schemas.report import SchemaValidationError, validate

from ..config import Paths, load_params
from ..prep.prepare import PrepareError, load_streams, prepare_campaign, write_outputs
from ._entry import run_campaign_stage


def _prepare(cid: str) -> dict:
    paths = Paths()
    params = load_params()
    if cid not in (params.get("campaigns") or {}):
        raise PrepareError(f"campaign {cid!r} is not under 'campaigns' in params.yaml")
    try:
        result = prepare_campaign(load_streams(paths.interim(cid) / "streams"), params, cid, consume=True)
    except ValueError as exc:           # a bad params section: the same sentence as the stage's own errors
        raise PrepareError(str(exc)) from exc
    target = paths.interim(cid) / "aligned.parquet"
    try:
        validate(AlignedFrame, result["frame"], source=str(target))
    except SchemaValidationError as exc:
        raise PrepareError(f"the aligned frame fails its schema, nothing written:\n{exc}") from exc
    write_outputs(result, paths.interim(cid))
    return result


def _summary(cid: str, result: dict) -> str:
    led, v = result["ledger"], result["alignment_verdict"]
    for stream, why in v["reasons"].items():
        msg = (v.get("messages") or {}).get(stream) or f"alignment of {stream} {v['streams'][stream]}: {'; '.join(why)}"
        print(f"prepare {cid}: {msg}", file=sys.stderr)
    return (f"prepare {cid}: {led.rows_in} ticks -> {led.rows_out} (removed {led.removed}); "
            f"streams {', '.join(sorted(result['alignment']))}; alignment {v['verdict']}")


def main(argv: list[str] | None = None) -> int:
    return run_campaign_stage(argv, "prepare", __doc__, _prepare, PrepareError, _summary)


if __name__ == "__main__":
    sys.exit(main())
