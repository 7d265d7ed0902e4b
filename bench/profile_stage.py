"""Where a per-campaign stage's cost grows faster than its data: profile its warm call at two scales and compare.

Not a benchmark topic (``python -m bench`` does not run it): the tool behind docs/scaling.md "Fuse: ... sessions ×
rows" (2026-12-24, seventh session). The scale roots are those of ``bench/bench_scaling.py`` (``python -m
bench.bench_scaling --keep /tmp/roots`` leaves ``/tmp/roots/x1 ... x64`` with the simulated raw data; run the stages
before the profiled one there once, e.g. ``HAARN_ROOT=/tmp/roots/x16 python -m pipeline.stages.ingest --campaign
flight_4000m``).

``python -m bench.profile_stage profile ROOT STAGE OUT.prof``
    calls the stage's ``main`` twice in one process on ROOT's campaign and writes the cProfile of the second (warm)
    call: the process's start-up, imports and first-touch caches are not in it (as ``bench_scaling``'s warm call).
``python -m bench.profile_stage compare SMALL.prof LARGE.prof [--min-s 0.3]``
    prints, for every function above ``--min-s`` cumulative seconds in LARGE, its cumulative and own time in both and
    their ratios, and its call counts and their ratio. A ratio well above the data's (3.99 from 16× to 64×) with the
    same call-count ratio is a term that grows faster than the data (each call does more); equal time and call ratios
    are linear work.
``python -m bench.profile_stage percall ROOT STAGE module:function [module:function ...]``
    no profiler: wraps the named functions (module under ``pipeline.``, e.g. ``prep.align:fit_clock``) with a CPU
    timer, runs the warm call, prints the call counts and CPU ms per call, and the whole warm call's CPU seconds.
    Alternate the roots (64×, 16×, 64×, 16×) to tell a cost per call that depends on the process's size from a
    drift of the machine.
"""
from __future__ import annotations

import argparse
import cProfile
import importlib
import json
import os
import pstats
import sys
import time
from pathlib import Path

CAMPAIGN = "flight_4000m"
MODULES = {"ingest": "stages.ingest", "prepare": "stages.prepare", "fuse": "stages.fuse", "labels": "stages.label"}


def _stage(root: Path, stage: str):
    """The stage's module, imported with ``HAARN_ROOT`` and the working folder at ``root``, and its arguments."""
    os.environ["HAARN_ROOT"] = str(root)
    os.chdir(root)
    return importlib.import_module("pipeline." + MODULES[stage]), ["--campaign", CAMPAIGN]


def _call(mod, args) -> float:
    c0 = time.process_time()
    if mod.main(args) != 0:
        raise RuntimeError(f"{mod.__name__} {' '.join(args)} failed")
    return time.process_time() - c0


def profile(root: Path, stage: str, out: Path) -> dict:
    """cProfile of the stage's warm call on ``root``, written to ``out``; the CPU seconds of both calls."""
    mod, args = _stage(root, stage)
    cold = _call(mod, args)
    prof = cProfile.Profile()
    prof.enable()
    warm = _call(mod, args)
    prof.disable()
    prof.dump_stats(str(out))
    return {"root": str(root), "stage": stage, "cold_cpu_s": round(cold, 3), "warm_cpu_s_profiled": round(warm, 3)}


def compare(small: Path, large: Path, min_s: float = 0.3, top: int = 45) -> list[dict]:
    """Per function above ``min_s`` cumulative seconds in ``large``: times and call counts in both, and ratios."""
    a, b = pstats.Stats(str(small)).stats, pstats.Stats(str(large)).stats
    rows = []
    for key, (_, calls_b, own_b, cum_b, _) in b.items():
        if cum_b <= min_s:
            continue
        _, calls_a, own_a, cum_a, _ = a.get(key, (0, 0, 0.0, 0.0, None))
        rows.append({"function": f"{key[0].split('site-packages/')[-1]}:{key[1]} {key[2]}",
                     "cum_s": [round(cum_a, 3), round(cum_b, 3)], "cum_ratio": round(cum_b / cum_a, 2) if cum_a else None,
                     "own_s": [round(own_a, 3), round(own_b, 3)], "calls": [calls_a, calls_b],
                     "calls_ratio": round(calls_b / calls_a, 2) if calls_a else None})
    rows.sort(key=lambda r: -r["cum_s"][1])
    return rows[:top]


def percall(root: Path, stage: str, targets: list[str]) -> dict:
    """Call counts and CPU ms per call of ``targets`` (``module:function`` under ``pipeline.``) in the warm call."""
    acc: dict[str, list] = {}

    def wrap(module, name: str, label: str):
        fn = getattr(module, name)

        def timed(*a, **k):
            c0 = time.process_time()
            try:
                return fn(*a, **k)
            finally:
                acc[label][0] += 1
                acc[label][1] += time.process_time() - c0
        setattr(module, name, timed)

    mod, args = _stage(root, stage)
    for target in targets:
        modname, name = target.split(":")
        acc[target] = [0, 0.0]
        wrap(importlib.import_module("pipeline." + modname), name, target)
    _call(mod, args)
    for v in acc.values():
        v[:] = [0, 0.0]
    warm = _call(mod, args)
    return {"root": str(root), "stage": stage, "warm_cpu_s": round(warm, 3),
            "per_call_ms": {k: {"calls": n, "cpu_ms": round(s / n * 1e3, 3) if n else None} for k, (n, s) in acc.items()}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("profile")
    p.add_argument("root", type=Path)
    p.add_argument("stage", choices=sorted(MODULES))
    p.add_argument("out", type=Path)
    c = sub.add_parser("compare")
    c.add_argument("small", type=Path)
    c.add_argument("large", type=Path)
    c.add_argument("--min-s", type=float, default=0.3)
    q = sub.add_parser("percall")
    q.add_argument("root", type=Path)
    q.add_argument("stage", choices=sorted(MODULES))
    q.add_argument("targets", nargs="+")
    a = ap.parse_args(argv)
    if a.cmd == "profile":
        out = profile(a.root.resolve(), a.stage, a.out.resolve())
    elif a.cmd == "compare":
        out = compare(a.small, a.large, a.min_s)
    else:
        out = percall(a.root.resolve(), a.stage, a.targets)
    for row in out if isinstance(out, list) else [out]:      # one JSON object per line (the stage prints its own lines)
        print(json.dumps(row))
    return 0


if __name__ == "__main__":
    sys.exit(main())
