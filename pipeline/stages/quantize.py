"""Stage ``quantize``: models/haarn_fp32.pt + the dataset -> models/haarn_int8/, reports/quantization.md."""
from __future__ import annotations

import argparse
import sys

from ..config import load_params, repo_root
from ..deploy.quantize import run_stage
from ._entry import run_stage_call


def main(argv: list[str] | None = None) -> int:
    argparse.ArgumentParser(prog="python -m pipeline.stages.quantize", description=__doc__).parse_args(argv)
    root = repo_root()
    # missing inputs and bad params: a sentence, not a traceback
    return run_stage_call(
        "quantize", lambda: run_stage(root, load_params(root / "params.yaml")), (FileNotFoundError, ValueError),
        lambda m: f"HAARN INT8: ω RMSE {m['fp32']['omega_rmse_rpm']:.1f} -> {m['int8']['omega_rmse_rpm']:.1f} rpm, "
                  f"C vs numpy bit-identical: {m['c_vs_numpy_bit_identical']}, flash {m['flash_bytes']} B, "
                  f"RAM {m['ram_bytes']} B")


if __name__ == "__main__":
    sys.exit(main())
