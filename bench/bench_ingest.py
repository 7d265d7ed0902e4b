"""Benchmark: raw MCAP messages per second through ``pipeline.prep.ingest`` vs a bare ``mcap`` iteration
with ``json.loads`` per message, on the same file (medians of repeats, measured in the same run).

``ingest_vs_bare_mcap_ratio`` = ingest rate / bare rate (goal >= 1.0). The ingest time covers the whole
campaign stage (manifest, read, decode, convert, sort, validate, write Parquet + reports); the reader-only
rate is reported beside it. Uses the largest MCAP under data/raw/sim if present, else a generated one.
"""
from __future__ import annotations

import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path

REPEATS = 3


def _bare(path: Path) -> int:
    from mcap.reader import make_reader

    n = 0
    with open(path, "rb") as f:
        for _schema, _channel, message in make_reader(f).iter_messages():
            json.loads(message.data)
            n += 1
    return n


def _campaign(tmp: Path) -> tuple[Path, Path]:
    from pipeline.config import repo_root

    sims = sorted((repo_root() / "data" / "raw" / "sim").glob("*/*.mcap"), key=lambda p: p.stat().st_size)
    if sims and (sims[-1].parent / "campaign.yaml").is_file():
        src = sims[-1]
        folder = tmp / "campaign"
        folder.mkdir()
        shutil.copy(src.parent / "campaign.yaml", folder / "campaign.yaml")
        shutil.copy(src, folder / src.name)
        text = (folder / "campaign.yaml").read_text(encoding="utf-8")
        import yaml
        m = yaml.safe_load(text)
        m["files"] = [{"path": src.name, "format": "mcap"}]
        (folder / "campaign.yaml").write_text(yaml.safe_dump(m, sort_keys=False), encoding="utf-8")
        return folder, folder / src.name
    from pipeline.io.synthetic import write_flight_campaign

    folder = write_flight_campaign(tmp / "campaign", n_sessions=1, duration_s=120.0, n_motors=6)
    return folder, folder / "flight_00.mcap"


def run() -> dict:
    from pipeline.prep.ingest import ingest_campaign
    from pipeline.io import load_manifest
    from pipeline.io.mcap_reader import read_mcap

    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        folder, mcap_file = _campaign(tmp)
        manifest = load_manifest(folder)
        bare, full, reader = [], [], []
        n_msg = _bare(mcap_file)  # warm-up (page cache, imports)
        ingest_campaign(folder, tmp / "out", show_progress=False)
        for _ in range(REPEATS):
            t0 = time.perf_counter()
            _bare(mcap_file)
            bare.append(n_msg / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            ingest_campaign(folder, tmp / "out", show_progress=False)
            full.append(n_msg / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            read_mcap(mcap_file, manifest)
            reader.append(n_msg / (time.perf_counter() - t0))
    bare_rate = statistics.median(bare)
    ingest_rate = statistics.median(full)
    return {
        "ingest_vs_bare_mcap_ratio": ingest_rate / bare_rate,
        "ingest_mcap_msgs_per_s": ingest_rate,
        "ingest_mcap_reader_msgs_per_s": statistics.median(reader),
        "bare_mcap_json_msgs_per_s": bare_rate,
        "ingest_bench_messages": n_msg,
    }


if __name__ == "__main__":
    print(json.dumps(run(), indent=2))
