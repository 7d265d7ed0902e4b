"""pytest plugin of mutation runs (``bench.mutation`` copies it into the throw-away tree and loads it with ``-p``):
the selected tests run fastest first, by the per-test durations mutmut measured in its stats run, so that under
``-x`` a killed mutant stops at its cheapest failing test. Which tests run, and what they assert, is unchanged."""
from __future__ import annotations

import json
from pathlib import Path

_DURATIONS: dict[str, float] | None = None


def _durations() -> dict[str, float]:
    global _DURATIONS
    if _DURATIONS is None:
        f = Path("mutmut-stats.json")          # mutmut runs the tests from its mutants/ folder
        try:
            _DURATIONS = dict(json.loads(f.read_text()).get("duration_by_test") or {}) if f.exists() else {}
        except (OSError, ValueError):
            _DURATIONS = {}
    return _DURATIONS


def pytest_collection_modifyitems(session, config, items):
    d = _durations()
    if d:
        items.sort(key=lambda it: d.get(it.nodeid, 0.0))       # stable: ties keep their order
