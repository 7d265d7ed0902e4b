"""Every real file of the corpus through the campaign workflow, in a scratch repository:
``haarn campaign add`` -> ``haarn campaign check`` -> the ingest, prepare, fuse and label stages (their own
``main`` functions, as ``dvc repro label@<id>`` runs them) -> ``haarn campaign list``.

``python -m pipeline.real_corpus`` (``make corpus``) writes ``reports/metrics/campaigns.json``: per input,
the exit codes, the streams read (rows each), salvaged files, fused rows, labeled rows and the skip reason
that ``haarn campaign list`` shows. Inputs: the licence-clear files vendored in ``tests/data/real/`` and,
when ``../shared/data/real/`` is beside the checkout, the whole shared corpus (ROS 2 bags excepted: their
reader is issue 18's). Paths in the output are relative to the corpus folder; nothing machine-specific.
The tests (``tests/test_real_corpus.py``) call :func:`run_input` on each file.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import yaml

from . import atomicio, cli
from .config import Paths, repo_root, shared_dir, vendored_real_dir

SUFFIX_KIND = {".ulg": "flight", ".bin": "flight", ".mcap": "flight", ".db3": "flight"}



def empty_campaigns_text(text: str) -> str:
    """``params.yaml`` text with its ``campaigns:`` block replaced by ``campaigns: {}`` (comments elsewhere kept)."""
    out, skip = [], False
    for line in text.splitlines(keepends=True):
        if re.match(r"^campaigns\s*:", line):
            out.append("campaigns: {}\n")
            skip = True
            continue
        if skip and (line.startswith((" ", "\t")) or not line.strip()):
            continue
        skip = False
        out.append(line)
    return "".join(out)

def corpus_inputs(real: Path) -> list[Path]:
    """The corpus's inputs: each log file, the stand folder and each stand sub-folder (as the shared tool)."""
    real = Path(real)
    out = sorted(real.glob("px4-ulog/*.ulg")) + sorted(real.glob("ardupilot-dataflash/*.BIN")) + \
        sorted(real.glob("ardupilot-dataflash/*/*.BIN")) + sorted(real.glob("ros2-bags/*.mcap")) + \
        sorted(real.glob("ros2-bags/*.db3"))
    stand = real / "test-stand-csv"
    if stand.is_dir():
        out += [stand] + sorted(p for p in stand.iterdir() if p.is_dir())
    return out


def scratch_repo(base: Path) -> Path:
    """A minimal repository: this checkout's params.yaml (no campaigns), dvc.yaml and calibrated plant."""
    src = repo_root()
    root = Path(base) / "repo"
    (root / "models").mkdir(parents=True)
    shutil.copy2(src / "dvc.yaml", root / "dvc.yaml")
    shutil.copytree(src / "vehicles", root / "vehicles")
    # calibrate@<vehicle> outputs: this checkout's where they exist (make repro), else the stage's own answer in
    # the scratch repository (no chamber campaign there: the datasheet, marked not calibrated)
    (root / "models" / "vehicles").mkdir(parents=True, exist_ok=True)
    if (src / "models" / "vehicles").is_dir():
        for f in (src / "models" / "vehicles").glob("*.json"):
            shutil.copy2(f, root / "models" / "vehicles" / f.name)
    text = (src / "params.yaml").read_text(encoding="utf-8")
    # Keep every section; the campaigns block starts empty (the scratch repo holds only the corpus inputs).
    text = empty_campaigns_text(text)
    (root / "params.yaml").write_text(text, encoding="utf-8")
    from .calibration import fit as calibrate  # lazy: calibrate pulls numba, pandas, scipy at import; only this path needs it
    from .vehicles import calibrated_path, registered  # lazy: vehicles pulls numba at import; only this path needs it

    for name in registered(yaml.safe_load(text) or {}):
        if not calibrated_path(name, root).is_file():
            calibrate.run_stage(name, root)
    return root


def _call(fn, argv: list[str]) -> tuple[int, str]:
    buf_out, buf_err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf_out), contextlib.redirect_stderr(buf_err):
        try:
            code = int(fn(argv) or 0)
        except SystemExit as exc:
            code = int(exc.code or 0)
    return code, buf_out.getvalue() + buf_err.getvalue()


def run_input(path: Path, root: Path, name: str, kind: str | None = None) -> dict[str, Any]:
    """One input through add, check and the four stages in the scratch repository ``root``."""
    from .stages import fuse, ingest, label, prepare  # lazy: stages.fuse pulls numba, pandas at import; only this path needs it

    path = Path(path)
    kind = kind or SUFFIX_KIND.get(path.suffix.lower(), "chamber")
    old = os.environ.get("HAARN_ROOT")
    os.environ["HAARN_ROOT"] = str(root)
    row: dict[str, Any] = {"kind": kind, "campaign": name}
    try:
        code, out = _call(cli.main, ["campaign", "add", str(path), "--kind", kind, "--name", name, "--no-dvc"])
        row["add_exit"] = code
        if code == 0:
            code, out = _call(cli.main, ["campaign", "check", name, "--no-dvc"])
        row["check_exit"] = code if row["add_exit"] == 0 else None
        if code != 0:
            row["error"] = [ln for ln in out.splitlines() if ln.strip()][-1][:300] if out.strip() else "?"
            return row
        exits = {}
        for stage, fn in (("ingest", ingest.main), ("prepare", prepare.main), ("fuse", fuse.main),
                          ("label", label.main)):
            exits[stage], log = _call(fn, ["--campaign", name])
            if exits[stage] != 0:
                row["error"] = f"{stage}: " + ([ln for ln in log.splitlines() if ln.strip()] or ["?"])[-1][:300]
                break
        row["stage_exit"] = exits
        row.update(summarise(root, name))
        code, out = _call(cli.main, ["campaign", "list"])
        line = next((ln for ln in out.splitlines() if ln.startswith(name + " ")), "")
        row["campaign_list"] = " ".join(line.split()[3:])
    finally:
        if old is None:
            os.environ.pop("HAARN_ROOT", None)
        else:
            os.environ["HAARN_ROOT"] = old
    return row


def summarise(root: Path, name: str) -> dict[str, Any]:
    """Streams read, rows, salvaged files, fused and labeled rows, skip reasons: from the stages' outputs."""
    import pandas as pd  # lazy: pandas costs ~0.4 s to import; only this summary needs it

    interim = Paths(root).interim(name)
    rep = json.loads((interim / "ingest" / "report.json").read_text())
    fused = interim / "fused.parquet"
    lab = Paths(root).labeled(name)
    metrics = json.loads((lab / "label_metrics.json").read_text()) if (lab / "label_metrics.json").is_file() else {}
    ledger = json.loads((lab / "ledger" / "label.json").read_text()) if (lab / "ledger" / "label.json").is_file() else {}
    return {
        "streams": {s: v["rows"] for s, v in rep["streams"].items()},
        "rows": rep["rows_out"],
        "salvaged": {f["file"]: f["salvaged"].get("messages_recovered") for f in rep["files"] if f.get("salvaged")},
        "quarantined": {q["file"]: q["reason"] for q in rep["quarantined"]},
        "all_zero": sorted({k for f in rep["files"] for k in (f["info"].get("all_zero") or {})}),
        "ingest_skip": rep.get("skipped"),
        "aligned_ticks": int(len(pd.read_parquet(interim / "aligned.parquet"))) if (interim / "aligned.parquet").is_file() else None,
        "fused_rows": int(len(pd.read_parquet(fused))) if fused.is_file() else None,
        "labeled_rows": metrics.get("samples"),
        "label_ledger_balanced": (ledger.get("rows_in") == (ledger.get("rows_out") or 0) + ledger.get("removed_total", 0))
        if ledger else None,
        "skip_reason": metrics.get("skipped"),
    }


def run_corpus(real: Path, base: Path) -> dict[str, Any]:
    root = scratch_repo(base)
    rows = {}
    for i, path in enumerate(corpus_inputs(real), 1):
        rel = str(path.relative_to(real))
        print(f"[{i}] {rel}", file=sys.stderr, flush=True)
        rows[rel] = run_input(path, root, f"corpus{i}")
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="default: reports/metrics/campaigns.json")
    args = ap.parse_args(argv)
    shared = shared_dir() / "data" / "real"
    real = shared if shared.is_dir() else vendored_real_dir()
    with tempfile.TemporaryDirectory(prefix="haarn-corpus-") as tmp:
        rows = run_corpus(real, Path(tmp))
        # No machine paths in a committed report: the corpus and the scratch repository by name only.
        text = json.dumps(rows).replace(str(real) + "/", "").replace(str(Path(tmp).resolve()) + "/repo/", "") \
            .replace(str(Path(tmp)) + "/repo/", "")
        rows = json.loads(text)
    out = Path(args.out) if args.out else Paths().metrics("campaigns")
    doc = {"corpus": "../shared/data/real" if real == shared else "tests/data/real",
           "workflow": "haarn campaign add --no-dvc -> campaign check -> ingest, prepare, fuse, label -> campaign list",
           "inputs": rows}
    atomicio.write_json(out, doc)
    width = max(len(k) for k in rows) + 2
    print(f"{'input':<{width}} add check {'rows':>7} {'fused':>6} {'labeled':>7}  skip reason")
    for k, r in rows.items():
        print(f"{k:<{width}} {r.get('add_exit')!s:<3} {r.get('check_exit')!s:<5} {r.get('rows', '-')!s:>7} "
              f"{r.get('fused_rows', '-')!s:>6} {r.get('labeled_rows', '-')!s:>7}  "
              f"{(r.get('skip_reason') or r.get('error') or '-')[:110]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
