"""Stage ``quantize``: models/haarn_fp32.pt + the dataset -> models/haarn_int8/, reports/quantization.md."""
from __future__ import annotations

import sys

from ..config import load_params, repo_root
from ..quantize import run_stage


def main() -> int:
    root = repo_root()
    try:
        m = run_stage(root, load_params(root / "params.yaml"))
    except (FileNotFoundError, ValueError) as exc:   # missing inputs and bad params: a sentence, not a traceback
        print(f"quantize: {exc}", file=sys.stderr)
        return 2
    print(f"HAARN INT8: ω RMSE {m['fp32']['omega_rmse_rpm']:.1f} -> {m['int8']['omega_rmse_rpm']:.1f} rpm, "
          f"C vs numpy bit-identical: {m['c_vs_numpy_bit_identical']}, flash {m['flash_bytes']} B, RAM {m['ram_bytes']} B")
    return 0


if __name__ == "__main__":
    sys.exit(main())
