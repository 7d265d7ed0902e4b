"""Stage ``simulate``: params.yaml ``simulation`` -> data/raw/sim/<id>/, data/truth/<id>/, simulate.json.

    python -m pipeline.stages.simulate [--scale X] [--workers N]
"""
from __future__ import annotations

import argparse
import os
import sys
import time

from .. import atomicio
from ..config import Paths, load_params
from ..sim.campaigns import SimConfigError, check_registered, parse_sim_config
from ..prep.timebase import DEFAULT_GRID_RATE_HZ
from ..sim.run import SOC_WINDOW, simulate_all
from ..sim.true_plant import true_plant
from ..vehicles import VehicleError
from ._entry import run_stage_call


def _simulate(scale: float | None, workers: int | None) -> dict:
    paths = Paths()
    params = load_params(paths.root / "params.yaml")
    if scale is not None:
        params.setdefault("simulation", {})["scale"] = scale
    try:
        cfg = parse_sim_config(params)
    except SimConfigError as exc:
        raise SimConfigError(f"params.yaml: {exc}") from exc
    for problem in check_registered(params, cfg):
        print(f"warning: params.yaml {problem}", file=sys.stderr)
    workers = max(1, min(workers or int(params["simulation"].get("workers", 1)), os.cpu_count() or 1))
    t0 = time.perf_counter()
    plant, vehicle_name, draw = true_plant(params, paths.root)
    metrics = simulate_all(cfg, paths.root, plant=plant, workers=workers, vehicle_name=vehicle_name,
                           unit_draw=draw)
    metrics["vehicle"] = vehicle_name
    atomicio.write_json(paths.metrics("simulate"), metrics)
    return {**metrics, "_workers": workers, "_wall_s": time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=None, help="override simulation.scale")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default simulation.workers)")
    args = ap.parse_args(argv)
    return run_stage_call(
        "simulate", lambda: _simulate(args.scale, args.workers), (SimConfigError, VehicleError),
        lambda m: f"simulate: {m['campaigns']} campaigns, {m['files']} files, {m['messages']} messages, "
                  f"{m['samples_20hz']} samples at {DEFAULT_GRID_RATE_HZ:g} Hz ({m['samples_20hz_soc_window']} flight "
                  f"samples in SOC {100 * SOC_WINDOW[0]:g}-{100 * SOC_WINDOW[1]:g} %) in {m['_wall_s']:.1f} s with {m['_workers']} worker(s)")


if __name__ == "__main__":
    sys.exit(main())
