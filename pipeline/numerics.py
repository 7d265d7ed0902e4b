"""One floating-point code path on every x86-64-v3 machine (AVX2, FMA, BMI1/2, F16C, LZCNT, MOVBE): the pins.

numpy, OpenBLAS, PyTorch and MKL each pick their kernels for the CPU they run on, and different kernels round
differently. On an AVX-512 CPU numpy computes float64 ``exp``/``log``/``power``/``arccos`` with Intel's SVML,
elsewhere with the C library; OpenBLAS picks a SkylakeX, Haswell or Zen ``dgemm``; PyTorch its AVX-512, AVX2 or
scalar kernels; MKL an Intel or a generic ``sgemm``. The last bits then differ, and training amplifies them: the
same commit, inputs and seeds gave other label tables and other HAARN weights on an AMD EPYC without AVX-512
than the committed ones. On an AMD EPYC with AVX-512, numpy's AVX-512 targets, OpenBLAS's own choice (SkylakeX)
and an unset ``MKL_CBWR`` each changed the pipeline's bits, and with the pins it reproduced the committed outputs
(docs/development.md, "Same results on another machine", measured 2026-12-24 and 25).

:func:`pin` sets, before numpy, scipy or torch is imported (``pipeline/__init__.py`` calls it, so every stage,
the ``haarn`` CLI and the tests get it), the level every x86-64-v3 machine has:

- ``NPY_DISABLE_CPU_FEATURES``: numpy's AVX-512 dispatch targets off (X86_V4, AVX512_ICL, AVX512_SPR: the
  names of the locked numpy 2.4; targets the CPU lacks are skipped). That also keeps numpy's AVX-512 quicksort,
  whose order of equal keys differs from the AVX2 one, out of ``argsort``;
- ``OPENBLAS_CORETYPE=Haswell``: OpenBLAS's AVX2 kernels (numpy's and scipy's BLAS);
- ``ATEN_CPU_CAPABILITY=avx2``: PyTorch's AVX2 kernels (the value is a ceiling);
- ``MKL_CBWR=AVX2``: MKL's conditional numerical reproducibility on its AVX2 branch (torch's BLAS);
- ``ONEDNN_MAX_CPU_ISA=AVX2``: oneDNN's ceiling.

A variable the user has set is kept (``setdefault``; this workplace's shells export ``OPENBLAS_CORETYPE=Haswell``
themselves, and the tags record what was in effect). Nothing is set where the CPU is not known to have AVX2
and FMA (only Linux's ``/proc/cpuinfo`` is read; other systems and other architectures, e.g. aarch64, keep the
libraries' own choice, and their last bits may differ). The numba kernels need no pin: compiled without
fast-math, LLVM keeps IEEE order whatever the vector width, and their ``exp``/``pow`` are the C library's.
:func:`describe` reports what is in effect (MLflow tags ``numerics.*``).
"""
from __future__ import annotations

import os
import platform
from importlib import metadata
import sys
from pathlib import Path
from typing import MutableMapping

PINS: dict[str, str] = {
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    "OPENBLAS_CORETYPE": "Haswell",
    "ATEN_CPU_CAPABILITY": "avx2",
    "MKL_CBWR": "AVX2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
}
#: the CPU flags (as /proc/cpuinfo names them) the pins need: OpenBLAS's Haswell and torch's AVX2 kernels
NEEDED_FLAGS = ("avx2", "fma")
#: all of x86-64-v3 (``abm`` is LZCNT): numpy's X86_V3 target needs every one of them; a CPU (or a VM that hides
#: a flag) with AVX2 and FMA but not the rest is pinned, and numpy then stays at X86_V2 (tag ``numerics.profile``)
X86_64_V3_FLAGS = ("avx", "avx2", "bmi1", "bmi2", "f16c", "fma", "abm", "movbe", "xsave")
#: the libraries whose releases change the bits (their versions are tagged beside the pins)
NUMERIC_LIBRARIES = ("numpy", "scipy", "numba", "llvmlite", "torch", "pandas", "pyarrow")
PROFILE = "x86-64-v3 (AVX2, FMA)"


def cpu_flags(cpuinfo: str) -> set[str]:
    """The flags of the first processor in the text of ``/proc/cpuinfo``."""
    for line in cpuinfo.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "flags":
            return set(value.split())
    return set()


def _read_cpuinfo() -> str:
    try:
        return Path("/proc/cpuinfo").read_text(errors="replace")
    except OSError:
        return ""


def pinnable(machine: str | None = None, cpuinfo: str | None = None) -> bool:
    """True where the pins are safe and mean the same: an x86-64 CPU whose flags include AVX2 and FMA."""
    machine = (machine or platform.machine()).lower()
    if machine not in ("x86_64", "amd64"):
        return False
    flags = cpu_flags(_read_cpuinfo() if cpuinfo is None else cpuinfo)
    return all(f in flags for f in NEEDED_FLAGS)


def pin(environ: MutableMapping[str, str] | None = None, machine: str | None = None,
        cpuinfo: str | None = None) -> dict[str, str]:
    """Set the pins that are not set yet in ``environ`` (default ``os.environ``); return the ones this call set.

    Effective only before numpy (``NPY_DISABLE_CPU_FEATURES``, ``OPENBLAS_CORETYPE``: read when the library
    loads) and torch (the rest: read at its first kernel) are imported in this process; child processes inherit
    the environment."""
    env = os.environ if environ is None else environ
    if not pinnable(machine, cpuinfo):
        return {}
    set_now = {}
    for key, value in PINS.items():
        if key not in env:
            env[key] = value
            set_now[key] = value
    return set_now


def _cpu_fields(cpuinfo: str) -> dict[str, str]:
    """``vendor_id``, ``cpu family``, ``model``, ``stepping`` and ``model name`` of the first processor."""
    out: dict[str, str] = {}
    for line in cpuinfo.splitlines():
        if not line.strip():
            if out:
                break
            continue
        key, _, value = line.partition(":")
        out.setdefault(key.strip(), value.strip())
    return out


def describe(machine: str | None = None, cpuinfo: str | None = None) -> dict[str, str]:
    """What is in effect in this process, as MLflow tags: the profile, each pin's value as the environment has it
    (``unset`` where none; a user's own value shows), numpy's highest dispatched x86 level, the CPU (model name,
    vendor/family/model/stepping, AVX-512 or not), the C library and Python, and the numeric libraries'
    versions. Two runs that differ in any of these may differ in their last bits."""
    machine = machine or platform.machine()
    cpuinfo = _read_cpuinfo() if cpuinfo is None else cpuinfo
    flags = cpu_flags(cpuinfo)
    if pinnable(machine, cpuinfo):
        missing = [f for f in X86_64_V3_FLAGS if f not in flags]
        profile = PROFILE if not missing else (f"{PROFILE} pins, but the CPU lacks {' '.join(missing)} of "
                                               "x86-64-v3: numpy stays below X86_V3")
    else:
        profile = f"unpinned ({machine})"
    tags = {"numerics.profile": profile}
    for key in PINS:
        tags[f"numerics.{key}"] = os.environ.get(key, "unset")
    if "numpy" in sys.modules:
        try:
            from numpy._core._multiarray_umath import __cpu_features__ as feats  # lazy: only once numpy is loaded
            levels = [k for k in ("X86_V2", "X86_V3", "X86_V4") if feats.get(k)]
            tags["numerics.numpy_level"] = levels[-1] if levels else "baseline"
        except ImportError:     # numpy < 2 or another layout: not reported
            pass
    cpu = _cpu_fields(cpuinfo)
    tags["numerics.cpu"] = cpu.get("model name") or platform.processor() or "unknown"
    ident = [cpu["vendor_id"]] if "vendor_id" in cpu else []
    ident += [f"{k.replace('cpu ', '')} {cpu[k]}" for k in ("cpu family", "model", "stepping") if k in cpu]
    tags["numerics.cpu_id"] = " ".join(ident) or "unknown"
    tags["numerics.avx512"] = "yes" if "avx512f" in flags else "no"
    libc, libc_version = platform.libc_ver()
    tags["numerics.libc"] = f"{libc} {libc_version}".strip() or "unknown"
    tags["numerics.python"] = platform.python_version()
    for lib in NUMERIC_LIBRARIES:
        try:
            tags[f"numerics.version.{lib}"] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            tags[f"numerics.version.{lib}"] = "absent"
    return tags
