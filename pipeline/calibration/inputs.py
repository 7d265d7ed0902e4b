"""The calibration input of one campaign (issue 15): what ``calibrate@<vehicle>`` reads, in a folder of its kind.

DVC cannot filter the ``campaigns`` mapping by kind or vehicle, so a dependency of ``calibrate@<vehicle>`` on
``data/interim`` (every campaign's frames) reran every fit when a flight campaign was added. The per-campaign stage
``calibration_input@<id>`` (a ``foreach`` over ``campaigns``) writes ``data/calibration_input/<kind>/<id>/``
instead: a chamber campaign's aligned frame (a byte copy of ``data/interim/<id>/aligned.parquet``) and
``campaign.json`` (its id, kind and ``params.yaml`` entry, which names its vehicle); a flight campaign's folder holds ``campaign.json`` only. The fits
depend on ``data/calibration_input/chamber`` (:data:`KIND_FOLDER`): a flight campaign added, changed or removed
leaves it untouched, a chamber campaign (of any vehicle: one folder for all, the fits' JSON is byte-stable) or a
change of its vehicle or frame reruns them. The folder carries a committed README so that it exists before the
first chamber campaign (a vehicle without one is calibrated from its datasheet).
"""
from __future__ import annotations

import shutil
from pathlib import Path

from .. import atomicio
from ..config import Paths, load_params

INPUT_DIR = "calibration_input"
KIND_FOLDER = "chamber"             # calibrate@<vehicle> depends on data/calibration_input/chamber only
FRAME = "aligned.parquet"


class CalibrationInputError(ValueError):
    """A campaign whose calibration input cannot be written (unregistered, no aligned frame)."""


def input_dir(paths: Paths, kind: str, campaign: str) -> Path:
    return paths.data / INPUT_DIR / kind / campaign


def chamber_frame(paths: Paths, campaign: str) -> Path:
    """The aligned frame of a chamber campaign as the fits read it (written by ``calibration_input@<id>``)."""
    return input_dir(paths, KIND_FOLDER, campaign) / FRAME


def write_input(campaign: str, root: Path | None = None) -> dict:
    """``data/calibration_input/<kind>/<campaign>/``: ``campaign.json`` and, for a chamber campaign, its frame."""
    paths = Paths(root)
    params = load_params(paths.root / "params.yaml")
    entry = (params.get("campaigns") or {}).get(campaign)
    if not isinstance(entry, dict) or not entry.get("kind"):
        raise CalibrationInputError(f"params.yaml campaigns.{campaign}: not registered (or without a kind)")
    kind = str(entry["kind"])
    out = input_dir(paths, kind, campaign)
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    # The params entry (kind, vehicle, ...): a chamber campaign moved to another vehicle changes this folder.
    # Read here without pipeline.vehicles, whose physics imports would cost this small stage seconds.
    meta = {"campaign": campaign, "kind": kind, "entry": entry}
    if kind == KIND_FOLDER:
        src = paths.interim(campaign) / FRAME
        if not src.is_file():
            raise CalibrationInputError(f"{src}: missing (chamber campaign {campaign!r}); run its prepare stage")
        with atomicio.atomic_path(out / FRAME) as tmp:
            shutil.copyfile(src, tmp)
        meta["frame"] = FRAME
    else:
        meta["frame"] = None
        meta["note"] = "not a chamber campaign: the fits do not read it"
    atomicio.write_json(out / "campaign.json", meta)
    return meta
