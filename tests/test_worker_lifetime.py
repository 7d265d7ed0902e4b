"""No worker process of a stage outlives its parent: SIGKILL the parent, every pool worker is gone in <= 5 s.

The stage's own pool code runs (``simulate_all``'s ProcessPoolExecutor, evaluate ``run_all``'s multiprocessing
Pool); only the unit of work is replaced by one that records its pid and sleeps, so the test is fast. The label
search runs in threads, not processes (tests/test_labels.py checks it forks none).
"""
import ast
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Every child script starts with this: the stage's unit of work becomes ``sleeper``, which records its pid.
_PREAMBLE = """
import os, sys, time
from pathlib import Path
sys.path.insert(0, {root!r})
out = Path({out!r})
def sleeper(*args):
    (out / f"w{{os.getpid()}}").write_text("x")
    time.sleep(120)
"""

SIM_CHILD = _PREAMBLE + """
import pipeline.sim.run as run
from pipeline.sim.campaigns import parse_sim_config
from tests.test_sim_core import tiny_params, SMALL_PACK
run._flight_unit = sleeper
run._chamber_unit = sleeper
run.simulate_all(parse_sim_config(tiny_params()), out / "root", plant=SMALL_PACK, workers=2, progress=False)
"""

EVAL_CHILD = _PREAMBLE + """
import pipeline.evaluation.runner as E
from pipeline.config import load_params
from pipeline.evaluation.schedule import stage_config
from pipeline.physics.params import PlantParams
E._unit = sleeper
E._warm_up = lambda *a: None
cfg = stage_config(load_params(), False, None)
E.run_all(cfg, PlantParams(), PlantParams(), None, 1, {{}}, tables=("table1", "sweep"), workers=2, batched=True)
"""

def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (exited, not yet reaped by init) is not running
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        return state not in ("Z", "X")
    except (FileNotFoundError, IndexError):
        return False


def _workers_die_with_parent(script: str, tmp_path: Path) -> None:
    out = tmp_path / "pids"
    out.mkdir()
    child = subprocess.Popen([sys.executable, "-c", textwrap.dedent(script.format(root=str(ROOT), out=str(out)))],
                             cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        deadline = time.monotonic() + 60
        while len(list(out.glob("w*"))) < 2:
            assert child.poll() is None, f"parent exited early with {child.returncode}"
            assert time.monotonic() < deadline, "workers did not start within 60 s"
            time.sleep(0.05)
        pids = sorted(int(p.name[1:]) for p in out.glob("w*"))
        assert child.pid not in pids and all(_alive(p) for p in pids)
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
        t_kill = time.monotonic()
        while any(_alive(p) for p in pids) and time.monotonic() - t_kill < 5.0:
            time.sleep(0.05)
        survivors = [p for p in pids if _alive(p)]
        assert not survivors, f"workers {survivors} outlived their SIGKILLed parent by > 5 s"
    finally:
        if child.poll() is None:
            child.kill()
        for p in out.glob("w*"):   # never leave a stray sleeper behind, even if the test failed
            try:
                os.kill(int(p.name[1:]), signal.SIGKILL)
            except ProcessLookupError:
                pass


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and fork: Linux")
def test_simulate_pool_workers_die_with_parent(tmp_path):
    _workers_die_with_parent(SIM_CHILD, tmp_path)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc and fork: Linux")
def test_evaluate_pool_workers_die_with_parent(tmp_path):
    _workers_die_with_parent(EVAL_CHILD, tmp_path)


def test_watch_thread_alone_ends_an_orphan(tmp_path):
    """The portable fallback (no prctl): the watcher thread exits the worker once its parent is gone."""
    script = f"""
import os, sys, time
sys.path.insert(0, {str(ROOT)!r})
from pipeline import procutil
procutil._prctl_pdeathsig = lambda sig: False       # only the watcher
parent = os.getpid()
pid = os.fork()
if pid == 0:
    procutil.die_with_parent(parent, period_s=0.1)
    time.sleep(60)
    os._exit(0)
open({str(tmp_path / 'pid')!r}, 'w').write(str(pid))
time.sleep(60)
"""
    child = subprocess.Popen([sys.executable, "-c", script])
    try:
        pid_file = tmp_path / "pid"
        deadline = time.monotonic() + 30
        while not pid_file.exists() or not pid_file.read_text():
            assert time.monotonic() < deadline
            time.sleep(0.05)
        worker = int(pid_file.read_text())
        assert _alive(worker)
        child.kill()
        child.wait(timeout=10)
        t = time.monotonic()
        while _alive(worker) and time.monotonic() - t < 5.0:
            time.sleep(0.05)
        assert not _alive(worker)
    finally:
        if child.poll() is None:
            child.kill()


def test_initializer_exits_when_parent_already_gone():
    r = subprocess.run([sys.executable, "-c", f"import sys; sys.path.insert(0, {str(ROOT)!r});"
                        "from pipeline import procutil; procutil.die_with_parent(1); print('survived')"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 1 and "survived" not in r.stdout


# Every pool a stage starts must pass the parent-death initializer (files still to be wired, if any, listed here).
PENDING: set[str] = set()


def test_every_process_pool_in_pipeline_uses_die_with_parent():
    offenders = []
    for path in sorted((ROOT / "pipeline").rglob("*.py")):
        rel = str(path.relative_to(ROOT))
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Call):
                name = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
                if name in ("Pool", "ProcessPoolExecutor", "Process"):
                    init = next((k.value for k in node.keywords if k.arg in ("initializer", "target")), None)
                    src = ast.unparse(init) if init is not None else ""
                    if "die_with_parent" not in src and rel not in PENDING:
                        offenders.append(f"{rel}:{node.lineno} {ast.unparse(node)[:80]}")
    assert not offenders, offenders
