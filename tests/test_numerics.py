"""The CPU-dispatch pins of pipeline/numerics.py: set where they are safe, kept where the user set them, in effect in
a fresh process that imports ``pipeline`` first, and recorded in the MLflow tags."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pipeline import numerics, tracking

ROOT = Path(__file__).resolve().parents[1]
X86_V3_CPUINFO = "processor\t: 0\nmodel name\t: Some CPU\nflags\t\t: fpu sse2 avx avx2 fma bmi2\n\nprocessor\t: 1\n"


def test_cpu_flags_are_read_from_the_first_processor():
    assert numerics.cpu_flags(X86_V3_CPUINFO) == {"fpu", "sse2", "avx", "avx2", "fma", "bmi2"}
    assert numerics.cpu_flags("model name : x\n") == set()


def test_pins_are_set_on_x86_64_with_avx2_and_fma():
    env: dict[str, str] = {}
    set_now = numerics.pin(env, machine="x86_64", cpuinfo=X86_V3_CPUINFO)
    assert env == numerics.PINS and set_now == numerics.PINS
    assert env["NPY_DISABLE_CPU_FEATURES"].split()[0] == "X86_V4"
    assert env["ATEN_CPU_CAPABILITY"] == "avx2" and env["MKL_CBWR"] == "AVX2"


def test_a_value_the_user_set_is_kept():
    env = {"MKL_CBWR": "COMPATIBLE", "OPENBLAS_CORETYPE": "Zen"}
    set_now = numerics.pin(env, machine="x86_64", cpuinfo=X86_V3_CPUINFO)
    assert env["MKL_CBWR"] == "COMPATIBLE" and env["OPENBLAS_CORETYPE"] == "Zen"
    assert "MKL_CBWR" not in set_now and set_now["ATEN_CPU_CAPABILITY"] == "avx2"


@pytest.mark.parametrize("machine, cpuinfo", [
    ("aarch64", X86_V3_CPUINFO),                              # another architecture: the names mean nothing there
    ("x86_64", X86_V3_CPUINFO.replace(" fma", "")),          # no FMA: OpenBLAS's Haswell kernels would fault
    ("x86_64", X86_V3_CPUINFO.replace(" avx2", "")),         # no AVX2
    ("x86_64", ""),                                           # no /proc/cpuinfo (not Linux): not known
])
def test_nothing_is_set_where_the_cpu_is_not_known_to_have_the_level(machine, cpuinfo):
    env: dict[str, str] = {}
    assert numerics.pin(env, machine=machine, cpuinfo=cpuinfo) == {} and env == {}


_PROBE = """
import hashlib, json, os, sys
{first}
import numpy as np, torch
from numpy._core._multiarray_umath import __cpu_features__ as feats
torch.set_num_threads(1); torch.manual_seed(0)
m = torch.nn.Sequential(torch.nn.Linear(9, 64), torch.nn.Tanh(), torch.nn.Linear(64, 3))
opt = torch.optim.Adam(m.parameters(), 1e-3)
x, y = torch.randn(2048, 9), torch.randn(2048, 3)
for _ in range(20):
    i = torch.randint(0, 2048, (512,))
    loss = ((m(x[i]) - y[i]) ** 2).mean(); opt.zero_grad(); loss.backward(); opt.step()
digest = hashlib.md5(b"".join(p.detach().numpy().tobytes() for p in m.parameters())).hexdigest()
print(json.dumps({{"digest": digest, "x86_v4": bool(feats.get("X86_V4")), "capability": torch.backends.cpu.get_cpu_capability(),
                   "env": {{k: os.environ.get(k) for k in {keys!r}}}}}))
"""


def _probe(first: str, env_extra: dict[str, str] | None = None) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in numerics.PINS}
    env.update(env_extra or {})
    env["PYTHONPATH"] = str(ROOT)
    code = _PROBE.format(first=first, keys=tuple(numerics.PINS))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True, timeout=300)
    import json
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not numerics.pinnable(), reason="this CPU is not known to be x86-64-v3: nothing is pinned here")
def test_importing_pipeline_first_puts_the_pins_in_effect_in_a_fresh_process():
    """A fresh interpreter that imports ``pipeline`` before numpy and torch computes the same bits as one started
    with the pins exported by hand, and numpy's AVX-512 targets are off and torch runs its AVX2 kernels in it. A
    user's own value still wins: ATEN_CPU_CAPABILITY=default (torch's scalar kernels) is kept and gives other bits,
    which shows the variable is read at all (a pin that came too late would leave the first digest at the
    library's own choice)."""
    by_import = _probe("import pipeline")
    by_hand = _probe("", dict(numerics.PINS))
    assert by_import["env"] == numerics.PINS
    assert by_import["digest"] == by_hand["digest"]
    assert by_import["x86_v4"] is False and by_import["capability"] == "AVX2"
    user = _probe("import pipeline", {"ATEN_CPU_CAPABILITY": "default"})
    assert user["env"]["ATEN_CPU_CAPABILITY"] == "default" and user["capability"] == "DEFAULT"
    assert user["digest"] != by_import["digest"]


def test_run_tags_record_the_pins_the_cpu_and_the_library_versions(tmp_path):
    tags = tracking.run_tags("train", tmp_path)
    for key in numerics.PINS:
        assert tags[f"numerics.{key}"] == os.environ.get(key, "unset")
    import numpy
    assert tags["numerics.version.numpy"] == numpy.__version__
    assert tags["numerics.profile"] == (numerics.PROFILE if numerics.pinnable() else
                                        f"unpinned ({__import__('platform').machine()})")
    assert tags["numerics.cpu"]
