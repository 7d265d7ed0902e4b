"""Stage ``prepare@<id>``: data/interim/<id>/streams -> aligned.parquet + prepare/ (ledgers, alignment, stamps)."""
from __future__ import annotations

import ctypes
import sys

import pyarrow as pa

from schemas.frames import AlignedFrame
from schemas.report import SchemaValidationError, validate

from ..config import Paths, load_params
from ..prep.prepare import FrameRejected, PrepareError, load_streams, prepare_campaign, prepare_files, write_outputs
from ._entry import run_campaign_stage


def _prepare(cid: str) -> dict:
    paths = Paths()
    params = load_params()
    if cid not in (params.get("campaigns") or {}):
        raise PrepareError(f"campaign {cid!r} is not under 'campaigns' in params.yaml")
    target = paths.interim(cid) / "aligned.parquet"

    def check(frame):
        try:
            validate(AlignedFrame, frame, source=str(target))
        except SchemaValidationError as exc:
            raise FrameRejected(str(exc)) from exc

    try:       # streamed: the values one batch or session at a time (prepare_files docstring: what it holds)
        return prepare_files(paths.interim(cid) / "streams", params, cid, paths.interim(cid), check=check)
    except FrameRejected:
        pass   # the whole-frame path below reports the failing rows of the whole frame and writes nothing
    except ValueError as exc:           # a bad params section: the same sentence as the stage's own errors
        raise PrepareError(str(exc)) from exc
    result = prepare_campaign(load_streams(paths.interim(cid) / "streams"), params, cid, consume=True)
    try:
        validate(AlignedFrame, result["frame"], source=str(target))
    except SchemaValidationError as exc:
        raise PrepareError(f"the aligned frame fails its schema, nothing written:\n{exc}") from exc
    write_outputs(result, paths.interim(cid))
    return result


def _summary(cid: str, result: dict) -> str:
    led, v = result["ledger"], result["alignment_verdict"]
    for stream, why in v["reasons"].items():
        state = v["streams"].get(stream, v["verdict"])          # "campaign": a reason of the whole campaign
        msg = (v.get("messages") or {}).get(stream) or f"alignment of {stream} {state}: {'; '.join(why)}"
        print(f"prepare {cid}: {msg}", file=sys.stderr)
    return (f"prepare {cid}: {led.rows_in} ticks -> {led.rows_out} (removed {led.removed}); "
            f"streams {', '.join(sorted(result['alignment']))}; alignment {v['verdict']}")


def _return_freed_memory() -> None:
    """Let freed memory go back to the system (the stage's peak RSS is then what it holds, docs/scaling.md): glibc's
    mmap threshold fixed at 1 MB (its default grows to 32 MB after the first large free, and the heap below it
    is kept), and Arrow's buffers from the same allocator instead of mimalloc's retained pages. Outputs unchanged."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, 1 << 20)       # M_MMAP_THRESHOLD
        libc.mallopt(-1, 1 << 20)       # M_TRIM_THRESHOLD
    except (OSError, AttributeError):   # not glibc: the allocator's defaults
        return
    pa.set_memory_pool(pa.system_memory_pool())


def main(argv: list[str] | None = None) -> int:
    _return_freed_memory()
    return run_campaign_stage(argv, "prepare", __doc__, _prepare, PrepareError, _summary)


if __name__ == "__main__":
    sys.exit(main())
