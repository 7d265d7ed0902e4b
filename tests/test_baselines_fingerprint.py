"""What the baselines store depends on (issue 15): ``evaluate_baselines`` flies only the model-independent
controllers, so a setting only the HAARN controllers read (``baselines.HAARN_ONLY_KEYS``) neither changes its
fingerprint nor reruns it under DVC, while every setting a baseline run reads does — and the stage imports no torch.
"""
import math
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import yaml

from pipeline.evaluation import baselines as EB
from pipeline.evaluation import schedule as ES
from pipeline.physics.params import PlantParams

ROOT = Path(__file__).resolve().parents[1]
LEAP = {"settle_s": 1.0, "leap_s": 5.0, "burst_s": 0.5}
#: A very short evaluation (one seed, one worker, sub-second scenarios, a two-point envelope grid), faults flown by
#: a baseline too, so that every kind of baseline run is in the store.
PARAMS = {"seed": 2, "evaluate": {
    "seeds": 1, "workers": 1,
    "table1": {"duration_s": 1.0, "steady_from_s": 0.5}, "table2": {"hover_s": 0.3, "step_s": 0.5},
    "table3": {"duration_s": 4.0, "leap": LEAP},
    "sweep": {"altitudes_m": [4000], "duration_s": 1.0, "steady_from_s": 0.5, "leap": LEAP},
    "faults": {"duration_s": 1.5, "start_s": 0.5, "length_s": 0.5, "controllers": ["haarn_fp32", "pid"]},
    "envelope": {"rig_s": 1.0, "rig_steady_from_s": 0.5, "mass_step_kg": 8.0, "alt_step_m": 4500.0,
                 "thermal_duration_s": 4.0, "thermal_mass_step_kg": 12.0, "seeds": 1, "leap": LEAP}}}
#: Each HAARN-only key at a non-default value.
HAARN_CHANGED = {"haarn_omega_source": "rotor_map", "haarn_current_limit": "instantaneous", "haarn_demand_cap": "none",
                 "guard": {"deadline_ms": 5.0}, "haarn_thermal": {"trigger": "off"}}


def _params(over: dict) -> dict:
    return {**PARAMS, "evaluate": ES.merge(PARAMS["evaluate"], over)}


def _fp(over: dict | None = None, seed: int = 2) -> str:
    P = PlantParams()
    return EB.fingerprint(ES.stage_config(_params(over or {})), P, P, seed, {})


def test_haarn_only_keys_are_settings_of_the_stage():
    assert set(EB.HAARN_ONLY_KEYS) == set(HAARN_CHANGED)
    for k, v in HAARN_CHANGED.items():
        assert ES.DEFAULTS[k] != v, k                       # the test changes every one of them
    ES.stage_config(_params(HAARN_CHANGED))                 # and the changed values are valid ones


@pytest.mark.parametrize("key", sorted(HAARN_CHANGED))
def test_a_haarn_only_key_leaves_the_fingerprint_unchanged(key):
    assert _fp({key: HAARN_CHANGED[key]}) == _fp()


def test_which_haarn_controllers_fly_the_faults_leaves_it_unchanged():
    assert _fp({"faults": {"controllers": ["haarn_int8", "pid"]}}) == _fp()
    assert _fp({"faults": {"controllers": ["pid"]}}) == _fp()
    assert _fp({"faults": {"controllers": ["haarn_fp32"]}}) != _fp()      # pid's fault runs are no longer made


@pytest.mark.parametrize("over", [
    {"seeds": 2}, {"static_current_limit_a": 70.0}, {"dt_plant_s": 0.005}, {"gust_sigma_mps": 0.1},
    {"lookup_altitudes_m": [0, 2000, 4000, 6000]}, {"table1": {"duration_s": 2.0}}, {"table2": {"step_fraction": 0.7}},
    {"table3": {"threshold_c": 80.0}}, {"sweep": {"altitudes_m": [0]}}, {"faults": {"baro_spike_pa": 2000.0}},
    {"envelope": {"mass_step_kg": 4.0}}, {"envelope": {"closed_loop": False}}], ids=lambda o: next(iter(o)))
def test_a_baseline_setting_changes_the_fingerprint(over):
    assert _fp(over) != _fp()


def test_the_scheduling_keys_and_the_seed():
    assert _fp({"workers": 2, "batched": False}) == _fp()
    assert _fp(seed=3) != _fp()


def _same_runs(a: dict, b: dict) -> None:
    assert a.keys() == b.keys() and a
    for k in a:
        ra, rb = a[k], b[k]
        pd.testing.assert_frame_equal(ra.ticks, rb.ticks, obj=str(k))
        for f in ("scenario", "controller", "seed", "fallback_events", "fallback_ticks", "crashed", "error",
                  "conflicts", "inference_ms", "bound"):
            assert getattr(ra, f) == getattr(rb, f), (k, f)
        for f in ("protection_s", "ff_thrust_deficit_pct"):
            x, y = getattr(ra, f), getattr(rb, f)
            assert x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y)), (k, f)


def test_the_store_is_reused_across_haarn_settings_and_its_runs_do_not_change(tmp_path):
    """The stage flown twice, once with every HAARN-only key changed: the same runs, the same fingerprint, and the
    evaluate stage's load path (``load_store`` with the fingerprint of its own settings) takes the store; with a
    baseline setting changed it refuses it."""
    P = PlantParams()
    a, b = tmp_path / "a.pkl", tmp_path / "b.pkl"
    EB.run_baselines(tmp_path, PARAMS, out=a, calibrated=P, true_params=P)
    EB.run_baselines(tmp_path, _params(HAARN_CHANGED), out=b, calibrated=P, true_params=P)
    sa, why = EB.load_store(a, _fp(HAARN_CHANGED))
    assert why is None and sa.runs
    assert {c for _, c, _ in sa.runs} == set(EB.BASELINE_CONTROLLERS)
    assert any(c == "pid" for _, c, _ in sa.runs) and len({k for k, _, _ in sa.runs}) > 5   # faults, envelope too
    sb, why = EB.load_store(b, _fp())
    assert why is None
    _same_runs(sa.runs, sb.runs)
    for over in ({"seeds": 2}, {"static_current_limit_a": 70.0}):
        store, why = EB.load_store(a, _fp(over))
        assert store.runs == {} and why


def _evaluate_keys(params_over: list) -> set:
    return {p for p in params_over if isinstance(p, str) and p.split(".")[0] == "evaluate"}


def test_dvc_params_of_the_baselines_stage_are_the_evaluate_keys_but_the_haarn_only_ones():
    """DVC reruns evaluate_baselines iff a key it lists changes. It refuses to run a stage listing a key params.yaml
    lacks, so the list is params.yaml's own `evaluate` keys, HAARN-only ones left out."""
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text(encoding="utf-8"))["stages"]
    listed = stages["evaluate_baselines"]["params"]
    present = yaml.safe_load((ROOT / "params.yaml").read_text(encoding="utf-8"))["evaluate"]
    assert "evaluate" not in listed
    assert _evaluate_keys(listed) == {f"evaluate.{k}" for k in present
                                     if k not in EB.HAARN_ONLY_KEYS + EB.SCHEDULING_KEYS}
    assert {"seed", "fusion", "simulation.vehicle", "vehicles.${simulation.vehicle}"} <= set(listed)
    assert "evaluate" in stages["evaluate"]["params"]           # the whole evaluation still sees every key


def test_the_stage_imports_no_torch():
    code = "import sys, pipeline.stages.evaluate_baselines; print(sorted(m for m in sys.modules if m == 'torch'))"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout + out.stderr
