"""Mutation score of the data-core modules (``make mutation`` -> ``reports/metrics/mutation.json``).

For each module below, a throw-away copy of the repository is made under a temporary folder, ``mutmut`` (3.x)
mutates that one file there and runs only the module's own fast tests against each mutant (mutmut also narrows
every mutant to the tests that call the mutated function).  The working tree is never modified.

Counted per module: ``killed`` (a test failed), ``survived`` (every selected test passed), ``timeout``,
``no_tests`` (no selected test reaches the mutated function: counts against the score), ``other``
(suspicious / segfault / not checked).  ``score = (killed + timeout) / (all mutants)``.  Where a module lists its
counted ``functions``, only their mutants are run.

Known limit: mutmut does not mutate decorated functions, so the numba ``@njit`` kernels are not mutated here;
each of them is checked against its numpy reference by the unit tests, and the numpy reference *is* mutated.

This is a benchmark, not part of ``make test``: it runs under ``nice -n 15`` with one child at a time and
takes tens of minutes on two cores.  ``python -m bench.mutation [module ...]`` runs a subset and merges the
result into the existing JSON.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "reports" / "metrics" / "mutation.json"

# module name -> (file to mutate, test files that make up its fast targeted selection, functions counted)
# ``functions`` None: every function of the file counts; otherwise only mutants of those functions are counted
# (the label *search*, not the stage's I/O wrapper around it).
MODULES: dict[str, dict] = {
    "ledger": {"path": "pipeline/ledger.py", "tests": ["tests/test_ledger.py"]},
    "filters": {"path": "pipeline/prep/filters.py", "tests": ["tests/test_filters.py"]},
    "resample": {"path": "pipeline/prep/resample.py", "tests": ["tests/test_resample.py"]},
    "align": {"path": "pipeline/prep/align.py", "tests": ["tests/test_align.py", "tests/test_align_floor.py",
                                                   "tests/test_align_faults.py", "tests/test_align_values.py",
                                                   "tests/test_align_tick.py"]},
    "fusion": {"path": "pipeline/prep/fusion.py", "tests": ["tests/test_fusion.py"]},
    "manifest": {"path": "pipeline/io/manifest.py", "tests": ["tests/test_io_units_manifest.py"]},
    "units": {"path": "pipeline/io/units.py", "tests": ["tests/test_io_units_manifest.py"]},
    # the label search, one entry per module of pipeline/labels/ (its functions, not the stage's I/O wrapper)
    "labels_table": {"path": "pipeline/labels/table.py", "tests": ["tests/test_label_search.py"],
                     "support": ["tests/test_labels.py"],
                     "functions": ["kappa_of", "build_rotor_table", "rotor_table", "table_lookup"]},
    "labels_grid": {"path": "pipeline/labels/grid.py", "tests": ["tests/test_label_search.py"],
                    "support": ["tests/test_labels.py"],
                    "functions": ["grid_stage", "electrical_cost", "max_thrust_pair"]},
    "labels_refine": {"path": "pipeline/labels/refine.py", "tests": ["tests/test_label_search.py"],
                      "support": ["tests/test_labels.py"],
                      "functions": ["exact_solve", "better", "merge", "refine_reference"]},
    "labels_search": {"path": "pipeline/labels/search.py", "tests": ["tests/test_label_search.py"],
                      "support": ["tests/test_labels.py"], "functions": ["label_arrays", "label_arrays_capped"]},
    "labels_frame": {"path": "pipeline/labels/frame.py", "tests": ["tests/test_label_search.py"],
                     "support": ["tests/test_labels.py"], "functions": ["thrust_required"]},
}

STATUS = {1: "killed", 3: "killed", 0: "survived", 5: "no_tests", 33: "no_tests", 34: "skipped",
          36: "timeout", -24: "timeout", 24: "timeout", 152: "timeout", 255: "timeout"}


def _mutant_function(key: str, module_dotted: str) -> str:
    """``pipeline.labels.grid.x_grid_stage__mutmut_3`` -> ``grid_stage``; methods ``xǁClsǁmeth__mutmut_1`` -> ``Cls.meth``."""
    name = key[len(module_dotted) + 1:]
    name = re.sub(r"__mutmut_\d+$", "", name)
    if name.startswith("xǁ"):
        return ".".join(name[2:].split("ǁ"))
    return name[2:] if name.startswith("x_") else name


def _copy_tree(dst: Path, tests: list[str], support: list[str] = ()) -> None:
    for sub in ("pipeline", "schemas"):
        shutil.copytree(ROOT / sub, dst / sub, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    (dst / "tests").mkdir()
    for f in ["tests/__init__.py", "tests/conftest.py", *tests, *support]:   # support: imported, not run
        if (ROOT / f).exists():
            shutil.copy2(ROOT / f, dst / f)
    if (ROOT / "tests" / "data").exists():
        shutil.copytree(ROOT / "tests" / "data", dst / "tests" / "data")
    for f in ("params.yaml", "dvc.yaml"):
        if (ROOT / f).exists():
            shutil.copy2(ROOT / f, dst / f)
    shutil.copy2(ROOT / "bench" / "mutation_order.py", dst / "mutation_order.py")   # fastest tests first (-x)


def _pyproject(path: str, tests: list[str]) -> str:
    base = (ROOT / "pyproject.toml").read_text()
    base = re.sub(r"(?ms)^\[tool\.mutmut\].*?(?=^\[|\Z)", "", base)
    return base + "\n[tool.mutmut]\n" + "\n".join([
        'source_paths = ["pipeline"]',
        f'only_mutate = ["{path}"]',
        'also_copy = ["schemas", "params.yaml", "dvc.yaml", "mutation_order.py"]',
        f"pytest_add_cli_args_test_selection = {json.dumps(tests)}",
        'pytest_add_cli_args = ["-p", "no:cacheprovider", "-p", "no:timeout", "-p", "mutation_order", "-q", "-x", '
        '"-m", "not slow"]',
        "timeout_multiplier = 10.0",
        "timeout_constant = 5.0",
        "use_git_change_detection = false",
        "track_dependencies = false",
    ]) + "\n"


def _patterns(spec: dict) -> list[str]:
    """mutmut name patterns of the counted functions (none: every mutant of the file): mutants of functions that
    are not counted are not run at all (they would cost time and are left out of the score anyway)."""
    dotted = spec["path"][:-3].replace("/", ".")
    return [f"{dotted}.x_{fn}__mutmut_*" for fn in spec.get("functions") or []]


def _sha256(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def run_module(name: str, spec: dict, workdir: Path, max_children: int, resume: bool = False,
               max_seconds: float | None = None, collect_only: bool = False) -> dict:
    """Mutate ``spec['path']`` in ``workdir/name`` and count the outcomes.

    ``resume``: reuse ``workdir/name`` as a previous (interrupted) run left it; mutmut skips the mutants it has
    already decided, so a run of hours can be done in several sittings. Refused when the mutated file there is
    not the repository's. ``max_seconds``: stop mutmut after that long (its whole process group); the mutants it
    did not reach are counted as ``not_run`` and the entry says ``complete: false``. ``collect_only``: only count
    what ``workdir/name`` holds."""
    dst = workdir / name
    tests = [t for t in spec["tests"] if (ROOT / t).exists()]
    meta = dst / "mutants" / (spec["path"] + ".meta")
    if (resume or collect_only) and meta.exists():
        if _sha256(dst / spec["path"]) != _sha256(ROOT / spec["path"]):
            raise RuntimeError(f"{dst / spec['path']} is not the repository's {spec['path']}: the run there is of "
                               "other code; run without --resume")
    elif collect_only:
        raise RuntimeError(f"{meta} does not exist: nothing to collect")
    else:
        if dst.exists():
            shutil.rmtree(dst)
        dst.mkdir(parents=True)
        _copy_tree(dst, tests, spec.get("support", []))
        (dst / "pyproject.toml").write_text(_pyproject(spec["path"], tests))
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env.update(PYTHONHASHSEED="0", NUMBA_CACHE_DIR=str(dst / ".numba_cache"), MPLBACKEND="Agg",
               HAARN_MUTATION="1")
    mutmut = Path(sys.executable).with_name("mutmut")
    t0 = time.monotonic()
    returncode = None
    if not collect_only:
        with open(dst / "mutmut.log", "a" if resume else "w") as fh:
            proc = subprocess.Popen([str(mutmut), "run", "--max-children", str(max_children), *_patterns(spec)],
                                    cwd=dst, env=env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)
            try:
                returncode = proc.wait(timeout=max_seconds)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, 9)          # mutmut and its forked children
                returncode = proc.wait()
    seconds = time.monotonic() - t0
    if not meta.exists():
        tail = (dst / "mutmut.log").read_text()[-3000:]
        raise RuntimeError(f"mutation run of {name} ({spec['path']}) produced no {meta.name} "
                           f"(mutmut exit {returncode}); log tail:\n{tail}")
    data = json.loads(meta.read_text())
    dotted = spec["path"][:-3].replace("/", ".")
    counts = {"killed": 0, "survived": 0, "timeout": 0, "no_tests": 0, "other": 0, "not_run": 0}
    survivors = []
    functions = spec.get("functions")
    for key, code in sorted(data["exit_code_by_key"].items()):
        fn = _mutant_function(key, dotted)
        if functions and fn.split(".")[0] not in functions:
            continue
        status = "not_run" if code is None else STATUS.get(code, "other")
        if status == "skipped":
            continue
        counts[status if status in counts else "other"] += 1
        if status in ("survived", "no_tests"):
            survivors.append(key)
    run = sum(v for k, v in counts.items() if k != "not_run")
    tests_match = all((dst / t).exists() and _sha256(dst / t) == _sha256(ROOT / t) for t in tests)
    return {"module": spec["path"], "source_sha256": _sha256(ROOT / spec["path"]), "tests": tests,
            "tests_match_repo": tests_match, **counts, "total": run + counts["not_run"],
            "complete": counts["not_run"] == 0,
            # of the mutants decided so far; with ``complete: false`` it is not the module's score
            "score": round((counts["killed"] + counts["timeout"]) / run, 4) if run else None,
            "functions": functions or "all", "surviving_mutants": survivors,
            "mutmut_exit": returncode, "seconds": None if collect_only else round(seconds, 1)}   # collected: unknown


def _summarise(result: dict) -> None:
    """``min_score`` over the modules whose entry is complete and of the repository's current file; the others
    are listed in ``incomplete_modules`` / ``stale_modules`` (and count as 0 in ``min_score``); an entry without
    ``complete`` is of the older bench, which wrote only finished runs."""
    for name, m in result["modules"].items():
        path = ROOT / (MODULES.get(name, {}).get("path") or m["module"])
        m["current"] = path.exists() and m.get("source_sha256") == _sha256(path)
    ok = {k: m for k, m in result["modules"].items() if m.get("complete", True) and m["current"]}
    result["min_score"] = min((result["modules"][k]["score"] or 0.0) if k in ok else 0.0 for k in result["modules"])
    result["incomplete_modules"] = sorted(k for k, m in result["modules"].items() if not m.get("complete", True))
    result["stale_modules"] = sorted(k for k, m in result["modules"].items() if not m["current"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("modules", nargs="*", help=f"subset of {sorted(MODULES)} (default: all)")
    ap.add_argument("--workdir", default=None, help="where the throw-away copies go (default: a temp dir)")
    ap.add_argument("--max-children", type=int, default=1)
    ap.add_argument("--out", default=str(OUT))
    ap.add_argument("--resume", action="store_true",
                    help="go on with the interrupted run in --workdir (mutants already decided are not rerun)")
    ap.add_argument("--max-seconds", type=float, default=None,
                    help="stop each module's run after this long; its entry then says complete: false")
    ap.add_argument("--collect-only", action="store_true", help="only count what --workdir holds")
    args = ap.parse_args(argv)
    names = args.modules or list(MODULES)
    unknown = sorted(set(names) - set(MODULES))
    if unknown:
        ap.error(f"unknown module(s) {unknown}; known: {sorted(MODULES)}")
    if (args.resume or args.collect_only) and not args.workdir:
        ap.error("--resume and --collect-only need --workdir (the folder of the earlier run)")
    workdir = Path(args.workdir or tempfile.mkdtemp(prefix="haarn-mutation-"))
    out = Path(args.out)
    result = json.loads(out.read_text()) if out.exists() else {"modules": {}}
    import importlib.metadata as md

    result["tool"] = f"mutmut {md.version('mutmut')}"
    for name in names:
        print(f"[mutation] {name}: {MODULES[name]['path']} ...", flush=True)
        r = run_module(name, MODULES[name], workdir, args.max_children, resume=args.resume,
                       max_seconds=args.max_seconds, collect_only=args.collect_only)
        # re-read before writing: another ``bench.mutation`` may have merged its modules meanwhile
        result = json.loads(out.read_text()) if out.exists() else {"modules": {}}
        result["tool"] = f"mutmut {md.version('mutmut')}"
        result["modules"][name] = r
        print(f"[mutation] {name}: killed {r['killed']} survived {r['survived']} timeout {r['timeout']} "
              f"no_tests {r['no_tests']} other {r['other']} not_run {r['not_run']} score {r['score']}"
              f"{'' if r['complete'] else ' (incomplete)'} ({r['seconds']} s)", flush=True)
        _summarise(result)
        sys.path.insert(0, str(ROOT))
        from pipeline import atomicio

        atomicio.write_json(out, result)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
