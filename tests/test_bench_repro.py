"""bench/bench_repro.py's per-stage timing (issue 15): each stage lasts from its ``Running stage`` line to the
next one, the time before the first is DVC's, and the CPU of the command's descendants is counted."""
import os
import sys
from pathlib import Path

from bench.bench_repro import run_timed, stage_seconds


def test_stage_seconds_from_marks():
    assert stage_seconds([("a", 1.0), ("b", 3.5)], 4.0) == {"_dvc_s": 1.0, "a": 2.5, "b": 0.5}
    assert stage_seconds([], 2.0) == {"_dvc_s": 2.0}


def test_run_timed_times_stages_as_their_lines_arrive(tmp_path):
    script = ("import time\nprint(\"Running stage 'first':\", flush=True)\ntime.sleep(0.6)\n"
              "print(\"Running stage 'second':\", flush=True)\nsum(range(20_000_000))\n")
    proc, total, stages = run_timed([sys.executable, "-c", script], Path(tmp_path), dict(os.environ))
    assert proc.returncode == 0 and "Running stage 'second'" in proc.stdout
    assert list(stages) == ["_dvc_s", "first", "second", "_cpu_s"]
    assert 0.55 <= stages["first"] < total and stages["second"] > 0
    assert abs(stages["_dvc_s"] + stages["first"] + stages["second"] - total) < 0.05
    assert stages["_cpu_s"] > 0.1           # the child's CPU (the sum loop: 0.21 CPU s measured on this machine), not this process's
