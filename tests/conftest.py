"""Test-wide settings: never touch the user's MLflow store, never phone home; the CPU pins first."""
import os

import pipeline  # noqa: F401  first: its CPU-dispatch pins (pipeline/numerics.py) before numpy or torch loads

import pytest

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
os.environ.setdefault("DVC_NO_ANALYTICS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture(autouse=True)
def _isolated_mlflow(tmp_path, monkeypatch):
    """Every test gets its own MLflow store unless it sets one itself."""
    monkeypatch.setenv("HAARN_MLFLOW_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    monkeypatch.setenv("MLFLOW_DISABLE_TELEMETRY", "true")
    yield


def pytest_collection_modifyitems(session, config, items):
    """The end-to-end files (marked ``slow``: DVC or the whole pipeline, minutes each) first, in file order, the
    rest after them in collection order (a stable sort). With ``--dist loadfile --no-loadscope-reorder`` (the
    Makefile's ``test``) xdist hands files out in this order, so the longest file starts at once instead of last:
    xdist's default reorder by test count put ``test_guide_e2e.py`` (3 tests, ~290 s) near the end of the queue
    and the suite's wall time became the rest of the queue plus that file (592-622 s on CI)."""
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
