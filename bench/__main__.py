"""Run the benchmarks and merge their figures into ``reports/benchmarks.json`` and ``benchmarks.md``.

Each ``bench/bench_<topic>.py`` exposes ``run() -> dict``; its keys are a public contract (docs/results.md, section Benchmarks).
``python -m bench`` runs all of them; ``python -m bench fusion labels`` runs only those topics and keeps
the other keys already in ``reports/benchmarks.json``. Timings are medians measured in this run on this
machine; ratios compare figures measured in the same run.
"""
from __future__ import annotations

import argparse
import importlib
import json
import platform
import sys
import time
import traceback
from pathlib import Path

from pipeline import atomicio
from pipeline.config import repo_root


def discover() -> list[str]:
    here = Path(__file__).resolve().parent
    return sorted(p.stem.removeprefix("bench_") for p in here.glob("bench_*.py"))


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _rows(prefix: str, value) -> list[tuple[str, str]]:
    if isinstance(value, dict):
        out = []
        for k in sorted(value):
            out += _rows(f"{prefix}.{k}" if prefix else k, value[k])
        return out
    return [(prefix, _fmt(value))]


def to_markdown(results: dict) -> str:
    lines = ["# Benchmarks", "",
             f"Measured by `make bench` on {results.get('_machine', {}).get('cpus', '?')} cores "
             f"({results.get('_machine', {}).get('platform', '?')}). Timings are medians of repeats where a benchmark "
             "repeats (each `bench/bench_*.py` docstring says how it measures; `simulate_*` and `repro_*` are single "
             "runs, minutes each); ratios compare figures measured in the same run.", "",
             "| key | value |", "|---|---|"]
    for key, val in _rows("", {k: v for k, v in results.items() if not k.startswith("_")}):
        lines.append(f"| `{key}` | {val} |")
    lines.append("")
    scaling = results.get("scaling")
    if isinstance(scaling, dict) and "flight_hours" in scaling:
        lines += ["## Growth with the data (`bench/bench_scaling.py`)", "",
                  f"The per-campaign stages of `{scaling.get('campaign')}` at {scaling.get('scales')} x the default "
                  f"flight hours ({scaling['flight_hours']} h), each stage as its own process; 1-min load average "
                  f"{scaling.get('load_average')} (the machine is shared: CPU seconds move less with the load than wall seconds; instruction counts not at all). "
                  "`exponent`: k of the instructions executed = a + c * hours^k through the scales "
                  f"{scaling.get('ir_scales')} (valgrind's cachegrind, every process of one run summed; None where the 1x "
                  "repeats leave a range wider than 0.1; `exponent_source` says when valgrind was missing and the CPU fit "
                  "is the headline); `cpu exponent`: k of the CPU s of a warm call (its main called again in its "
                  "process: the one-time start-up not counted) through the three largest scales, None where its range "
                  "over the repeats is wider than 0.1 (unresolved); `exponent (cold)`: the same fit of the whole first "
                  "run through 1x/4x/16x (the method before 2026-12-24); peak RSS is the stage's largest process.", "",
                  "| stage | exponent | k range | instructions | cpu exponent | cpu k range | exponent (cold) | warm CPU s | "
                  "wall s | CPU s | peak RSS MB | RSS MB per flight h | flight h in 24 GB |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for stage, r in scaling.items():
            if isinstance(r, dict) and "exponent" in r:
                lines.append(f"| {stage} | {r['exponent']} | {r.get('exponent_range')} | {r.get('instructions')} | "
                             f"{r.get('cpu_exponent')} | {r.get('cpu_exponent_range')} | {r.get('exponent_cold')} | "
                             f"{r.get('warm_cpu_seconds')} | {r['seconds']} | "
                             f"{r['cpu_seconds']} | {r['peak_rss_mb']} | {r['rss_mb_per_flight_hour']} | "
                             f"{r['flight_hours_in_24gb']} |")
        lines += ["", "![Stage CPU time and peak RSS vs campaign length, log-log](figures/bench/scaling.png)", ""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("topics", nargs="*", help=f"topics to run (default: all of {discover()})")
    args = parser.parse_args(argv)
    topics = args.topics or discover()
    root = repo_root()
    out_json = root / "reports" / "benchmarks.json"
    results = json.loads(out_json.read_text()) if out_json.is_file() else {}
    failed = []
    for topic in topics:
        print(f"[bench] {topic} ...", flush=True)
        t0 = time.perf_counter()
        try:
            module = importlib.import_module(f"bench.bench_{topic}")
            figures = module.run()
        except Exception:  # a failing benchmark is reported, the others still run
            traceback.print_exc()
            failed.append(topic)
            continue
        results.update(figures)
        print(f"[bench] {topic}: {json.dumps(figures, default=str)[:400]} ({time.perf_counter() - t0:.1f} s)")
    import os
    results["_machine"] = {"cpus": os.cpu_count(), "platform": platform.platform(),
                           "python": sys.version.split()[0]}
    atomicio.write_json(out_json, results)
    atomicio.write_text(root / "reports" / "benchmarks.md", to_markdown(results))
    if failed:
        print(f"[bench] failed: {failed}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
