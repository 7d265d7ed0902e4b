"""MLflow tracking: one SQLite store per project, runs that own their evaluation, a registry as teams use it.

Store. ``tracking_uri()`` is ``sqlite:///<project>/mlflow.db`` where ``<project>`` is the checkout that holds
``dvc.yaml`` — also when a stage runs inside a DVC experiment's temporary copy
(``<project>/.dvc/tmp/exps/<tmp>/``, used by ``dvc exp run --temp`` and the queue): the copy is recognised
by its path and mapped back to the checkout, so an experiment's runs are never deleted with its folder.
``HAARN_MLFLOW_URI`` overrides the store (tests point it at a temporary folder and never touch the user's).

Runs. One training makes a parent run ``haarn <params hash>`` with two children, ``train fp32 <model md5>``
(the PyTorch model, registered as ``haarn``) and ``quantize int8 <npz md5>`` (the integer model with its C
sources, registered as ``haarn_int8``). Tags (``git.commit``, ``git.dirty``, ``dvc.exp_name``,
``params.hash``) are computed when the stage starts, before DVC rewrites ``dvc.lock``; ``dvc.lock`` and the
files DVC itself writes do not make a checkout dirty.

Evaluation. ``log_evaluation`` puts the by-altitude table (tidy: ``controller``, ``alt_m``, one column per
figure), the figures and per-altitude metrics (``by_alt.<figure>`` with ``step = alt_m``) onto the model's
runs. It is idempotent (a digest tag), so the ``evaluate`` stage and the ``track`` stage can both call it:
when DVC skips ``evaluate`` because the retrained model is byte-identical, ``track`` still logs the cached
evaluation onto the new run.

Champion. The ``champion`` alias moves only by ``haarn promote RUN`` or by ``params.yaml: tracking``'s
``champion_rule`` (default ``beats_champion``: the first model, or one with a strictly lower
``champion_metric`` on the test set than the current champion). Runs made by ``dvc exp run`` never move it.
"""
from __future__ import annotations

import hashlib
import json
import math
import numbers
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from dataclasses import dataclass, asdict
from pathlib import Path
from typing import Any, Iterable, Sequence

import yaml

from . import numerics
from .config import Paths, repo_root, reject_unknown_keys
from .reports.plotting import ALTITUDE_FIGURES, altitude_figure

# mlflow, torch, numpy, pandas and the model/train modules are imported inside the functions that log: the
# modules that only need the store URI, the tags or the config (cli, summary, the stages' import of this one)
# stay light, and train/quantize import this module without a circle back to them (the dataset digest lives
# here, not in train).

EXPERIMENT = "haarn"
REGISTERED_MODEL = "haarn"
REGISTERED_MODEL_INT8 = "haarn_int8"
ALIAS = "champion"
CHAMPION_RULES = ("beats_champion", "never", "always")
_EXPS_MARK = os.sep.join(("", ".dvc", "tmp", "exps", ""))


# ---------------------------------------------------------------------------------------------- store

def store_root(root: Path | None = None) -> Path:
    """The project checkout whose ``mlflow.db`` is the store: ``root`` (default: the repository root),
    mapped out of a DVC experiment's temporary copy ``<project>/.dvc/tmp/exps/<tmp>/``."""
    root = Path(root or repo_root()).resolve()
    text = str(root) + os.sep
    if _EXPS_MARK in text:
        return Path(text.split(_EXPS_MARK, 1)[0])
    return root


def tracking_uri(root: Path | None = None) -> str:
    env = os.environ.get("HAARN_MLFLOW_URI")
    if env:
        return env
    return f"sqlite:///{store_root(root) / 'mlflow.db'}"


def setup(root: Path | None = None, experiment: str = EXPERIMENT):
    """Point MLflow at the project's store and experiment; return the ``mlflow`` module."""
    os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
    import mlflow  # lazy: mlflow costs ~3 s to import; only the logging paths need it

    mlflow.set_tracking_uri(tracking_uri(root))
    if mlflow.get_experiment_by_name(experiment) is None:
        uri = tracking_uri(root)
        base = Path(uri[len("sqlite:///"):]).parent if uri.startswith("sqlite:///") else store_root(root)
        artifacts = (base / "mlruns").resolve()
        artifacts.mkdir(parents=True, exist_ok=True)
        mlflow.create_experiment(experiment, artifact_location=artifacts.as_uri())
    mlflow.set_experiment(experiment)
    return mlflow


# ---------------------------------------------------------------------------------------------- tags

def _git(root: Path, *args: str) -> str:
    out = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=10)
    return out.stdout if out.returncode == 0 else ""


#: libyaml's loader when PyYAML has it (~7x faster on a 290 kB dvc.lock: ~0.06 vs ~0.4 CPU s, and a stage reads the
#: lock two to four times); the same documents as ``yaml.SafeLoader`` (tests/test_stage_imports.py compares them).
_LockLoader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_lock_cache: dict[Path, tuple[tuple[int, int], dict]] = {}


def read_dvc_lock(root: Path | None = None) -> dict:
    """``dvc.lock`` of ``root`` parsed (``{}`` when missing), read once per process while the file's mtime and
    size stay the same. The returned dict is shared: do not modify it."""
    lock = Path(root or repo_root()) / "dvc.lock"
    try:
        st = lock.stat()
    except FileNotFoundError:
        return {}
    key = (st.st_mtime_ns, st.st_size)
    hit = _lock_cache.get(lock)
    if hit is None or hit[0] != key:
        hit = (key, yaml.load(lock.read_text(), Loader=_LockLoader) or {})
        _lock_cache[lock] = hit
    return hit[1]


def dvc_outputs(root: Path) -> list[str]:
    """Paths DVC writes (every ``outs`` path in ``dvc.lock``, plus ``dvc.lock`` itself)."""
    outs = ["dvc.lock"]
    data = read_dvc_lock(root)
    if data:
        for stage in (data.get("stages") or {}).values():
            outs += [o["path"] for o in (stage or {}).get("outs", []) or [] if "path" in o]
    return outs


def git_state(root: Path | None = None) -> tuple[str, bool | None]:
    """(HEAD commit, dirty): dirty when a tracked source or params file differs from HEAD; ``dvc.lock`` and
    DVC's own outputs do not count (``dvc repro`` rewrites them). (``unknown``, None) outside git."""
    root = Path(root or repo_root())
    try:
        commit = _git(root, "rev-parse", "HEAD").strip()
        if not commit:
            return "unknown", None
        generated = [o.rstrip("/") for o in dvc_outputs(root)]
        changed = []
        for line in _git(root, "status", "--porcelain", "--untracked-files=no").splitlines():
            path = line[3:].split(" -> ")[-1].strip().strip('"')
            if not any(path == g or path.startswith(g + "/") for g in generated):
                changed.append(path)
        return commit, bool(changed)
    except (OSError, subprocess.SubprocessError):
        return "unknown", None


def git_commit(root: Path | None = None) -> str:
    commit, dirty = git_state(root)
    return commit + ("-dirty" if dirty else "")


def params_hash(params: dict[str, Any], sections: Sequence[str]) -> str:
    """md5 of the canonical JSON of the ``params.yaml`` sections a stage reads."""
    chosen = {s: params.get(s) for s in sorted(sections)}
    return hashlib.md5(json.dumps(chosen, sort_keys=True, default=str).encode()).hexdigest()


def dvc_lock_hashes(stage: str, root: Path | None = None) -> dict[str, str]:
    """The ``dvc.lock`` md5 of each dependency of ``stage`` as locked by the previous run (empty if none)."""
    data = read_dvc_lock(root or repo_root())
    if not data:
        return {}
    deps = (data.get("stages", {}).get(stage) or {}).get("deps", [])
    return {d["path"]: d.get("md5", "") for d in deps if "path" in d}


def run_tags(stage: str, root: Path | None = None, params: dict[str, Any] | None = None,
             sections: Sequence[str] = ()) -> dict[str, str]:
    """Tags of a stage's run; call it when the stage starts (before DVC rewrites ``dvc.lock``)."""
    root = Path(root or repo_root())
    commit, dirty = git_state(root)
    tags = {"stage": stage, "git_commit": commit + ("-dirty" if dirty else ""), "git.commit": commit,
            "git.dirty": "unknown" if dirty is None else str(dirty).lower(),
            "dvc.exp_name": os.environ.get("DVC_EXP_NAME", "") or "workspace",
            "dvc.baseline_rev": os.environ.get("DVC_EXP_BASELINE_REV", "")}
    if params is not None:
        tags["params.hash"] = params_hash(params, sections)
    for path, md5 in dvc_lock_hashes(stage, root).items():
        tags[f"dvc.dep.{path}"] = md5
    tags.update(numerics.describe())     # CPU pins, CPU and library versions: why two machines' runs may differ
    return tags


def in_experiment() -> bool:
    """True inside ``dvc exp run`` (DVC sets ``DVC_EXP_NAME`` or runs in ``.dvc/tmp/exps``)."""
    return bool(os.environ.get("DVC_EXP_NAME")) or _EXPS_MARK in str(Path.cwd().resolve()) + os.sep


def input_digest(paths: Iterable[Path]) -> str:
    """md5 over the bytes of the given files (sorted by path): the data set's digest for ``mlflow.data``."""
    h = hashlib.md5()
    for p in sorted(Path(x) for x in paths):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def dataset_digest(dataset_folder: Path, root: Path, splits: Sequence[str]) -> tuple[str, str]:
    """(digest for ``mlflow.data``, its origin): the DVC hash of the dataset out if locked, else md5 of the
    split files (``<split>.parquet`` of ``splits`` that exist)."""
    files_md5 = input_digest(dataset_folder / f"{s}.parquet" for s in splits if (dataset_folder / f"{s}.parquet").is_file())
    data = read_dvc_lock(root)
    if data:
        dataset_out = Path(Paths(root).rel(Paths(root).dataset))
        for stage in (data.get("stages") or {}).values():
            for out in (stage or {}).get("outs", []) or []:
                if Path(out.get("path", "")) == dataset_out and out.get("md5"):
                    return str(out["md5"]), files_md5
    return files_md5, files_md5


def file_md5(path: Path) -> str:
    path = Path(path)
    if path.is_dir():
        return input_digest(p for p in path.rglob("*") if p.is_file())
    return hashlib.md5(path.read_bytes()).hexdigest()


# ---------------------------------------------------------------------------------------------- config

@dataclass(frozen=True)
class TrackingConfig:
    """``params.yaml: tracking``: when a new model becomes the ``champion``."""

    champion_rule: str = "beats_champion"           # beats_champion | never | always
    champion_metric: str = "test.omega_rmse_rpm"    # a run metric; lower is better

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> "TrackingConfig":
        section = dict(params.get("tracking") or {})
        reject_unknown_keys(section, cls, "params.yaml: tracking")
        cfg = cls(**section)
        if cfg.champion_rule not in CHAMPION_RULES:
            raise ValueError(f"params.yaml: tracking.champion_rule: {cfg.champion_rule!r} is not one of "
                             f"{list(CHAMPION_RULES)}")
        return cfg


# ---------------------------------------------------------------------------------------------- registry

def _latest_version(client, name: str, run_id: str) -> str | None:
    versions = [v for v in client.search_model_versions(f"name='{name}'") if v.run_id == run_id]
    return str(max(int(v.version) for v in versions)) if versions else None


def decide_champion(client, cfg: TrackingConfig, metrics: dict[str, float], model: str = REGISTERED_MODEL,
                    alias: str = ALIAS) -> tuple[bool, str]:
    """(move the alias?, why) for a new model with ``metrics`` (flat MLflow names)."""
    if in_experiment():
        return False, "a dvc experiment never moves the champion (use `haarn promote RUN`)"
    if cfg.champion_rule == "never":
        return False, "tracking.champion_rule is never (use `haarn promote RUN`)"
    if cfg.champion_rule == "always":
        return True, "tracking.champion_rule is always"
    try:
        current = client.get_model_version_by_alias(model, alias)
    except Exception:  # noqa: BLE001 - MlflowException: no champion yet
        return True, "no champion yet"
    theirs = client.get_run(current.run_id).data.metrics.get(cfg.champion_metric)
    mine = metrics.get(cfg.champion_metric)
    if mine is None or not math.isfinite(mine):
        return False, f"this run has no finite {cfg.champion_metric}"
    if theirs is None or not math.isfinite(theirs) or mine < theirs:
        return True, f"{cfg.champion_metric} {mine:.6g} beats the champion's {theirs}"
    return False, f"{cfg.champion_metric} {mine:.6g} does not beat the champion's {theirs:.6g}"


def promote(run: str, alias: str = ALIAS, root: Path | None = None) -> dict[str, str]:
    """Point ``alias`` of ``haarn`` (and of ``haarn_int8``) at the versions logged by ``run``.

    ``run`` is a run id or run name: the FP32 run, the INT8 run or their parent. Returns {model: version}."""
    from mlflow import MlflowClient  # lazy: mlflow costs ~3 s to import; only the logging paths need it

    mlflow = setup(root)
    client = MlflowClient()
    exp = mlflow.get_experiment_by_name(EXPERIMENT)
    found = client.search_runs([exp.experiment_id], filter_string=f"attributes.run_name = '{run}'") or []
    try:
        found = found or [client.get_run(run)]
    except Exception:  # noqa: BLE001
        pass
    if not found:
        raise ValueError(f"haarn promote: no run with id or name {run!r} in {tracking_uri(root)}")
    target = found[0]
    family = {target.info.run_id}
    parent = target.data.tags.get("mlflow.parentRunId") or target.info.run_id
    family.add(parent)
    family |= {r.info.run_id for r in client.search_runs(
        [exp.experiment_id], filter_string=f"tags.mlflow.parentRunId = '{parent}'")}
    moved: dict[str, str] = {}
    for name in (REGISTERED_MODEL, REGISTERED_MODEL_INT8):
        try:
            versions = [v for v in client.search_model_versions(f"name='{name}'") if v.run_id in family]
        except Exception:  # noqa: BLE001
            versions = []
        if versions:
            v = max(versions, key=lambda x: int(x.version))
            client.set_registered_model_alias(name, alias, v.version)
            moved[name] = str(v.version)
    if not moved:
        raise ValueError(f"haarn promote: run {run!r} ({target.info.run_id}) has no registered model version")
    return moved


# ---------------------------------------------------------------------------------------------- training

def _input_columns(model) -> tuple[str, ...]:
    cols = getattr(model, "input_columns", None)
    if cols:
        return tuple(cols)
    from .learn import model as model_module  # lazy: model pulls numpy, torch at import; only this path needs it

    return tuple(model_module.INPUT_COLUMNS)


def _output_columns(model) -> tuple[str, ...]:
    cols = getattr(model, "output_columns", None)
    if cols:
        return tuple(cols)
    from .learn import model as model_module  # lazy: model pulls numpy, torch at import; only this path needs it

    return tuple(model_module.TARGET_COLUMNS)


def _log_split_inputs(mlflow, splits, dataset_folder: Path, digest: str) -> None:
    """The train/val/test splits as MLflow dataset inputs (one digest: the dataset's)."""
    import mlflow.data  # lazy: mlflow costs ~3 s to import; only the logging paths need it

    for split, context in (("train", "training"), ("val", "validation"), ("test", "testing")):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            ds = mlflow.data.from_pandas(splits[split], source=str(dataset_folder / f"{split}.parquet"),
                                         name=f"haarn_dataset_{split}", digest=digest[:36])
            mlflow.log_input(ds, context=context)


def _log_fp32_model(mlflow, model, test_frame, in_cols, out_cols):
    """Log and register the FP32 model with a named-column signature and a 5-row input example."""
    import mlflow.pytorch  # lazy: mlflow costs ~3 s to import; only the logging paths need it
    import numpy as np  # lazy: numpy costs ~0.1-0.3 s to import; this module's top stays without it (cli imports it)
    import pandas as pd  # lazy: pandas costs ~0.4 s to import; this module's top stays without it (cli imports it)
    import torch  # lazy: torch costs ~2 s to import; only the model paths need it
    from mlflow.models import infer_signature  # lazy: mlflow costs ~3 s to import; only the logging paths need it

    example = pd.DataFrame(np.array(test_frame[list(in_cols)].to_numpy(np.float32)[:5], copy=True),
                           columns=list(in_cols))
    with torch.inference_mode():
        out = model(torch.from_numpy(example.to_numpy(np.float32).copy())).numpy()
    signature = infer_signature(example, pd.DataFrame(out, columns=list(out_cols)))
    # A named-column signature (units in the names) needs the pickle format (pt2 takes tensor specs
    # only); the model's class travels with it as code (a copy of this package), so any MLflow client
    # loads it with `mlflow.pytorch.load_model` or as a pyfunc taking a DataFrame with these columns.
    with tempfile.TemporaryDirectory() as code, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        shutil.copytree(Path(__file__).resolve().parent, Path(code) / "pipeline",
                        ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        return mlflow.pytorch.log_model(
            model, name="haarn", signature=signature, input_example=example,
            serialization_format="pickle", code_paths=[str(Path(code) / "pipeline")],
            registered_model_name=REGISTERED_MODEL,
            pip_requirements=[f"torch=={torch.__version__.split('+')[0]}", f"numpy=={np.__version__}",
                              f"pandas=={pd.__version__}", f"mlflow=={mlflow.__version__}"])


def log_training_run(result, splits, cfg, metrics: dict, root: Path, dataset_folder: Path,
                     artifacts: list[Path], tags: dict[str, str] | None = None,
                     params: dict[str, Any] | None = None, model_path: Path | None = None) -> dict[str, Any]:
    """Parent run ``haarn <params hash>`` with the child ``train fp32 <model md5>``: params, per-epoch
    metrics, dataset inputs, tags, test metrics and the model registered as ``haarn`` with a named-column
    signature (the model's own input columns, units in the names) and an input example."""
    from mlflow import MlflowClient  # lazy: mlflow costs ~3 s to import; only the logging paths need it

    mlflow = setup(root)
    params = params if params is not None else {"seed": cfg.seed, "train": asdict(cfg)}
    tags = dict(tags or run_tags("train", root, params, ("seed", "train")))
    tags.setdefault("params.hash", params_hash(params, ("seed", "train")))
    digest, files_md5 = dataset_digest(dataset_folder, root, tuple(splits))
    model_md5 = file_md5(model_path) if model_path and Path(model_path).is_file() else tags["params.hash"]
    tcfg = TrackingConfig.from_params(params)
    model = result.model.eval()
    in_cols, out_cols = _input_columns(model), _output_columns(model)
    flat_test = {f"test.{k}": float(v) for k, v in metrics["test"].items()}
    with mlflow.start_run(run_name=f"haarn {tags['params.hash'][:7]}", tags={**tags, "haarn.kind": "parent"}) as parent:
        mlflow.log_params({"seed": cfg.seed, "dvc.exp_name": tags["dvc.exp_name"]})
        mlflow.log_metrics(flat_test)
        with mlflow.start_run(run_name=f"train fp32 {model_md5[:7]}", nested=True,
                              tags={**tags, "haarn.kind": "fp32", "model.md5": model_md5,
                                    "dataset.digest": digest, "dataset.files_md5": files_md5}) as run:
            mlflow.log_params({**{f"train.{k}": v for k, v in asdict(cfg).items()},
                               "architecture": metrics.get("architecture", ""), "params": metrics["params"],
                               "macs": metrics["macs"], "inputs": ",".join(in_cols),
                               **{f"rows.{s}": len(df) for s, df in splits.items()},
                               # the rows the default variant's fit saw: logged + train.augment's relabelled copies
                               "rows.train_fit": int(((metrics.get("variants") or {}).get(metrics.get("variant"))
                                                      or {}).get("train_rows", len(splits["train"]))),
                               "rows.train_augmented": int((metrics.get("augment") or {}).get("augmented_rows", 0))})
            for h in result.history:
                mlflow.log_metrics({k: float(v) for k, v in h.items() if k != "epoch"}, step=int(h["epoch"]))
            _log_split_inputs(mlflow, splits, dataset_folder, digest)
            mlflow.log_metrics(flat_test)
            mlflow.log_metrics({"best_val_loss": metrics["best_val_loss"], "epochs_run": metrics["epochs_run"],
                                "best_epoch": metrics["best_epoch"]})
            for path in artifacts:
                if path.is_dir():
                    mlflow.log_artifacts(str(path), artifact_path=path.name)
                elif path.is_file():
                    mlflow.log_artifact(str(path))
            info = _log_fp32_model(mlflow, model, splits["test"], in_cols, out_cols)
            client = MlflowClient()
            version = getattr(info, "registered_model_version", None) or _latest_version(
                client, REGISTERED_MODEL, run.info.run_id)
            alias = getattr(cfg, "register_alias", ALIAS) or ALIAS
            move, why = decide_champion(client, tcfg, flat_test, REGISTERED_MODEL, alias)
            if move:
                client.set_registered_model_alias(REGISTERED_MODEL, alias, str(version))
            mlflow.set_tags({"champion.moved": str(move).lower(), "champion.reason": why})
            print(f"train: MLflow run {run.info.run_name!r} ({run.info.run_id}), model {REGISTERED_MODEL} "
                  f"v{version}; champion {'moved' if move else 'kept'}: {why}", flush=True)
    return {"run_id": run.info.run_id, "parent_run_id": parent.info.run_id, "run_name": run.info.run_name,
            "experiment_id": run.info.experiment_id, "model_uri": info.model_uri,
            "registered_model": REGISTERED_MODEL, "registered_version": int(version), "alias": alias,
            "champion": bool(move), "tracking_uri": tracking_uri(root)}

# ---------------------------------------------------------------------------------------------- INT8

def read_run_file(run_file: Path) -> dict[str, Any]:
    run_file = Path(run_file)
    if not run_file.is_file():
        return {}
    try:
        return json.loads(run_file.read_text()) or {}
    except ValueError as exc:
        raise ValueError(f"{run_file}: not JSON ({exc})") from None


def log_int8_run(metrics: dict[str, Any], cfg, root: Path, artifacts: list[Path], int8_folder: Path,
                 run_file: Path | None = None, params: dict[str, Any] | None = None) -> str:
    """``quantize int8 <md5>``: a sibling of ``train fp32`` under the training's parent run, with the INT8
    metrics, the C sources and the integer model registered as ``haarn_int8`` (a pyfunc over the integer
    reference, the same arithmetic as the C). Without a training run: a standalone run."""
    from mlflow import MlflowClient  # lazy: mlflow costs ~3 s to import; only the logging paths need it

    mlflow = setup(root)
    info = read_run_file(run_file or Paths(Path(root)).models / "haarn_run.json")
    parent, fp32_run = info.get("parent_run_id"), info.get("run_id")
    if parent is None and fp32_run:           # a run file from before parent runs: nest under the FP32 run
        parent = fp32_run
    flat = {}
    for group in ("fp32", "int8", "int8_torch", "int8_vs_torch_max_abs_diff"):
        for k, v in (metrics.get(group) or {}).items():
            flat[f"{group}.{k}"] = float(v)
    for k in ("params", "params_folded", "macs", "weight_bytes_int8", "flash_bytes", "ram_bytes",
              "int8_vs_torch_max_code_diff", "int8_vs_torch_code_match_rate"):
        if k in metrics:
            flat[k] = float(metrics[k])
    if metrics.get("c_vs_numpy_bit_identical") is not None:
        flat["c_vs_numpy_bit_identical"] = float(bool(metrics["c_vs_numpy_bit_identical"]))
    npz = next(iter(sorted(Path(int8_folder).glob("*.npz"))), None)
    md5 = file_md5(npz) if npz else "nomodel"
    params = params if params is not None else {"quantize": asdict(cfg)}
    tags = run_tags("quantize", root, params, ("seed", "quantize"))
    tags.update({"haarn.kind": "int8", "model.md5": md5})
    if fp32_run:
        tags["haarn.fp32_run_id"] = fp32_run

    def _log() -> str:
        with mlflow.start_run(run_name=f"quantize int8 {md5[:7]}", nested=parent is not None, tags=tags) as run:
            mlflow.log_params({f"quantize.{k}": v for k, v in asdict(cfg).items()})
            mlflow.log_metrics(flat)
            for p in artifacts:
                if p.is_dir():
                    mlflow.log_artifacts(str(p), artifact_path=p.name)
                elif p.is_file():
                    mlflow.log_artifact(str(p))
            if npz is not None:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    version = _register_int8(mlflow, Path(int8_folder), run.info.run_id)
                client = MlflowClient()
                try:
                    fp32_champion = client.get_model_version_by_alias(REGISTERED_MODEL, ALIAS).run_id == fp32_run
                except Exception:  # noqa: BLE001
                    fp32_champion = False
                if fp32_champion and version:          # INT8 follows its FP32 model's champion alias
                    client.set_registered_model_alias(REGISTERED_MODEL_INT8, ALIAS, str(version))
            return run.info.run_id

    if parent:
        with mlflow.start_run(run_id=parent):
            return _log()
    return _log()


def _register_int8(mlflow, folder: Path, run_id: str) -> str | None:
    import numpy as np  # lazy: numpy costs ~0.1-0.3 s to import; this module's top stays without it (cli imports it)
    import pandas as pd  # lazy: pandas costs ~0.4 s to import; this module's top stays without it (cli imports it)
    from mlflow import MlflowClient  # lazy: mlflow costs ~3 s to import; only the logging paths need it
    from mlflow.models import infer_signature  # lazy: mlflow costs ~3 s to import; only the logging paths need it

    from .deploy.int8_pyfunc import HaarnInt8PyFunc  # lazy: int8_pyfunc pulls mlflow at import; only this path needs it
    from .deploy.int8_reference import load_int8_reference  # lazy: int8_reference pulls numpy at import; only this path needs it
    from .learn.model import INPUT_COLUMNS, TARGET_COLUMNS  # lazy: model pulls numpy, torch at import; only this path needs it

    ref = load_int8_reference(folder)
    in_cols = list(getattr(ref, "input_columns", None) or INPUT_COLUMNS)[:ref.model.n_inputs]
    out_cols = list(getattr(ref, "output_columns", None) or TARGET_COLUMNS)
    m = ref.model
    lo = np.asarray(m.input_min, np.float64).reshape(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        hi = lo + 1.0 / (np.asarray(m.input_gain, np.float64).reshape(-1) * float(m.input_scale))
    hi = np.where(np.isfinite(hi), hi, lo + 1.0)
    example = pd.DataFrame(np.linspace(lo, hi, 3).astype(np.float32), columns=in_cols)
    signature = infer_signature(example, pd.DataFrame(ref(example.to_numpy(np.float32)), columns=out_cols))
    info = mlflow.pyfunc.log_model(name="haarn_int8", python_model=HaarnInt8PyFunc(in_cols, out_cols),
                                   artifacts={"int8": str(folder)}, signature=signature, input_example=example,
                                   registered_model_name=REGISTERED_MODEL_INT8,
                                   pip_requirements=[f"numpy=={np.__version__}", f"mlflow=={mlflow.__version__}"])
    return str(getattr(info, "registered_model_version", None)
               or _latest_version(MlflowClient(), REGISTERED_MODEL_INT8, run_id) or "") or None


# ---------------------------------------------------------------------------------------------- evaluation

def _sig(v: Any, digits: int = 4) -> float | None:
    try:
        v = float(v)
    except (TypeError, ValueError):
        return None
    if not math.isfinite(v):
        return None
    return float(f"{v:.{digits}g}")


def altitude_table(by_altitude: dict) -> "pd.DataFrame":
    """Tidy by-altitude frame: ``controller``, ``alt_m`` (int), one column per figure (4 significant digits)."""
    import pandas as pd  # lazy: pandas costs ~0.4 s to import; this module's top stays without it (cli imports it)

    rows = []
    for ctrl, per in sorted(by_altitude.items()):
        for alt, vals in per.items():
            row = {"controller": ctrl, "alt_m": int(round(float(alt)))}
            row.update({k: _sig(v) for k, v in sorted(vals.items())
                        if v is None or (isinstance(v, numbers.Number) and not isinstance(v, bool))})
            rows.append(row)
    if not rows:
        return pd.DataFrame(columns=["controller", "alt_m", *ALTITUDE_FIGURES])
    df = pd.DataFrame(rows).sort_values(["controller", "alt_m"], kind="stable").reset_index(drop=True)
    first = ["controller", "alt_m", *[f for f in ALTITUDE_FIGURES if f in df.columns]]
    return df[first + [c for c in df.columns if c not in first]]


def _table_digest(df) -> str:
    return hashlib.md5(df.to_csv(index=False).encode()).hexdigest()


def _run_controller(run, default: str) -> str:
    kind = run.data.tags.get("haarn.kind")
    return {"fp32": "haarn_fp32", "int8": "haarn_int8"}.get(kind, default)


def _log_table_replace(mlflow, client, run_id: str, df, artifact_file: str) -> None:
    """``mlflow.log_table``, but replacing (not appending to) an existing table of the same name."""
    folder, _, name = artifact_file.rpartition("/")
    existing = {a.path for a in client.list_artifacts(run_id, folder or None)}
    if artifact_file not in existing:
        mlflow.log_table(df, artifact_file=artifact_file)
        return

    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / name
        p.write_text(json.dumps({"columns": list(df.columns), "data": json.loads(df.to_json(orient="values"))}))
        mlflow.log_artifact(str(p), artifact_path=folder or None)


def find_runs(run_file: Path, root: Path | None = None) -> dict[str, str]:
    """{kind: run_id} of the training in ``run_file``: ``fp32``, ``parent`` and (if logged) ``int8``."""
    from mlflow import MlflowClient  # lazy: mlflow costs ~3 s to import; only the logging paths need it

    info = read_run_file(run_file)
    if not info.get("run_id"):
        return {}
    mlflow = setup(root)
    client = MlflowClient()
    runs = {"fp32": info["run_id"]}
    parent = info.get("parent_run_id")
    if parent:
        runs["parent"] = parent
        exp = mlflow.get_experiment_by_name(EXPERIMENT)
        kids = client.search_runs([exp.experiment_id], order_by=["attributes.start_time DESC"],
                                  filter_string=f"tags.mlflow.parentRunId = '{parent}' and tags.`haarn.kind` = 'int8'")
        if kids:
            runs["int8"] = kids[0].info.run_id
    return runs


def log_holdout(metrics: dict, run_file: Path, root: Path | None = None) -> dict[str, str]:
    """Log the held-out campaigns' scores (``reports/metrics/holdout.json``) onto the training's parent and FP32
    runs: metrics ``holdout.<campaign>.<model>.<figure>``, the file as ``holdout/holdout.json`` and the tag
    ``holdout.campaigns``. Idempotent (tag ``holdout.digest``); returns {kind: run_id} of the runs written. When
    nothing is held out any more (a campaign trained on or removed), a run that carried scores gets the empty file
    and an empty ``holdout.campaigns`` tag (MLflow cannot delete its metrics: their last values stay in the history);
    a run that never carried any is left alone."""
    campaigns = metrics.get("campaigns") or {}
    runs = find_runs(Path(run_file), root)
    if not runs:
        return {}
    from mlflow import MlflowClient  # lazy: mlflow costs ~3 s to import; only the logging paths need it
    from mlflow.entities import Metric  # lazy: as above

    client = MlflowClient()                 # find_runs has pointed MLflow at the project's store
    digest = hashlib.md5(json.dumps(metrics, sort_keys=True).encode()).hexdigest()
    now = int(time.time() * 1000)
    values = [Metric(f"holdout.{c}.{m}.{k}", float(v), now, 0) for c, e in sorted(campaigns.items())
              for m, figs in sorted(e.items()) if isinstance(figs, dict)
              for k, v in sorted(figs.items()) if isinstance(v, (int, float)) and math.isfinite(v)]
    written: dict[str, str] = {}
    for kind, run_id in runs.items():
        tags = client.get_run(run_id).data.tags if kind != "int8" else {}
        if kind == "int8" or tags.get("holdout.digest") == digest or not (campaigns or tags.get("holdout.campaigns")):
            continue
        for i in range(0, len(values), 900):
            client.log_batch(run_id, metrics=values[i:i + 900])
        client.log_dict(run_id, metrics, "holdout/holdout.json")
        client.set_tag(run_id, "holdout.digest", digest)
        client.set_tag(run_id, "holdout.campaigns", ",".join(sorted(campaigns)))
        written[kind] = run_id
    return written


def log_evaluation(by_altitude: dict, run_file: Path, root: Path | None = None, tables: dict | None = None,
                   figures: Sequence[Path] = (), extra_tags: dict[str, str] | None = None,
                   source: str = "evaluate") -> dict[str, str]:
    """Log the evaluation onto the runs of the model in ``run_file`` (idempotent; returns {kind: run_id} of
    the runs written). On each run: ``evaluation/by_altitude.json`` (``log_table``), the scenario ``tables``,
    the by-altitude figure (``log_figure``) and ``figures`` (PNG files), per-altitude metrics
    ``by_alt.<figure>`` of the run's own controller and ``by_alt.<controller>.<figure>`` (FP32 and parent
    runs) with ``step = alt_m``."""
    from mlflow import MlflowClient  # lazy: mlflow costs ~3 s to import; only the logging paths need it


    runs = find_runs(Path(run_file), root)
    if not runs:
        print(f"{source}: {run_file} names no MLflow run — evaluation not logged", flush=True)
        return {}
    mlflow = setup(root)
    client = MlflowClient()
    table = altitude_table(by_altitude)
    digest = _table_digest(table)
    written: dict[str, str] = {}
    fig = altitude_figure(table) if len(table) else None
    for kind, run_id in runs.items():
        run = client.get_run(run_id)
        if run.data.tags.get("evaluation.digest") == digest:
            continue
        own = _run_controller(run, "haarn_fp32")
        with mlflow.start_run(run_id=run_id, nested=mlflow.active_run() is not None):
            _log_table_replace(mlflow, client, run_id, table, "evaluation/by_altitude.json")
            for name, df in (tables or {}).items():
                _log_table_replace(mlflow, client, run_id, df, f"evaluation/{name}.json")
            if fig is not None:
                mlflow.log_figure(fig, "evaluation/by_altitude.png")
            for p in figures:
                if Path(p).is_file():
                    mlflow.log_artifact(str(p), artifact_path="evaluation/figures")
            steps = []
            for rec in table.to_dict(orient="records"):
                for f in ALTITUDE_FIGURES:
                    v = rec.get(f)
                    if v is None or not math.isfinite(v):
                        continue
                    if rec["controller"] == own:
                        steps.append((f"by_alt.{f}", v, rec["alt_m"]))
                    if kind != "int8":
                        steps.append((f"by_alt.{rec['controller']}.{f}", v, rec["alt_m"]))
            oracle = {r["alt_m"]: r.get("ete_g_per_w") for r in table.to_dict(orient="records")
                      if r["controller"] == "oracle"}
            for rec in table.to_dict(orient="records"):
                o, v = oracle.get(rec["alt_m"]), rec.get("ete_g_per_w")
                if rec["controller"] == own and o and v is not None and math.isfinite(v) and math.isfinite(o):
                    steps.append(("by_alt.ete_share_of_oracle_pct", 100.0 * v / o, rec["alt_m"]))
            from mlflow.entities import Metric  # lazy: mlflow costs ~3 s to import; only the logging paths need it

            now = int(time.time() * 1000)
            ms = [Metric(k, float(v), now, int(s)) for k, v, s in steps]
            for i in range(0, len(ms), 900):
                client.log_batch(run_id, metrics=ms[i:i + 900])
            mlflow.set_tags({"evaluation.digest": digest, "evaluation.source": source,
                             "evaluation.controller": own, **(extra_tags or {})})
        written[kind] = run_id
    if fig is not None:
        import matplotlib.pyplot as plt  # lazy: matplotlib costs ~0.7 s to import; only drawing a figure needs it

        plt.close(fig)
    return written
