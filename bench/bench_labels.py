"""Labeling throughput at the default grid (``LabelConfig`` from params.yaml: Δδ 0.1°, 2 workers, chunks of
1000) on ``N`` random states (0-5500 m, ±ISA, hover to heavy load), through ``pipeline.labels.search.label_all``
as the label stage runs it (its thread pool included), median of ``REPEATS``.

Keys: ``labels_per_s`` (wall), ``labels_cpu_s`` (CPU seconds of one run: this process and its pool workers,
``os.times``), ``labels_per_cpu_s`` (labels per CPU second: what one free core does), ``labels_load_average``
(1-min load average during the runs: the wall rate is shared with whatever else the machine runs),
``grid_domega_rpm``, ``grid_ddelta_deg``, ``labels_workers``.
"""
from __future__ import annotations

import os
import time
from dataclasses import replace

import numpy as np

from pipeline.labels.problem import LabelConfig, LabelInputs
from pipeline.labels.search import label_all
from pipeline.labels.table import rotor_table
from pipeline.config import load_params
from pipeline.physics import atmosphere
from pipeline.physics.params import PlantParams


def _states(n: int, seed: int = 0) -> LabelInputs:
    rng = np.random.default_rng(seed)
    isa = atmosphere.isa(rng.uniform(0.0, 5500.0, n))
    temp = isa.temp_k - 273.15 + rng.uniform(-10.0, 15.0, n)
    rho = np.asarray(atmosphere.air_density(isa.pressure_pa, temp, rng.uniform(10.0, 90.0, n)))
    return LabelInputs(rng.uniform(20.0, 55.0, n) * 9.80665 / 6.0 * rng.uniform(0.9, 1.15, n), rho, temp,
                       temp + rng.uniform(0.0, 60.0, n), rng.uniform(40.0, 50.0, n),
                       rng.uniform(1500.0, 3500.0, n))


N = 20_000
REPEATS = 3


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def run(n: int = N, repeats: int = REPEATS) -> dict:
    config = LabelConfig.from_params(load_params().get("labels"))
    config = replace(config, audit_samples=0)
    params = PlantParams()     # the throughput does not depend on the numbers, only on the equations
    rotor_table(params, config)          # the table is built once per stage: not part of the rate
    inp = _states(n)
    label_all(inp.take(slice(0, 200)), params, replace_workers(config, 1), progress=False)   # JIT warm-up
    rates, cpus, loads, stats = [], [], [], {}
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), _cpu()
        _, stats = label_all(inp, params, config, progress=False)
        rates.append(n / (time.perf_counter() - t0))
        cpus.append(_cpu() - c0)
        loads.append(os.getloadavg()[0])
    cpu = float(np.median(cpus))
    return {"labels_per_s": float(np.median(rates)), "labels_cpu_s": round(cpu, 3),
            "labels_per_cpu_s": float(n / cpu) if cpu > 0 else None,
            "labels_load_average": round(float(np.median(loads)), 2), "labels_bench_samples": n,
            "grid_domega_rpm": float(stats["domega_rpm"]),
            "grid_ddelta_deg": float(config.pitch_step_deg), "labels_workers": config.workers}


def replace_workers(config, workers: int):
    return replace(config, workers=workers)


if __name__ == "__main__":
    print(run())
