"""Physics benchmarks: rotor BEMT throughput (label stage) and the closed-loop step (evaluation)."""
from __future__ import annotations

import time

import numpy as np

from pipeline.physics import PlantParams, plant, rotor


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def run() -> dict:
    params = PlantParams()
    rng = np.random.default_rng(0)
    n = 100_000
    om, pitch = rng.uniform(1500, 5000, n), rng.uniform(0, 30, n)
    rotor.rotor_loads(om[:10], pitch[:10], 0.8, -5.0, params.rotor)          # compile / load the kernel cache
    t_big = _median_time(lambda: rotor.rotor_loads(om, pitch, 0.8, -5.0, params.rotor), 3)
    env = plant.Environment.isa(4000.0)
    state = plant.PlantState.initial(params, alt_m=4000.0, temp_c=env.temp_c, ground_alt_m=4000.0)
    cmd = plant.Command(duty=0.5, pitch_cmd_deg=10.0, current_limit_a=80.0)

    def steps():
        s = state
        for _ in range(200):
            s, _ = plant.step(s, cmd, env, 0.01, params)

    t_step = _median_time(steps, 5) / 200
    return {
        "physics_rotor_us_per_point_station": t_big / n / params.rotor.n_stations * 1e6,
        "physics_rotor_s_per_million_points": t_big / n * 1e6,
        "physics_step_us": t_step * 1e6,
    }


if __name__ == "__main__":
    print(run())
