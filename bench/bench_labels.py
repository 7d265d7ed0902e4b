"""Labeling throughput at the default grid (labels.LabelConfig from params.yaml), on 2000+ random states."""
from __future__ import annotations

import time

import numpy as np

from pipeline import labels
from pipeline.config import load_params
from pipeline.physics import atmosphere
from pipeline.physics.params import PlantParams


def _states(n: int, seed: int = 0) -> labels.LabelInputs:
    rng = np.random.default_rng(seed)
    isa = atmosphere.isa(rng.uniform(0.0, 5500.0, n))
    temp = isa.temp_k - 273.15 + rng.uniform(-10.0, 15.0, n)
    rho = np.asarray(atmosphere.air_density(isa.pressure_pa, temp, rng.uniform(10.0, 90.0, n)))
    return labels.LabelInputs(rng.uniform(20.0, 55.0, n) * 9.80665 / 6.0 * rng.uniform(0.9, 1.15, n), rho, temp,
                              temp + rng.uniform(0.0, 60.0, n), rng.uniform(40.0, 50.0, n),
                              rng.uniform(1500.0, 3500.0, n))


def run(n: int = 4000, repeats: int = 3) -> dict:
    config = labels.LabelConfig.from_params(load_params().get("labels"))
    config = labels.replace(config, audit_samples=0)
    params = PlantParams()     # the throughput does not depend on the numbers, only on the equations
    labels.rotor_table(params, config)          # the table is built once per stage: not part of the rate
    inp = _states(n)
    rates, stats = [], {}
    for _ in range(repeats):
        t0 = time.perf_counter()
        _, stats = labels.label_all(inp, params, config, progress=False)
        rates.append(n / (time.perf_counter() - t0))
    return {"labels_per_s": float(np.median(rates)), "grid_domega_rpm": float(stats["domega_rpm"]),
            "grid_ddelta_deg": float(config.pitch_step_deg), "labels_workers": config.workers}


if __name__ == "__main__":
    print(run())
