"""Simulate campaigns end to end: raw files + manifest under ``data/raw/sim/<id>/``, truth under
``data/truth/<id>/``. Work is split into units (one flight, or one chamber campaign) that may run in
worker processes; every unit draws from its own seed, so the result does not depend on the schedule.
"""
from __future__ import annotations

import shutil
import zlib
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import procutil
from .. import truth as truth_store
from ..config import Paths
from ..physics.params import PlantParams
from . import chamber, flight, manifests, sensors, writers
from .campaigns import FlightCampaign, SimConfig, session_rng
from .clocks import ClockModel
from ..progress import progress as _progress
from ..prep.filters import FilterParams
from ..prep.timebase import DEFAULT_GRID_RATE_HZ, NS_PER_S

# The expected-count metrics (``samples_20hz``, ``samples_20hz_soc_window``: the keys keep the paper's 20 Hz) use
# the pipeline's DEFAULT SOC window and grid rate (FilterParams, timebase), not params.yaml's: simulate does not
# depend on the filters/align params, so that editing them does not re-simulate.
_SOC = FilterParams()
SOC_WINDOW = ((_SOC.soc_center_pct - _SOC.soc_halfwidth_pct) / 100.0,
              (_SOC.soc_center_pct + _SOC.soc_halfwidth_pct) / 100.0)
DAY_NS = 86_400 * NS_PER_S
CLOCK_MODEL_TEXT = ("publish_time - t_true = offset_ns + drift_ppm*1e-6*(t_true - t_ref_ns); "
                    "log_time - t_true = latency_ns + Exp(latency_jitter_ns) (+ spike_ns*U(0.5,1.5) with "
                    "probability spike_prob), made non-decreasing per stream (FIFO); t_true is the FC clock")


def raw_dir(root: Path, cid: str) -> Path:
    return Paths(root).sim_raw / cid


def n_flights(spec: FlightCampaign, scale: float) -> int:
    return max(1, int(round(spec.flights * scale)))


def flight_t0_ns(cfg: SimConfig, cid: str, index: int) -> int:
    """FC clock at a flight's start: campaign day (stable from the id) + two hours per sortie."""
    day = zlib.crc32(cid.encode("utf-8")) % 60
    return cfg.epoch_ns + day * DAY_NS + index * 7_200 * NS_PER_S


def _flight_unit(args) -> dict[str, Any]:
    cid, spec, index, cfg, plant_dict, root = args
    params = PlantParams.from_dict(plant_dict)
    specs = sensors.sensor_specs(cfg.sensors)
    seq = np.random.SeedSequence([cfg.seed, zlib.crc32(cid.encode("utf-8")), index])
    res = flight.simulate_flight(spec, index, cfg, params, specs, seq, flight_t0_ns(cfg, cid, index))
    path = raw_dir(root, cid) / f"{res.session}.mcap"
    writers.write_mcap(path, res.channels, metadata={"campaign": cid, "session": res.session,
                                                     "generator": "haarn simulator"})
    return {"session": res.session, "truth": res.truth, "info": res.info, "messages": res.n_messages,
            "stamps": res.stamps,
            "files": [path.name], "duration_s": res.info["duration_s"]}


def _chamber_unit(args) -> dict[str, Any]:
    cid, spec, index, cfg, plant_dict, root = args
    params = PlantParams.from_dict(plant_dict)
    specs = sensors.sensor_specs(cfg.sensors)
    runs = chamber.simulate_campaign(spec, cfg.scale, params, specs, lambda i: session_rng(cfg.seed, cid, i),
                                     conditions={index})
    frames, infos, files, rows, dur = [], {}, [], 0, 0.0
    single = ClockModel().to_dict()
    for session, cols, truth, info in runs:
        path = raw_dir(root, cid) / "runs" / f"{session}.csv"
        rows += writers.write_stand_csv(path, cols)
        files.append(f"runs/{path.name}")
        frames.append(truth)
        info = dict(info, t0_ns=0, clocks={"stand": {**single, "t_ref_ns": 0}})
        infos[session] = info
        dur += info["duration_s"]
    return {"chamber": True, "truth": pd.concat(frames, ignore_index=True), "infos": infos, "rows": rows,
            "files": files, "duration_s": dur, "n_sessions": len(runs)}


def _samples_20hz(duration_s: float) -> int:
    return int(np.floor(duration_s * DEFAULT_GRID_RATE_HZ + 1e-9))


def simulate_all(cfg: SimConfig, root: Path, plant: PlantParams | None = None, workers: int = 1,
                 clean: bool = True, progress: bool | None = None, vehicle_name: str | None = None,
                 unit_draw: dict | None = None) -> dict[str, Any]:
    """Simulate every campaign of ``cfg`` under ``root``; return the metrics dict. ``vehicle_name`` goes into
    each manifest's ``vehicle.name`` and ``unit_draw`` (the production unit's deviations) into the truth."""
    root = Path(root)
    plant = plant or PlantParams()
    if clean:
        for folder in (Paths(root).sim_raw, Paths(root).truth_root):
            if folder.exists():
                shutil.rmtree(folder)
    units: list[tuple[str, Any, tuple]] = []
    for cid, spec in cfg.campaigns.items():
        if isinstance(spec, FlightCampaign):
            pdict = plant.replace(vehicle={"mass_kg": float(spec.mass_kg)}).to_dict()
            for i in range(n_flights(spec, cfg.scale)):
                units.append((cid, _flight_unit, (cid, spec, i, cfg, pdict, root)))
        else:       # one unit per chamber condition (its repeats), for balance across workers
            for i in range(len(spec.grid_conditions())):
                units.append((cid, _chamber_unit, (cid, spec, i, cfg, plant.to_dict(), root)))
    if workers > 1 and len(units) > 1:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("fork"),
                                 initializer=procutil.die_with_parent,
                                 initargs=procutil.pool_initargs()) as pool:
            futures = [pool.submit(fn, args) for _cid, fn, args in units]
            results = [f.result() for f in _progress(futures, "simulate unit", every=max(1, len(futures) // 20),
                                                     enabled=progress is not False)]
    else:
        results = [fn(args) for _cid, fn, args in _progress(units, "simulate unit", every=max(1, len(units) // 20),
                                                             enabled=progress is not False)]

    by_campaign: dict[str, Any] = {}
    for cid, spec in cfg.campaigns.items():
        mine = [r for (c, _fn, _a), r in zip(units, results) if c == cid]
        by_campaign[cid] = _finish_campaign(cid, spec, cfg, plant, root, mine, vehicle_name, unit_draw)
    totals = {k: sum(m[k] for m in by_campaign.values())
              for k in ("files", "messages", "mcap_messages", "csv_rows", "sessions", "samples_20hz",
                        "samples_20hz_soc_window")}
    return {"campaigns": len(by_campaign), **totals, "scale": cfg.scale, "seed": cfg.seed,
            "by_campaign": by_campaign}


def _finish_campaign(cid: str, spec, cfg: SimConfig, plant: PlantParams, root: Path,
                     results: list[dict], vehicle_name: str | None = None,
                     unit_draw: dict | None = None) -> dict[str, Any]:
    folder = raw_dir(root, cid)
    if isinstance(spec, FlightCampaign):
        params = plant.replace(vehicle={"mass_kg": float(spec.mass_kg)})
        man = manifests.flight_manifest(cid, spec.description, spec.site, spec.mass_kg, params.vehicle.n_rotors)
        sessions = {r["session"]: r["info"] for r in results}
        truth = pd.concat([r["truth"] for r in results], ignore_index=True)
        mcap_messages, csv_rows = sum(r["messages"] for r in results), 0
        files = [f for r in results for f in r["files"]]
        durations = [r["duration_s"] for r in results]
        soc = truth["soc_frac"].to_numpy()
        in_win = int(np.sum((soc >= SOC_WINDOW[0]) & (soc <= SOC_WINDOW[1])))
        soc_window_20hz = _samples_20hz(in_win / cfg.truth_rate_hz)
    else:
        params = plant
        rig = {"type": "environmental chamber, single motor + propeller on a six-axis load cell",
               "esc": "speed-controlled", "supply": f"bench supply {spec.supply_v:g} V",
               "load_cell": "resolution 0.1 N, accuracy 0.5 %", "motor_temp": "PT1000 class A on the housing",
               "daq_rate_hz": spec.rate_hz, "protocol": spec.protocol,
               "speed_column": "mechanical rpm (stand configured with the motor's pole count)"}
        man = manifests.chamber_manifest(cid, spec.description, spec.site, rig)
        sessions = {k: v for r in results for k, v in r["infos"].items()}
        truth = pd.concat([r["truth"] for r in results], ignore_index=True)
        files = [f for r in results for f in r["files"]]
        mcap_messages, csv_rows = 0, sum(r["rows"] for r in results)
        durations = [info["duration_s"] for info in sessions.values()]
        soc_window_20hz = 0
    if vehicle_name:
        man["vehicle"] = {"name": vehicle_name, **man.get("vehicle", {})}
    manifests.write_manifest(folder, man)
    meta = {"vehicle": vehicle_name, "unit_draw": dict(unit_draw or {}),"campaign": cid, "kind": spec.kind, "seed": cfg.seed, "scale": cfg.scale, "site": dict(spec.site),
            "plant": params.to_dict(), "clock_model": CLOCK_MODEL_TEXT,
            "truth_rate_hz": cfg.truth_rate_hz if spec.kind == "flight" else spec.rate_hz,
            "sessions": sessions}
    truth_store.write_truth(Paths(root).truth(cid), meta, truth)
    stamps = [r["stamps"] for r in results if r.get("stamps") is not None]
    if stamps:                  # clock faults: the true instant of each faulted message (issue 14)
        truth_store.write_stamps(Paths(root).truth(cid), pd.concat(stamps, ignore_index=True))
    return {"kind": spec.kind, "files": len(files), "sessions": len(sessions),
            "mcap_messages": mcap_messages, "csv_rows": csv_rows, "messages": mcap_messages + csv_rows,
            "duration_s": round(float(sum(durations)), 3),
            "samples_20hz": int(sum(_samples_20hz(d) for d in durations)),
            "samples_20hz_soc_window": soc_window_20hz}
