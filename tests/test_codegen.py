"""Generated C for HAARN INT8: compiles alone, and is bit-identical to the numpy integer reference.

Stated tolerance against torch's quantized model: the last hidden layer's int8 codes within
``quantize.TORCH_CODE_TOLERANCE`` (3) codes; the outputs (torch: one per-tensor output scale, the C: one per
output channel) within TORCH_CODE_TOLERANCE + 1 of torch's output LSB.
"""
from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from pipeline.learn import train
from pipeline.deploy import codegen, quantize
from pipeline.deploy.codegen.emit import _f32
from pipeline.deploy.int8_reference import Int8Reference
from pipeline.learn.model import INPUT_COLUMNS, load_haarn_module

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs the host gcc")


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("repo")
    splits = train.synthetic_dataset(5000, seed=21)
    params = {"seed": 389, "train": {"epochs": 5, "batch_size": 128}, "quantize": {"check_c": False}}
    train.run_stage(root, params, splits=splits, track=False)
    model, _ = load_haarn_module(root / "models/haarn_fp32.pt")
    calib = splits["train"][list(INPUT_COLUMNS)].to_numpy(np.float32)
    qcore = quantize.quantize_core(model, calib)
    int8 = quantize.extract_int8_model(qcore, model, quantize.output_ranges(model, calib))
    c_dir = tmp_path_factory.mktemp("c")
    codegen.write_c(int8, c_dir, input_columns=INPUT_COLUMNS)
    build = tmp_path_factory.mktemp("build")
    exe = codegen.compile_harness(c_dir, build)
    return {"splits": splits, "model": model, "qcore": qcore, "int8": int8, "c_dir": c_dir, "exe": exe,
            "build": build}


def test_compiles_alone_strict(built, tmp_path):
    for flags in (["-std=c99", "-Wall", "-Werror"],
                  ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Werror", "-O2"]):
        proc = subprocess.run(["gcc", *flags, "-c", str(built["c_dir"] / "haarn_int8.c"), "-o",
                               str(tmp_path / "h.o")], capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr
    header = (built["c_dir"] / "haarn_int8.h").read_text()
    assert "void haarn_infer(const float in[HAARN_N_IN], float out[HAARN_N_OUT]);" in header
    assert "haarn_infer_q" in header and "#include <stdint.h>" in header
    source = (built["c_dir"] / "haarn_int8.c").read_text()
    assert "#include <math.h>" not in source and "malloc" not in source     # dependency-free


def _edge_inputs(x: np.ndarray) -> np.ndarray:
    lo, hi = x.min(0), x.max(0)
    span = hi - lo
    edge = np.stack([lo, hi, lo - span, hi + span, lo - 10 * span, (lo + hi) / 2])
    k = x.shape[1]
    special = np.array([[np.nan] * k, [np.inf] * k, [-np.inf] * k, [0.0] * k, [1e30] * k, [-1e30] * k])
    return np.concatenate([edge, special]).astype(np.float32)


def test_c_bit_identical_to_numpy_over_whole_test_set(built):
    ref = Int8Reference(built["int8"])
    x = built["splits"]["test"][list(INPUT_COLUMNS)].to_numpy(np.float32)
    x = np.concatenate([x, _edge_inputs(x)])
    c = codegen.run_harness(built["exe"], x, built["build"])
    x_q, y_q = ref.codes(x)
    np.testing.assert_array_equal(c["input_codes"], x_q)
    np.testing.assert_array_equal(c["output_codes"], y_q)
    y = ref.outputs_float32(x)
    assert y.dtype == np.float32 and c["outputs"].dtype == np.float32
    np.testing.assert_array_equal(c["outputs"].view(np.uint32), y.view(np.uint32))   # bit patterns
    # the stage's own check agrees
    assert quantize.c_vs_numpy(built["c_dir"], ref, x)["bit_identical"] is True


def test_c_within_tolerance_of_torch_quantized(built):
    x = built["splits"]["test"][list(INPUT_COLUMNS)].to_numpy(np.float32)
    c = codegen.run_harness(built["exe"], x, built["build"])
    torch_int8 = quantize.TorchInt8(built["model"], built["qcore"])
    _, hidden_t = torch_int8.codes(x, quantize.LINEAR_LAYERS[:-1])
    diff = np.abs(Int8Reference(built["int8"]).hidden_codes(x).astype(int) - hidden_t.astype(int))
    assert diff.max() <= quantize.TORCH_CODE_TOLERANCE
    lsb_t = float(built["qcore"].out.scale) * np.asarray(built["model"].normaliser.y_range)
    y_t = torch_int8(x)
    assert np.all(np.abs(c["outputs"][:, :2] - y_t[:, :2]) <= (quantize.TORCH_CODE_TOLERANCE + 1) * lsb_t + 1e-3)
    # the current limit passes through a sigmoid: bounded by the steepest step of torch's per-tensor LUT
    n = built["model"].normaliser
    zs = float(built["qcore"].out.scale) * np.arange(-128, 128)
    lut_t = n.current_min_a + (n.current_max_a - n.current_min_a) / (1 + np.exp(-zs))
    lut_step = np.abs(np.diff(lut_t)).max()
    assert np.all(np.abs(c["outputs"][:, 2] - y_t[:, 2]) <= (quantize.TORCH_CODE_TOLERANCE + 1) * lut_step + 1e-3)


def test_emission_is_deterministic_and_exact(built):
    a = codegen.emit_c(built["int8"], input_columns=INPUT_COLUMNS)
    b = codegen.emit_c(built["int8"], input_columns=INPUT_COLUMNS)
    assert a == b
    for v in (0.0, -0.0, 1.0, 0.1, -123.456, 1e-30, 3.4e38):
        lit = _f32(v)
        assert float.fromhex(lit[:-1]) == float(np.float32(v))
    src = a["haarn_int8.c"]
    assert src.count("static const int8_t haarn_w") == 4
    assert "static const float haarn_current_lut[256]" in src


def test_object_sizes_and_bench(built):
    sizes = codegen.object_sizes(built["c_dir"], built["build"])
    assert sizes["rodata"] >= 10_976 and sizes["text"] > 0 and sizes["stack_bytes"] > 0
    x = built["splits"]["test"][list(INPUT_COLUMNS)].to_numpy(np.float32)[:16]
    lat = codegen.bench_harness(built["exe"], x, built["build"], repeats=3)
    assert lat["batch_1_ns"] > 0 and lat["batch_1024_ns"] > 0


def test_compile_error_is_reported(tmp_path):
    (tmp_path / "haarn_int8.c").write_text("int broken( {")
    with pytest.raises(codegen.HarnessError, match="compiling haarn_int8.c"):
        codegen.compile_object(tmp_path, tmp_path)


def test_generic_in_input_and_layer_sizes_on_host(tmp_path):
    """Other input counts and depths (issue 11 may change the default model's inputs) compile and stay exact."""
    from tests.test_mcu import random_int8_model, make_inputs

    for n_in, hidden in ((5, (48, 24)), (9, (32,)), (7, (16, 16, 16, 16))):
        model = random_int8_model(n_in=n_in, hidden=hidden, seed=n_in)
        c_dir = tmp_path / f"c{n_in}_{len(hidden)}"
        codegen.write_c(model, c_dir)
        exe = codegen.compile_harness(c_dir, c_dir / "build")
        x = make_inputs(model, 300)
        c = codegen.run_harness(exe, x, c_dir / "build")
        ref = Int8Reference(model)
        x_q, y_q = ref.codes(x)
        np.testing.assert_array_equal(c["input_codes"], x_q)
        np.testing.assert_array_equal(c["output_codes"], y_q)
        np.testing.assert_array_equal(c["outputs"].view(np.uint32), ref.outputs_float32(x).view(np.uint32))
