"""MLflow tracking for every stage: one SQLite store at an absolute path inside the repository.

The URI is absolute because DVC experiments run stages from temporary folders. Runs are tagged with the
git commit and the ``dvc.lock`` hashes of the run's inputs, so a number in the UI traces back to the exact
data that made it. ``HAARN_MLFLOW_URI`` overrides the store (tests point it at a temporary folder and never
touch the user's store).
"""
from __future__ import annotations

import os
import subprocess
from pathlib import Path
from typing import Iterable

import yaml

from .config import repo_root

EXPERIMENT = "haarn"


def tracking_uri(root: Path | None = None) -> str:
    env = os.environ.get("HAARN_MLFLOW_URI")
    if env:
        return env
    return f"sqlite:///{(root or repo_root()).resolve() / 'mlflow.db'}"


def setup(root: Path | None = None, experiment: str = EXPERIMENT):
    """Point MLflow at the project's store and experiment; return the ``mlflow`` module."""
    os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
    import mlflow

    root = root or repo_root()
    mlflow.set_tracking_uri(tracking_uri(root))
    if mlflow.get_experiment_by_name(experiment) is None:
        artifacts = (root / "mlruns").resolve()
        artifacts.mkdir(parents=True, exist_ok=True)
        mlflow.create_experiment(experiment, artifact_location=artifacts.as_uri())
    mlflow.set_experiment(experiment)
    return mlflow


def git_commit(root: Path | None = None) -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root or repo_root(), capture_output=True,
                             text=True, timeout=10)
        commit = out.stdout.strip() or "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=root or repo_root(), capture_output=True, text=True, timeout=10)
        return commit + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def dvc_lock_hashes(stage: str, root: Path | None = None) -> dict[str, str]:
    """The ``dvc.lock`` md5 of each dependency of ``stage`` (empty when not locked yet).

    Note: during ``dvc repro`` the lock of the running stage is written after it finishes, so a run sees the
    hashes of the previous lock; the stage also records the md5 of its own inputs (see ``input_digest``).
    """
    lock = (root or repo_root()) / "dvc.lock"
    if not lock.is_file():
        return {}
    data = yaml.safe_load(lock.read_text()) or {}
    deps = (data.get("stages", {}).get(stage) or {}).get("deps", [])
    return {d["path"]: d.get("md5", "") for d in deps if "path" in d}


def run_tags(stage: str, root: Path | None = None) -> dict[str, str]:
    tags = {"git_commit": git_commit(root), "stage": stage}
    for path, md5 in dvc_lock_hashes(stage, root).items():
        tags[f"dvc.dep.{path}"] = md5
    return tags


def input_digest(paths: Iterable[Path]) -> str:
    """md5 over the bytes of the given files (sorted by path): the data set's digest for ``mlflow.data``."""
    import hashlib

    h = hashlib.md5()
    for p in sorted(Path(x) for x in paths):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()
