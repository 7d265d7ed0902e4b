"""The one reader (and writer) of ``data/truth/<id>/``: the simulator's ground truth.

Only validation and evaluation may import this module; ingest, prepare, fuse, calibrate, labels, dataset
and train must not (``tests/test_architecture.py`` enforces it). Keeping truth behind one module makes that
rule checkable.

Layout (docs/CONTRACTS.md §5):

* ``truth.json``: ``campaign``, ``kind``, ``seed``, ``site``, ``plant`` (``PlantParams.to_dict()`` of the
  true plant), ``clock_model`` (the equations), and ``sessions``: per session (file stem) its ``t0_ns``,
  ``duration_s``, scenario data (``mass_kg``, ambient offsets, ...) and ``clocks``: per stream
  ``{offset_ns, drift_ppm, jitter_ns, latency_ns, latency_jitter_ns, spike_prob, spike_ns, t_ref_ns}`` so that
  ``publish_time - t_true = offset_ns + drift_ppm·1e-6·(t_true - t_ref_ns)`` and
  ``log_time - t_true = latency > 0``.
* ``truth.parquet``: one row per truth tick, ``t_ns`` on the flight computer's clock, ``session``,
  ``alt_m`` (true altitude MSL; chamber: pressure altitude of the chamber), ``thrust_n`` (per-rotor mean),
  ``torque_nm``, ``omega_rpm``, ``pitch_deg``, ``esc_input_current_a`` (ESC input current, per-motor mean; what
  the ESC telemetry and, on a stand, the supply current report), ``motor_phase_current_a`` (motor winding current,
  per-motor mean), ``motor_temp_c`` (hottest
  winding), ``density_kgm3``, ``pressure_pa``, ``temp_c``, ``rh_pct`` and, for flights, ``vz_mps``,
  ``soc_frac``, ``battery_voltage_v``, ``battery_current_a``, ``tilt_deg``, ``gust_mps``.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pandas as pd

from . import atomicio
from .config import Paths

TRUTH_JSON = "truth.json"
TRUTH_PARQUET = "truth.parquet"


class TruthError(RuntimeError):
    """Truth files missing or malformed."""


def truth_dir(campaign_id: str, root: Path | None = None) -> Path:
    return Paths(root).truth(campaign_id)


def write_truth(folder: Path, meta: dict[str, Any], frame: pd.DataFrame) -> list[Path]:
    """Write ``truth.json`` and ``truth.parquet`` atomically (sorted by session, t_ns)."""
    folder = Path(folder)
    frame = frame.sort_values(["session", "t_ns"], kind="stable").reset_index(drop=True)
    return [atomicio.write_json(folder / TRUTH_JSON, meta), atomicio.write_parquet(folder / TRUTH_PARQUET, frame)]


TRUTH_STAMPS = "stamps.parquet"


def write_stamps(folder: Path, frame: pd.DataFrame) -> Path:
    """``stamps.parquet``: ``session, stream, publish_ns, t_true_ns`` of messages whose clock was faulted."""
    frame = frame.sort_values(["session", "stream", "publish_ns"], kind="stable").reset_index(drop=True)
    return atomicio.write_parquet(Path(folder) / TRUTH_STAMPS, frame)


def load_stamps(campaign_id: str, root: Path | None = None) -> pd.DataFrame | None:
    """The true instants of faulted messages, or None when the campaign has no clock faults."""
    p = truth_dir(campaign_id, root) / TRUTH_STAMPS
    return pd.read_parquet(p) if p.is_file() else None


def load_truth(campaign_id: str, root: Path | None = None, columns: list[str] | None = None,
               ) -> tuple[dict[str, Any], pd.DataFrame]:
    """Return ``(truth.json as dict, truth.parquet as DataFrame)`` of one campaign; with ``columns``, only those
    of them the file has, plus ``t_ns`` and ``session`` (the quality report reads 3 of 24 columns)."""
    folder = truth_dir(campaign_id, root)
    jpath, ppath = folder / TRUTH_JSON, folder / TRUTH_PARQUET
    for p in (jpath, ppath):
        if not p.is_file():
            raise TruthError(f"truth of campaign {campaign_id!r}: {p} does not exist (run `python -m pipeline.stages.simulate`)")
    try:
        meta = json.loads(jpath.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise TruthError(f"{jpath}: not valid JSON ({exc})") from exc
    if columns is None:
        frame = pd.read_parquet(ppath)
    else:
        import pyarrow.parquet as pq  # lazy: only the column-restricted read needs the schema
        have = set(pq.read_schema(ppath).names)
        frame = pd.read_parquet(ppath, columns=[c for c in dict.fromkeys(["t_ns", "session", *columns]) if c in have])
    for col in ("t_ns", "session"):
        if col not in frame.columns:
            raise TruthError(f"{ppath}: column {col!r} missing")
    return meta, frame


def load_plant(campaign_id: str, root: Path | None = None):
    """The true ``PlantParams`` the campaign was simulated with."""
    from .physics.params import PlantParams  # lazy: physics.params pulls numba at import; only this path needs it

    meta, _ = load_truth(campaign_id, root)
    return PlantParams.from_dict(meta["plant"])


def campaigns_with_truth(root: Path | None = None) -> list[str]:
    base = Paths(root).truth_root
    if not base.is_dir():
        return []
    return sorted(p.name for p in base.iterdir() if (p / TRUTH_JSON).is_file())
