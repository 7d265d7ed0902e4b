"""The paper's published figures, from their one home ``pipeline/paper_figures.yaml``.

Every report that quotes the paper (evaluation, quantization, plant, fusion quality, MCU, docs/results.md) reads
:data:`FIGURES`; a stage that imports this module lists both files in its ``dvc.yaml`` deps.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

FILE = Path(__file__).with_name("paper_figures.yaml")
SECTIONS = ("tables", "ete_gain_4000m_pct", "model", "fusion_rmse_vs_gps_pct", "fusion_rmse_alt_m",
            "thrust_loss_4000m_pct", "dataset", "text")


def load(path: Path = FILE) -> dict[str, Any]:
    """The figures as a dict; a missing or unknown top-level key fails with one sentence naming the file."""
    data = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    if not isinstance(data, dict):
        raise ValueError(f"{path}: expected a mapping of the paper's figures, got {type(data).__name__}")
    missing = [k for k in SECTIONS if k not in data]
    unknown = sorted(set(data) - set(SECTIONS))
    if missing or unknown:
        raise ValueError(f"{path}: missing key(s) {missing}, unknown key(s) {unknown}; expected exactly {list(SECTIONS)}")
    return data


def num(x: float) -> str:
    """A paper figure as printed: ``15.2``, ``98``, ``0.3`` (no trailing zeros, no exponent)."""
    return f"{x:g}"


FIGURES: dict[str, Any] = load()
