"""Stage ``fusion_summary``: every campaign's fuse/metrics.json -> reports/metrics/fusion.json."""
from __future__ import annotations

import json
import sys

from .. import atomicio
from ..config import Paths, load_params
from ..fusion_summary import summarise


def main(argv: list[str] | None = None) -> int:
    paths = Paths()
    params = load_params()
    per = {}
    missing = []
    for cid in sorted(params.get("campaigns") or {}):
        f = paths.interim(cid) / "fuse" / "metrics.json"
        if f.is_file():
            per[cid] = json.loads(f.read_text(encoding="utf-8"))
        else:
            missing.append(str(f))
    if missing:
        print("fusion_summary: missing fuse metrics (run the fuse stages): " + ", ".join(missing), file=sys.stderr)
        return 1
    out = summarise(per)
    atomicio.write_json(paths.metrics("fusion"), out)
    o = out["overall"]
    print(f"fusion_summary: {len(per)} campaigns; RMSE fused {o['rmse_fused_m']} m, GPS {o['rmse_gps_m']} m, "
          f"baro {o['rmse_baro_m']} m; alignment p99 {o['alignment_p99_ms']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
