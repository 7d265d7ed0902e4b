"""How long the simulator takes to write the default campaigns, and ten times as much data.

``simulate_default_s`` runs ``simulate_all`` at ``simulation.scale`` of params.yaml, ``simulate_10x_s`` at ten
times that scale, both into temporary roots with the worker count of params.yaml. One run each (the 10x run
alone takes minutes); ``simulate_10x_ratio`` = 10x / default, measured in the same run.
"""
from __future__ import annotations

import copy
import os
import tempfile
import time
from pathlib import Path

from pipeline.config import load_params
from pipeline.sim.campaigns import parse_sim_config
from pipeline.sim.run import simulate_all


def _time_simulation(params: dict, scale: float, workers: int) -> float:
    p = copy.deepcopy(params)
    p["simulation"]["scale"] = scale
    cfg = parse_sim_config(p)
    with tempfile.TemporaryDirectory(prefix="haarn-bench-sim-") as tmp:
        t0 = time.perf_counter()
        simulate_all(cfg, Path(tmp), workers=workers)
        return time.perf_counter() - t0


def run() -> dict:
    params = load_params()
    scale = float(params["simulation"].get("scale", 1.0))
    workers = max(1, min(int(params["simulation"].get("workers", 1)), os.cpu_count() or 1))
    default_s = _time_simulation(params, scale, workers)
    tenfold_s = _time_simulation(params, 10 * scale, workers)
    return {"simulate_default_s": round(default_s, 2), "simulate_10x_s": round(tenfold_s, 2),
            "simulate_10x_ratio": round(tenfold_s / default_s, 2)}
