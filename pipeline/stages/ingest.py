"""Stage ``ingest@<id>``: one raw campaign folder -> data/interim/<id>/{streams,ingest}."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..config import Paths, load_params
from ..prep.ingest import IngestError, ingest_campaign
from ._entry import run_stage_call


def _ingest(cid: str, raw: str | None, out: str | None) -> dict:
    paths = Paths()
    if raw is None:
        entry = (load_params().get("campaigns") or {}).get(cid)
        if entry is None:
            raise IngestError(f"campaign {cid!r} is not in params.yaml: campaigns")
        raw = paths.campaign_raw(entry if isinstance(entry, dict) else None, cid)
    return ingest_campaign(raw, Path(out) if out else paths.interim(cid))


def _summary(report: dict) -> str:
    for w in report["warnings"]:
        print(f"ingest: warning: {w}", file=sys.stderr)
    return report["summary"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="ingest one raw campaign into canonical streams")
    ap.add_argument("--campaign", required=True, help="campaign id (a key of params.yaml: campaigns)")
    ap.add_argument("--raw", help="raw campaign folder (default: params campaigns.<id>.raw or data/raw/<id>)")
    ap.add_argument("--out", help="output folder (default: data/interim/<id>)")
    args = ap.parse_args(argv)
    return run_stage_call("ingest", lambda: _ingest(args.campaign, args.raw, args.out), IngestError, _summary)


if __name__ == "__main__":
    raise SystemExit(main())
