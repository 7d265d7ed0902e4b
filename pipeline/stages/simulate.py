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
from ..sim.campaigns import SimConfigError, parse_sim_config
from ..sim.run import simulate_all
from ..sim.true_plant import true_plant
from ..simulate import check_registered
from ..vehicles import VehicleError


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", type=float, default=None, help="override simulation.scale")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default simulation.workers)")
    args = ap.parse_args(argv)
    paths = Paths()
    params = load_params(paths.root / "params.yaml")
    if args.scale is not None:
        params.setdefault("simulation", {})["scale"] = args.scale
    try:
        cfg = parse_sim_config(params)
    except SimConfigError as exc:
        print(f"params.yaml: {exc}", file=sys.stderr)
        return 2
    for problem in check_registered(params, cfg):
        print(f"warning: params.yaml {problem}", file=sys.stderr)
    workers = args.workers or int(params["simulation"].get("workers", 1))
    workers = max(1, min(workers, os.cpu_count() or 1))
    t0 = time.perf_counter()
    try:
        plant, vehicle_name, draw = true_plant(params, paths.root)
    except VehicleError as exc:
        print(f"simulate: {exc}", file=sys.stderr)
        return 2
    metrics = simulate_all(cfg, paths.root, plant=plant, workers=workers, vehicle_name=vehicle_name,
                           unit_draw=draw)
    metrics["vehicle"] = vehicle_name
    atomicio.write_json(paths.metrics("simulate"), metrics)
    print(f"simulate: {metrics['campaigns']} campaigns, {metrics['files']} files, {metrics['messages']} messages, "
          f"{metrics['samples_20hz']} samples at 20 Hz ({metrics['samples_20hz_soc_window']} flight samples in "
          f"SOC 65-75 %) in {time.perf_counter() - t0:.1f} s with {workers} worker(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
