"""Stage ``ingest@<id>``: one raw campaign folder -> data/interim/<id>/{streams,ingest}."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..config import Paths, load_params
from ..ingest import IngestError, ingest_campaign


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="ingest one raw campaign into canonical streams")
    ap.add_argument("--campaign", required=True, help="campaign id (a key of params.yaml: campaigns)")
    ap.add_argument("--raw", help="raw campaign folder (default: params campaigns.<id>.raw or data/raw/<id>)")
    ap.add_argument("--out", help="output folder (default: data/interim/<id>)")
    args = ap.parse_args(argv)
    paths = Paths()
    raw = args.raw
    if raw is None:
        entry = (load_params().get("campaigns") or {}).get(args.campaign)
        if entry is None:
            print(f"ingest: campaign {args.campaign!r} is not in params.yaml: campaigns", file=sys.stderr)
            return 2
        raw = entry.get("raw") if isinstance(entry, dict) else None
        raw = paths.root / raw if raw else paths.raw(args.campaign)
    out = Path(args.out) if args.out else paths.interim(args.campaign)
    try:
        report = ingest_campaign(raw, out)
    except IngestError as e:
        print(f"ingest: {e}", file=sys.stderr)
        return 2
    for w in report["warnings"]:
        print(f"ingest: warning: {w}", file=sys.stderr)
    print(report["summary"])
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
