"""Benchmark: ROS 2 bags (``rosbags``) written and ingested, against the simulator's JSON MCAP of the same flight.

One simulated flight file (the largest under ``data/raw/sim/flight_*``, else a 50 s flight simulated here) is
written as a ROS 2 bag in MCAP and sqlite3 storage (``pipeline.ros2_export``) and each is ingested with the
campaign stage's function (``pipeline.prep.ingest.ingest_campaign``); the JSON MCAP is ingested the same way.
Keys: ``write_msgs_per_s.<storage>``, ``ingest_msgs_per_s.<storage>``, ``ingest_msgs_per_s.json_mcap``
(bag messages / s and JSON messages / s, medians of ``REPEATS``), ``ros2_vs_json_ingest_ratio.<storage>``
(time to ingest the JSON MCAP / time to ingest the bag: < 1 means the bag is slower), ``bag_messages``.
"""
from __future__ import annotations

import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

REPEATS = 3


def _flight(tmp: Path) -> tuple[Path, dict]:
    """(JSON flight file, its manifest) from data/raw/sim, else simulated here."""
    from pipeline.config import load_params, repo_root

    sims = sorted((repo_root() / "data" / "raw" / "sim").glob("flight_*/flight_*.mcap"),
                  key=lambda p: p.stat().st_size)
    if sims:
        return sims[-1], yaml.safe_load((sims[-1].parent / "campaign.yaml").read_text(encoding="utf-8"))
    from pipeline.physics.plant import PlantParams
    from pipeline.sim import sensors
    from pipeline.sim.campaigns import FlightCampaign, parse_sim_config
    from pipeline.sim.flight import simulate_flight
    from pipeline.sim.manifests import flight_manifest
    from pipeline.sim.writers import write_mcap

    cfg = parse_sim_config(load_params(repo_root() / "params.yaml"))
    site = {"name": "bench-4000", "alt_m": 4000.0, "lat_deg": 33.99, "lon_deg": 107.76}
    spec = FlightCampaign("bench_ros2", site=site, mass_kg=50.0, flights=1, soc_start=(0.74, 0.74),
                          soc_stop=0.62, max_duration_s=60.0)
    res = simulate_flight(spec, 0, cfg, PlantParams().replace(vehicle={"mass_kg": 50.0}),
                          sensors.sensor_specs(cfg.sensors), np.random.SeedSequence([389, 18]), 1_750_000_000 * 10**9)
    path = tmp / "sim" / f"{res.session}.mcap"
    write_mcap(path, res.channels)
    return path, flight_manifest("bench_ros2", "bench", site, 50.0, 6)


def _ingest_seconds(folder: Path, out: Path) -> float:
    from pipeline.prep.ingest import ingest_campaign

    times = []
    for _ in range(REPEATS):
        shutil.rmtree(out, ignore_errors=True)
        t = time.perf_counter()
        ingest_campaign(folder, out, show_progress=False)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def run() -> dict:
    from pipeline.io import propose_manifest
    from pipeline.io.manifest import dump_manifest
    from pipeline.io.ros2_bag import open_bag
    from pipeline.ros2_export import _json_channels, flight_messages, write_bag

    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        src, manifest = _flight(tmp)
        js = tmp / "json"
        js.mkdir()
        shutil.copy(src, js / src.name)
        manifest = dict(manifest, files=[{"path": src.name, "format": "mcap"}])
        (js / "campaign.yaml").write_text(dump_manifest(manifest), encoding="utf-8")
        n_json = sum(len(c["log"]) for c in _json_channels(src).values())
        t_json = _ingest_seconds(js, tmp / "out_json")
        out: dict = {"write_msgs_per_s": {}, "ingest_msgs_per_s": {"json_mcap": n_json / t_json},
                     "ros2_vs_json_ingest_ratio": {}, "source": src.name, "json_messages": n_json}
        for storage in ("mcap", "sqlite3"):
            t = time.perf_counter()
            msgs = flight_messages(_json_channels(src), -30.0)
            folder = tmp / storage
            write_bag(folder / src.stem, msgs, storage)
            out["write_msgs_per_s"][storage] = len(msgs) / (time.perf_counter() - t)
            n_bag = open_bag(folder / src.stem).messages
            prop = propose_manifest(folder, "flight")
            prop.pop("notes")
            prop["vehicle"] = manifest.get("vehicle", {})
            (folder / "campaign.yaml").write_text(dump_manifest(prop), encoding="utf-8")
            t_bag = _ingest_seconds(folder, tmp / f"out_{storage}")
            out["ingest_msgs_per_s"][storage] = n_bag / t_bag
            out["ros2_vs_json_ingest_ratio"][storage] = t_json / t_bag
            out["bag_messages"] = n_bag
    return out


if __name__ == "__main__":
    import json
    print(json.dumps(run(), indent=2))
