"""How the per-campaign stages grow with the data: ingest, prepare, fuse and label at 1x, 4x, 16x and 64x the
default flight hours of one flight campaign (0.133 / 0.533 / 2.11 / 8.43 h), each stage as its own process (its DVC
command).

For each scale a scratch root gets the repository's ``params.yaml`` with one simulated flight campaign
(``CAMPAIGN``, ``simulation.scale`` = 1, 4, 16, 64: the number of flights times the scale, as
``python -m pipeline.stages.simulate --scale``), the calibrated plant of ``models/`` and an empty ``dvc.yaml``;
the repository's calibrated vehicles (``models/vehicles/``) and rotor tables (``data/label_tables/``: the
``calibrate@`` and ``label_table@`` stages, not per campaign) and ``align.label_if_failed`` for the campaign (the
bench measures cost; a longer simulated campaign whose alignment verdict is `failed` would skip the labels);
the simulator writes the raw data (not timed), then ``python -m pipeline.stages.<stage> --campaign <id>`` runs
stage by stage with ``HAARN_ROOT`` at the scratch root, each stage ``REPEATS`` times (the minimum time and
the maximum RSS are kept: on a shared machine the minimum is the least disturbed run; other jobs only ever add
CPU time through contention, never remove it). Per stage and scale:
wall seconds, CPU seconds
(user + system of the stage and of the worker processes it waited for, from ``os.wait4``: less sensitive
to the other jobs on a shared machine than the wall time) and the peak RSS of the stage's process (VmHWM
of /proc/self/status at its exit; the label stage's two fork workers share the parent's pages and add a
bounded chunk each, so the stage's main process is the one that grows with the campaign).

The data measure is the campaign's flight hours (20 Hz ticks / 72,000).

``exponent`` is k of warm CPU seconds = a + c hours^k, fitted through the three LARGEST scales (4x, 16x, 64x,
``FIT_SCALES``; since 2026-12-24, fifth session, docs/scaling.md "Resolving the growth at 64x"). Warm: each run of a
stage (its own process, as above) calls the stage's ``main`` once more in the same process on the same inputs
(``WARM``, the same work: the outputs are rewritten), and the CPU seconds of that second call are the cost measured
(the minimum over the runs at each scale). The first call also pays the process's one-time start-up: interpreter,
imports, lazy imports, numba cache loads (~1.2 CPU s for the fuse stage's EKF), matplotlib (~1.4 s), which is 1-2
CPU s of a 2-3 s run at 1x (``exponent_cold``, the method before, swung by +-0.4 for the same code). The warm call
keeps every per-call cost that does not depend on the data (a, ``per_call_cpu_s``: e.g. the fuse stage's two report
figures), and a cancels in the fit: k is the exponent of the cost INCREMENTS, set by their ratio,
(C64 - C16)/(C16 - C4) = (h64^k - h16^k)/(h16^k - h4^k) (~4^k: the hours' increments are in ratio 3.95-4.0). Why the largest
scales: at a steady load the run-to-run scatter of a warm call is an absolute ~0.01-0.2 CPU s whatever the scale, so
against the 1x -> 4x increment (0.3-1.7 CPU s) it moved the fit through 1x/4x/16x by +-0.1 to +-0.4; the 4x -> 16x
and 16x -> 64x increments are 4x and 16x that size. A load that changes during the run scales the CPU seconds of
the same work instead (up to 2x measured): no choice of scales removes that, and the range below shows it. The fit through 1x/4x/16x (the rule before) is kept for the record
(``exponent_1_4_16``, ``exponent_range_1_4_16``). What the warm call does not pay again is first-touch page faults
for heap the first call left mapped (a cost that grows with memory: the cold figures are kept beside it).

The rule, the same for every stage: ``exponent_range`` is the lowest and highest k over every choice of one warm
sample per fitted scale (``REPEATS``^3 = 27 choices): the scatter of k itself. A stage whose range is wider than
``RESOLUTION`` (0.1: k cannot be told within +-0.05, the Done-when's 1.05 from 1.0), or whose fit has an
increment <= 0 for some choice, has ``exponent`` None, ``exponent_resolved`` false and ``exponent_note`` saying
which (no number is made up); ``exponent_warm`` is then the point estimate, for the record. A negative fixed part a
(the rule before 2026-12-24, fifth session, also left k unresolved then) no longer does: k is the increments'
exponent, which a does not enter; ``exponent_note`` says so when it happens (``per_call_cpu_s`` < 0).
``startup_measured_cpu_s``: per scale, the first call's CPU minus the warm call's (the measured start-up).
``exponent_cold`` and ``exponent_wall``: the three-point fit of the first call's CPU and wall seconds through
1x/4x/16x (the method before 2026-12-24), whose fitted constant is ``startup_cpu_s``. ``rss_mb_per_flight_hour`` is the slope of the linear fit of the peak RSS
(of the first call: VmHWM read before the warm call), and ``flight_hours_in_24gb`` the campaign length whose
extrapolated peak RSS reaches 24 GB.

``import_cpu_s`` is measured, not fitted: the CPU seconds of the stage's process when its module is imported and
``main`` not yet called (interpreter start, pandas, pandera, scipy, numba caches) — a floor under the fitted
``startup_cpu_s`` (which also holds the fixed work inside ``main``: schema objects, the label stage's table).
Why three repeats: the minimum over three runs is the least disturbed one (contention only adds CPU time), and
three warm samples per scale give the 27 choices of ``exponent_range``. The repeats go round robin over the scales
(1x, 4x, 16x, 64x, then again): a machine whose load changes during the bench (the CPU seconds of the same work rise
with the load on the shared cores) no longer shows it as growth with the data, as it did when every run of 1x came
before every run of 16x.

Cost of the 64x scale (8.43 flight hours, 192 flights): see docs/scaling.md (simulate once per ``--keep`` folder;
the 64x runs are most of the bench's minutes).

One stage and two code versions (how docs/scaling.md "Prepare in chunks" was measured):
``python -m bench.bench_scaling --stages prepare --keep /tmp/roots --code /tmp/old_checkout`` prints the JSON
(``python -m bench scaling`` records every stage in ``reports/``); ``--keep`` simulates each scale once and reuses
it, the stages before the measured one run once unmeasured, ``--code`` runs the stages from another checkout.

**The headline exponent counts instructions** (since 2026-12-25, eleventh session; docs/scaling.md "Counting
instructions"). On this VM the CPU seconds of the same work drift by up to 2x within one bench run (no hardware
counters: ``perf stat`` is not supported), so the CPU-time rule above left every stage unresolved in four committed
runs. After the CPU-time runs, each stage runs once more per scale of ``IR_SCALES`` (1x, 4x, 16x: the issue's
scales; ``--ir-scales 1,4,16,64`` adds 64x) under ``valgrind --tool=cachegrind --cache-sim=no`` and the
instructions executed (Ir) of all its processes are summed: a count that does not depend on the load or on the
machine's speed (SQLite's performance figures are such counts). ``exponent`` is k of I = a + c hours^k through
those three scales (:func:`ir_result`); its range is k's over every sign choice of +-rel on the three counts, rel
the spread of ``IR_REPEATS`` runs at 1x; ``exponent_resolved`` is that range within :data:`RESOLUTION` (the same
rule as the CPU fit). What a count does not see: the memory hierarchy (a cache miss is one instruction) and
waiting. The CPU-time rule's headline keys move to ``cpu_exponent``, ``cpu_exponent_resolved``,
``cpu_exponent_range``, ``cpu_exponent_note``, ``cpu_exponent_fit_scales``; without valgrind they stay the
headline and ``exponent_source`` says so. Ir keys: ``scaling.<stage>.{exponent_source, instructions,
instructions_repeats_1x, instructions_repeat_rel, instructions_processes, instructions_fixed,
instructions_exponent_point, instructions_exponent_largest (with 64x)}``, ``scaling.ir_scales``.

Keys (CPU time): ``scaling.<stage>.{exponent, exponent_resolved, exponent_range, exponent_warm, exponent_note, per_call_cpu_s,
exponent_fit_scales, exponent_1_4_16, exponent_range_1_4_16, warm_cpu_seconds, warm_cpu_samples,
startup_measured_cpu_s, exponent_cold, exponent_wall, startup_cpu_s, import_cpu_s, peak_rss_mb_16x, peak_rss_mb_64x,
rss_mb_per_flight_hour, flight_hours_in_24gb, seconds, cpu_seconds, peak_rss_mb}`` (``seconds``,
``cpu_seconds``, ``peak_rss_mb``: of the first call, lists over the scales; ``--warm 0``: no warm call, ``exponent``
is then ``exponent_cold``),
``scaling.labels.search.{samples, label_seconds, table_seconds, exponent_vs_samples}`` (the label search
alone, wall seconds from the stage's metrics, log-log slope against the labeled samples: no fixed cost to
remove), ``scaling.flight_hours``, ``scaling.load_average`` (1-min load before and after), the figure
``reports/figures/bench/scaling.png``.
"""
from __future__ import annotations

import copy
import itertools
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

CAMPAIGN = "flight_4000m"
SCALES = (1, 4, 16, 64)
STAGES = ("ingest", "prepare", "fuse", "labels")
#: the stage's entry module under ``pipeline.`` (its DVC command ``python -m pipeline.stages.<stage>``)
MODULES = {"ingest": "stages.ingest", "prepare": "stages.prepare", "fuse": "stages.fuse", "labels": "stages.label"}
FIGURE = Path("reports") / "figures" / "bench" / "scaling.png"
TICKS_PER_HOUR = 20 * 3600
REPEATS = 3        # each stage runs three times at each scale (the later ones on the same inputs, the same work)
WARM = 1           # each run is followed by this many warm calls of the stage in its process (the growth's measure)
RESOLUTION = 0.1   # a k whose range over the repeats is wider than this is reported unresolved (None)
FIT_SCALES = 3     # k is fitted through the warm CPU of the largest three scales (4x, 16x, 64x: the two largest increments)
#: Instruction counts (2026-12-25, eleventh session; docs/scaling.md "Counting instructions"): each stage once per
#: scale under ``valgrind --tool=cachegrind --cache-sim=no``, the instructions executed (Ir) of its process and of every
#: process it forks or starts summed. Ir does not depend on the machine's load, so k is fitted through the issue's
#: own scales (1x, 4x, 16x); 64x only with ``--ir-scales`` (under valgrind its ingest alone takes ~15 min).
IR_SCALES = (1, 4, 16)
IR_REPEATS = 2     # runs at 1x after the unmeasured warm-up run: their difference is the count's repeatability


def _scratch_root(base: Path, params: dict, scale: int, repo: Path) -> Path:
    from pipeline.physics.params import PlantParams

    root = base / f"x{scale}"
    root.mkdir(parents=True)
    p = copy.deepcopy(params)
    sim = p["simulation"]
    sim["campaigns"] = {CAMPAIGN: sim["campaigns"][CAMPAIGN]}
    sim["scale"] = float(scale)
    p["campaigns"] = {CAMPAIGN: copy.deepcopy(params["campaigns"][CAMPAIGN])}
    # the bench measures cost: the label stage labels the campaign even where a longer simulated campaign's
    # alignment verdict is `failed` (one session's bound over the limit would otherwise skip the whole stage)
    p["campaigns"][CAMPAIGN].setdefault("align", {})["label_if_failed"] = True
    (root / "params.yaml").write_text(yaml.safe_dump(p, sort_keys=False))
    (root / "dvc.yaml").write_text("stages: {}\n")
    (root / "models").mkdir()
    plant = repo / "models" / "plant_calibrated.json"
    if plant.is_file():
        shutil.copy(plant, root / "models" / plant.name)
    else:    # the bench measures cost, not accuracy: the simulator's plant stands in
        (root / "models" / plant.name).write_text(json.dumps({"plant": PlantParams().to_dict()}))
    # the label stage reads its vehicle's calibrate@ output and label_table@ file (stages of their own in dvc.yaml,
    # not per campaign): copied, so the label stage does the work it does in `dvc repro`
    for folder, pattern in (("models/vehicles", "*.json"), ("data/label_tables", "*.npz")):
        (root / folder).mkdir(parents=True, exist_ok=True)
        for src in sorted((repo / folder).glob(pattern)):
            shutil.copy(src, root / folder / src.name)
    return root


# Runs ``python -m pipeline.<stage>`` and writes the process's own peak RSS (VmHWM of its address space) to a
# file: ``ru_maxrss`` of a child would start at the RSS of the (large) bench process it was forked from.
_WRAPPER = """
import importlib, json, os, resource, sys, time
stage, args = sys.argv[1], sys.argv[2:]
warm = int(os.environ.get("HAARN_BENCH_WARM", "0"))
code, imported, main_cpu, hwm, warm_cpu, cold_end = 0, float("nan"), float("nan"), "nan", [], float("nan")
cpu = lambda: sum(sum(resource.getrusage(w)[:2]) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN))
peak = lambda: ([line.split()[1] for line in open("/proc/self/status") if line.startswith("VmHWM:")] or ["nan"])[0]
try:
    mod = importlib.import_module("pipeline." + stage)
    imported = cpu()          # CPU s of the interpreter start and the stage's imports: no data touched yet
    code = mod.main(args)
    main_cpu, hwm, cold_end = cpu() - imported, peak(), time.time()   # one run's figures, before any warm call
    for _ in range(warm if code == 0 else 0):    # the same call again in this process: same inputs, same work
        c0 = cpu()
        if mod.main(args) != 0:
            raise RuntimeError("a warm call failed")
        warm_cpu.append(cpu() - c0)
except SystemExit as exc:
    code = exc.code
finally:
    hwm = peak() if hwm == "nan" else hwm
    open(os.environ["HAARN_BENCH_HWM_FILE"], "w").write(json.dumps(
        {"hwm_kb": hwm, "import_cpu_s": imported, "main_cpu_s": main_cpu, "warm_cpu_s": warm_cpu,
         "cold_end_time": cold_end}))
sys.exit(code)
"""


def _run_stage(stage: str, root: Path, repo: Path, code: Path | None = None, warm: int = 0) -> dict:
    """One run of ``stage`` in ``root`` (its own process), then ``warm`` more calls of the stage's ``main`` in that
    process (:data:`WARM`); ``code``: the folder whose ``pipeline`` package runs (default ``repo``). The run's
    figures (``seconds``, ``cpu_seconds``, ``peak_rss_mb``) are those of the first call alone; ``warm_cpu_s``
    lists the CPU seconds of each warm call."""
    hwm_file = root / f".hwm_{stage}"
    env = dict(os.environ, HAARN_ROOT=str(root), PYTHONPATH=str(code or repo), HAARN_BENCH_HWM_FILE=str(hwm_file),
               HAARN_BENCH_WARM=str(int(warm)))
    t0, start = time.perf_counter(), time.time()
    proc = subprocess.Popen([sys.executable, "-c", _WRAPPER, MODULES[stage], "--campaign", CAMPAIGN], cwd=root, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    err = proc.stderr.read()
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{stage} at {root.name} failed ({proc.returncode}): {err.decode()[-800:]}")
    rec = json.loads(hwm_file.read_text())
    total = usage.ru_utime + usage.ru_stime
    warm_cpu = [float(x) for x in rec["warm_cpu_s"]]
    cold_wall = float(rec["cold_end_time"]) - start if warm_cpu else wall
    return {"seconds": cold_wall, "cpu_seconds": total - sum(warm_cpu),
            "peak_rss_mb": float(rec["hwm_kb"]) / 1024.0, "import_cpu_s": float(rec["import_cpu_s"]),
            "warm_cpu_s": warm_cpu}


def valgrind() -> str | None:
    """The ``valgrind`` executable, or None (then the instruction counts are skipped and said so)."""
    return shutil.which("valgrind")


def cachegrind_ir(path: Path) -> int:
    """The instructions executed (Ir) of one process: the ``summary:`` line of its cachegrind output file."""
    text = Path(path).read_text()
    events = None
    for line in text.splitlines():
        if line.startswith("events:"):
            events = line.split()[1:]
        elif line.startswith("summary:"):
            values = line.split()[1:]
            if events is None or "Ir" not in events or len(values) != len(events):
                raise ValueError(f"{path}: summary line without an Ir event ({line!r})")
            return int(values[events.index("Ir")])
    raise ValueError(f"{path}: no summary line (the process did not finish under cachegrind)")


#: An idle OpenBLAS (or OpenMP, MKL) worker thread spins for a while after each call, executing instructions for a
#: wall-time-dependent while: with numpy's default two OpenBLAS threads the label stage's count at 1x varied by
#: 0.76 % between runs, with one thread by 0.055 % (measured 2026-12-25, docs/scaling.md "Counting instructions").
#: The work (the same products) is the same; the spinning is not work.
SINGLE_THREADED_BLAS = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def _run_stage_ir(stage: str, root: Path, repo: Path, code: Path | None, numba_cache: Path) -> dict:
    """One run of ``stage`` in ``root`` under cachegrind: its instruction count, the sum over every process of the
    run (``--trace-children``: any program it starts too). A plain fork (no exec) would be counted twice: valgrind's
    child writes its own file holding the parent's count up to the fork (a review measured it), so ``processes`` is
    kept in the result; no measured stage forks today (labels uses threads; ``processes`` is 1). Python's hash seed
    is fixed, BLAS runs single-threaded (:data:`SINGLE_THREADED_BLAS`) and numba's cache is ``numba_cache`` (filled
    by an unmeasured warm-up run, so that no run counts a compilation); progress bars are off (stderr is not a
    terminal). The label stage's two search threads stay as configured (their work is the same either way)."""
    out = root / f".cachegrind_{stage}"
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir()
    env = dict(os.environ, HAARN_ROOT=str(root), PYTHONPATH=str(code or repo), PYTHONHASHSEED="0",
               NUMBA_CACHE_DIR=str(numba_cache), **SINGLE_THREADED_BLAS)
    cmd = [valgrind() or "valgrind", "--tool=cachegrind", "--cache-sim=no", "--trace-children=yes",
           f"--cachegrind-out-file={out}/cg.%p", sys.executable, "-m", "pipeline." + MODULES[stage],
           "--campaign", CAMPAIGN]
    proc = subprocess.run(cmd, cwd=root, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    if proc.returncode != 0:
        raise RuntimeError(f"{stage} at {root.name} failed under cachegrind ({proc.returncode}): "
                           f"{proc.stderr.decode(errors='replace')[-800:]}")
    files = sorted(out.glob("cg.*"))
    total = sum(cachegrind_ir(f) for f in files)
    shutil.rmtree(out, ignore_errors=True)
    return {"instructions": total, "processes": len(files)}


def _measure_ir(stages, roots: dict, repo: Path, code: Path | None, base: Path, ir_scales=IR_SCALES,
                repeats: int = IR_REPEATS) -> dict:
    """{stage: {"instructions": [Ir per scale of ``ir_scales``], "repeats_1x": [...], "processes": [...]}}.

    First every stage once at the smallest scale, unmeasured (it fills numba's cache for the CPU valgrind presents),
    then the smallest scale ``repeats`` times and every other scale once, the scales on two workers (a count does
    not depend on the load; the stages of one scale run in pipeline order, as each reads the one before's output).
    The stage outputs every run rewrites are those of the CPU-time runs (the same inputs, the same files)."""
    from concurrent.futures import ThreadPoolExecutor

    numba_cache = base / ".numba_cache_valgrind"
    numba_cache.mkdir(parents=True, exist_ok=True)
    small = ir_scales[0]
    for stage in stages:
        _run_stage_ir(stage, roots[small], repo, code, numba_cache)

    def one_scale(scale: int, n: int) -> dict:
        res = {}
        for stage in stages:
            res[stage] = [_run_stage_ir(stage, roots[scale], repo, code, numba_cache) for _ in range(n)]
            print(f"[bench scaling] x{scale} {stage} instructions: {[r['instructions'] for r in res[stage]]}",
                  flush=True)
        return res

    order = sorted(ir_scales, reverse=True)           # the longest first: the two workers finish together
    with ThreadPoolExecutor(max_workers=2) as pool:
        done = dict(zip(order, pool.map(lambda s: one_scale(s, repeats if s == small else 1), order)))
    out = {}
    for stage in stages:
        runs = {s: done[s][stage] for s in ir_scales}
        out[stage] = {"instructions": [min(r["instructions"] for r in runs[s]) for s in ir_scales],
                      "repeats_1x": [r["instructions"] for r in runs[small]],
                      "processes": [runs[s][0]["processes"] for s in ir_scales]}
    return out


def ir_result(hours, ir: dict, scales=IR_SCALES) -> dict:
    """The growth exponent k of the instruction count I = a + c hours^k through the three scales of ``scales``
    (:func:`_power_fit`; ``hours`` the flight hours of those scales), and its range when every count may be off by
    the repeatability measured at 1x (``rel``: the relative spread of the repeats there, every sign choice of
    +-rel on the three counts). ``resolved``: the fit exists for every choice and the range is within
    :data:`RESOLUTION` (the same rule as the CPU-time fit)."""
    counts = [float(x) for x in ir["instructions"]][:3]
    reps = [float(x) for x in ir.get("repeats_1x") or counts[:1]]
    rel = (max(reps) - min(reps)) / min(reps) if min(reps) > 0 else 0.0
    rel = max(rel, 1e-4)          # no repeat spread measured below 0.01 % is trusted as smaller
    fit = _power_fit(hours[:3], counts)
    ks = []
    for signs in itertools.product((-1.0, 1.0), repeat=3):
        f = _power_fit(hours[:3], [c * (1.0 + s * rel) for c, s in zip(counts, signs)])
        ks.append(None if f is None else f[0])
    spread = None if any(k is None for k in ks) else [round(min(ks), 3), round(max(ks), 3)]
    resolved = fit is not None and spread is not None and spread[1] - spread[0] <= RESOLUTION
    out = {"exponent": round(fit[0], 3) if fit is not None and resolved else None,
           "exponent_resolved": bool(resolved), "exponent_range": spread,
           "exponent_fit_scales": list(scales[:3]), "exponent_source": "instructions (cachegrind Ir)",
           "instructions": [int(x) for x in ir["instructions"]], "instructions_repeats_1x": [int(x) for x in reps],
           "instructions_repeat_rel": round(rel, 6), "instructions_processes": ir.get("processes"),
           "instructions_fixed": None if fit is None else int(round(fit[1])),
           "instructions_exponent_point": None if fit is None else round(fit[0], 3)}
    h, every = [float(x) for x in hours], [float(x) for x in ir["instructions"]]
    out["instructions_per_flight_hour"] = [int(round((every[i + 1] - every[i]) / (h[i + 1] - h[i])))
                                           for i in range(len(every) - 1)]
    if not resolved:
        out["exponent_note"] = ("not resolved: " + ("an instruction-count increment <= 0" if fit is None or spread is None
                                                    else f"k between {spread[0]} and {spread[1]} within the 1x "
                                                         f"repeatability ({rel:.2%})"))
    elif fit[1] < 0:
        out["exponent_note"] = ("resolved, but not a growth rate: the fit's fixed part is negative "
                                f"({int(round(fit[1]))} instructions), i.e. the instructions per flight hour fall "
                                f"between the scales ({out['instructions_per_flight_hour']}): a slowly growing term "
                                "beside a linear one, which a + c hours^k does not describe; read the increments")
    if len(ir["instructions"]) > 3:
        top = _power_fit(hours[-3:], [float(x) for x in ir["instructions"]][-3:])
        out["instructions_exponent_largest"] = None if top is None else round(top[0], 3)
    return out


#: the CPU-time rule's headline keys, kept under ``cpu_<key>`` when the instruction counts give the headline
CPU_HEADLINE_KEYS = ("exponent", "exponent_resolved", "exponent_range", "exponent_note", "exponent_fit_scales")


def with_instructions(cpu_result: dict, ir_part: dict | None, note: str | None = None) -> dict:
    """The stage's result with the headline ``exponent`` (and its ``_resolved``, ``_range``, ``_note``,
    ``_fit_scales``) from the instruction counts, the CPU-time rule's under ``cpu_exponent`` etc.; without counts
    (no valgrind), the CPU-time rule's headline stays and ``note`` says why."""
    out = dict(cpu_result)
    if ir_part is None:
        out["exponent_source"] = "CPU seconds (the CPU-time rule)" + (f"; {note}" if note else "")
        return out
    for key in CPU_HEADLINE_KEYS:
        if key in out:
            out["cpu_" + key] = out.pop(key)
    out.update(ir_part)
    return out


def _slope(x, y) -> float:
    return float(np.polyfit(np.log(x), np.log(y), 1)[0])


def _power_fit(hours, cost):
    """(k, a, c) of cost = a + c hours^k through the three (hours, cost) points: the growth exponent k of the
    data-dependent part with the fixed start-up a removed (k from the ratio of the two cost increments,
    (C3 - C2)/(C2 - C1) = (h3^k - h2^k)/(h2^k - h1^k), by bisection). None where an increment is not positive
    (noise larger than the growth)."""
    h = np.asarray(hours, float)
    y = np.asarray(cost, float)
    d1, d2 = y[1] - y[0], y[2] - y[1]
    if d1 <= 0 or d2 <= 0:
        return None
    target = d2 / d1
    ratio = lambda k: (h[2] ** k - h[1] ** k) / (h[1] ** k - h[0] ** k)
    lo, hi = 0.05, 4.0
    if not ratio(lo) <= target <= ratio(hi):
        return None
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ratio(mid) < target else (lo, mid)
    k = 0.5 * (lo + hi)
    c = d1 / (h[1] ** k - h[0] ** k)
    return k, float(y[0] - c * h[0] ** k), c


def _exponent(hours, cost):
    fit = _power_fit(hours, cost)
    return None if fit is None else round(fit[0], 3)


def _startup(hours, cost):
    fit = _power_fit(hours, cost)
    return None if fit is None else round(fit[1], 2)


def figure(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.reports.plotting import series_style

    from matplotlib.ticker import FixedLocator, NullLocator, ScalarFormatter

    hours = np.asarray(result["flight_hours"], float)
    counted = bool(result.get("ir_scales")) and all("instructions" in result[stage] for stage in STAGES)
    fig, axes = plt.subplots(1, 3 if counted else 2, figsize=(16 if counted else 11, 4.6))
    cpu_ax, rss_ax = axes[0], axes[-1]
    for i, stage in enumerate(STAGES):
        r = result[stage]
        warm = r.get("warm_cpu_seconds") or r["cpu_seconds"]
        pre = "cpu_" if counted else ""
        k = (r.get(pre + "exponent") if r.get(pre + "exponent_resolved", True)
             else f"unresolved, {r.get(pre + 'exponent_range')}")
        cpu_ax.loglog(hours, warm, label=f"{stage} (k = {k})", **series_style(i))
        rss_ax.loglog(hours, r["peak_rss_mb"], label=stage, **series_style(i))
        if counted:
            ir_h = [h for s, h in zip(result["scales"], hours) if s in result["ir_scales"]]
            axes[1].loglog(ir_h, np.asarray(r["instructions"], float) / 1e9,
                           label=f"{stage} (k = {r['exponent']}, range {r['exponent_range']})", **series_style(i))
    first = np.asarray(result["ingest"].get("warm_cpu_seconds") or result["ingest"]["cpu_seconds"])
    cpu_ax.loglog(hours, first[0] * hours / hours[0], color="0.5", lw=0.8, label="linear (slope 1)")
    cpu_ax.set_title("CPU time of a warm call vs campaign length")
    cpu_ax.set_ylabel("CPU s of the stage's main, called again in its process")
    if counted:
        axes[1].set_title("Instructions executed vs campaign length (cachegrind)")
        axes[1].set_ylabel("instructions (10^9, every process of one run)")
    rss_ax.set_title("Stage peak memory vs campaign length")
    rss_ax.set_ylabel("peak RSS (MB, the stage's main process)")
    for ax in axes:
        ax.xaxis.set_major_locator(FixedLocator(hours))
        ax.xaxis.set_minor_locator(NullLocator())
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.set_xlabel("campaign length (flight hours, 20 Hz ticks / 72,000)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle(f"Per-campaign stages at {', '.join(f'{x}x' for x in result['scales'])} the default flight hours ({CAMPAIGN}, "
                 f"load average {result['load_average'][0]:.1f})", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _prepared_root(base: Path, params: dict, scale: int, repo: Path, keep: bool) -> tuple[Path, float]:
    """The scratch root of ``scale`` with its simulated raw data, and its flight hours. ``keep``: a root left
    in ``base`` by an earlier run (``--keep``) is reused as it is (its raw data and stage outputs)."""
    from pipeline.config import load_params
    from pipeline.sim.campaigns import parse_sim_config
    from pipeline.sim.run import simulate_all

    root = base / f"x{scale}"
    done = root / ".simulated.json"
    if keep and done.is_file():
        return root, json.loads(done.read_text())["hours"]
    if root.exists():
        shutil.rmtree(root)
    root = _scratch_root(base, params, scale, repo)
    p = load_params(root / "params.yaml")
    workers = max(1, min(int(p["simulation"].get("workers", 1)), os.cpu_count() or 1))
    metrics = simulate_all(parse_sim_config(p), root, workers=workers, progress=False)
    hours = metrics["samples_20hz"] / TICKS_PER_HOUR
    done.write_text(json.dumps({"hours": hours}))
    return root, hours


def _measure(stages, root: Path, repo: Path, code: Path | None, repeats: int, scale: int, warm: int = 0) -> dict:
    """Each stage of ``stages`` ``repeats`` times in ``root`` (minimum time, maximum RSS; each run followed by
    ``warm`` warm calls, their CPU seconds kept per run); the stages of :data:`STAGES` before them that are not
    measured run once first when their output is missing."""
    first = STAGES.index(stages[0])
    for stage in STAGES[:first]:
        if not (root / ".ran" / stage).is_file():
            _run_stage(stage, root, repo, code)
            (root / ".ran").mkdir(exist_ok=True)
            (root / ".ran" / stage).write_text("")
    out = {}
    for stage in stages:
        runs = [_run_stage(stage, root, repo, code, warm) for _ in range(repeats)]
        out[stage] = {"seconds": min(r["seconds"] for r in runs), "cpu_seconds": min(r["cpu_seconds"] for r in runs),
                      "peak_rss_mb": max(r["peak_rss_mb"] for r in runs),
                      "import_cpu_s": min(r["import_cpu_s"] for r in runs),
                      "warm_cpu_s": [min(r["warm_cpu_s"]) for r in runs if r["warm_cpu_s"]]}
        (root / ".ran").mkdir(exist_ok=True)
        (root / ".ran" / stage).write_text("")
        print(f"[bench scaling] x{scale} {stage}: {out[stage]}", flush=True)
    return out


def _merge_runs(runs: list[dict]) -> dict:
    """The runs of one stage at one scale (each :func:`_measure` of one repeat): minimum times, maximum RSS, every
    run's warm CPU seconds."""
    return {"seconds": min(r["seconds"] for r in runs), "cpu_seconds": min(r["cpu_seconds"] for r in runs),
            "peak_rss_mb": max(r["peak_rss_mb"] for r in runs), "import_cpu_s": min(r["import_cpu_s"] for r in runs),
            "warm_cpu_s": [w for r in runs for w in r["warm_cpu_s"]]}


def _exponent_range(hours, samples: list[list[float]]):
    """(lowest, highest) k of :func:`_power_fit` over every choice of one sample per scale (``samples``: per
    scale, the warm CPU seconds of each run), or None when a choice has no fit (an increment <= 0)."""
    ks = []
    for combo in itertools.product(*samples):
        fit = _power_fit(hours, combo)
        if fit is None:
            return None
        ks.append(fit[0])
    return (round(min(ks), 3), round(max(ks), 3)) if ks else None


def _scale_key(scale: int) -> str:
    return f"peak_rss_mb_{scale}x"


def _resolution(hours, samples: list[list[float]]) -> dict:
    """The growth exponent of :data:`FIT_SCALES` scales' warm CPU (``hours``, ``samples``: per scale, every run's warm
    CPU seconds): k of :func:`_power_fit` through the minimum per scale, its range over every choice of one sample per
    scale, and whether that range resolves k to +-``RESOLUTION``/2 (the rule, the same for every stage)."""
    warm = [min(x) for x in samples]
    fit = _power_fit(hours, warm)
    spread = _exponent_range(hours, samples)
    resolved = fit is not None and spread is not None and spread[1] - spread[0] <= RESOLUTION
    note = None
    if not resolved:
        note = ("not resolved: " + ("a warm-CPU increment <= 0 for some choice of repeats" if spread is None or fit is None
                                    else f"k between {spread[0]} and {spread[1]} over the repeats (more than "
                                         f"±{RESOLUTION / 2})")
                + "; the growth is below the measurement's noise at these scales")
    return {"k": None if fit is None else round(fit[0], 3), "a": None if fit is None else round(fit[1], 3),
            "range": None if spread is None else list(spread), "resolved": bool(resolved), "note": note}


def _stage_result(hours, r: list[dict], scales: tuple = SCALES) -> dict:
    wall = [x["seconds"] for x in r]
    cpu = [x["cpu_seconds"] for x in r]
    rss = [x["peak_rss_mb"] for x in r]
    per_hour, base = np.polyfit(hours, rss, 1)
    out = {
        "exponent": None, "exponent_cold": _exponent(hours, cpu), "exponent_wall": _exponent(hours, wall),
        "startup_cpu_s": _startup(hours, cpu),
        "import_cpu_s": round(float(np.median([x["import_cpu_s"] for x in r])), 2),
        **{_scale_key(s): round(v, 1) for s, v in zip(scales, rss) if s >= 16},
        "rss_mb_per_flight_hour": round(float(per_hour), 1),
        "flight_hours_in_24gb": (round(float((24 * 1024 - base) / per_hour), 1) if per_hour > 0 else None),
        "seconds": [round(x, 2) for x in wall], "cpu_seconds": [round(x, 2) for x in cpu],
        "peak_rss_mb": [round(x, 1) for x in rss]}
    samples = [x.get("warm_cpu_s") or [] for x in r]
    if all(samples):
        warm = [min(x) for x in samples]
        top = _resolution(hours[-FIT_SCALES:], samples[-FIT_SCALES:])        # the rule: the largest scales
        low = _resolution(hours[:3], samples[:3])                             # the fit before (1x, 4x, 16x), for the record
        out.update({"warm_cpu_seconds": [round(x, 3) for x in warm],
                    "warm_cpu_samples": [[round(v, 3) for v in x] for x in samples],
                    "exponent_warm": top["k"], "per_call_cpu_s": top["a"],
                    "startup_measured_cpu_s": [round(c - w, 2) for c, w in zip(cpu, warm)],
                    "exponent_range": top["range"], "exponent_fit_scales": list(scales[-FIT_SCALES:]),
                    "exponent_1_4_16": low["k"], "exponent_range_1_4_16": low["range"]})
        out["exponent"] = top["k"] if top["resolved"] else None
        out["exponent_resolved"] = top["resolved"]
        if top["note"]:
            out["exponent_note"] = top["note"]
        elif top["a"] is not None and top["a"] < 0:
            out["exponent_note"] = (f"resolved; the fit's fixed part is negative ({top['a']} CPU s): the increments "
                                    "grow as hours^k, the smallest of the fitted scales is below that power law's line")
    else:           # no warm calls (``--warm 0``): the cold fit, the method before 2026-12-24
        out["exponent"] = out["exponent_cold"]
    return out


def run(stages: tuple = STAGES, keep: Path | None = None, code: Path | None = None, repeats: int = REPEATS,
        warm: int = WARM, ir_scales: tuple | None = IR_SCALES) -> dict:
    """The benchmark (``python -m bench scaling``: every stage, the figure). ``stages``: a subset in pipeline
    order (the earlier stages run once, unmeasured, where their outputs are missing; no figure, no label
    search unless ``labels`` is measured); ``keep``: a folder whose scale roots are reused and kept (the
    same simulated data for two code versions); ``code``: run the stages from another checkout."""
    from pipeline.config import load_params, repo_root

    stages = tuple(s for s in STAGES if s in stages)
    ir_scales = tuple(sorted(set(ir_scales or ())))
    if any(s not in SCALES for s in ir_scales) or 0 < len(ir_scales) < 3:
        raise ValueError(f"--ir-scales: three or more of {SCALES} (got {ir_scales})")
    repo = repo_root()
    params = load_params(repo / "params.yaml")
    load0 = os.getloadavg()[0]
    rows = {s: [] for s in stages}
    hours, search = [], []
    with tempfile.TemporaryDirectory(prefix="haarn-bench-scaling-") as tmp:
        base = Path(keep) if keep else Path(tmp)
        base.mkdir(parents=True, exist_ok=True)
        roots = []
        for scale in SCALES:
            root, h = _prepared_root(base, params, scale, repo, keep is not None)
            roots.append(root)
            hours.append(h)
        # Round robin: repeat r of every scale before repeat r + 1 of any, so that a change of the machine's load
        # during the run is spread over the scales instead of being read as growth with the data.
        per = {s: [[] for _ in SCALES] for s in stages}
        for _ in range(repeats):
            for i, (scale, root) in enumerate(zip(SCALES, roots)):
                for stage, r in _measure(stages, root, repo, code, 1, scale, warm).items():
                    per[stage][i].append(r)
        for stage in stages:
            rows[stage] = [_merge_runs(runs) for runs in per[stage]]
        if "labels" in stages:           # the label search's own seconds, of the last CPU-time run
            for root in roots:
                lm = json.loads((root / "data" / "labeled" / CAMPAIGN / "label_metrics.json").read_text())
                search.append({k: lm.get(k) for k in ("samples", "label_seconds", "table_seconds", "seconds")})
        load1 = os.getloadavg()[0]
        ir, ir_note = None, None
        if ir_scales and valgrind():
            by_scale = dict(zip(SCALES, roots))
            ir = _measure_ir(stages, {s: by_scale[s] for s in ir_scales}, repo, code, base, ir_scales)
        elif ir_scales:
            ir_note = "valgrind not found: no instruction counts"
    result: dict = {"flight_hours": [round(h, 4) for h in hours], "campaign": CAMPAIGN, "scales": list(SCALES),
                    "load_average": [round(load0, 2), round(load1, 2)],
                    "ir_scales": list(ir_scales) if ir is not None else []}
    ir_hours = [h for s, h in zip(SCALES, hours) if ir_scales and s in ir_scales]
    for stage in stages:
        result[stage] = with_instructions(_stage_result(hours, rows[stage], SCALES),
                                          None if ir is None else ir_result(ir_hours, ir[stage], tuple(ir_scales)),
                                          ir_note)
    # The label stage's fixed cost (rotor-table load, audit; the table is label_table@'s) dwarfs its search at
    # these campaign lengths (the SOC window keeps a fraction of the ticks): the search's own growth, from the
    # stage's metrics.
    if "labels" in stages:
        n_lab = [x["samples"] for x in search]
        result["labels"]["search"] = {
            "samples": n_lab, "label_seconds": [round(x["label_seconds"], 3) for x in search],
            "table_seconds": [round(x["table_seconds"], 2) for x in search],
            "exponent_vs_samples": round(_slope(n_lab, [x["label_seconds"] for x in search]), 3)
            if min(n_lab) > 0 else None}
    if stages == STAGES:
        figure(result, repo / FIGURE)
    return {"scaling": result}


def _main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(description="bench scaling (prints JSON; `python -m bench scaling` records it)")
    ap.add_argument("--stages", default=",".join(STAGES), help="comma-separated subset of " + ",".join(STAGES))
    ap.add_argument("--keep", type=Path, help="reuse and keep the scale roots in this folder")
    ap.add_argument("--code", type=Path, help="run the stages from this checkout (PYTHONPATH)")
    ap.add_argument("--repeats", type=int, default=REPEATS)
    ap.add_argument("--warm", type=int, default=WARM, help="warm calls after each run (0: the cold fit only)")
    def scales(text: str) -> tuple:
        try:
            return tuple(int(x) for x in text.split(",") if x.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of scales, e.g. 1,4,16") from None

    ap.add_argument("--ir-scales", type=scales, default=IR_SCALES,
                    help="scales counted under cachegrind (empty: none); the smallest is repeated")
    a = ap.parse_args(argv)
    print(json.dumps(run(tuple(a.stages.split(",")), a.keep, a.code, a.repeats, a.warm, a.ir_scales or None), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(_main())
