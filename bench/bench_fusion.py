"""Benchmark of the EKF against filterpy on identical inputs, and of ingest -> prepare -> fuse per flight hour.

Keys: ``ekf_vs_filterpy_ratio`` (production batch kernel steps/s over filterpy's, same inputs, 3-state mode,
gating off, medians of repeats), ``ekf_steps_per_s``.

The online filter of the closed loop. Per 20 Hz tick the closed loop (``harness.run_batch``) advances the EKFs of
all the vehicles of a batch in ONE call, ``harness._Batch._estimate(s)`` (the compiled ``fusion._batch_estimate``:
every filter's step and the loop's read-out). ``ekf_online_vs_filterpy_ratio`` = filterpy's process CPU time per
filter step (``filterpy_cpu_us_per_step``, measured in the same run, same inputs: 3-state mode, gating off) over
the process CPU time of that whole call per member: ``_Batch._estimate`` itself, unchanged, for a batch of
``ekf_online_batch_size`` (30, the closed-loop bench's batch) filters, with the tick's inputs as ``_sense`` hands them
(a fresh ``z_baro`` array; ``gps_alt`` and ``hdop`` rows of the ``(_N_SENSED, members)`` sensed array) and its
outputs new arrays; divided by the members; medians of repeats (``ekf_online_cpu_ns_per_step``;
``ekf_online_batch_call_cpu_us`` the whole call). Process CPU time, because on a shared machine the wall-clock
ratio (``ekf_online_vs_filterpy_wall_ratio``) mostly measures which loop the scheduler preempted more. (Before
2026-12-24 the key timed ``AltitudeEKFBatch.step_packed``, a path the closed loop no longer took.)
``ekf_online_single_vs_filterpy_ratio`` / ``ekf_online_single_cpu_ns_per_step``: one ``AltitudeEKF.step`` call per
filter and tick (the per-member path, ``ekf_online_steps_per_s`` its wall rate).
``filterpy_cpu_us_per_step`` (process CPU time, median), ``fusion_load_average``, ``filterpy_steps_per_s``,
``ingest_to_fusion_s_per_flight_hour`` (ingest + prepare + fuse of one simulated flight, scaled to one hour of
flight) with its parts.
"""
from __future__ import annotations

import copy
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

REPEATS = 5


def _inputs(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    h = 3000 + np.cumsum(rng.normal(0, 0.05, n))
    zb = h + rng.normal(0, 0.3, n)
    zg = h + rng.normal(0, 2, n)
    zg[rng.random(n) < 0.2] = np.nan
    return zb, zg, rng.uniform(0.7, 1.9, n), np.full(n, 0.05)


def _filterpy_steps_per_s(p, zb, zg, hd, dts, cpu: list | None = None) -> float:
    from filterpy.kalman import KalmanFilter

    Hb, Hbg = np.array([[1.0, 0, 0]]), np.array([[1.0, 0, 0], [1.0, 0, 0]])
    times, cpus = [], []
    for _ in range(REPEATS):
        kf = KalmanFilter(dim_x=3, dim_z=2)
        kf.x = np.array([[zb[0]], [0.0], [0.0]])
        kf.P = np.diag([p.p0_h_m2, p.p0_v_m2ps2, p.p0_a_m2ps4])
        t0, c0 = time.perf_counter(), time.process_time()
        for i in range(len(zb)):
            if i:
                dt = dts[i]
                kf.predict(F=np.array([[1, dt, 0.5 * dt * dt], [0, 1, dt], [0, 0, 1]]),
                           Q=np.diag([p.q_h_m2ps, p.q_v_m2ps3, p.q_a_m2ps5]) * dt)
            if np.isfinite(zg[i]):
                sg = p.sigma_gps0_m * max(hd[i], p.hdop_min)
                kf.update(np.array([[zb[i]], [zg[i]]]), R=np.diag([p.sigma_baro_m ** 2, sg * sg]), H=Hbg)
            else:
                kf.update(np.array([[zb[i]]]), R=np.array([[p.sigma_baro_m ** 2]]), H=Hb)
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    if cpu is not None:
        cpu.append(statistics.median(cpus) / len(zb))
    return len(zb) / statistics.median(times)


def _kernel_steps_per_s(p, zb, zg, hd, dts) -> float:
    from pipeline.prep.fusion import _run

    n = len(zb)
    t_s = np.cumsum(dts) - dts[0]
    ok = np.isfinite(zg)
    restart = np.zeros(n, dtype=np.bool_)
    restart[0] = True
    bias0 = np.zeros(n)
    outs = [np.empty(n) for _ in range(4)] + [np.empty(n, dtype=np.int64)]
    _run(t_s, zb, zg, ok, hd, restart, bias0, p.n_state, p.cfg(), p.reset_gap_s, *outs)   # compile / warm
    times = []
    for _ in range(REPEATS):
        t0 = time.perf_counter()
        _run(t_s, zb, zg, ok, hd, restart, bias0, p.n_state, p.cfg(), p.reset_gap_s, *outs)
        times.append(time.perf_counter() - t0)
    return n / statistics.median(times)


def _online_steps_per_s(p, zb, zg, hd, dts, cpu: list | None = None) -> float:
    from pipeline.prep.fusion import AltitudeEKF

    times, cpus = [], []
    for _ in range(REPEATS):
        ekf = AltitudeEKF(p)
        ekf.step(zb[0], zg[0], hd[0], 0.0)
        t0, c0 = time.perf_counter(), time.process_time()
        for i in range(1, len(zb)):
            ekf.step(zb[i], zg[i], hd[i], dts[i])
        times.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    if cpu is not None:
        cpu.append(statistics.median(cpus) / (len(zb) - 1))
    return (len(zb) - 1) / statistics.median(times)


ONLINE_BATCH = 30


def _closed_loop_ticks(zb, zg, hd, batch: int, n: int) -> list[dict]:
    """Per tick the EKF inputs of ``batch`` members as ``harness._Batch._sense`` hands them to ``_estimate``: a dict
    whose ``z_baro`` is a fresh float array (``air_batch.pressure_altitude``'s output) and whose ``gps_alt`` and
    ``hdop`` are rows 2 and 3 of the ``(_N_SENSED, members)`` array ``_read_sensors`` fills. Member k sees the
    inputs shifted by k ticks (different filters, same statistics). Built before the timed loop."""
    from pipeline.closedloop.harness import _N_SENSED

    ticks = []
    for i in range(n):
        sensed = np.full((_N_SENSED, batch), np.nan)
        sensed[2], sensed[3] = zg[i:i + batch], hd[i:i + batch]
        ticks.append(dict(z_baro=np.array(zb[i:i + batch]), gps_alt=sensed[2], hdop=sensed[3], p_meas=sensed[0],
                          baro_temp=sensed[1], amb_t=sensed[8], rh=sensed[9], esc=sensed[4:8], surf=sensed[10]))
    return ticks


def _online_batch_cpu_per_member_step(p, zb, zg, hd, dts, batch: int = ONLINE_BATCH) -> tuple[float, float]:
    """(CPU s per member step, wall s per member step) of the closed loop's EKF call per tick,
    ``harness._Batch._estimate(s)`` itself (the method, unchanged, on an object holding the three attributes it
    reads: ``ekf`` an ``AltitudeEKFBatch`` of ``batch`` filters, ``rows`` the int64 member rows, ``sc.dt_ctrl_s``),
    with the tick's inputs as :func:`_closed_loop_ticks` builds them; its outputs (the altitude estimates and
    vertical speeds, new arrays) are what the loop goes on with."""
    from types import SimpleNamespace

    from pipeline.closedloop.harness import _Batch
    from pipeline.prep.fusion import AltitudeEKFBatch

    dt = float(dts[1])
    if not np.all(dts[1:] == dt):
        raise ValueError("bench_fusion: the closed loop's EKF ticks at one dt_ctrl_s")
    n = len(zb) - batch
    ticks = _closed_loop_ticks(zb, zg, hd, batch, n)
    estimate = _Batch._estimate
    cpus, walls = [], []
    for _ in range(REPEATS):
        loop = SimpleNamespace(ekf=AltitudeEKFBatch(batch, p), rows=np.arange(batch, dtype=np.int64),
                               sc=SimpleNamespace(dt_ctrl_s=dt))
        estimate(loop, ticks[0])
        t0, c0 = time.perf_counter(), time.process_time()
        for s in ticks[1:]:
            hv = estimate(loop, s)
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    steps = (n - 1) * batch
    return statistics.median(cpus) / steps, statistics.median(walls) / steps


def _pipeline_per_flight_hour() -> dict:
    """Simulate one flight into a temporary root, then time ingest, prepare and fuse on it."""
    from pipeline.config import load_params
    from pipeline.prep.fuse import fuse_frame
    from pipeline.prep.ingest import ingest_campaign
    from pipeline.prep.prepare import load_streams, prepare_campaign
    from pipeline.sim.campaigns import parse_sim_config
    from pipeline.sim.run import simulate_all

    params = load_params()
    sim = params["simulation"]["campaigns"]
    cid = next((c for c in ("flight_4000m", *sim) if c in sim and sim[c].get("kind") == "flight"), None)
    if cid is None:
        return {"ingest_to_fusion_s_per_flight_hour": None, "ingest_to_fusion_note": "no simulated flight"}
    p2 = copy.deepcopy(params)
    p2["simulation"]["campaigns"] = {cid: {**sim[cid], "flights": 1}}
    with tempfile.TemporaryDirectory(prefix="bench_fusion_") as tmp:
        root = Path(tmp)
        (root / "dvc.yaml").write_text("stages: {}\n")
        simulate_all(parse_sim_config(p2), root, workers=1, progress=False)
        interim = root / "data" / "interim" / cid
        t0 = time.perf_counter()
        ingest_campaign(root / "data" / "raw" / "sim" / cid, interim, show_progress=False)
        t1 = time.perf_counter()
        res = prepare_campaign(load_streams(interim / "streams"), params, cid)
        t2 = time.perf_counter()
        fuse_frame(res["frame"], params, cid)
        t3 = time.perf_counter()
    flight_s = res["quality"]["ticks_in"] / res["quality"]["rate_hz"]
    scale = 3600.0 / flight_s
    return {"ingest_to_fusion_s_per_flight_hour": (t3 - t0) * scale,
            "ingest_s_per_flight_hour": (t1 - t0) * scale, "prepare_s_per_flight_hour": (t2 - t1) * scale,
            "fuse_s_per_flight_hour": (t3 - t2) * scale, "bench_flight_s": flight_s}


def run() -> dict:
    from pipeline.prep.fusion import FusionParams

    p = FusionParams(bias_mode="calibrated", gate_chi2=0.0)
    zb, zg, hd, dts = _inputs(4000)
    fp_cpu, on_cpu = [], []
    fp = _filterpy_steps_per_s(p, zb, zg, hd, dts, fp_cpu)
    online = _online_steps_per_s(p, zb, zg, hd, dts, on_cpu)
    batch_cpu, batch_wall = _online_batch_cpu_per_member_step(p, zb, zg, hd, dts)
    fp_wall = 1.0 / fp
    ours = _kernel_steps_per_s(p, zb, zg, hd, dts)
    big = _inputs(400_000, seed=1)
    ours_big = _kernel_steps_per_s(p, *big)
    out = {"ekf_vs_filterpy_ratio": ours / fp, "ekf_steps_per_s": ours, "ekf_steps_per_s_400k": ours_big,
           "ekf_online_steps_per_s": online, "filterpy_steps_per_s": fp,
           "ekf_online_vs_filterpy_ratio": round(fp_cpu[0] / batch_cpu, 1),
           "ekf_online_vs_filterpy_wall_ratio": fp_wall / batch_wall,
           "ekf_online_batch_size": ONLINE_BATCH,
           "ekf_online_cpu_ns_per_step": round(batch_cpu * 1e9, 1),
           "ekf_online_batch_call_cpu_us": round(batch_cpu * ONLINE_BATCH * 1e6, 2),
           "ekf_online_single_vs_filterpy_ratio": round(fp_cpu[0] / on_cpu[0], 1),
           "ekf_online_single_cpu_ns_per_step": round(on_cpu[0] * 1e9, 1),
           "filterpy_cpu_us_per_step": round(fp_cpu[0] * 1e6, 2),
           "fusion_load_average": round(os.getloadavg()[0], 2)}
    out.update(_pipeline_per_flight_hour())
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run(), indent=2))
