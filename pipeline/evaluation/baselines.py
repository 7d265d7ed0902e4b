"""The model-independent half of the evaluation (issue 15): the runs of the baseline controllers (PID, lookup,
autopilot, oracle), flown once by the stage ``evaluate_baselines`` and reused by ``evaluate``.

Why. The baselines read no model: their runs depend only on the scenarios, the seeds, the calibrated and true
plants and the fusion settings. In one ``evaluate`` they were ~half of its closed-loop work (the oracle's
exhaustive pitch search is the most expensive controller), yet they reran every time a new model was trained.

How. A closed-loop member's result does not depend on the batch it is flown in (``harness.run_batch``:
bit-identical to :func:`harness.run`, tests/test_closed_loop_batch.py, tests/test_control_haarn.py). So the work
units ``(scenario, [(controller, seed), ...])`` the evaluation asks :func:`runner.run_batches` for — Table 1-3, the
sweep, the faults and the envelope's test points — can be served member by member from a store of earlier runs:

* ``evaluate_baselines`` runs the schedule and the envelope for :data:`BASELINE_CONTROLLERS` only and
  :func:`record` s every run into ``data/evaluation/baselines.pkl`` (``RunResult`` s keyed by the scenario's
  fields, the controller and the seed, with a fingerprint of everything else a run depends on);
* ``evaluate`` (``run.run_stage(reuse=...)``) runs the whole evaluation as before; every member found in the
  store is taken from it, the others (the HAARN controllers; a baseline run the store lacks) are flown. The
  figures, tables and evaluate.json are then those of one run of everything (tested:
  tests/test_evaluate_split.py compares the two).

A store made with other settings (its fingerprint differs) is not used: everything is flown, and ``evaluate``
says so. ``evaluate.json.reuse`` counts the members reused and flown.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import pickle
import time
from pathlib import Path
from typing import Any, Iterator

from .. import atomicio
from ..config import Paths
from ..control import load_calibrated
from ..physics.params import PlantParams
from ..sim.true_plant import simulated_vehicle, true_plant as _sim_true_plant
from ..vehicles import calibrated_path
from . import runner
from .controllers import Models
from .envelope import envelope
from .schedule import CONTROLLERS, HAARN_CONTROLLERS, stage_config

#: The controllers whose runs do not depend on a trained model.
BASELINE_CONTROLLERS = tuple(c for c in CONTROLLERS if c not in HAARN_CONTROLLERS)
STORE_VERSION = 1
#: Settings of the stage that change how the runs are scheduled, not what they compute.
SCHEDULING_KEYS = ("workers", "batched")
#: ``evaluate`` settings only the HAARN controllers read (``controllers.build_controller``: the guard and the three
#: modes of ``HaarnController``): no baseline run depends on them, so they are not in the fingerprint, and the stage's
#: DVC params (dvc.yaml, tested) list every other key of params.yaml's ``evaluate`` section, not these.
HAARN_ONLY_KEYS = ("guard", "haarn_omega_source", "haarn_current_limit", "haarn_demand_cap", "haarn_thermal")


def plants(root: Path, params: dict, calibrated: PlantParams | None = None,
           true_params: PlantParams | None = None) -> tuple[PlantParams, PlantParams]:
    """(calibrated, true) plants of the closed loop: it flies the simulated vehicle's production unit (issue 12),
    controlled from its calibration; the given ones where given."""
    calibrated = calibrated or load_calibrated(calibrated_path(simulated_vehicle(params), root))
    if true_params is None:
        true_params = _sim_true_plant(params, root)[0]
    return calibrated, true_params or PlantParams()


def baselines_path(root: Path) -> Path:
    return Paths(root).evaluation_baselines


def scenario_key(sc) -> str:
    """The scenario's identity: a hash of all its fields (name, air, durations, faults, leaps, step, table…)."""
    text = json.dumps(dataclasses.asdict(sc), sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def fingerprint(cfg: dict, calibrated: PlantParams, true_params: PlantParams, base_seed: int,
                fusion: dict | None) -> str:
    """Everything besides the scenario, controller and seed that a baseline run depends on, and which baseline runs
    the stage makes: ``cfg`` without the scheduling and the HAARN-only keys, the fault cases' controllers cut to the
    baselines among them (which HAARN controllers fly the faults changes no baseline run)."""
    cfg = {k: v for k, v in cfg.items() if k not in SCHEDULING_KEYS + HAARN_ONLY_KEYS}
    if isinstance(cfg.get("faults"), dict):
        cfg["faults"] = {**cfg["faults"], "controllers": [c for c in cfg["faults"].get("controllers", ())
                                                          if c in BASELINE_CONTROLLERS]}
    text = json.dumps({"cfg": cfg, "seed": int(base_seed), "fusion": fusion or {}, "calibrated": repr(calibrated),
                       "true": repr(true_params), "version": STORE_VERSION}, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


@dataclasses.dataclass
class RunStore:
    """Runs by (scenario key, controller, seed); ``reused`` / ``flown`` count the members served and run."""

    fingerprint: str
    runs: dict = dataclasses.field(default_factory=dict)
    reused: int = 0
    meta: dict = dataclasses.field(default_factory=dict)      # the baselines stage's wall_s, controllers
    flown: dict = dataclasses.field(default_factory=dict)     # controller -> members flown

    def counts(self) -> dict[str, Any]:
        return {"members_reused": self.reused, "members_flown": dict(sorted(self.flown.items())),
                "baseline_members_flown": sum(v for k, v in self.flown.items() if k in BASELINE_CONTROLLERS)}


@contextlib.contextmanager
def reusing(store: RunStore, record: bool = False) -> Iterator[RunStore]:
    """While active, :func:`runner.run_batches` serves each member found in ``store`` and flies only the others
    (a unit left with none is not run); with ``record``, the members it flies are added to ``store``.

    Implemented by wrapping ``runner.run_batches`` for the duration (the runner and the envelope call it through
    the module), so neither needs to know about the store."""
    original = runner.run_batches

    def run_batches(units: list, label: str, every_share: int, workers: int) -> list:
        keys = [scenario_key(sc) for sc, _ in units]
        todo, where = [], []
        for u, ((sc, pairs), k) in enumerate(zip(units, keys)):
            missing = [(name, seed) for name, seed in pairs if (k, name, seed) not in store.runs]
            if missing:
                todo.append((sc, missing))
                where.append(u)
        done = original(todo, label, every_share, workers) if todo else []
        fresh: dict = {}
        for u, (sc, missing), res in zip(where, todo, done):
            for (name, seed), r in zip(missing, res):
                fresh[(keys[u], name, seed)] = r
                store.flown[name] = store.flown.get(name, 0) + 1
        out = []
        for (sc, pairs), k in zip(units, keys):
            row = []
            for name, seed in pairs:
                if (k, name, seed) in fresh:
                    row.append(fresh[(k, name, seed)])
                else:
                    row.append(store.runs[(k, name, seed)])
                    store.reused += 1
            out.append(row)
        if record:
            store.runs.update(fresh)
        return out

    runner.run_batches = run_batches
    try:
        yield store
    finally:
        runner.run_batches = original


def load_store(path: Path, expected_fingerprint: str) -> tuple[RunStore, str | None]:
    """The store at ``path`` if it was made with the same settings, else an empty one and why not."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing (run `dvc repro evaluate_baselines`)")
    with open(path, "rb") as fh:
        data = pickle.load(fh)      # our own stage's output (a DVC-tracked file), not user input
    if data.get("version") != STORE_VERSION or data.get("fingerprint") != expected_fingerprint:
        return RunStore(expected_fingerprint), (f"{path} was made with other evaluate/fusion/plant settings: "
                                                "every run is flown")
    return RunStore(expected_fingerprint, dict(data["runs"]),
                    meta={k: v for k, v in data.items() if k not in ("runs", "fingerprint", "version")}), None


def save_store(path: Path, store: RunStore, meta: dict) -> None:
    payload = {"version": STORE_VERSION, "fingerprint": store.fingerprint, "runs": store.runs, **meta}
    atomicio.write_bytes(path, pickle.dumps(payload, protocol=pickle.HIGHEST_PROTOCOL))


def run_baselines(root: Path, params: dict, quick: bool = False, overrides: dict | None = None,
                  out: Path | None = None, calibrated: PlantParams | None = None,
                  true_params: PlantParams | None = None) -> dict:
    """The stage ``evaluate_baselines``: the schedule and the envelope of :data:`BASELINE_CONTROLLERS`, every run
    recorded into ``out`` (default ``data/evaluation/baselines.pkl``); returns a summary."""
    cfg = stage_config(params, quick, overrides)
    calibrated, true_params = plants(root, params, calibrated, true_params)
    seed, fusion = int(params.get("seed", 0)), params.get("fusion") or {}
    store = RunStore(fingerprint(cfg, calibrated, true_params, seed, fusion))
    models = Models(None, None, None)
    t0 = time.perf_counter()
    with reusing(store, record=True):
        runner.run_all(cfg, calibrated, true_params, models, seed, fusion, controllers=BASELINE_CONTROLLERS,
                       workers=int(cfg["workers"]), batched=bool(cfg["batched"]))
        envelope(cfg, calibrated, true_params, models, seed, fusion, int(cfg["workers"]),
                 controllers=BASELINE_CONTROLLERS)
    wall = time.perf_counter() - t0
    save_store(out or baselines_path(root), store, {"wall_s": wall, "controllers": list(BASELINE_CONTROLLERS)})
    return {"runs": len(store.runs), "wall_s": wall}
