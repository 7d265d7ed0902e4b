"""Emit ``haarn_int8.h`` / ``haarn_int8.c`` from an :class:`~pipeline.deploy.int8_reference.Int8Model`.

The C implements exactly the arithmetic documented in :mod:`pipeline.deploy.int8_reference` (and nothing else):
constant tables are ``static const`` (flash), floats are written as C99 hexadecimal literals so every
float32 constant is bit-exact, activations live in two ping-pong stack buffers. Templates are in
``templates/`` (``string.Template`` placeholders ``${name}``).

Host helpers (tests, the quantize stage's bit-identity check and the latency benchmark) compile the
generated source with the host's ``gcc`` together with ``templates/harness.c.in``.
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path
from string import Template
from typing import Sequence

import numpy as np

from ..int8_reference import INPUT_CLAMP, Int8Model
from ... import atomicio

TEMPLATES = Path(__file__).resolve().parent / "templates"
HEADER_NAME = "haarn_int8.h"
SOURCE_NAME = "haarn_int8.c"


class HarnessError(RuntimeError):
    """The host compiler is missing or compiling/running the generated C failed."""


def _f32(v: float) -> str:
    """Exact C99 literal of a float32 value (hexadecimal mantissa)."""
    v = float(np.float32(v))
    if not np.isfinite(v):
        raise ValueError(f"non-finite constant {v} cannot be emitted")
    text = v.hex()                       # e.g. 0x1.8000000000000p+3
    if "." in text:
        mant, exp = text.split("p")
        mant = mant.rstrip("0")
        text = (mant + "0" if mant.endswith(".") else mant) + "p" + exp
    return f"{text}f"


def _join(values: Sequence[str], per_line: int = 16, indent: str = "    ") -> str:
    lines = [", ".join(values[i:i + per_line]) for i in range(0, len(values), per_line)]
    return (",\n").join(indent + line for line in lines)


def _int32(v: int) -> str:
    v = int(v)
    # INT32_MIN cannot be written as a plain literal in C.
    return "(-2147483647 - 1)" if v == -2 ** 31 else str(v)


def _layer_tables(model: Int8Model) -> str:
    blocks = []
    for i, l in enumerate(model.layers, start=1):
        n_out, n_in = l.weight.shape
        blocks.append(
            f"/* layer {i}: {n_in} -> {n_out}, input zero point {l.input_zero_point}, output zero point "
            f"{l.output_zero_point}, clamp [{l.act_min}, {l.act_max}] */\n"
            f"static const int8_t haarn_w{i}[{n_out * n_in}] = {{\n"
            + _join([str(int(v)) for v in l.weight.reshape(-1)], per_line=32) + "\n};\n"
            f"static const int32_t haarn_b{i}[{n_out}] = {{\n" + _join([_int32(v) for v in l.bias], 8) + "\n};\n"
            f"static const int32_t haarn_m{i}[{n_out}] = {{\n" + _join([_int32(v) for v in l.multiplier], 8) + "\n};\n"
            f"static const int32_t haarn_s{i}[{n_out}] = {{\n" + _join([_int32(v) for v in l.shift], 16) + "\n};\n")
    return "\n".join(blocks)


def _buffers_and_calls(model: Int8Model) -> tuple[str, str, int]:
    """Ping-pong buffers A/B for the hidden activations and the per-layer calls."""
    hidden = [int(l.weight.shape[0]) for l in model.layers[:-1]]
    size_a = max([h for j, h in enumerate(hidden) if j % 2 == 0] or [1])
    size_b = max([h for j, h in enumerate(hidden) if j % 2 == 1] or [1])
    buffers = f"    int8_t buf_a[{size_a}];\n"
    if len(hidden) > 1:
        buffers += f"    int8_t buf_b[{size_b}];\n"
    calls = []
    src = "in_q"
    for j, l in enumerate(model.layers):
        i = j + 1
        dst = "out_q" if j == len(model.layers) - 1 else ("buf_a" if j % 2 == 0 else "buf_b")
        n_out, n_in = l.weight.shape
        calls.append(f"    haarn_fully_connected({src}, {n_in}, {-l.input_zero_point}, haarn_w{i}, haarn_b{i}, "
                     f"haarn_m{i}, haarn_s{i}, {n_out}, {l.output_zero_point}, {l.act_min}, {l.act_max}, {dst});")
        src = dst
    activation_bytes = size_a + (size_b if len(hidden) > 1 else 0) + 2 * model.n_inputs + 2 * model.n_outputs
    return buffers.rstrip("\n"), "\n".join(calls), activation_bytes


def emit_c(model: Int8Model, source: str = "models/haarn_fp32.pt",
           input_columns: Sequence[str] = (), output_columns: Sequence[str] = ()) -> dict[str, str]:
    """Return ``{"haarn_int8.h": text, "haarn_int8.c": text}``."""
    if model.n_outputs != 3:
        raise ValueError(f"the HAARN output head needs 3 outputs, model has {model.n_outputs}")
    sizes = [model.n_inputs] + [int(l.weight.shape[0]) for l in model.layers]
    buffers, calls, activation_bytes = _buffers_and_calls(model)
    fields = {
        "architecture": "-".join(map(str, sizes)), "source": source,
        "input_columns": ", ".join(input_columns) or "(see model)",
        "output_columns": ", ".join(output_columns) or "(see model)",
        "n_in": model.n_inputs, "n_out": model.n_outputs,
        "macs": int(sum(l.weight.size for l in model.layers)), "weight_bytes": model.weight_bytes(),
        "const_bytes": sum(model.constant_bytes().values()), "activation_bytes": activation_bytes,
        "input_zero_point": model.input_zero_point,
        "output_zero_point": ", ".join(str(int(v)) for v in model.output_zero_points[:2]),
        "input_clamp": _f32(INPUT_CLAMP),
        "input_min": ", ".join(_f32(v) for v in model.input_min),
        "input_gain": ", ".join(_f32(v) for v in model.input_gain),
        "output_gain": ", ".join(_f32(v) for v in model.output_gain),
        "output_offset": ", ".join(_f32(v) for v in model.output_offset),
        "current_lut": _join([_f32(v) for v in model.current_lut], per_line=6),
        "layer_tables": _layer_tables(model), "buffers": buffers, "layer_calls": calls,
    }
    header = Template((TEMPLATES / "haarn_int8.h.in").read_text()).substitute(fields)
    source_text = Template((TEMPLATES / "haarn_int8.c.in").read_text()).substitute(fields)
    return {HEADER_NAME: header, SOURCE_NAME: source_text}


def write_c(model: Int8Model, folder: str | Path, **kwargs) -> list[Path]:
    return [atomicio.write_text(Path(folder) / name, text) for name, text in emit_c(model, **kwargs).items()]


# --------------------------------------------------------------------------------------------- host

def _gcc() -> str:
    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None:
        raise HarnessError("no host C compiler (gcc) on PATH")
    return gcc


def _run(cmd: list[str], what: str) -> subprocess.CompletedProcess:
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    if proc.returncode != 0:
        raise HarnessError(f"{what} failed ({' '.join(cmd)}):\n{proc.stderr.strip()}")
    return proc


def compile_object(c_folder: str | Path, out_folder: str | Path,
                   flags: Sequence[str] = ("-std=c99", "-Wall", "-Werror")) -> Path:
    """``gcc <flags> -c haarn_int8.c`` alone (the acceptance check of the generated source)."""
    out = Path(out_folder) / "haarn_int8.o"
    _run([_gcc(), *flags, "-c", str(Path(c_folder) / SOURCE_NAME), "-o", str(out)], "compiling haarn_int8.c")
    return out


def compile_harness(c_folder: str | Path, out_folder: str | Path, opt: str = "-O2") -> Path:
    """Build the host harness executable against the generated source; returns its path."""
    out_folder = Path(out_folder)
    out_folder.mkdir(parents=True, exist_ok=True)
    harness_c = out_folder / "haarn_harness.c"
    harness_c.write_text((TEMPLATES / "harness.c.in").read_text())
    exe = out_folder / "haarn_harness"
    _run([_gcc(), "-std=c99", "-Wall", "-Werror", opt, "-I", str(c_folder), str(harness_c),
          str(Path(c_folder) / SOURCE_NAME), "-o", str(exe)], "compiling the host harness")
    return exe


def _write_inputs(x: np.ndarray, path: Path) -> None:
    x = np.ascontiguousarray(np.asarray(x, np.float32))
    path.write_bytes(np.array([len(x)], "<i4").tobytes() + x.astype("<f4").tobytes())


def run_harness(exe: str | Path, x: np.ndarray, work: str | Path) -> dict[str, np.ndarray]:
    """Run the compiled C over ``x`` (N,7): float32 outputs, int8 output codes and int8 input codes."""
    work = Path(work)
    x = np.asarray(x, np.float32)
    n_in = x.shape[1]
    inp, out = work / "haarn_in.bin", work / "haarn_out.bin"
    _write_inputs(x, inp)
    _run([str(exe), "run", str(inp), str(out)], "running the host harness")
    raw = out.read_bytes()
    n = len(x)
    n_out = 3
    expect = n * n_out * 4 + n * n_out + n * n_in
    if len(raw) != expect:
        raise HarnessError(f"{out}: {len(raw)} bytes, expected {expect}")
    y = np.frombuffer(raw[:n * n_out * 4], "<f4").reshape(n, n_out)
    yq = np.frombuffer(raw[n * n_out * 4:n * n_out * 5], np.int8).reshape(n, n_out)
    xq = np.frombuffer(raw[n * n_out * 5:], np.int8).reshape(n, n_in)
    return {"outputs": y.copy(), "output_codes": yq.copy(), "input_codes": xq.copy()}


def bench_harness(exe: str | Path, x: np.ndarray, work: str | Path, repeats: int = 15) -> dict[str, float]:
    """Per-inference nanoseconds of ``haarn_infer`` at batch 1 and over a batch of 1024 (medians)."""
    work = Path(work)
    inp = work / "haarn_bench_in.bin"
    _write_inputs(x, inp)
    proc = _run([str(exe), "bench", str(inp), str(int(repeats))], "benchmarking the host harness")
    vals = dict(line.split() for line in proc.stdout.strip().splitlines())
    return {k: float(v) for k, v in vals.items()}


def object_sizes(c_folder: str | Path, out_folder: str | Path) -> dict[str, int]:
    """Host (x86-64, ``-Os``) section sizes and worst-case stack of the generated source.

    ``text`` is machine code, ``rodata`` the constant tables; ``stack_bytes`` sums GCC's
    ``-fstack-usage`` of every function (an upper bound on the deepest call chain). Host code size is
    only a proxy for Thumb-2, which is usually more compact.
    """
    out_folder = Path(out_folder)
    out_folder.mkdir(parents=True, exist_ok=True)
    obj = out_folder / "haarn_int8_size.o"
    _run([_gcc(), "-std=c99", "-Os", "-fstack-usage", "-c", str(Path(c_folder) / SOURCE_NAME), "-o", str(obj)],
         "compiling haarn_int8.c for size")
    sizes = {"text": 0, "rodata": 0, "data": 0, "bss": 0}
    size_tool = shutil.which("size")
    if size_tool:
        proc = _run([size_tool, "-A", str(obj)], "reading section sizes")
        for line in proc.stdout.splitlines():
            parts = line.split()
            if len(parts) >= 2 and parts[1].isdigit():
                name = parts[0]
                for key in sizes:
                    if name == f".{key}" or name.startswith(f".{key}."):
                        sizes[key] += int(parts[1])
    su = obj.with_suffix(".su")
    stack = 0
    if su.is_file():
        for line in su.read_text().splitlines():
            parts = line.split("\t")
            if len(parts) >= 2 and parts[1].strip().isdigit():
                stack += int(parts[1])
    sizes["stack_bytes"] = stack
    return sizes
