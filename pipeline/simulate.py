"""Stage ``simulate``: write the default campaigns of ``params.yaml`` under ``data/raw/sim/<id>/`` (manifest
+ MCAP / stand CSV) and their ground truth under ``data/truth/<id>/``; metrics to
``reports/metrics/simulate.json`` (``campaigns``, ``files``, ``messages``, ``samples_20hz``, ``by_campaign``).

    python -m pipeline.stages.simulate [--scale X] [--workers N]
"""
from __future__ import annotations


def check_registered(params: dict, cfg) -> list[str]:
    """Simulated campaigns missing from the top-level ``campaigns`` registry (or pointing elsewhere)."""
    reg = params.get("campaigns") or {}
    problems = []
    for cid, spec in cfg.campaigns.items():
        entry = reg.get(cid)
        want = f"data/raw/sim/{cid}"
        if not isinstance(entry, dict) or entry.get("raw") != want or entry.get("kind") != spec.kind:
            problems.append(f"campaigns.{cid} should be {{kind: {spec.kind}, raw: {want}}}, got {entry!r}")
    return problems
