"""Stage ``fusion_summary``: every campaign's ``data/interim/<id>/fuse/metrics.json`` ->
``reports/metrics/fusion.json`` = ``{"overall": {...}, "campaigns": {"<id>": {...}}}``.

Per campaign: ``alignment_p99_ms`` (stream -> ms, against the simulator's clocks; null without truth),
``alignment_bound_p99_ms`` (stream -> ms, the truth-free bound of ``pipeline.prep.align``; it must be >= the
former), ``alignment_verdict`` (ok / degraded / failed; unchecked: no stream had a sender clock to check),
``rmse_fused_m``, ``rmse_gps_m``, ``rmse_baro_m`` (against truth, same ticks) and the fusion counts.
Overall (over the campaigns whose alignment verdict is ok or unchecked; degraded and failed ones are listed in
``campaigns_alignment_flagged``): ``alignment_p99_ms`` and ``alignment_bound_p99_ms`` = the worst campaign per stream; RMSEs pooled over campaigns (root of the
tick-weighted mean square); ``rmse_reduction_vs_gps_pct`` from the pooled RMSEs; ``fused_beats_both``
true only if it holds in every campaign that has GPS and truth.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .. import atomicio
from ..config import Paths


KEYS = ("alignment_p99_ms", "alignment_bound_p99_ms", "alignment_verdict", "rmse_fused_m", "rmse_gps_m", "rmse_baro_m", "rmse_reduction_vs_gps_pct",
        "fused_beats_both", "rmse_ticks", "alignment_residual_p99_ms", "gps_gated_ticks", "gps_used_ticks",
        "gps_ok_ticks", "ticks", "filter_restarts", "truth_available")


def _pooled(per: dict[str, dict], key: str) -> float | None:
    num = den = 0.0
    for m in per.values():
        v, n = m.get(key), m.get("rmse_ticks") or 0
        if v is not None and n:
            num += v * v * n
            den += n
    return (num / den) ** 0.5 if den else None


def summarise(per_campaign: dict[str, dict[str, Any]]) -> dict[str, Any]:
    campaigns = {cid: {k: m.get(k) for k in KEYS if k in m} for cid, m in sorted(per_campaign.items())}
    # A campaign whose own (truth-free) alignment verdict is not ok -- the clock-fault stress campaign, or a
    # real one with bad clocks -- is reported per campaign but left out of the overall figures.
    flagged = sorted(c for c, m in campaigns.items() if m.get("alignment_verdict") not in (None, "ok", "unchecked"))
    pool = {c: m for c, m in campaigns.items() if c not in flagged}
    worst: dict[str, float] = {}
    for m in pool.values():
        for s, v in (m.get("alignment_p99_ms") or {}).items():
            if v is not None:
                worst[s] = max(worst.get(s, 0.0), float(v))
    bound: dict[str, float] = {}
    for m in pool.values():
        for s, v in (m.get("alignment_bound_p99_ms") or {}).items():
            if v is not None:
                bound[s] = max(bound.get(s, 0.0), float(v))
    with_gps = {c: m for c, m in pool.items() if m.get("rmse_gps_m") is not None}
    overall = {"alignment_p99_ms": dict(sorted(worst.items())),
               "alignment_bound_p99_ms": dict(sorted(bound.items())),
               "alignment_verdicts": {c: m.get("alignment_verdict") for c, m in campaigns.items()},
               "campaigns_alignment_flagged": flagged,
               "rmse_fused_m": _pooled(with_gps, "rmse_fused_m"),
               "rmse_gps_m": _pooled(with_gps, "rmse_gps_m"),
               "rmse_baro_m": _pooled(with_gps, "rmse_baro_m"),
               "campaigns_with_truth_and_gps": sorted(with_gps),
               "fused_beats_both": bool(with_gps) and all(m.get("fused_beats_both") for m in with_gps.values()),
               "ticks": sum(int(m.get("ticks") or 0) for m in pool.values())}
    if overall["rmse_fused_m"] is not None and overall["rmse_gps_m"]:
        overall["rmse_reduction_vs_gps_pct"] = 100.0 * (overall["rmse_fused_m"] / overall["rmse_gps_m"] - 1.0)
    return {"overall": overall, "campaigns": campaigns}


def run_stage(params: dict, root: Path | None = None) -> dict[str, Any]:
    """Read every campaign's fuse metrics (``params["campaigns"]``, sorted), write ``reports/metrics/fusion.json``
    (:func:`summarise`) and return it. A campaign without its fuse metrics is named in one FileNotFoundError."""
    paths = Paths(root)
    per, missing = {}, []
    for cid in sorted(params.get("campaigns") or {}):
        f = paths.interim(cid) / "fuse" / "metrics.json"
        if f.is_file():
            per[cid] = json.loads(f.read_text(encoding="utf-8"))
        else:
            missing.append(str(f))
    if missing:
        raise FileNotFoundError("missing fuse metrics (run the fuse stages first, e.g. `dvc repro fuse@<id>`): "
                                + ", ".join(missing))
    out = summarise(per)
    atomicio.write_json(paths.metrics("fusion"), out)
    return out
