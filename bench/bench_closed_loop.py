"""Closed-loop simulation speed: simulated seconds per wall second for one controller (the sea-level PID,
4000 m, 10 °C hover at MTOW, full-rate loop: 100 Hz plant, 20 Hz sensors + EKF + controller), median of 3 seeds,
through the per-run loop ``harness.run`` (``closed_loop_sim_s_per_s``); and the same hover for a batch of
30 vehicles (30 seeds — the size of one evaluation work unit, 6 controllers x 5 seeds) through
``harness.run_batch``, as vehicle-seconds simulated per wall second (``closed_loop_batched_sim_s_per_s``,
median of 3 repeats; ``closed_loop_batch_speedup`` = batched / per-run, same process).
``closed_loop_batched_sim_s_per_cpu_s`` and ``closed_loop_sim_s_per_cpu_s``: the same per process CPU second (on a
shared machine the wall rate mostly measures the other jobs; ``closed_loop_load_average`` the 1-min load average at
the end).
The true plant stands in for the calibrated one so the bench needs no pipeline artifact."""
import os
import statistics
import time

BATCH = 30


def run() -> dict:
    from pipeline.closedloop import harness as S
    from pipeline.control.pid import PidController
    from pipeline.physics.params import PlantParams

    P = PlantParams()
    sc = S.Scenario("bench", 4000.0, 10.0, 20.0, mass_kg=P.vehicle.mtow_kg)
    S.run(S.Scenario("warm", 4000.0, 10.0, 1.0), PidController(P, 80.0), P, 99, model_params=P)   # JIT, caches
    rates, rates_cpu = [], []
    for seed in range(3):
        t0, c0 = time.perf_counter(), time.process_time()
        r = S.run(sc, PidController(P, 80.0), P, seed, model_params=P)
        rates.append(sc.duration_s / (time.perf_counter() - t0))
        rates_cpu.append(sc.duration_s / (time.process_time() - c0))
        assert not r.crashed, r.error
    batched, batched_cpu = [], []
    for rep in range(3):
        members = [(PidController(P, 80.0), 1000 * rep + k) for k in range(BATCH)]
        t0, c0 = time.perf_counter(), time.process_time()
        res = S.run_batch(sc, members, P, model_params=P)
        batched.append(BATCH * sc.duration_s / (time.perf_counter() - t0))
        batched_cpu.append(BATCH * sc.duration_s / (time.process_time() - c0))
        assert not any(r.crashed for r in res)
    single, batch = statistics.median(rates), statistics.median(batched)
    return {"closed_loop_sim_s_per_s": single, "closed_loop_batched_sim_s_per_s": batch,
            "closed_loop_batched_sim_s_per_cpu_s": statistics.median(batched_cpu),
            "closed_loop_sim_s_per_cpu_s": statistics.median(rates_cpu),
            "closed_loop_batch_size": BATCH, "closed_loop_batch_speedup": batch / single,
            "closed_loop_load_average": round(os.getloadavg()[0], 2)}


if __name__ == "__main__":
    print(run())
