"""Stage ``label@<id>``: fused.parquet + the calibrated vehicle -> data/labeled/<id>/ (ETE and thermal labels)."""
from __future__ import annotations

import json
import sys

from ..io.manifest import ManifestError
from ..labels.problem import LabelError
from ..labels.run import run_stage
from ._entry import run_campaign_stage


def _summary(cid: str, m: dict) -> str:
    return json.dumps({k: m[k] for k in ("campaign", "samples", "infeasible", "labels_per_s", "skipped")})


def main(argv=None) -> int:
    # a bad campaign.yaml (ManifestError) is a sentence too, not a traceback
    return run_campaign_stage(argv, "label", __doc__, run_stage, (LabelError, ManifestError), _summary)


if __name__ == "__main__":
    sys.exit(main())
