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
    # each library's pin by name and value (docs/development.md lists them; a dropped one changes bits elsewhere)
    assert env == {"NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR", "OPENBLAS_CORETYPE": "Haswell",
                   "ATEN_CPU_CAPABILITY": "avx2", "MKL_CBWR": "AVX2", "ONEDNN_MAX_CPU_ISA": "AVX2"}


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


#: every variable by which these libraries choose kernels (this workplace's shells export OPENBLAS_CORETYPE and
#: OPENBLAS_L2_SIZE themselves): a fresh probe starts without any, whatever PINS holds, so a pin dropped from PINS
#: leaves the library its own choice instead of an inherited one
LIBRARY_ENV_PREFIXES = ("NPY_", "OPENBLAS_", "MKL_", "ATEN_", "ONEDNN_", "DNNL_")


def _clean_env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith(LIBRARY_ENV_PREFIXES)}
    env["PYTHONPATH"] = str(ROOT)
    return env


def _probe(first: str, env_extra: dict[str, str] | None = None) -> dict:
    env = _clean_env()
    env.update(env_extra or {})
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


_EFFECTS = """
import json
import pipeline
import numpy, scipy.linalg, threadpoolctl, torch
from numpy._core._multiarray_umath import __cpu_features__ as feats
blas = sorted({i.get("architecture") for i in threadpoolctl.threadpool_info() if i["internal_api"] == "openblas"})
x, conv = torch.randn(2, 16, 32, 32), torch.nn.Conv2d(16, 16, 3)
with torch.backends.mkldnn.verbose(torch.backends.mkldnn.VERBOSE_ON):
    conv(x)
print(json.dumps({"openblas": blas, "x86_v3": bool(feats.get("X86_V3")), "x86_v4": bool(feats.get("X86_V4")),
                  "capability": torch.backends.cpu.get_cpu_capability()}))
"""


@pytest.mark.skipif(not numerics.pinnable(), reason="this CPU is not known to be x86-64-v3: nothing is pinned here")
def test_each_library_runs_the_pinned_kernels_in_a_fresh_process():
    """What each pin does, read from the libraries themselves after ``import pipeline``: numpy's and scipy's OpenBLAS
    on their Haswell kernels, oneDNN's ISA AVX2 (its verbose line), torch's AVX2 kernels, numpy without X86_V4."""
    env = _clean_env()
    out = subprocess.run([sys.executable, "-c", _EFFECTS], capture_output=True, text=True, env=env, check=True,
                         timeout=300).stdout.strip().splitlines()
    import json
    got = json.loads(out[-1])
    isa = [line.split("isa:", 1)[1] for line in out if line.startswith("onednn_verbose") and "isa:" in line]
    assert got["openblas"] == ["Haswell"]           # both numpy's and scipy's bundled OpenBLAS
    assert isa and isa[0].strip() == "Intel AVX2"
    assert got["capability"] == "AVX2" and got["x86_v4"] is False


def test_the_tags_show_the_environment_not_the_pin_table(monkeypatch):
    """A user's own value is what the run was computed with, so that is what the tag must say."""
    monkeypatch.setenv("MKL_CBWR", "COMPATIBLE")
    monkeypatch.delenv("OPENBLAS_CORETYPE", raising=False)
    tags = numerics.describe()
    assert tags["numerics.MKL_CBWR"] == "COMPATIBLE" and tags["numerics.OPENBLAS_CORETYPE"] == "unset"


def test_the_tags_name_the_cpu_and_a_missing_part_of_x86_64_v3():
    info = ("processor\t: 0\nvendor_id\t: GenuineIntel\ncpu family\t: 6\nmodel\t\t: 85\nmodel name\t: Xeon X\n"
            "stepping\t: 7\nflags\t\t: fpu avx avx2 bmi1 bmi2 f16c fma abm movbe xsave avx512f\n\nprocessor\t: 1\n"
            "vendor_id\t: Other\n")
    tags = numerics.describe(machine="x86_64", cpuinfo=info)
    assert tags["numerics.profile"] == numerics.PROFILE
    assert tags["numerics.cpu"] == "Xeon X" and tags["numerics.avx512"] == "yes"
    assert tags["numerics.cpu_id"] == "GenuineIntel family 6 model 85 stepping 7"
    hidden = numerics.describe(machine="x86_64", cpuinfo=info.replace(" f16c", "").replace(" movbe", ""))
    assert hidden["numerics.profile"].endswith("lacks f16c movbe of x86-64-v3: numpy stays below X86_V3")
    assert hidden["numerics.avx512"] == "yes"
    for flag in ("avx", "bmi1", "bmi2", "f16c", "abm", "movbe", "xsave"):      # each part of x86-64-v3 is named
        one = numerics.describe(machine="x86_64", cpuinfo=info.replace(f" {flag} ", " "))
        assert one["numerics.profile"].endswith(f"lacks {flag} of x86-64-v3: numpy stays below X86_V3"), flag
    no_avx512 = numerics.describe(machine="x86_64", cpuinfo=info.replace(" avx512f", ""))
    assert no_avx512["numerics.avx512"] == "no"
    assert numerics.describe(machine="aarch64", cpuinfo=info)["numerics.profile"] == "unpinned (aarch64)"


def test_run_tags_record_the_pins_the_cpu_and_the_library_versions(tmp_path):
    import numpy      # numpy_level is reported once numpy is loaded, as in every stage
    tags = tracking.run_tags("train", tmp_path)
    for key in numerics.PINS:
        assert tags[f"numerics.{key}"] == os.environ.get(key, "unset")
    assert tags["numerics.version.numpy"] == numpy.__version__
    assert tags["numerics.profile"] == (numerics.PROFILE if numerics.pinnable() else
                                        f"unpinned ({__import__('platform').machine()})")
    assert tags["numerics.cpu"] and tags["numerics.cpu_id"]
    if numerics.pinnable() and all(f in numerics.cpu_flags(numerics._read_cpuinfo()) for f in numerics.X86_64_V3_FLAGS):
        assert tags["numerics.numpy_level"] == "X86_V3"       # pinned below X86_V4 on a full x86-64-v3 CPU
    else:
        assert tags["numerics.numpy_level"]
    import platform
    assert tags["numerics.python"] == platform.python_version()
    assert tags["numerics.libc"] == " ".join(platform.libc_ver()).strip()
