"""Closed-loop simulation speed: simulated seconds per wall second for one controller (PID, 4000 m hover)."""
import statistics
import time


def run() -> dict:
    from pipeline import scenarios as S
    from pipeline.control.pid import PidController
    from pipeline.physics.params import PlantParams

    P = PlantParams()
    sc = S.Scenario("bench", 4000.0, 10.0, 10.0)
    rates = []
    for seed in range(3):
        t0 = time.perf_counter()
        S.run(sc, PidController(P, 80.0), P, seed, model_params=P)
        rates.append(sc.duration_s / (time.perf_counter() - t0))
    return {"closed_loop_sim_s_per_s": statistics.median(rates)}
