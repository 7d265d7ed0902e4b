"""How long a user waits for ``dvc repro``: a full run from a clean clone, then after adding one flight campaign.

Both timings run in a temporary copy of the repository (the files git knows plus the workspace's current
edits; no ``data/``, no DVC cache, no run-cache, no MLflow store), exactly what a user gets from
``git clone`` + ``make install`` + ``make repro``:

- ``repro_full_s``: wall time of ``dvc repro`` of the default (simulation -> evaluation);
- ``repro_incremental_s``: wall time of the next ``dvc repro`` after ``haarn campaign add`` of one flight
  campaign (a copy of one simulated flight, so it is the size of a real campaign; the real PX4 log
  when the simulator wrote no flight) — the default path: the added campaign is **held out** (params.yaml
  ``dataset.train_campaigns`` does not name it), so its own chain, the dataset and the ``holdout`` scores rerun,
  not the training;
- ``repro_train_on_new_s`` (and ``_ratio``, ``_cpu_s``, ``_stages``): the next ``dvc repro`` after ``haarn
  campaign train bench_flight``, i.e. what deciding to train on it costs (dataset, train, quantize, evaluate, ...);
- ``repro_incremental_ratio`` = incremental / full, measured in the same run;
- ``repro_stage_s.{full,incremental,train_on_new}.<stage>``: wall seconds of each stage of each run (and
  ``repro_incremental_ran`` / ``repro_train_on_new_ran``: the stages that ran), from the moment
  ``dvc repro`` prints ``Running stage '<stage>'`` to the next such line (or the end of the run): the stage's
  command plus DVC's hashing and caching of its outputs, what the user waits for. ``_dvc_s`` is the rest (DVC's
  start-up, the pipeline's status check, the stages it skips). Timestamps are taken as the lines arrive
  (``dvc repro`` runs with ``PYTHONUNBUFFERED=1``);
- ``repro_full_cpu_s`` / ``repro_incremental_cpu_s``: CPU seconds (user + system) of each ``dvc repro`` and
  every process under it (``RUSAGE_CHILDREN``: reaped descendants count), and ``repro_incremental_cpu_ratio``:
  less sensitive to other jobs on the machine than the wall times;
- ``repro_load_average``: the 1-min load average before the full run, after it, after the incremental one and
  after the train-on-it one
  (on a shared machine the wall times include the other jobs' share of the cores).

The helpers here (copy, run, stages that ran) are shared with ``tests/test_guide_e2e.py``, which follows
the guide with a small simulation scale.
"""
from __future__ import annotations

import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml
from pipeline.config import real_data_dir

ROOT = Path(__file__).resolve().parents[1]
REAL_ULOG = real_data_dir() / "px4-ulog" / "pyulog_sample_log_small_REAL_cubeorange_vtol.ulg"
#: Committed files under an excluded folder that a stage reads as an input (not an output): the figures of make
#: targets that are not stages (`make mcu` needs the ARM toolchain; `make bench` takes minutes), read by quantize
#: (mcu.json) and results_doc (both).
KEEP_INPUTS = {"reports/metrics/mcu.json", "reports/benchmarks.json"}
#: Never copied: the environment, data and stores a clean clone does not have.
EXCLUDE_TOP = {".venv", "data", "mlflow.db", "mlflow.db-journal", "mlruns", ".git", "models", "reports",
               ".pytest_cache", ".numba_cache", "tmp", "dvc.lock"}
_RUNNING = re.compile(r"Running stage '([^']+)'")


def repo_files(root: Path = ROOT) -> list[str]:
    """Files git tracks plus untracked, not-ignored ones (the workspace's current state), as relative paths."""
    out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], cwd=root,
                         capture_output=True, check=True)
    files = sorted({f for f in out.stdout.decode().split("\0") if f})
    return [f for f in files if (f.split("/", 1)[0] not in EXCLUDE_TOP or f in KEEP_INPUTS) and (root / f).is_file()
            and "__pycache__" not in f]


def copy_repo(dest: Path, root: Path = ROOT, keep_lock: bool = False) -> Path:
    """Copy the repository into ``dest`` (a new git repository) the way a clean clone would look.

    ``dvc.lock`` is left out unless ``keep_lock``: a full repro from scratch must not depend on locks made
    with other parameters.
    """
    dest.mkdir(parents=True, exist_ok=True)
    for rel in repo_files(root):
        if rel == "dvc.lock" and not keep_lock:
            continue
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(root / rel, target)
    subprocess.run(["git", "init", "-q"], cwd=dest, check=True)
    return dest


def set_params(params_path: Path, overrides: dict[str, Any], strict: bool = False) -> dict[str, Any]:
    """Set dotted keys (``simulation.scale``) in a copy's params.yaml; keys absent from the file are ignored,
    or with ``strict`` rejected (``ValueError`` naming them, nothing written), like a stage's unknown-key check.

    Returns the overrides that applied. Only for temporary copies: the file is rewritten by ``yaml``.
    """
    data = yaml.safe_load(params_path.read_text()) or {}
    applied = {}
    for dotted, value in overrides.items():
        node = data
        *parents, leaf = dotted.split(".")
        for key in parents:
            if not isinstance(node, dict) or key not in node or not isinstance(node[key], dict):
                node = None
                break
            node = node[key]
        if isinstance(node, dict) and leaf in node:
            node[leaf] = value
            applied[dotted] = value
    unknown = sorted(set(overrides) - set(applied))
    if strict and unknown:
        raise ValueError(f"{params_path}: unknown key(s) {unknown}; an override must name a key the file has")
    params_path.write_text(yaml.safe_dump(data, sort_keys=False))
    return applied


def env_for(copy: Path, mlflow_uri: str | None = None) -> dict[str, str]:
    """Environment of a command run in ``copy``: the venv's tools first, the copy's own package, own store."""
    env = dict(os.environ)
    bin_dir = str(Path(sys.executable).parent)
    env["PATH"] = bin_dir + os.pathsep + env.get("PATH", "")
    env["PYTHONPATH"] = str(copy)
    env["HAARN_ROOT"] = str(copy)
    env["HAARN_MLFLOW_URI"] = mlflow_uri or f"sqlite:///{copy / 'mlflow.db'}"
    env.update({"DVC_NO_ANALYTICS": "1", "MLFLOW_DISABLE_TELEMETRY": "true", "PYTHONHASHSEED": "0",
                "MPLBACKEND": "Agg"})
    return env


def run_cmd(cmd: list[str], copy: Path, env: dict[str, str], timeout: float = 1800) -> tuple[subprocess.CompletedProcess, float]:
    """Run ``cmd`` in ``copy``; return the completed process and its wall time [s]."""
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=copy, env=env, capture_output=True, text=True, timeout=timeout)
    return proc, time.perf_counter() - t0


def run_timed(cmd: list[str], copy: Path, env: dict[str, str], timeout: float = 3600
              ) -> tuple[subprocess.CompletedProcess, float, dict[str, float]]:
    """:func:`run_cmd` for ``dvc repro``, with the wall seconds of each stage it ran (``repro_stage_s``).

    The output is read line by line as it arrives and each ``Running stage '<name>'`` line is timestamped; a
    stage lasts until the next one starts (or the command ends). ``_dvc_s`` is the time before the first stage
    (DVC start-up, status of the whole pipeline). Returns the process (stdout and stderr merged), the total wall
    time and the per-stage seconds in the order the stages ran."""
    env = {**env, "PYTHONUNBUFFERED": "1"}
    c0 = _children_cpu_s()
    t0 = time.perf_counter()
    marks: list[tuple[str, float]] = []
    lines: list[str] = []
    with subprocess.Popen(cmd, cwd=copy, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          bufsize=1) as proc:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            for name in _RUNNING.findall(line):
                marks.append((name, time.perf_counter() - t0))
            if time.perf_counter() - t0 > timeout:
                proc.kill()
                raise subprocess.TimeoutExpired(cmd, timeout)
        code = proc.wait()
    total = time.perf_counter() - t0
    stages = stage_seconds(marks, total)
    stages["_cpu_s"] = round(_children_cpu_s() - c0, 2)
    return (subprocess.CompletedProcess(cmd, code, "".join(lines), ""), total, stages)


def _children_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def stage_seconds(marks: list[tuple[str, float]], total_s: float) -> dict[str, float]:
    """``{stage: seconds}`` from ``[(stage, start s)]`` in order and the run's total; ``_dvc_s``: before the first."""
    out = {"_dvc_s": round(marks[0][1] if marks else total_s, 2)}
    for i, (name, start) in enumerate(marks):
        end = marks[i + 1][1] if i + 1 < len(marks) else total_s
        out[name] = round(end - start, 2)
    return out


def dvc_cmd(*args: str) -> list[str]:
    exe = Path(sys.executable).with_name("dvc")
    return ([str(exe)] if exe.exists() else [sys.executable, "-m", "dvc"]) + list(args)


def haarn_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "pipeline", *args]


def stages_run(output: str) -> list[str]:
    """Names of the stages ``dvc repro`` ran, from its ``Running stage '<name>':`` lines, in order."""
    return _RUNNING.findall(output)


def fail_message(what: str, proc: subprocess.CompletedProcess) -> str:
    tail = "\n".join((proc.stdout + "\n" + proc.stderr).strip().splitlines()[-40:])
    return f"{what} failed with exit code {proc.returncode}:\n{tail}"


def sim_flight(copy: Path) -> Path | None:
    """A simulated flight campaign folder in ``copy`` (its manifest says ``kind: flight``), if any."""
    for manifest in sorted((copy / "data" / "raw" / "sim").glob("*/campaign.yaml")):
        data = yaml.safe_load(manifest.read_text()) or {}
        if data.get("kind") == "flight":
            return manifest.parent
    return None


def _add_flight(copy: Path, tmp: Path, env: dict[str, str]) -> None:
    """``haarn campaign add`` of one flight campaign named ``bench_flight`` (a copy of a simulated flight)."""
    flight = sim_flight(copy)
    if flight is not None:
        source = tmp / "new_flight"
        shutil.copytree(flight, source)
        add = haarn_cmd("campaign", "add", str(source), "--kind", "flight", "--name", "bench_flight")
    else:
        source = tmp / REAL_ULOG.name
        shutil.copy2(REAL_ULOG, source)
        add = haarn_cmd("campaign", "add", str(source), "--kind", "flight", "--name", "bench_flight",
                        "--mass-kg", "20")
    proc, _ = run_cmd(add, copy, env)
    if proc.returncode != 0:
        raise RuntimeError(fail_message("`haarn campaign add`", proc))


def _repro(copy: Path, env: dict[str, str], what: str) -> tuple[float, dict, list[str]]:
    proc, wall_s, stages = run_timed(dvc_cmd("repro"), copy, env)
    if proc.returncode != 0:
        raise RuntimeError(fail_message(f"{what} `dvc repro`", proc))
    return wall_s, stages, stages_run(proc.stdout + proc.stderr)


def run_bench() -> dict:
    with tempfile.TemporaryDirectory(prefix="haarn-bench-repro-") as tmp:
        copy = copy_repo(Path(tmp) / "repo")
        env = env_for(copy)
        load = [os.getloadavg()[0]]
        full_s, full_stages, _ = _repro(copy, env, "full")
        load.append(os.getloadavg()[0])
        _add_flight(copy, Path(tmp), env)        # held out by default: dataset.train_campaigns does not name it
        inc_s, inc_stages, inc_ran = _repro(copy, env, "incremental")
        load.append(os.getloadavg()[0])
        proc, _ = run_cmd(haarn_cmd("campaign", "train", "bench_flight"), copy, env)
        if proc.returncode != 0:
            raise RuntimeError(fail_message("`haarn campaign train`", proc))
        tr_s, tr_stages, tr_ran = _repro(copy, env, "train-on-it")
        load.append(os.getloadavg()[0])
        out = {"repro_full_s": round(full_s, 2), "repro_incremental_s": round(inc_s, 2),
               "repro_incremental_ratio": round(inc_s / full_s, 4), "repro_incremental_stages": len(inc_ran),
               "repro_full_cpu_s": full_stages.pop("_cpu_s"), "repro_incremental_cpu_s": inc_stages.pop("_cpu_s"),
               "repro_train_on_new_s": round(tr_s, 2), "repro_train_on_new_ratio": round(tr_s / full_s, 4),
               "repro_train_on_new_cpu_s": tr_stages.pop("_cpu_s"), "repro_train_on_new_stages": len(tr_ran),
               "repro_stage_s": {"full": full_stages, "incremental": inc_stages, "train_on_new": tr_stages},
               "repro_incremental_ran": sorted(inc_ran), "repro_train_on_new_ran": sorted(tr_ran),
               "repro_load_average": [round(x, 2) for x in load]}
        out["repro_incremental_cpu_ratio"] = round(out["repro_incremental_cpu_s"] / out["repro_full_cpu_s"], 4)
        return out


def run() -> dict:
    """One measurement each (a full repro takes minutes; a median of repeats would take too long)."""
    return run_bench()


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
