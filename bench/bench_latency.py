"""HAARN inference latency: torch FP32, torch INT8, the numpy integer reference and the generated C (host).

``run()`` returns ``{"latency_us": {impl: {"batch_1": µs, "batch_1024": µs}}}``, per-inference microseconds
(median call time / batch), all measured in this run. It uses ``models/haarn_fp32.pt`` and
``models/haarn_int8/`` when present, otherwise a freshly built, untrained model quantized on synthetic data
(the arithmetic and therefore the cost are the same). The C figures come from the host harness's own timing
loop (no Python call overhead): batch 1 repeats one ``haarn_infer`` call, batch 1024 loops over 1024 rows.
"""
from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

from pipeline.deploy import codegen, quantize
from pipeline.config import repo_root
from pipeline.deploy.int8_reference import Int8Reference, load_int8_model
from pipeline.learn.model import INPUT_COLUMNS, Haarn, Normaliser, build_haarn, load_haarn_module
from pipeline.learn.train import synthetic_dataset


def _models(root: Path):
    """(fp32 Haarn, TorchInt8, Int8Reference, C folder or None, inputs, source)."""
    fp32_path = root / "models" / "haarn_fp32.pt"
    int8_dir = root / "models" / "haarn_int8"
    data = synthetic_dataset(4000, seed=0)
    x = data["test"][list(INPUT_COLUMNS)].to_numpy(np.float32)
    if fp32_path.is_file() and (int8_dir / "haarn_int8.npz").is_file() and (int8_dir / "haarn_int8.c").is_file():
        model, _ = load_haarn_module(fp32_path)
        tq = quantize.load_torch_int8(int8_dir)
        ref = Int8Reference(load_int8_model(int8_dir))
        return model, tq, ref, int8_dir, x, "models/"
    model: Haarn = build_haarn(Normaliser.fit(data["train"], 10.0, 80.0), seed=0).eval()
    qcore = quantize.quantize_core(model, data["train"][list(INPUT_COLUMNS)].to_numpy(np.float32))
    return model, quantize.TorchInt8(model, qcore), Int8Reference(quantize.extract_int8_model(qcore, model)), None, x, "untrained"


def run() -> dict:
    warnings.filterwarnings("ignore", category=UserWarning)
    torch.set_num_threads(1)
    root = repo_root()
    model, tq, ref, c_dir, x, source = _models(root)
    rng = np.random.default_rng(0)
    batches = {"batch_1": x[:1].copy(), "batch_1024": x[rng.integers(0, len(x), 1024)].copy()}
    out: dict[str, dict[str, float]] = {}

    def fp32(a):
        with torch.inference_mode():
            return model(torch.from_numpy(a))

    for name, fn in (("torch_fp32", fp32), ("torch_int8", tq), ("numpy_int8_ref", ref)):
        out[name] = {k: quantize.median_call_us(fn, b, repeats=7, min_seconds=0.1) / len(b) for k, b in batches.items()}
    with tempfile.TemporaryDirectory(prefix="haarn_bench_") as tmp:
        tmp = Path(tmp)
        if c_dir is None:
            c_dir = tmp / "c"
            codegen.write_c(ref.model, c_dir, input_columns=INPUT_COLUMNS)
        try:
            exe = codegen.compile_harness(c_dir, tmp, opt="-O2")
            ns = codegen.bench_harness(exe, batches["batch_1024"], tmp, repeats=15)
            out["c_int8_ref_host"] = {"batch_1": ns["batch_1_ns"] / 1000.0, "batch_1024": ns["batch_1024_ns"] / 1000.0}
        except codegen.HarnessError as exc:
            print(f"[bench latency] C harness skipped: {exc}")
    return {"latency_us": out, "latency_model_source": source}


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
