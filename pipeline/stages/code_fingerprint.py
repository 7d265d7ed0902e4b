"""Stage ``code_<stage>``: the fingerprint of the modules a per-campaign stage runs -> data/code/<stage>.json.

``python -m pipeline.stages.code_fingerprint --stage ingest`` hashes every file of the import closure of
``pipeline.stages.ingest`` (:func:`pipeline.codedeps.fingerprint`). In ``dvc.yaml`` the ``code_<stage>`` stage lists
those modules as its deps, and every ``<stage>@<campaign>`` depends on the one fingerprint file instead of on the
modules themselves: a module change still reruns every campaign's stage (through the fingerprint), and
``dvc.lock`` holds each module once instead of once per campaign (DVC rewrites the whole lock after every stage, so
its size is a cost of every stage run; docs/scaling.md, "DVC's own cost per stage").
"""
from __future__ import annotations

import argparse
import json

from .. import atomicio
from ..codedeps import fingerprint, module_file
from ..config import Paths
from ._entry import run_stage_call

#: The per-campaign stages whose code deps go through a fingerprint (``dvc.yaml``: ``code_<stage>``).
STAGES = ("ingest", "prepare", "fuse", "calibration_input", "label")


class FingerprintError(ValueError):
    pass


def write_fingerprint(stage: str, root=None) -> dict:
    """Write ``data/code/<stage>.json`` (atomically) for ``pipeline.stages.<stage>``; return its summary."""
    if stage not in STAGES or module_file(f"pipeline.stages.{stage}") is None:
        raise FingerprintError(f"--stage {stage!r}: not one of the fingerprinted stages {list(STAGES)}")
    paths = Paths(root)
    fp = fingerprint(f"pipeline.stages.{stage}")
    out = paths.code_fingerprint(stage)
    atomicio.write_text(out, json.dumps(fp, indent=1, sort_keys=True) + "\n")
    return {"stage": stage, "files": len(fp["files"]), "out": paths.rel(out)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.stages.code_fingerprint", description=__doc__.splitlines()[0])
    ap.add_argument("--stage", required=True, choices=STAGES)
    args = ap.parse_args(argv)
    return run_stage_call(f"code_{args.stage}", lambda: write_fingerprint(args.stage), FingerprintError,
                          lambda m: json.dumps(m))


if __name__ == "__main__":
    raise SystemExit(main())
