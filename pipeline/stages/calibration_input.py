"""Stage ``calibration_input@<campaign>``: a chamber campaign's aligned frame -> data/calibration_input/chamber/<id>/
(a flight campaign's folder, data/calibration_input/flight/<id>/, holds its campaign.json only), so that the fits
depend on the chamber campaigns alone (pipeline/calibration/inputs.py)."""
from __future__ import annotations

import json

from ..calibration.inputs import CalibrationInputError, write_input
from ._entry import run_campaign_stage


def main(argv=None) -> int:
    return run_campaign_stage(argv, "calibration_input", __doc__, write_input, CalibrationInputError,
                              lambda cid, meta: json.dumps(meta))


if __name__ == "__main__":
    raise SystemExit(main())
