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

    def steps(step_fn=plant.step, n_steps=200):
        s = state
        for _ in range(n_steps):
            s, _ = step_fn(s, cmd, env, 0.01, params)

    steps()                                                                  # compile / self-check once
    t_step = _median_time(steps, 5) / 200
    t_ref = _median_time(lambda: steps(plant._step_reference, 50), 3) / 50

    # a batch of independent vehicles (seeds x controllers), shape (n_batch, n_rotors)
    n_batch, n_rot = 64, params.vehicle.n_rotors
    batch_state = plant.PlantState(np.tile(state.omega_rpm + 2500.0, (n_batch, 1)),
                                   np.tile(state.pitch_deg, (n_batch, 1)), np.tile(state.motor_temp_c, (n_batch, 1)),
                                   np.tile(state.esc_temp_c, (n_batch, 1)), np.linspace(0.5, 1.0, n_batch),
                                   np.full(n_batch, 4000.0), np.zeros(n_batch), 0.0, np.zeros(n_batch), 4000.0)
    batch_cmd = plant.Command(rng.uniform(0.4, 0.6, (n_batch, n_rot)), 10.0, 80.0)

    def batch_steps():
        s = batch_state
        for _ in range(20):
            s, _ = plant.step(s, batch_cmd, env, 0.01, params)

    batch_steps()
    t_batch = _median_time(batch_steps, 5) / 20
    return {
        "physics_rotor_us_per_point_station": t_big / n / params.rotor.n_stations * 1e6,
        "physics_rotor_s_per_million_points": t_big / n * 1e6,
        "physics_step_us": t_step * 1e6,
        "physics_step_reference_us": t_ref * 1e6,        # the numpy reference, same run (before/after)
        "physics_step_batch_us_per_rotor": t_batch / (n_batch * n_rot) * 1e6,
    }


if __name__ == "__main__":
    print(run())
