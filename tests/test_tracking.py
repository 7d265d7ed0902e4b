"""MLflow as its users know it (issue 13), read back through the MLflow client on a temporary store.

One small training (synthetic data, 2 epochs) plus its INT8 quantization is the fixture; a second training
runs as a DVC experiment would (``DVC_EXP_NAME`` set). Tests never touch the user's store
(``HAARN_MLFLOW_URI`` points at the test's folder; conftest.py)."""
from __future__ import annotations

import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline import atomicio, track, tracking
from pipeline.learn import train
from pipeline.reports import summary
from pipeline.learn import model as model_module

REPO = Path(__file__).resolve().parent.parent
ALTS = [0, 1000, 2000, 3000, 4000]
CONTROLLERS = ["haarn_fp32", "haarn_int8", "pid"]


def _by_altitude(offset: float = 0.0) -> dict:
    """An evaluate.json ``by_altitude`` section (values are made up: this tests logging, not physics)."""
    out = {}
    for k, c in enumerate(CONTROLLERS):
        out[c] = {str(a): {"ete_g_per_w": 8.0 - a / 2000 + 0.1 * k + offset, "ete_g_per_w_ci95": 0.0123456,
                           "thrust_loss_pct": 0.5 * k + a / 4000, "motor_temp_peak_c": 40.0 + a / 250 + k}
                  for a in ALTS}
    return out


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """A project root with a tracked training + INT8 quantization, and a second training made 'in a dvc exp'."""
    from pipeline.deploy import quantize

    root = tmp_path_factory.mktemp("repo")
    old = {k: os.environ.get(k) for k in ("HAARN_MLFLOW_URI", "DVC_EXP_NAME")}
    os.environ["HAARN_MLFLOW_URI"] = f"sqlite:///{root / 'mlflow.db'}"
    try:
        splits = train.synthetic_dataset(900, seed=3)
        params = {"seed": 389, "train": {"epochs": 2, "batch_size": 128}, "quantize": {"check_c": False}}
        train.run_stage(root, params, splits=splits)
        quantize.run_stage(root, params, splits=splits)
        first = json.loads((root / "models/haarn_run.json").read_text())
        os.environ["DVC_EXP_NAME"] = "throwaway-exp"
        exp_root = tmp_path_factory.mktemp("exp")
        train.run_stage(exp_root, {"seed": 390, "train": {"epochs": 2, "batch_size": 128}}, splits=splits)
        second = json.loads((exp_root / "models/haarn_run.json").read_text())
        os.environ.pop("DVC_EXP_NAME")
        yield root, splits, first, second
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@pytest.fixture
def client(store):
    from mlflow import MlflowClient

    root = store[0]
    os.environ["HAARN_MLFLOW_URI"] = f"sqlite:///{root / 'mlflow.db'}"
    return MlflowClient(tracking_uri=os.environ["HAARN_MLFLOW_URI"])


def test_store_is_the_project_from_a_dvc_experiment_copy(tmp_path, monkeypatch):
    monkeypatch.delenv("HAARN_MLFLOW_URI")
    project = tmp_path / "proj"
    inside = project / ".dvc" / "tmp" / "exps" / "tmpab12cd"
    inside.mkdir(parents=True)
    assert tracking.store_root(inside) == project.resolve()
    assert tracking.tracking_uri(inside) == f"sqlite:///{project.resolve() / 'mlflow.db'}"
    assert tracking.store_root(project) == project.resolve()
    monkeypatch.setenv("HAARN_MLFLOW_URI", "sqlite:////elsewhere/x.db")
    assert tracking.tracking_uri(inside) == "sqlite:////elsewhere/x.db"


def test_git_dirty_ignores_dvc_lock_and_dvc_outputs(tmp_path):
    def git(*a):
        subprocess.run(["git", *a], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "dvc.lock").write_text("schema: '2.0'\nstages:\n  s:\n    outs:\n    - path: reports/m.json\n")
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports/m.json").write_text("{}")
    (tmp_path / "params.yaml").write_text("a: 1\n")
    git("add", ".")
    git("-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "x")
    assert tracking.git_state(tmp_path)[1] is False
    (tmp_path / "dvc.lock").write_text("schema: '2.0'\nstages:\n  s:\n    outs:\n    - path: reports/m.json\n# new\n")
    (tmp_path / "reports/m.json").write_text('{"b": 2}')
    assert tracking.git_state(tmp_path)[1] is False          # what DVC rewrites is not "dirty"
    (tmp_path / "params.yaml").write_text("a: 2\n")
    commit, dirty = tracking.git_state(tmp_path)
    assert dirty is True and len(commit) == 40


def test_runs_named_tagged_parent_with_fp32_and_int8_children(store, client):
    root, splits, first, _ = store
    fp32 = client.get_run(first["run_id"])
    parent = client.get_run(first["parent_run_id"])
    assert fp32.data.tags["mlflow.parentRunId"] == parent.info.run_id
    assert fp32.info.run_name == f"train fp32 {tracking.file_md5(root / 'models/haarn_fp32.pt')[:7]}"
    assert parent.info.run_name.startswith("haarn ")
    kids = client.search_runs([fp32.info.experiment_id],
                              filter_string=f"tags.mlflow.parentRunId = '{parent.info.run_id}'")
    assert sorted(k.data.tags["haarn.kind"] for k in kids) == ["fp32", "int8"]
    for key in ("git.commit", "git.dirty", "dvc.exp_name", "params.hash"):
        assert key in fp32.data.tags, key
    assert fp32.data.tags["dvc.exp_name"] == "workspace"
    # the rows the fit saw, beside the split sizes (no train.augment here: the logged training split itself)
    assert fp32.data.params["rows.train_fit"] == fp32.data.params["rows.train"] == str(len(splits["train"]))
    assert fp32.data.params["rows.train_augmented"] == "0"
    assert fp32.data.tags["params.hash"] == tracking.params_hash(
        {"seed": 389, "train": {"epochs": 2, "batch_size": 128}, "quantize": {"check_c": False}},
        ("seed", "train", "tracking"))
    int8 = next(k for k in kids if k.data.tags["haarn.kind"] == "int8")
    arts = {a.path for a in client.list_artifacts(int8.info.run_id, "haarn_int8")}
    assert {"haarn_int8/haarn_int8.c", "haarn_int8/haarn_int8.h"} <= arts
    versions = client.search_model_versions("name='haarn_int8'")
    assert [v.run_id for v in versions] == [int8.info.run_id]


def test_signature_and_input_example_name_the_models_own_columns(store, client):
    import mlflow.pyfunc

    root, splits, first, _ = store
    model = mlflow.pyfunc.load_model(first["model_uri"])
    cols = [c.name for c in model.metadata.get_input_schema().inputs]
    assert cols == list(model_module.INPUT_COLUMNS)             # from the model, units in the names
    assert [c.name for c in model.metadata.get_output_schema().inputs] == list(model_module.TARGET_COLUMNS)
    local = client.download_artifacts(first["run_id"], "haarn/input_example.json", str(root / "dl"))
    example = json.loads(Path(local).read_text())
    assert example["columns"] == cols
    x = splits["test"][cols].iloc[:4].astype(np.float32)
    pred = model.predict(x)
    predictor = model_module.load_haarn(root / "models/haarn_fp32.pt")
    np.testing.assert_allclose(np.asarray(pred, np.float64), predictor(x.to_numpy()), rtol=1e-5, atol=1e-4)


def test_champion_moves_only_by_rule_or_promote(store, client):
    root, _, first, second = store
    champ = client.get_model_version_by_alias("haarn", "champion")
    assert champ.run_id == first["run_id"]                      # first model: no champion yet
    assert second["champion"] is False                          # the dvc experiment did not move it
    assert client.get_run(second["run_id"]).data.tags["dvc.exp_name"] == "throwaway-exp"
    # the rule itself: strictly better on the champion metric, outside experiments
    cfg = tracking.TrackingConfig()
    mine = client.get_run(first["run_id"]).data.metrics["test.omega_rmse_rpm"]
    assert tracking.decide_champion(client, cfg, {"test.omega_rmse_rpm": mine - 1})[0] is True
    assert tracking.decide_champion(client, cfg, {"test.omega_rmse_rpm": mine})[0] is False
    assert tracking.decide_champion(client, tracking.TrackingConfig("never"), {"test.omega_rmse_rpm": 0.0})[0] is False
    with pytest.raises(ValueError, match="champion_rule"):
        tracking.TrackingConfig.from_params({"tracking": {"champion_rule": "sometimes"}})
    # explicit promotion by run name, through the CLI
    from pipeline.cli import main

    name = client.get_run(second["run_id"]).info.run_name
    assert main(["promote", name]) == 0
    assert client.get_model_version_by_alias("haarn", "champion").run_id == second["run_id"]
    assert main(["promote", "no-such-run"]) == 2
    assert main(["promote", first["parent_run_id"]]) == 0       # parent id: its FP32 and INT8 versions
    assert client.get_model_version_by_alias("haarn", "champion").run_id == first["run_id"]
    assert str(client.get_model_version_by_alias("haarn_int8", "champion").version) == "1"


def _write_evaluation(root: Path, by: dict) -> None:
    atomicio.write_json(root / "reports/metrics/evaluate.json", {"by_altitude": by, "scenarios": {}})
    ev = root / "reports/evaluation"
    atomicio.write_text(ev / "table1.csv", "controller,ete_g_per_w\npid,6.3\nhaarn_fp32,6.0\n")


def test_track_logs_cached_evaluation_onto_the_model_runs_once(store, client):
    root, _, first, _ = store
    _write_evaluation(root, _by_altitude())
    written = track.run_stage(root)
    assert set(written) == {"fp32", "int8", "parent"}
    run_id = first["run_id"]
    local = client.download_artifacts(run_id, "evaluation/by_altitude.json", str(root / "dl1"))
    table = json.loads(Path(local).read_text())
    df = pd.DataFrame(table["data"], columns=table["columns"])
    assert list(df.columns[:5]) == ["controller", "alt_m", "ete_g_per_w", "thrust_loss_pct", "motor_temp_peak_c"]
    assert sorted(df.controller.unique()) == CONTROLLERS and len(df) == len(CONTROLLERS) * len(ALTS)
    assert df["ete_g_per_w_ci95"].iloc[0] == 0.01235                   # 4 significant digits
    hist = client.get_metric_history(run_id, "by_alt.ete_g_per_w")     # the run's own model, against altitude
    assert [m.step for m in sorted(hist, key=lambda m: m.step)] == ALTS
    want = _by_altitude()["haarn_fp32"]
    assert all(abs(m.value - want[str(m.step)]["ete_g_per_w"]) < 1e-3 for m in hist)
    int8_hist = client.get_metric_history(written["int8"], "by_alt.ete_g_per_w")
    assert all(abs(m.value - _by_altitude()["haarn_int8"][str(m.step)]["ete_g_per_w"]) < 1e-3 for m in int8_hist)
    assert len(client.get_metric_history(run_id, "by_alt.pid.motor_temp_peak_c")) == len(ALTS)
    arts = {a.path for a in client.list_artifacts(run_id, "evaluation")}
    assert {"evaluation/by_altitude.png", "evaluation/table1.json"} <= arts
    # idempotent: the same evaluation again (the evaluate stage and then track) adds nothing
    assert track.run_stage(root) == {}
    assert len(client.get_metric_history(run_id, "by_alt.ete_g_per_w")) == len(ALTS)
    # a new evaluation replaces the table (not appended)
    _write_evaluation(root, _by_altitude(offset=1.0))
    assert "fp32" in track.run_stage(root)
    local = client.download_artifacts(run_id, "evaluation/by_altitude.json", str(root / "dl2"))
    assert len(json.loads(Path(local).read_text())["data"]) == len(CONTROLLERS) * len(ALTS)


def test_headline_metrics_are_few_and_hold_no_timings():
    heads = summary.headline(REPO / "reports" / "metrics")
    if not heads:
        pytest.skip("reports/metrics/*.json not present in this checkout")
    keys = [f"{s}.{k}" for s, v in heads.items() for k in v]
    assert 10 <= len(keys) <= 60, len(keys)
    import re

    timing = re.compile(r"(wall|seconds|per_s$|_ms_median|inference|latency|_us\b)")
    assert not [k for k in keys if timing.search(k)], keys
    full = json.loads((REPO / "reports/metrics/labels.json").read_text()) if (REPO / "reports/metrics/labels.json").is_file() else {}
    if "labels_per_s" in full:                     # a timing in the full file stays out of the headline
        assert "labels.labels_per_s" not in keys


def test_wide_plot_tables_have_one_column_per_controller():
    tidy = tracking.altitude_table(_by_altitude())
    w = summary.wide(tidy, "alt_m", "ete_g_per_w")
    assert list(w.columns) == ["alt_m", *CONTROLLERS] and list(w.alt_m) == ALTS


def test_outputs_are_world_readable(tmp_path):
    p = atomicio.write_text(tmp_path / "x.txt", "hi")
    assert os.stat(p).st_mode & stat.S_IROTH


def test_progress_prints_lines_off_a_terminal(capsys):
    import io

    from pipeline.progress import progress

    buf = io.StringIO()
    bar = progress(range(3), desc="train HAARN epoch", stream=buf)
    for i in bar:
        bar.set_postfix(val=f"{i}")
    lines = buf.getvalue().splitlines()
    assert len(lines) == 3 and lines[-1].startswith("train HAARN epoch: 3/3 [") and lines[-1].endswith("val=2")


def _tiny_project(tmp_path: Path, with_track: bool = False):
    """A git + DVC project with the real ``train`` stage on a small synthetic data set (and, with_track, a
    stand-in ``evaluate`` that writes made-up by-altitude figures, plus the real ``track`` stage)."""
    import shutil

    dvc = shutil.which("dvc", path=str(Path(sys.executable).parent)) or shutil.which("dvc")
    if not dvc:
        pytest.skip("dvc is not installed")
    proj = tmp_path / "proj"
    data = proj / "data/processed/dataset"
    data.mkdir(parents=True)
    for split, df in train.synthetic_dataset(400, seed=5).items():
        df.to_parquet(data / f"{split}.parquet", index=False)
    (proj / "params.yaml").write_text("seed: 389\ntrain:\n  epochs: 1\n  batch_size: 64\n"
                                      "tracking:\n  champion_rule: beats_champion\n")
    stages = ("stages:\n  train:\n    cmd: python -m pipeline.stages.train\n    deps: [data/processed/dataset]\n"
              "    params: [seed, train, tracking]\n    outs:\n      - models/haarn_fp32.pt\n"
              "      - models/haarn_run.json: {cache: false}\n      - reports/metrics/train.json: {cache: false}\n"
              "      - reports/figures/train: {cache: false}\n")
    if with_track:
        (proj / "standin_eval.py").write_text(
            "import json, pathlib\n"
            f"by = {json.dumps(_by_altitude())}\n"
            "p = pathlib.Path('reports'); (p / 'metrics').mkdir(parents=True, exist_ok=True)\n"
            "(p / 'metrics/evaluate.json').write_text(json.dumps({'by_altitude': by}))\n"
            "(p / 'evaluation').mkdir(exist_ok=True); (p / 'evaluation/table1.csv').write_text('controller,x\\npid,1\\n')\n"
            "(p / 'figures/evaluation').mkdir(parents=True, exist_ok=True)\n")
        stages += ("  evaluate:\n    cmd: python standin_eval.py\n    deps: [standin_eval.py, models/haarn_fp32.pt]\n"
                   "    outs:\n      - reports/metrics/evaluate.json: {cache: false}\n"
                   "      - reports/evaluation: {cache: false}\n      - reports/figures/evaluation: {cache: false}\n"
                   "  track:\n    cmd: python -m pipeline.stages.track\n    deps: [models/haarn_run.json, "
                   "reports/metrics/evaluate.json, reports/evaluation, reports/figures/evaluation]\n")
    (proj / "dvc.yaml").write_text(stages)
    (proj / ".gitignore").write_text("mlflow.db\nmlruns/\n")
    env = {k: v for k, v in os.environ.items() if k not in ("HAARN_MLFLOW_URI", "HAARN_ROOT", "DVC_EXP_NAME")}
    env.update({"PYTHONPATH": str(REPO), "PATH": f"{Path(sys.executable).parent}:{env.get('PATH', '')}",
                "DVC_NO_ANALYTICS": "1", "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t",
                "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@t"})

    def run(*cmd, timeout=300):
        cmd = [dvc if c == "dvc" else c for c in cmd]
        p = subprocess.run(list(cmd), cwd=proj, env=env, capture_output=True, text=True, timeout=timeout)
        assert p.returncode == 0, f"{' '.join(cmd)}:\n{p.stdout[-2000:]}\n{p.stderr[-3000:]}"
        return p

    run("git", "init", "-q")
    run("dvc", "init", "-q")
    run("git", "add", ".")
    run("git", "commit", "-qm", "tiny project")
    return proj, run


def _fp32_runs(proj: Path):
    from mlflow import MlflowClient

    client = MlflowClient(tracking_uri=f"sqlite:///{proj / 'mlflow.db'}")
    exp = client.get_experiment_by_name("haarn")
    return client, client.search_runs([exp.experiment_id], filter_string="tags.`haarn.kind` = 'fp32'",
                                      order_by=["attributes.start_time ASC"])


@pytest.mark.slow
def test_dvc_exp_run_temp_lands_in_the_project_store(tmp_path):
    """`dvc exp run --temp` on a tiny one-stage project: the run is in <project>/mlflow.db afterwards, tagged
    with the experiment's name, and did not move the champion alias."""
    proj, run = _tiny_project(tmp_path)
    run("dvc", "exp", "run", "--temp", "-n", "tiny-exp", "-S", "train.epochs=2")
    assert not list((proj / ".dvc" / "tmp" / "exps").glob("tmp*/mlflow.db"))
    _, runs = _fp32_runs(proj)
    assert len(runs) == 1 and runs[0].info.run_name.startswith("train fp32 ")
    assert runs[0].data.tags["dvc.exp_name"] == "tiny-exp"
    assert runs[0].data.metrics["epochs_run"] == 2                     # the experiment's params, not the workspace's
    assert runs[0].data.tags["champion.moved"] == "false"


@pytest.mark.slow
def test_retrained_identical_model_run_gets_the_cached_evaluation(tmp_path):
    """`dvc repro`, then a forced retrain that gives byte-identical weights: DVC skips `evaluate`, and the
    new training run (the one `dvc.lock` points at) still holds the by-altitude table and metrics."""
    proj, run = _tiny_project(tmp_path, with_track=True)
    run("dvc", "repro")
    md5 = tracking.file_md5(proj / "models/haarn_fp32.pt")
    out = run("dvc", "repro", "-f", "-s", "train").stdout + run("dvc", "repro").stdout
    assert tracking.file_md5(proj / "models/haarn_fp32.pt") == md5            # byte-reproducible training
    assert "Running stage 'evaluate'" not in out and "Running stage 'track'" in out, out
    client, runs = _fp32_runs(proj)
    assert len(runs) == 2
    newest = json.loads((proj / "models/haarn_run.json").read_text())["run_id"]
    assert runs[-1].info.run_id == newest
    assert runs[-1].data.tags["evaluation.source"] == "track"
    steps = sorted(m.step for m in client.get_metric_history(newest, "by_alt.ete_g_per_w"))
    assert steps == ALTS
    assert "evaluation/by_altitude.json" in {a.path for a in client.list_artifacts(newest, "evaluation")}
