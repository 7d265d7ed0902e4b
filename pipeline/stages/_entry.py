"""The common tail of a stage entry point: run the stage's one call, turn its own expected errors into one
sentence on stderr and an exit code, print its summary.

    return run_stage_call("dataset", run_stage, DatasetError, lambda m: json.dumps(m["rows"]))

Only the errors a stage expects (bad params, a missing input, its own error class) become a sentence; anything
else is a bug and keeps its traceback.
"""
from __future__ import annotations

import argparse
import sys
from typing import Any, Callable

EXIT_OK, EXIT_USER = 0, 2


def run_stage_call(stage: str, call: Callable[[], Any],
                   errors: type[BaseException] | tuple[type[BaseException], ...],
                   summary: Callable[[Any], str | None] | None = None, code: int = EXIT_USER) -> int:
    """``call()``; on one of ``errors`` print ``<stage>: <error>`` to stderr and return ``code``, else print
    ``summary(result)`` (when it is not None) and return 0."""
    try:
        out = call()
    except errors as exc:
        print(f"{stage}: {exc}", file=sys.stderr)
        return code
    line = summary(out) if summary is not None else None
    if line is not None:
        print(line)
    return EXIT_OK


def run_campaign_stage(argv: list[str] | None, stage: str, doc: str, call: Callable[[str], Any],
                       errors: type[BaseException] | tuple[type[BaseException], ...],
                       summary: Callable[[str, Any], str | None]) -> int:
    """A per-campaign stage ``python -m pipeline.stages.<stage> --campaign ID`` (its help: ``doc``'s first line):
    :func:`run_stage_call` of ``call(ID)`` under the name ``<stage> ID``, summarised by ``summary(ID, result)``."""
    ap = argparse.ArgumentParser(prog=f"python -m pipeline.stages.{stage}", description=doc.splitlines()[0])
    ap.add_argument("--campaign", required=True)
    cid = ap.parse_args(argv).campaign
    return run_stage_call(f"{stage} {cid}", lambda: call(cid), errors, lambda out: summary(cid, out))
