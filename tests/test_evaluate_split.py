"""The evaluation split in two stages (issue 15): ``evaluate_baselines`` flies the model-independent controllers once,
``evaluate`` reuses their runs and flies only the HAARN controllers — and the outputs are those of one run of
everything (a reduced stage, compared key by key), with no baseline member flown twice."""
import dataclasses
import json
import pickle

import pandas as pd
import pytest

from pipeline.evaluation import baselines as EB
from pipeline.evaluation import schedule as ES
from pipeline.evaluation.run import run_stage
from pipeline.physics.params import PlantParams
from tests.test_evaluate_metrics import tiny_models

LEAP = {"settle_s": 2.0, "leap_s": 10.0, "burst_s": 0.5}
PARAMS = {"seed": 2, "evaluate": {
    "seeds": 1, "workers": 2, "gust_sigma_mps": 0.2, "guard": {"deadline_ms": float("inf")},
    "table1": {"duration_s": 3.0, "steady_from_s": 1.5}, "table2": {"hover_s": 0.5, "step_s": 1.0},
    "table3": {"duration_s": 15.0, "leap": LEAP},
    "sweep": {"altitudes_m": [0, 4000], "duration_s": 3.0, "steady_from_s": 1.5, "leap": LEAP},
    "faults": {"duration_s": 5.0, "start_s": 1.0, "length_s": 3.0},
    "envelope": {"rig_s": 1.5, "rig_steady_from_s": 0.75, "mass_step_kg": 8.0, "alt_step_m": 4500.0,
                 "thermal_duration_s": 15.0, "thermal_mass_step_kg": 12.0, "seeds": 1, "leap": LEAP}}}
#: Figures that are wall-clock measurements (they differ between any two runs of the same stage) and the reuse
#: bookkeeping, which only the split run has.
TIMING = {"wall_s", "_wall_s", "_cpu_s", "reuse"}


def _timing(key: str) -> bool:
    return key in TIMING or key.startswith("inference_ms")      # Table 4's host inference times


def _strip(obj):
    if isinstance(obj, dict):
        return {k: _strip(v) for k, v in obj.items() if not _timing(k)}
    if isinstance(obj, list):
        return [_strip(v) for v in obj]
    return obj


def _diff(a, b, path=""):
    """Paths where two JSON trees differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{path}.{k} (only one side)" for k in set(a) ^ set(b)]
        for k in set(a) & set(b):
            out += _diff(a[k], b[k], f"{path}.{k}")
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _diff(x, y, f"{path}[{i}]")]
    return [] if a == b else [path]


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    """The reduced evaluation once whole, once split (baselines stage, then the stage reusing its store)."""
    P = PlantParams()
    models = tiny_models()
    whole = tmp_path_factory.mktemp("whole")
    split = tmp_path_factory.mktemp("split")
    store = split / "data" / "evaluation" / "baselines.pkl"
    base = EB.run_baselines(split, PARAMS, out=store, calibrated=P, true_params=P)
    run_stage(whole, PARAMS, models=models, calibrated=P, true_params=P, out_root=whole, mlflow_log=False)
    run_stage(split, PARAMS, models=models, calibrated=P, true_params=P, out_root=split, mlflow_log=False,
              reuse=store)
    read = lambda root: json.loads((root / "reports" / "metrics" / "evaluate.json").read_text())  # noqa: E731
    return read(whole), read(split), base, store, whole, split


def test_split_evaluation_equals_the_whole_one(both):
    whole, split, _, _, whole_root, split_root = both
    assert whole["crashed_runs"] == 0 and whole["runs"] > 0
    assert set(whole["by_altitude"]) == set(ES.CONTROLLERS)
    diffs = _diff(_strip(whole), _strip(split))
    assert not diffs, diffs[:20]
    tables = sorted((whole_root / "reports" / "evaluation").glob("*.csv"))
    assert tables
    for f in tables:      # the report's tables too (the host inference-time columns aside)
        a, b = pd.read_csv(f), pd.read_csv(split_root / "reports" / "evaluation" / f.name)
        keep = [c for c in a.columns if not _timing(str(c))]
        pd.testing.assert_frame_equal(a[keep], b[keep], obj=f.name)


def test_split_evaluation_flies_each_baseline_member_once(both):
    _, split, base, store, _, _ = both
    reuse = split["reuse"]
    assert reuse["used"] is True
    assert reuse["baseline_members_flown"] == 0, reuse                       # all came from the store
    assert set(reuse["members_flown"]) == set(ES.HAARN_CONTROLLERS), reuse     # the models: flown here
    assert reuse["members_reused"] > 0
    with open(store, "rb") as fh:
        runs = pickle.load(fh)["runs"]
    assert len(runs) == base["runs"] > 0
    assert {c for _, c, _ in runs} == set(EB.BASELINE_CONTROLLERS)            # no model's run in the store
    # every stored run was used: the envelope's grid and the schedule asked for exactly these members
    assert reuse["members_reused"] >= len(runs)


def test_a_store_of_other_settings_is_not_used(tmp_path):
    path = tmp_path / "baselines.pkl"
    EB.save_store(path, EB.RunStore("other-settings", {("k", "pid", 0): object()}), {"wall_s": 1.0})
    store, why = EB.load_store(path, "these-settings")
    assert store.runs == {} and "other" in why
    store, why = EB.load_store(path, "other-settings")
    assert len(store.runs) == 1 and why is None and store.meta["wall_s"] == 1.0
    with pytest.raises(FileNotFoundError, match="evaluate_baselines"):
        EB.load_store(tmp_path / "missing.pkl", "x")


def test_fingerprint_sees_controller_settings_not_scheduling():
    P = PlantParams()
    cfg = ES.stage_config(PARAMS)
    fp = EB.fingerprint(cfg, P, P, 2, {})
    assert EB.fingerprint({**cfg, "workers": 1, "batched": False}, P, P, 2, {}) == fp
    assert EB.fingerprint({**cfg, "static_current_limit_a": 70.0}, P, P, 2, {}) != fp
    assert EB.fingerprint(cfg, P, P, 3, {}) != fp
    assert EB.fingerprint(cfg, P, P, 2, {"q_alt": 1.0}) != fp
    other = PlantParams(rotor=dataclasses.replace(P.rotor, chord_m=P.rotor.chord_m * 1.01))
    assert EB.fingerprint(cfg, P, other, 2, {}) != fp and EB.fingerprint(cfg, other, P, 2, {}) != fp
