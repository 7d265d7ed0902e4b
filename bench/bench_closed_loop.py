"""Closed-loop simulation speed: simulated seconds per wall second for one controller (the sea-level PID,
4000 m, 10 °C hover at MTOW, full-rate loop: 100 Hz plant, 20 Hz sensors + EKF + controller), median of 3 seeds.
The true plant stands in for the calibrated one so the bench needs no pipeline artifact."""
import statistics
import time


def run() -> dict:
    from pipeline import scenarios as S
    from pipeline.control.pid import PidController
    from pipeline.physics.params import PlantParams

    P = PlantParams()
    sc = S.Scenario("bench", 4000.0, 10.0, 20.0, mass_kg=P.vehicle.mtow_kg)
    S.run(S.Scenario("warm", 4000.0, 10.0, 1.0), PidController(P, 80.0), P, 99, model_params=P)   # JIT, caches
    rates = []
    for seed in range(3):
        t0 = time.perf_counter()
        r = S.run(sc, PidController(P, 80.0), P, seed, model_params=P)
        rates.append(sc.duration_s / (time.perf_counter() - t0))
        assert not r.crashed, r.error
    return {"closed_loop_sim_s_per_s": statistics.median(rates)}


if __name__ == "__main__":
    print(run())
