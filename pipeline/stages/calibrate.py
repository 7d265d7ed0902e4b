"""Stage ``calibrate@<vehicle>``: the vehicle's chamber campaigns -> models/vehicles/<vehicle>.json."""
from __future__ import annotations

import argparse
import json
import sys

from ..calibrate import CalibrationError, run_stage
from ..vehicles import VehicleError


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="calibrate one vehicle's plant model from its chamber campaigns")
    ap.add_argument("--vehicle", default=None, help="vehicle name (default: haarn-hex-50kg)")
    args = ap.parse_args(argv)
    try:
        out = run_stage(args.vehicle)
    except (CalibrationError, VehicleError) as exc:
        print(f"calibrate: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"vehicle": out["vehicle"], "calibrated": out["fit"]["calibrated"],
                      **{p: v["residual_rms"] for p, v in out["fit"]["parts"].items()}}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
