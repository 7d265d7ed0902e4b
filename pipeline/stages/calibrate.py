"""Stage ``calibrate@<vehicle>``: the vehicle's chamber campaigns -> models/vehicles/<vehicle>.json."""
from __future__ import annotations

import argparse
import json

from ..calibration.fit import CalibrationError, run_stage
from ..vehicles import VehicleError
from ._entry import run_stage_call


def _summary(out: dict) -> str:
    return json.dumps({"vehicle": out["vehicle"], "calibrated": out["fit"]["calibrated"],
                       **{p: v["residual_rms"] for p, v in out["fit"]["parts"].items()}})


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="calibrate one vehicle's plant model from its chamber campaigns")
    ap.add_argument("--vehicle", default=None, help="vehicle name (default: haarn-hex-50kg)")
    args = ap.parse_args(argv)
    return run_stage_call("calibrate", lambda: run_stage(args.vehicle), (CalibrationError, VehicleError), _summary)


if __name__ == "__main__":
    raise SystemExit(main())
