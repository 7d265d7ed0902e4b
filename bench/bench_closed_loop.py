"""Closed-loop simulation speed: simulated seconds per wall second for one controller (the sea-level PID,
4000 m, 10 °C hover at MTOW, full-rate loop: 100 Hz plant, 20 Hz sensors + EKF + controller), median of 3 seeds,
through the per-run loop ``harness.run`` (``closed_loop_sim_s_per_s``); and the same hover for a batch of
30 vehicles (30 seeds — the size of one evaluation work unit, 6 controllers x 5 seeds) through
``harness.run_batch``, as vehicle-seconds simulated per wall second (``closed_loop_batched_sim_s_per_s``,
median of 3 repeats; ``closed_loop_batch_speedup`` = batched / per-run, same process).
``closed_loop_batched_sim_s_per_cpu_s`` and ``closed_loop_sim_s_per_cpu_s``: the same per process CPU second (on a
shared machine the wall rate mostly measures the other jobs; ``closed_loop_load_average`` the 1-min load average at
the end).
The true plant stands in for the calibrated one so the bench needs no pipeline artifact.

The learned controllers (``closed_loop_batched_haarn_*``, only when ``models/`` holds the trained HAARN): the same
hover, a batch of 30 ``haarn_fp32`` (resp. ``haarn_int8``) vehicles built as the evaluation builds them
(``evaluation.controllers.build_controller`` with params.yaml's ``evaluate`` section), vehicle-seconds per CPU
second, median of 3 repeats: ``..._fp32_sim_s_per_cpu_s`` with the FP32 network as it is flown
(``control.haarn.RowwiseFp32``: one call per tick for the batch), ``..._fp32_torch_sim_s_per_cpu_s`` with the torch
module itself (not batch-invariant: one single-row call per vehicle and tick, the path before 2026-12-24),
``..._int8_sim_s_per_cpu_s`` the INT8 integer reference."""
import os
import statistics
import time

BATCH = 30
HAARN_SIM_S = 10.0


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
    out = {"closed_loop_sim_s_per_s": single, "closed_loop_batched_sim_s_per_s": batch,
           "closed_loop_batched_sim_s_per_cpu_s": statistics.median(batched_cpu),
           "closed_loop_sim_s_per_cpu_s": statistics.median(rates_cpu),
           "closed_loop_batch_size": BATCH, "closed_loop_batch_speedup": batch / single}
    out.update(haarn_batched(P))
    out["closed_loop_load_average"] = round(os.getloadavg()[0], 2)
    return out


def haarn_batched(P, repeats: int = 3, seconds: float = HAARN_SIM_S) -> dict:
    """The learned controllers' batched figures (module docstring); {} without the trained models."""
    from pipeline.closedloop import harness as S
    from pipeline.config import Paths, load_params, repo_root
    from pipeline.evaluation import controllers as C
    from pipeline.evaluation.schedule import stage_config

    root = repo_root()
    m = Paths(root).models
    if not all((m / f).exists() for f in ("haarn_fp32.pt", "haarn_paper_fp32.pt", "haarn_int8")):
        return {}
    import torch
    torch.set_num_threads(1)                                # as in the evaluation's workers
    cfg = stage_config(load_params(root / "params.yaml"))
    try:
        flown, plain = C.load_models(root), C.load_models(root, torch=True)
    except TypeError:                                       # a commit before RowwiseFp32: the torch modules only
        flown = plain = C.load_models(root)
    sc = S.Scenario("bench_haarn", 4000.0, 10.0, seconds, mass_kg=P.vehicle.mtow_kg)
    out = {}
    for key, models, name in (("fp32", flown, "haarn_fp32"), ("fp32_torch", plain, "haarn_fp32"),
                              ("int8", flown, "haarn_int8")):
        S.run_batch(S.Scenario("warm", 4000.0, 10.0, 0.5, mass_kg=P.vehicle.mtow_kg),
                    [(C.build_controller(name, cfg, P, P, models, P.vehicle.mtow_kg), 99)], P, model_params=P)
        cpu = []
        for rep in range(repeats):
            members = [(C.build_controller(name, cfg, P, P, models, P.vehicle.mtow_kg), 1000 * rep + k)
                       for k in range(BATCH)]
            c0 = time.process_time()
            res = S.run_batch(sc, members, P, model_params=P)
            cpu.append(BATCH * sc.duration_s / (time.process_time() - c0))
            assert not any(r.crashed for r in res), [r.error for r in res if r.crashed]
        out[f"closed_loop_batched_haarn_{key}_sim_s_per_cpu_s"] = statistics.median(cpu)
    return out


if __name__ == "__main__":
    print(run())
