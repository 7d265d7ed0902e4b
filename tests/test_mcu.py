"""The generated C on a microcontroller target: Cortex-M7/M4 cross builds, model-only sizes from the linker map,
stack depth, and a bit-exact run under QEMU (mps2-an500 = Cortex-M7, mps2-an386 = Cortex-M4) on a subset.

``make mcu`` runs the whole test split; here a random-but-valid INT8 model (any input/layer sizes) keeps the test
independent of DVC outputs. Skipped, with the reason, where the toolchain is not installed (``.ci/run`` installs it).
"""
from __future__ import annotations

import subprocess

import numpy as np
import pytest

from pipeline.deploy import codegen, mcu
from pipeline.deploy.int8_reference import Int8Layer, Int8Model, Int8Reference, quantize_multiplier

needs_toolchain = pytest.mark.skipif(bool(mcu.missing_tools()), reason=mcu.missing_sentence())


def random_int8_model(n_in: int = 7, hidden: tuple[int, ...] = (128, 64, 32), seed: int = 0) -> Int8Model:
    """A valid INT8 model with random weights and realistic scales (activations spread over the int8 range)."""
    rng = np.random.default_rng(seed)
    sizes = [n_in, *hidden, 3]
    layers, zp_in = [], int(rng.integers(-128, -100))
    for j in range(len(sizes) - 1):
        k, n = sizes[j], sizes[j + 1]
        w = rng.integers(-127, 128, size=(n, k)).astype(np.int8)
        real = rng.uniform(0.5, 2.0, n) / (np.sqrt(k) * 127.0 * 0.5)
        mult, shift = quantize_multiplier(real)
        # the bias cancels the mean input offset, so about half of the ReLU channels are active
        bias = (-w.astype(np.int64).sum(1) * 60 + rng.integers(-3000, 3000, n)).astype(np.int32)
        last = j == len(sizes) - 2
        # the output layer as the quantize stage emits it: kernel offset 0, a zero point per output channel
        # (folded into the bias) that the dequantisation subtracts
        zp_out = 0 if last else int(rng.integers(-128, -90))
        layers.append(Int8Layer(w, bias, mult, shift, zp_in, zp_out, -128 if last else zp_out, 127))
        zp_in = zp_out
    lut = np.sort(rng.uniform(10.0, 80.0, 256)).astype(np.float32)
    return Int8Model(tuple(layers), rng.uniform(-10, 10, n_in).astype(np.float32),
                     rng.uniform(5.0, 60.0, n_in).astype(np.float32), layers[0].input_zero_point, 0.01,
                     np.array([0.02, 0.015, 0.03]), rng.integers(-20, 20, 3).astype(np.int32),
                     np.array([37.5, 0.11], np.float32),
                     np.array([1500.0, 10.0], np.float32), lut)


def make_inputs(model: Int8Model, n: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    # spans the int8 input range and a little beyond (saturation)
    x = model.input_min + rng.uniform(-20.0, 270.0, size=(n, model.n_inputs)) / model.input_gain
    special = np.array([[np.nan], [np.inf], [-np.inf], [0.0], [1e30], [-1e30]]) * np.ones((1, model.n_inputs))
    return np.concatenate([x, special]).astype(np.float32)




@pytest.fixture(scope="module")
def m7(tmp_path_factory):
    model = random_int8_model()
    c_dir = tmp_path_factory.mktemp("c")
    codegen.write_c(model, c_dir)
    b = mcu.build(c_dir, tmp_path_factory.mktemp("m7"), mcu.CORES["m7"])
    return {"model": model, "c_dir": c_dir, "build": b}


def _size_tool(obj) -> dict[str, int]:
    out = subprocess.run(["arm-none-eabi-size", "-A", str(obj)], capture_output=True, text=True, check=True).stdout
    sizes = {k: 0 for k in ("text", "rodata", "data", "bss")}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 2 and parts[1].isdigit():
            for k in sizes:
                if parts[0] == f".{k}" or parts[0].startswith(f".{k}."):
                    sizes[k] += int(parts[1])
    return sizes


@needs_toolchain
def test_m7_bit_exact_in_qemu_every_row(m7, tmp_path):
    model = m7["model"]
    x = make_inputs(model, 600)
    r = mcu.run_qemu(m7["build"], x, tmp_path)
    cmp = mcu.compare_rows(r, Int8Reference(model), x)
    assert cmp["rows"] == len(x) == 606
    assert cmp["bit_exact_rows"] == cmp["rows"], cmp["first_mismatch_rows"]
    # the codes are not degenerate: the comparison can tell models apart
    assert len(np.unique(r["output_codes"][:, 0])) > 10
    # measured (painted) stack never exceeds the static bound from -fstack-usage along the call graph
    depth = mcu.stack_depth(m7["build"].model_object)
    assert 0 < r["stats"]["stack_measured_b"] <= depth["stack_b"]


@needs_toolchain
def test_qemu_output_differs_for_another_model(m7, tmp_path):
    """A model with other weights gives other codes: the bit-exact check can fail."""
    other = random_int8_model(seed=5)
    x = make_inputs(m7["model"], 50)
    r = mcu.run_qemu(m7["build"], x, tmp_path)
    cmp = mcu.compare_rows(r, Int8Reference(other), x)
    assert cmp["bit_exact_rows"] < cmp["rows"]


@needs_toolchain
def test_model_sections_from_map_match_the_object(m7):
    b = m7["build"]
    sec = mcu.model_sections(b.map_file)
    assert sec["sizes"] == _size_tool(b.model_object)          # the map counts the model object, nothing else
    consts = m7["model"].constant_bytes()
    assert sec["sizes"]["rodata"] >= consts["weights_int8"] + consts["current_lut_float32"]
    # small tables the compiler may fold into literal pools in .text
    assert sec["sizes"]["rodata"] + sec["sizes"]["text"] >= sum(consts.values())
    assert mcu.undefined_symbols(b.model_object) == []          # no libc/libgcc calls from the model
    depth = mcu.stack_depth(b.model_object)
    assert depth["chain"][0] == "haarn_infer" and depth["all_static"] and not depth["external_calls"]
    hidden = [int(l.weight.shape[0]) for l in m7["model"].layers[:-1]]
    assert depth["stack_b"] >= max(hidden[0::2]) + max(hidden[1::2])   # both ping-pong buffers live on the stack


@needs_toolchain
def test_instruction_count_from_trace(m7, tmp_path):
    b = m7["build"]
    sec = mcu.model_sections(b.map_file)
    x = make_inputs(m7["model"], 2)[:2]
    c = mcu.count_instructions(b, x, tmp_path, sec["ranges"]["text"])
    macs = int(sum(l.weight.size for l in m7["model"].layers))
    # every MAC needs at least a load pair and a multiply-accumulate; a plain-C loop stays under ~12 per MAC
    assert 3 * macs < c["instructions_per_inference"] < 12 * macs + 100 * 227
    assert c["trace_rows"] == 2 and c["instructions_max"] - c["instructions_min"] < 0.01 * c["instructions_min"]


@needs_toolchain
def test_m4_and_other_input_count(tmp_path):
    """Generic in the input and layer sizes (issue 11 may change the input count); the M4 build in mps2-an386."""
    model = random_int8_model(n_in=5, hidden=(48, 24), seed=3)
    codegen.write_c(model, tmp_path / "c")
    b = mcu.build(tmp_path / "c", tmp_path / "m4", mcu.CORES["m4"])
    x = make_inputs(model, 200)
    r = mcu.run_qemu(b, x, tmp_path / "run")
    cmp = mcu.compare_rows(r, Int8Reference(model), x)
    assert cmp["bit_exact_rows"] == cmp["rows"] == len(x)
    assert r["input_codes"].shape == (len(x), 5)


def test_missing_toolchain_is_one_sentence(monkeypatch):
    monkeypatch.setattr(mcu.shutil, "which", lambda name: None)
    with pytest.raises(mcu.McuError, match=r"apt-get install -y gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm"):
        mcu.ensure_toolchain(install=False)


def test_budget_note_names_the_larger_part():
    small = {"flash_b": 15_000, "ram_b": 400, "text_b": 600, "rodata_b": 14_400, "data_b": 0, "bss_b": 0,
             "stack_b": 400}
    assert "≤ 16 kB" in mcu.budget_note(small) and "≤ 4 kB" in mcu.budget_note(small)
    big = {**small, "flash_b": 20_000, "rodata_b": 19_400, "ram_b": 5000, "stack_b": 5000}
    note = mcu.budget_note(big)
    assert "flash 20,000 B > 16 kB: .rodata 19,400 B" in note and "RAM 5,000 B > 4 kB: stack 5,000 B" in note


def test_quantization_report_uses_mcu_json_only_for_the_same_artifact(tmp_path):
    model = random_int8_model(seed=2)
    codegen.write_c(model, tmp_path / "c")
    core = {"text_b": 650, "rodata_b": 15_000, "data_b": 0, "bss_b": 0, "stack_b": 330, "flash_b": 15_650,
            "ram_b": 330, "instructions_per_inference": 88_000.0, "instructions_min": 88_000,
            "instructions_max": 88_001, "trace_rows": 16, "cpi_low": 0.6, "cpi_high": 2.0,
            "us_per_inference_at_480mhz_low": 110.0, "us_per_inference_at_480mhz_high": 366.7, "rows": 10,
            "bit_exact_rows": 10, "stack_chain": ["haarn_infer", "haarn_infer_q"], "stack_measured_b": 330,
            "qemu_machine": "mps2-an500"}
    m = {"m7": core, "m4": {**core, "qemu_machine": "mps2-an386"}, "rows": 10, "bit_exact_rows": 10,
         "paper_us_per_inference": 7000.0, "instruction_counter": "trace", "gcc_version": "arm-none-eabi-gcc 12",
         "qemu_version": "QEMU emulator version 7.2", "artifact_sha256": mcu.artifact_digest(tmp_path / "c"),
         "budget": {"note": mcu.budget_note(core)}}
    from pipeline import atomicio
    atomicio.write_json(tmp_path / "mcu.json", m)
    fresh = mcu.fresh_metrics(tmp_path / "mcu.json", tmp_path / "c")
    assert fresh["fresh"] is True
    text = "\n".join(mcu.quantization_section(fresh))
    assert "10 / 10 rows bit-exact" in text and "110.0–366.7" in text
    assert "110–367 µs" in mcu.quantization_rows(fresh)[0][2]
    codegen.write_c(random_int8_model(seed=3), tmp_path / "c")          # another artifact: the JSON is stale
    stale = mcu.fresh_metrics(tmp_path / "mcu.json", tmp_path / "c")
    assert stale["fresh"] is False and "another build" in "\n".join(mcu.quantization_section(stale))
    assert mcu.fresh_metrics(tmp_path / "absent.json", tmp_path / "c") is None


ROOT = mcu.MCU_DIR.parent
CONTRACT = ("text_b", "rodata_b", "data_b", "bss_b", "stack_b", "instructions_per_inference",
            "us_per_inference_at_480mhz_low", "us_per_inference_at_480mhz_high")


def test_committed_mcu_json_has_the_contract_keys():
    import json

    path = ROOT / "reports" / "metrics" / "mcu.json"
    if not path.is_file():
        pytest.skip(f"{path} absent (written by `make mcu`)")
    m = json.loads(path.read_text())
    assert {"rows", "bit_exact_rows", "m7", "m4"} <= set(m)
    for core in ("m7", "m4"):
        assert set(CONTRACT) <= set(m[core]), core
        d = m[core]
        assert d["us_per_inference_at_480mhz_low"] == pytest.approx(
            d["instructions_per_inference"] * d["cpi_low"] / 480.0, abs=0.01)
        assert d["us_per_inference_at_480mhz_high"] == pytest.approx(
            d["instructions_per_inference"] * d["cpi_high"] / 480.0, abs=0.01)


@needs_toolchain
def test_committed_artifact_on_real_test_rows(tmp_path):
    """The pipeline's own artifact (after `dvc checkout`) on the first rows of the real test split."""
    c_dir = ROOT / "models" / "haarn_int8"
    if not (c_dir / "haarn_int8.npz").is_file() or not (ROOT / "data/processed/dataset/test.parquet").is_file():
        pytest.skip("models/haarn_int8 or the dataset is absent (dvc checkout / dvc repro)")
    from pipeline.deploy.int8_reference import load_int8_model

    model = load_int8_model(c_dir)
    assert model.meta.get("input_columns"), "the artifact names its input columns"
    import pandas as pd

    test = pd.read_parquet(ROOT / "data/processed/dataset/test.parquet")
    x = test[list(model.meta["input_columns"])].to_numpy(np.float32)[:300]
    b = mcu.build(c_dir, tmp_path / "m7", mcu.CORES["m7"])
    cmp = mcu.compare_rows(mcu.run_qemu(b, x, tmp_path / "run"), Int8Reference(model), x)
    assert cmp["bit_exact_rows"] == cmp["rows"] == len(x)
