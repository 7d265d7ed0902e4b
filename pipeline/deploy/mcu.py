"""The INT8 artifact on a microcontroller target: Cortex-M7/M4 builds, sizes, and a bit-exact run in QEMU.

``make mcu`` (``python -m pipeline.deploy.mcu``) takes the committed C in ``models/haarn_int8/`` and

1. cross-compiles it with ``arm-none-eabi-gcc`` for a Cortex-M7 (``-mcpu=cortex-m7 -mthumb -mfpu=fpv5-d16
   -mfloat-abi=hard -Os``) and a Cortex-M4 (``-mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard -Os``),
   linked with the bare-metal harness in ``mcu/`` (startup, linker script, semihosting);
2. reads the model's own ``.text``/``.rodata``/``.data``/``.bss`` from the linker map (input sections of
   ``haarn_int8.o`` only: harness, startup and libc excluded) and its stack depth from ``-fstack-usage`` with
   GCC's call graph (``-fcallgraph-info=su``: the deepest call chain from ``haarn_infer``), and measures the
   stack in the emulator as well (painted stack);
3. runs the M7 build under ``qemu-system-arm -M mps2-an500`` (and the M4 build under ``-M mps2-an386``) on the
   whole test split, fed from the host through semihosting files, and compares every row with the numpy
   integer reference (``pipeline/deploy/int8_reference.py``): int8 input codes, int8 output codes and the float32
   outputs' bit patterns;
4. counts instructions per inference. Debian's QEMU 7.2 loads TCG plugins but ships none (no ``libinsn.so``,
   no ``qemu-plugin.h``), and QEMU does not implement the DWT cycle counter (``CYCCNT`` does not advance; the
   harness checks this every run), so the count comes from an instruction trace: ``-singlestep -d exec,nochain``
   filtered (``-dfilter``) to the model's code, over a subset of rows (one trace line = one instruction);
5. converts instructions to µs on a real 480 MHz part with a stated CPI range (``CPI`` below) beside the
   paper's 7 ms, and writes ``reports/metrics/mcu.json`` and a table on stdout.

This is a make target, not a DVC stage: it needs a cross toolchain and an emulator that ``dvc repro`` must not
require; ``reports/metrics/mcu.json`` is committed to git and ``reports/quantization.md`` reads it when present.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .. import atomicio, paper
from .codegen import HEADER_NAME, SOURCE_NAME
from ..config import Paths, repo_root
from .int8_reference import Int8Reference, load_int8_model

MCU_DIR = Path(__file__).resolve().parents[2] / "mcu"
APT_PACKAGES = ("gcc-arm-none-eabi", "libnewlib-arm-none-eabi", "qemu-system-arm")
MODEL_OBJECT = "haarn_int8.o"
# paper Table 4: INT8 inference (pipeline/paper_figures.yaml)
PAPER_US_PER_INFERENCE = 1000.0 * paper.FIGURES["tables"]["table4"]["haarn_int8"]["inference_ms_median"]
CLOCK_HZ = 480e6
FLASH_BUDGET_B = 16 * 1024
RAM_BUDGET_B = 4 * 1024


@dataclass(frozen=True)
class Core:
    name: str
    cflags: tuple[str, ...]
    machine: str            # QEMU machine with this core
    cpi_low: float
    cpi_high: float
    cpi_basis: str


# Stated cycles-per-instruction ranges (not measured: QEMU is not cycle-accurate).
CORES = {
    "m7": Core("m7", ("-mcpu=cortex-m7", "-mthumb", "-mfpu=fpv5-d16", "-mfloat-abi=hard", "-Os"), "mps2-an500",
               0.6, 2.0,
               "Cortex-M7 dual-issue 6-stage pipeline: ~0.6 CPI for well-paired load/MAC loops with code and "
               "weights in TCM or warm L1 caches (best case); 2.0 with cold caches / flash wait states and "
               "taken-branch and load-use stalls on every inner-loop iteration (e.g. STM32H7 at 480 MHz)"),
    "m4": Core("m4", ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard", "-Os"), "mps2-an386",
               1.1, 2.5,
               "Cortex-M4 single-issue 3-stage pipeline: CPI >= 1; ~1.1 from zero-wait memory (loads pipeline, "
               "branches cost 1-3 cycles), 2.5 with flash wait states; no M4 runs at 480 MHz, the figure is "
               "scaled to the M7's clock for comparison"),
}


class McuError(RuntimeError):
    """The cross toolchain or QEMU is missing, or building/running the harness failed."""


# --------------------------------------------------------------------------------------------- toolchain

def toolchain_status() -> dict[str, str | None]:
    """Paths of the tools ``make mcu`` needs (None where missing)."""
    return {t: shutil.which(t) for t in ("arm-none-eabi-gcc", "arm-none-eabi-size", "arm-none-eabi-nm",
                                         "qemu-system-arm")}


def missing_tools() -> list[str]:
    return [t for t, p in toolchain_status().items() if p is None]


def missing_sentence() -> str:
    miss = missing_tools()
    return (f"the MCU toolchain is missing ({', '.join(miss)}): install the Debian packages "
            f"{' '.join(APT_PACKAGES)} (as root: apt-get update && apt-get install -y {' '.join(APT_PACKAGES)})")


def ensure_toolchain(install: bool = True) -> None:
    """Install the toolchain with apt where we are root and apt exists; raise with a clear sentence otherwise."""
    if not missing_tools():
        return
    if install and hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("apt-get"):
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        print(f"mcu: installing {' '.join(APT_PACKAGES)} with apt-get", file=sys.stderr)
        for cmd in (["apt-get", "update", "-qq"], ["apt-get", "install", "-y", "-qq", *APT_PACKAGES]):
            proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
            if proc.returncode != 0:
                raise McuError(f"`{' '.join(cmd)}` failed: {proc.stderr.strip().splitlines()[-1:]}; "
                               + missing_sentence())
    if missing_tools():
        raise McuError(missing_sentence())


def _run(cmd: Sequence[str], what: str, cwd: str | Path | None = None, timeout: float = 900) -> subprocess.CompletedProcess:
    try:
        proc = subprocess.run(list(cmd), capture_output=True, text=True, cwd=cwd, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        raise McuError(f"{what} timed out after {timeout:.0f} s ({' '.join(cmd)})") from exc
    if proc.returncode != 0:
        raise McuError(f"{what} failed (exit {proc.returncode}, {' '.join(cmd)}):\n"
                       f"{(proc.stderr or proc.stdout).strip()}")
    return proc


# --------------------------------------------------------------------------------------------- build

@dataclass(frozen=True)
class Build:
    core: Core
    elf: Path
    map_file: Path
    model_object: Path
    folder: Path


def build(c_folder: str | Path, out_folder: str | Path, core: Core) -> Build:
    """Cross-compile the generated C (strict: ``-std=c99 -Wall -Werror``) and link it with the harness."""
    c_folder, out = Path(c_folder).resolve(), Path(out_folder).resolve()     # the compiler runs in ``out``
    out.mkdir(parents=True, exist_ok=True)
    for name in (HEADER_NAME, SOURCE_NAME):
        if not (c_folder / name).is_file():
            raise McuError(f"{c_folder / name}: missing (run `dvc repro quantize` or `dvc checkout`)")
    gcc = "arm-none-eabi-gcc"
    common = [*core.cflags, "-std=c99", "-Wall", "-Werror", "-ffreestanding"]
    model_o = out / MODEL_OBJECT
    _run([gcc, *common, "-fstack-usage", "-fcallgraph-info=su", "-c", str(c_folder / SOURCE_NAME), "-o",
          str(model_o)], f"compiling {SOURCE_NAME} for {core.name}", cwd=out)
    objs = [model_o]
    for src in ("startup.c", "harness.c"):
        o = out / (Path(src).stem + ".o")
        _run([gcc, *common, "-I", str(c_folder), "-I", str(MCU_DIR), "-ffunction-sections", "-c",
              str(MCU_DIR / src), "-o", str(o)], f"compiling mcu/{src} for {core.name}", cwd=out)
        objs.append(o)
    elf, map_file = out / f"haarn_{core.name}.elf", out / f"haarn_{core.name}.map"
    _run([gcc, *core.cflags, "-nostartfiles", "--specs=nano.specs", "-T", str(MCU_DIR / "mps2.ld"),
          f"-Wl,-Map={map_file}", "-Wl,--gc-sections", *map(str, objs), "-lgcc", "-o", str(elf)],
         f"linking the {core.name} harness", cwd=out)
    return Build(core, elf, map_file, model_o, out)


_SECTION_KINDS = ("text", "rodata", "data", "bss")


def model_sections(map_file: str | Path, object_name: str = MODEL_OBJECT) -> dict[str, Any]:
    """Bytes of the model object's input sections in the linker map, by kind, plus their address ranges.

    GNU ld writes ``<name> <address> <size> <object>`` on one line, or the name alone on a line when it is long
    and the rest on the next. Only allocated sections linked into the image are counted (discarded ones
    appear before the "Linker script and memory map" header).
    """
    text = Path(map_file).read_text()
    start = text.find("Linker script and memory map")
    if start < 0:
        raise McuError(f"{map_file}: not a GNU ld map (no 'Linker script and memory map')")
    lines = text[start:].splitlines()
    sizes = {k: 0 for k in _SECTION_KINDS}
    ranges: dict[str, list[tuple[int, int]]] = {k: [] for k in _SECTION_KINDS}
    pat = re.compile(r"^\s*0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S+)\s*$")
    i = 0
    while i < len(lines):
        line = lines[i]
        m = re.match(r"^ (\.[\w.$]+)\s*(.*)$", line)
        if m:
            name, rest = m.group(1), m.group(2)
            tail = None
            if rest:
                tail = re.match(r"^0x([0-9a-f]+)\s+0x([0-9a-f]+)\s+(\S+)\s*$", rest)
            elif i + 1 < len(lines):
                tail = pat.match(lines[i + 1])
                if tail:
                    i += 1
            if tail and Path(tail.group(3)).name == object_name:
                addr, size = int(tail.group(1), 16), int(tail.group(2), 16)
                kind = next((k for k in _SECTION_KINDS if name == f".{k}" or name.startswith(f".{k}.")), None)
                if kind is not None and size > 0:
                    sizes[kind] += size
                    ranges[kind].append((addr, size))
        i += 1
    return {"sizes": sizes, "ranges": ranges}


def undefined_symbols(model_object: str | Path) -> list[str]:
    """Symbols the model object needs from outside (libc/libgcc); the artifact is meant to need none."""
    proc = _run(["arm-none-eabi-nm", "-u", str(model_object)], "reading undefined symbols")
    return sorted(line.split()[-1] for line in proc.stdout.splitlines() if line.strip())


def _parse_callgraph(ci_file: Path) -> tuple[dict[str, int], dict[str, list[str]]]:
    """GCC ``-fcallgraph-info=su`` (VCG): node titles with their frame size, and call edges."""
    txt = ci_file.read_text()
    frames: dict[str, int] = {}
    calls: dict[str, list[str]] = {}
    for m in re.finditer(r'node:\s*\{\s*title:\s*"([^"]+)"\s*label:\s*"([^"]*)"', txt):
        title, label = m.group(1), m.group(2)
        fm = re.search(r"(\d+)\s+bytes\s*\((\w[\w,]*)\)", label.replace("\\n", "\n"))
        frames[title] = int(fm.group(1)) if fm else 0
    for m in re.finditer(r'edge:\s*\{\s*sourcename:\s*"([^"]+)"\s*targetname:\s*"([^"]+)"', txt):
        calls.setdefault(m.group(1), []).append(m.group(2))
    return frames, calls


def stack_depth(model_object: str | Path, entry: str = "haarn_infer") -> dict[str, Any]:
    """Deepest stack of ``entry``: sum of ``-fstack-usage`` frames along the worst call chain (GCC call graph).

    A callee outside the object (libc/libgcc) has no frame size in the graph: it is listed in
    ``external_calls`` and the depth is then a lower bound.
    """
    obj = Path(model_object)
    su, ci = obj.with_suffix(".su"), obj.with_suffix(".ci")
    if not su.is_file() or not ci.is_file():
        raise McuError(f"{obj}: no .su/.ci beside it (compile with -fstack-usage -fcallgraph-info=su)")
    per_function: dict[str, int] = {}
    qualifiers: dict[str, str] = {}
    for line in su.read_text().splitlines():
        parts = line.split("\t")
        if len(parts) >= 3 and parts[1].strip().isdigit():
            fn = parts[0].rsplit(":", 1)[-1]
            per_function[fn] = int(parts[1])
            qualifiers[fn] = parts[2].strip()
    frames, calls = _parse_callgraph(ci)

    def short(title: str) -> str:
        return title.rsplit(":", 1)[-1]

    by_short = {short(t): t for t in frames}
    if entry not in by_short:
        raise McuError(f"{ci}: no call-graph node for {entry}")

    def deepest(title: str, seen: tuple[str, ...]) -> tuple[int, list[str]]:
        if title in seen:
            raise McuError(f"{ci}: recursion through {short(title)}; stack depth unbounded")
        frame = frames.get(title, 0)
        best, chain = 0, []
        for callee in calls.get(title, []):
            d, c = deepest(callee, seen + (title,))
            if d > best:
                best, chain = d, c
        return frame + best, [short(title), *chain]

    depth, chain = deepest(by_short[entry], ())
    external = sorted({short(c) for cs in calls.values() for c in cs if c not in frames})
    return {"stack_b": int(depth), "chain": chain, "per_function_b": per_function,
            "all_static": all(q == "static" for q in qualifiers.values()), "external_calls": external}


# --------------------------------------------------------------------------------------------- QEMU

def qemu_command(elf: Path, machine: str, extra: Sequence[str] = ()) -> list[str]:
    return ["qemu-system-arm", "-M", machine, "-nographic", "-monitor", "none", "-serial", "none",
            "-semihosting-config", "enable=on,target=native", *extra, "-kernel", str(elf)]


def _write_inputs(x: np.ndarray, mode: int, path: Path) -> None:
    x = np.ascontiguousarray(np.asarray(x, "<f4"))
    path.write_bytes(np.array([len(x), mode], "<i4").tobytes() + x.tobytes())


def _read_stats(path: Path) -> dict[str, int]:
    raw = path.read_bytes() if path.is_file() else b""
    if len(raw) != 16:
        raise McuError(f"{path}: {len(raw)} bytes, expected 16 (the harness did not finish)")
    rows, stack, cycles, ctrl = np.frombuffer(raw, "<u4")
    return {"rows": int(rows), "stack_measured_b": int(stack), "dwt_cycles": int(cycles), "dwt_ctrl": int(ctrl)}


def run_qemu(b: Build, x: np.ndarray, work: str | Path, mode: int = 0, extra: Sequence[str] = (),
             timeout: float = 1800) -> dict[str, Any]:
    """Run the harness on ``x`` (N, n_in) in QEMU. Mode 0 returns outputs, output codes and input codes."""
    work = Path(work).resolve()
    work.mkdir(parents=True, exist_ok=True)
    x = np.asarray(x, np.float32)
    n, n_in = x.shape
    for name in ("haarn_out.bin", "haarn_stats.bin"):
        (work / name).unlink(missing_ok=True)
    _write_inputs(x, mode, work / "haarn_in.bin")
    proc = _run(qemu_command(b.elf, b.core.machine, extra), f"QEMU {b.core.machine} ({b.core.name})", cwd=work,
                timeout=timeout)
    stats = _read_stats(work / "haarn_stats.bin")
    if stats["rows"] != n:
        raise McuError(f"QEMU {b.core.machine}: harness processed {stats['rows']} of {n} rows\n{proc.stdout}")
    out: dict[str, Any] = {"stats": stats, "stderr": proc.stderr}
    if mode == 0:
        n_out = 3
        rec = np.dtype([("y", "<f4", (n_out,)), ("yq", "i1", (n_out,)), ("xq", "i1", (n_in,))])
        raw = (work / "haarn_out.bin").read_bytes()
        if len(raw) != n * rec.itemsize:
            raise McuError(f"{work / 'haarn_out.bin'}: {len(raw)} bytes, expected {n * rec.itemsize}")
        r = np.frombuffer(raw, rec)
        out.update(outputs=r["y"].copy(), output_codes=r["yq"].copy(), input_codes=r["xq"].copy())
    return out


def compare_rows(c: dict[str, Any], reference: Int8Reference, x: np.ndarray) -> dict[str, Any]:
    """Per-row bit-exact comparison of the emulator's outputs with the numpy integer reference."""
    x_q, y_q = reference.codes(x)
    y = reference.outputs_float32(x)
    same_in = np.all(c["input_codes"] == x_q, axis=1)
    same_codes = np.all(c["output_codes"] == y_q, axis=1)
    same_bits = np.all(c["outputs"].view(np.uint32) == y.view(np.uint32), axis=1)
    ok = same_in & same_codes & same_bits
    bad = np.flatnonzero(~ok)
    return {"rows": int(len(x)), "bit_exact_rows": int(ok.sum()),
            "input_codes_identical_rows": int(same_in.sum()), "output_codes_identical_rows": int(same_codes.sum()),
            "float32_outputs_identical_rows": int(same_bits.sum()),
            "first_mismatch_rows": [int(i) for i in bad[:10]]}


def count_instructions(b: Build, x: np.ndarray, work: str | Path, text_ranges: Sequence[tuple[int, int]]) -> dict[str, Any]:
    """Instructions per ``haarn_infer`` call from a QEMU instruction trace filtered to the model's code.

    ``-singlestep`` makes every translation block one instruction and ``-d exec,nochain`` logs every block
    executed, so the trace lines whose PC lies in the model's ``.text`` are the model's instructions.
    """
    if not text_ranges:
        raise McuError("no model .text ranges in the linker map")
    work = Path(work).resolve()
    work.mkdir(parents=True, exist_ok=True)
    log = work / f"trace_{b.core.name}.log"
    dfilter = ",".join(f"0x{a:x}+0x{s:x}" for a, s in text_ranges)
    per_row = []
    for i in range(len(x)):         # one QEMU run per row: per-row counts, min/mean/max
        log.unlink(missing_ok=True)
        run_qemu(b, x[i:i + 1], work, mode=1,
                 extra=["-singlestep", "-d", "exec,nochain", "-dfilter", dfilter, "-D", str(log)], timeout=600)
        count = 0
        with open(log, "rb") as fh:
            for line in fh:
                if line.startswith(b"Trace "):
                    count += 1
        per_row.append(count)
    log.unlink(missing_ok=True)
    arr = np.array(per_row, np.int64)
    return {"instructions_per_inference": float(arr.mean()), "instructions_min": int(arr.min()),
            "instructions_max": int(arr.max()), "trace_rows": int(len(arr))}


def dwt_probe(b: Build, x: np.ndarray, work: str | Path) -> dict[str, Any]:
    """Does the emulator's DWT cycle counter advance around ``haarn_infer``? (QEMU: no.)"""
    s = run_qemu(b, x, work, mode=2, timeout=120)["stats"]
    return {"dwt_cycles_total": s["dwt_cycles"], "dwt_ctrl": s["dwt_ctrl"], "dwt_cyccnt_works": s["dwt_cycles"] > 0}


def plugin_status() -> dict[str, Any]:
    """Whether Debian's QEMU ships TCG plugins (libinsn.so etc.)."""
    found = []
    dpkg = shutil.which("dpkg")
    if dpkg:
        for pkg in ("qemu-system-arm", "qemu-system-data", "qemu-system-common"):
            proc = subprocess.run([dpkg, "-L", pkg], capture_output=True, text=True)
            found += [p for p in proc.stdout.splitlines() if "plugin" in p.lower() and p.endswith(".so")]
    return {"tcg_plugins_shipped": sorted(set(found))}


# --------------------------------------------------------------------------------------------- whole run

def evaluate_core(core: Core, c_folder: Path, reference: Int8Reference, x: np.ndarray, work: Path,
                  trace_rows: int = 16, verify: bool = True) -> dict[str, Any]:
    b = build(c_folder, work / core.name, core)
    sec = model_sections(b.map_file)
    stack = stack_depth(b.model_object)
    undef = undefined_symbols(b.model_object)
    out: dict[str, Any] = {f"{k}_b": int(v) for k, v in sec["sizes"].items()}
    out["stack_b"] = stack["stack_b"]
    out["stack_chain"] = stack["chain"]
    out["undefined_symbols"] = undef
    out["cflags"] = " ".join(core.cflags)
    out["qemu_machine"] = core.machine
    if verify:
        r = run_qemu(b, x, work / core.name)
        out.update(compare_rows(r, reference, x))
        out["stack_measured_b"] = r["stats"]["stack_measured_b"]
    sub = x[np.linspace(0, len(x) - 1, min(trace_rows, len(x))).round().astype(int)]
    out.update(count_instructions(b, sub, work / core.name, sec["ranges"]["text"]))
    if undef:       # calls into libgcc/libc are outside the traced range: the count would be low
        out["instruction_count_note"] = f"model calls {undef} outside its own code; not in the count"
    out["dwt"] = dwt_probe(b, x[:4], work / core.name)
    out["cpi_low"], out["cpi_high"], out["cpi_basis"] = core.cpi_low, core.cpi_high, core.cpi_basis
    ipi = out["instructions_per_inference"]
    out["us_per_inference_at_480mhz_low"] = round(ipi * core.cpi_low / CLOCK_HZ * 1e6, 2)
    out["us_per_inference_at_480mhz_high"] = round(ipi * core.cpi_high / CLOCK_HZ * 1e6, 2)
    out["flash_b"] = out["text_b"] + out["rodata_b"] + out["data_b"]
    out["ram_b"] = out["data_b"] + out["bss_b"] + out["stack_b"]
    return out


def budget_note(m7: dict[str, Any]) -> str:
    flash, ram = m7["flash_b"], m7["ram_b"]
    parts = []
    if flash <= FLASH_BUDGET_B:
        parts.append(f"flash {flash:,} B ≤ 16 kB ({FLASH_BUDGET_B:,} B)")
    else:
        parts.append(f"flash {flash:,} B > 16 kB: .rodata {m7['rodata_b']:,} B (int8 weights, int32 bias/"
                     f"multiplier/shift tables, 1 kB current LUT) + .text {m7['text_b']:,} B")
    if ram <= RAM_BUDGET_B:
        parts.append(f"RAM {ram:,} B ≤ 4 kB ({RAM_BUDGET_B:,} B)")
    else:
        parts.append(f"RAM {ram:,} B > 4 kB: stack {m7['stack_b']:,} B (activation buffers) + .data/.bss "
                     f"{m7['data_b'] + m7['bss_b']:,} B")
    return "; ".join(parts)


def artifact_digest(c_folder: str | Path) -> str:
    """sha256 of the generated header + source: which artifact an ``mcu.json`` describes."""
    h = hashlib.sha256()
    for name in (HEADER_NAME, SOURCE_NAME):
        h.update((Path(c_folder) / name).read_bytes())
    return h.hexdigest()


def fresh_metrics(metrics_file: str | Path, c_folder: str | Path) -> dict[str, Any] | None:
    """``reports/metrics/mcu.json`` if it exists; ``fresh`` says whether it was measured on this very artifact."""
    metrics_file = Path(metrics_file)
    if not metrics_file.is_file():
        return None
    try:
        m = json.loads(metrics_file.read_text())
        m["fresh"] = m.get("artifact_sha256") == artifact_digest(c_folder)
    except (ValueError, OSError):
        return None
    return m


def quantization_rows(m: dict[str, Any]) -> list[tuple[str, str, str]]:
    """The Table-4 rows of ``reports/quantization.md`` from the MCU measurements (replacing host proxies)."""
    d = m["m7"]
    pm, p4 = paper.FIGURES["model"], paper.FIGURES["tables"]["table4"]
    paper_latency = (f"{paper.num(p4['haarn_int8']['inference_ms_median'])} ms (Table 4; §3.5: "
                     f"{'–'.join(map(paper.num, pm['mcu_inference_ms']))} ms @ {paper.num(pm['mcu_clock_mhz'])} MHz)")
    return [
        ("Inference on Cortex-M7 @ 480 MHz", paper_latency,
         f"{d['us_per_inference_at_480mhz_low']:.0f}–{d['us_per_inference_at_480mhz_high']:.0f} µs "
         f"({d['instructions_per_inference']:,.0f} instructions per inference counted in QEMU × stated CPI "
         f"{d['cpi_low']}–{d['cpi_high']}; `make mcu`)"),
        ("RAM", f"{paper.num(pm['ram_kb'])} kB", f"{d['ram_b']:,} B on Cortex-M7 (.data {d['data_b']} + .bss {d['bss_b']} + stack "
                         f"{d['stack_b']}: arm-none-eabi-gcc -Os, linker map and -fstack-usage)"),
        ("Flash", f"{paper.num(pm['flash_kb'])} kB", f"{d['flash_b']:,} B on Cortex-M7 (.text {d['text_b']:,} + .rodata {d['rodata_b']:,} "
                           f"+ .data {d['data_b']}, model object only)"),
    ]


def quantization_section(m: dict[str, Any] | None) -> list[str]:
    """Markdown lines of the MCU section of ``reports/quantization.md``."""
    head = ["## On the microcontroller (`make mcu`)", ""]
    if m is None:
        return head + ["`reports/metrics/mcu.json` is absent: the figures above are host (x86-64) proxies. "
                       "`make mcu` cross-compiles the C for Cortex-M7/M4 and runs it in QEMU.", ""]
    if not m.get("fresh"):
        return head + ["`reports/metrics/mcu.json` was measured on another build of the artifact (its sha256 "
                       "differs from `models/haarn_int8/haarn_int8.{h,c}`): the figures above are host proxies; "
                       "rerun `make mcu`, then this stage.", ""]
    return head + [
        f"The generated C cross-compiled with {m['gcc_version'].split(' (')[0]} and run in {m['qemu_version'].split(' (')[0]} "
        f"on the whole test split: **{m['bit_exact_rows']:,} / {m['rows']:,} rows bit-exact** with the numpy integer "
        "reference on both cores (int8 input codes, int8 output codes, float32 output bit patterns). Sizes are the "
        "model object's sections in the linker map (harness, startup and libc excluded); stack is the deepest call "
        "chain from `haarn_infer` (`-fstack-usage`); the painted-stack measurement in QEMU gives "
        f"{m['m7'].get('stack_measured_b', 'n/a')} B on the M7 (static bound {m['m7']['stack_b']} B). "
        f"Instructions: {m['instruction_counter']}. µs at 480 MHz = instructions × stated CPI / 480 MHz "
        "(QEMU is not cycle-accurate; see `cpi_basis` in the JSON). "
        + (f"That is {m['m7']['instructions_per_inference'] / m['macs']:.1f} instructions per MAC overall "
           f"({m['macs']:,} MACs): GCC's -Os inner loop in plain C is two sign-extending byte loads, the zero-point "
           "add, a multiply-accumulate, the loop compare and branch (and a spilled loop bound), more than the "
           "~1–4 cycles per MAC of CMSIS-NN-style kernels assumed by the estimate below." if m.get("macs") else ""),
        "",
        render_table(m), "",
        f"Budget (Cortex-M7, 16 kB flash / 4 kB RAM): {m['budget']['note']}.", ""]


def load_test_inputs(root: Path, columns: Sequence[str]) -> np.ndarray:
    from ..learn.train import load_splits  # lazy: train pulls pandas, torch at import; only this path needs it

    dataset = Paths(root).dataset
    splits = load_splits(dataset)
    test = splits["test"]
    missing = [c for c in columns if c not in test.columns]
    if missing:
        raise ValueError(f"{dataset}: the test split has no column(s) {missing} that the INT8 model reads")
    return test[list(columns)].to_numpy(np.float32)


def run(root: Path, rows: int | None = None, trace_rows: int = 16, cores: Sequence[str] = ("m7", "m4"),
        work: Path | None = None) -> dict[str, Any]:
    c_folder = Paths(root).models / "haarn_int8"
    int8 = load_int8_model(c_folder)
    reference = Int8Reference(int8)
    columns = int8.meta.get("input_columns")
    if not columns:
        from ..learn.model import INPUT_COLUMNS  # lazy: model pulls torch at import; only this path needs it
        columns = list(INPUT_COLUMNS)
    x = load_test_inputs(root, columns)
    if rows is not None and rows < len(x):
        x = x[:rows]
    result: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="haarn_mcu_") as tmp:
        base = Path(work) if work is not None else Path(tmp)
        for name in cores:
            print(f"mcu: {name}: build, {len(x):,} rows in QEMU {CORES[name].machine}, trace {trace_rows} rows",
                  file=sys.stderr, flush=True)
            result[name] = evaluate_core(CORES[name], c_folder, reference, x, base, trace_rows)
    m7 = result.get("m7") or next(iter(result.values()))
    result["artifact_sha256"] = artifact_digest(c_folder)
    result["rows"] = m7["rows"]
    result["bit_exact_rows"] = min(result[c]["bit_exact_rows"] for c in cores)
    result["paper_us_per_inference"] = PAPER_US_PER_INFERENCE
    result["clock_hz"] = CLOCK_HZ
    result["macs"] = int(sum(l.weight.size for l in int8.layers))
    result["architecture"] = "-".join(map(str, [int8.n_inputs] + [int(l.weight.shape[0]) for l in int8.layers]))
    result["budget"] = {"flash_b": FLASH_BUDGET_B, "ram_b": RAM_BUDGET_B,
                        "m7_flash_within": m7["flash_b"] <= FLASH_BUDGET_B, "m7_ram_within": m7["ram_b"] <= RAM_BUDGET_B,
                        "note": budget_note(m7)}
    result.update(plugin_status())
    dwt_works = any(result[c]["dwt"]["dwt_cyccnt_works"] for c in cores)
    result["instruction_counter"] = (
        "QEMU instruction trace (-singlestep -d exec,nochain -dfilter <model .text>): "
        + ("Debian's QEMU ships no TCG plugin" if not result["tcg_plugins_shipped"] else
           f"TCG plugins {result['tcg_plugins_shipped']} shipped but not used")
        + (", and the emulated DWT CYCCNT does not count (reads 0)" if not dwt_works else
           ", DWT CYCCNT counts in this emulator (see dwt) but is not cycle-accurate"))
    result["qemu_version"] = subprocess.run(["qemu-system-arm", "--version"], capture_output=True,
                                            text=True).stdout.splitlines()[0]
    result["gcc_version"] = subprocess.run(["arm-none-eabi-gcc", "--version"], capture_output=True,
                                           text=True).stdout.splitlines()[0]
    return result


def render_table(m: dict[str, Any]) -> str:
    cores = [c for c in ("m7", "m4") if c in m]
    head = "| | " + " | ".join(f"Cortex-{c.upper()} (QEMU {m[c]['qemu_machine']})" for c in cores) + " |"
    rows = [head, "|---|" + "---|" * len(cores)]

    def row(label: str, fn) -> None:
        rows.append(f"| {label} | " + " | ".join(fn(m[c]) for c in cores) + " |")

    row(".text (model code) [B]", lambda d: f"{d['text_b']:,}")
    row(".rodata (model constants) [B]", lambda d: f"{d['rodata_b']:,}")
    row(".data / .bss [B]", lambda d: f"{d['data_b']:,} / {d['bss_b']:,}")
    row("stack, deepest chain (-fstack-usage) [B]", lambda d: f"{d['stack_b']:,} ({' → '.join(d['stack_chain'])})")
    row("stack measured in QEMU (painted) [B]", lambda d: f"{d.get('stack_measured_b', 'n/a')}")
    row("flash = text + rodata + data [B]", lambda d: f"{d['flash_b']:,}")
    row("RAM = data + bss + stack [B]", lambda d: f"{d['ram_b']:,}")
    row("bit-exact rows vs numpy reference", lambda d: f"{d['bit_exact_rows']:,} / {d['rows']:,}")
    row("instructions per inference (trace)", lambda d: f"{d['instructions_per_inference']:,.0f} "
        f"({d['instructions_min']:,}–{d['instructions_max']:,}, {d['trace_rows']} rows)")
    row("stated CPI", lambda d: f"{d['cpi_low']}–{d['cpi_high']}")
    row("µs per inference at 480 MHz", lambda d: f"{d['us_per_inference_at_480mhz_low']:.1f}–"
        f"{d['us_per_inference_at_480mhz_high']:.1f}")
    row("paper (Table 4, INT8)", lambda d: f"{m['paper_us_per_inference']:,.0f} µs")
    return "\n".join(rows)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m pipeline.deploy.mcu", description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=None, help="test rows to run in QEMU (default: all)")
    ap.add_argument("--trace-rows", type=int, default=16, help="rows traced for the instruction count")
    ap.add_argument("--no-install", action="store_true", help="do not apt-get install a missing toolchain")
    ap.add_argument("--out", default=None, help="metrics JSON (default reports/metrics/mcu.json)")
    args = ap.parse_args(argv)
    root = repo_root()
    try:
        ensure_toolchain(install=not args.no_install)
        m = run(root, rows=args.rows, trace_rows=args.trace_rows)
    except (McuError, FileNotFoundError, ValueError) as exc:
        print(f"mcu: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Paths(root).metrics("mcu")
    atomicio.write_json(out, m)
    print(f"wrote {out}\n")
    print(render_table(m))
    print(f"\nbit_exact_rows {m['bit_exact_rows']:,} / rows {m['rows']:,}; {m['budget']['note']}")
    return 0 if m["bit_exact_rows"] == m["rows"] else 1


if __name__ == "__main__":
    sys.exit(main())
