"""The label stages: ``label@<campaign>`` (the campaign's fused frame and its vehicle's calibrated plant ->
data/labeled/<campaign>/ labeled.parquet, label_metrics.json and the ledger; a campaign that cannot be labeled
is skipped with every reason, never a crash) and ``label_table@<vehicle>`` (the vehicle's rotor table)."""
from __future__ import annotations

import json
import time
from pathlib import Path

import pandas as pd

from .. import atomicio
from ..config import Paths, campaign_section, load_params
from ..ledger import Ledger
from ..physics.params import PlantParams
from ..prep.timebase import DEFAULT_GRID_RATE_HZ, NS_PER_S
from ..vehicles import calibrated_path, campaign_vehicle
from .frame import label_frame, label_metrics
from .problem import EXTRA_COLUMNS, LABEL_COLUMNS, LabelConfig, LabelError
from .table import build_rotor_table, label_table_path, save_rotor_table, stage_table, table_key


def _manifest_vehicle(campaign: str, paths: Paths, entry: dict) -> tuple[Path, dict]:
    """(path of the campaign's ``campaign.yaml``, its ``vehicle`` section: {} when there is no manifest), read
    and validated by :func:`~pipeline.io.manifest.load_manifest` (a bad manifest raises its sentences)."""
    # lazy: pipeline.io.manifest brings pandera and the stream schemas (~1 s of imports); label_table imports
    # this module and reads no manifest
    from ..io.manifest import MANIFEST_NAME, load_manifest

    folder = paths.campaign_raw(entry, campaign)
    manifest = folder / MANIFEST_NAME
    if not manifest.is_file():
        return manifest, {}
    return manifest, load_manifest(folder, require_files=False).vehicle


def _campaign_mass(campaign: str, paths: Paths, entry: dict) -> float | None:
    mass = _manifest_vehicle(campaign, paths, entry)[1].get("mass_kg")
    return float(mass) if mass is not None else None


def campaign_plant(campaign: str, params: dict, paths: Paths) -> tuple[str, PlantParams, str, bool]:
    """(vehicle name, plant, one sentence for the ledger, calibrated?) of a campaign: its vehicle's
    ``models/vehicles/<name>.json`` (the calibrate@<name> stage), which is the datasheet when no chamber campaign
    names the vehicle. The manifest's ``vehicle.name``, where given, must agree with params.yaml."""
    name = campaign_vehicle(params, campaign)
    entry = (params.get("campaigns") or {}).get(campaign) or {}
    manifest, declared = _manifest_vehicle(campaign, paths, entry)
    declared = declared.get("name")
    if declared is not None and str(declared) != name:
        raise LabelError(f"{manifest}: vehicle.name {declared!r} but params.yaml campaigns.{campaign}.vehicle is "
                         f"{name!r}; make them agree")
    path = calibrated_path(name, paths.root)
    if not path.is_file():
        raise LabelError(f"{path}: missing; run `dvc repro calibrate@{name}` first")
    data = json.loads(path.read_text(encoding="utf-8"))
    fit = data.get("fit") or {}
    calibrated = bool(fit.get("calibrated", True))
    if calibrated:
        note = (f"plant: vehicle {name}, calibrated from chamber campaign(s) {', '.join(fit.get('campaigns', []))} "
                f"({path.relative_to(paths.root) if paths.root in path.parents else path})")
    else:
        note = f"plant: vehicle {name}, NOT CALIBRATED (datasheet values): {fit.get('reason', 'no chamber campaign')}"
    return name, PlantParams.from_dict(data["plant"]), note, calibrated


def _has_values(df: pd.DataFrame, column: str) -> bool:
    return column in df.columns and bool(df[column].notna().any())


# What the label inputs are, where they come from and what a user can do when a campaign lacks them.
LABEL_INPUTS: dict[str, str] = {
    "amb_temp_c": "no ambient temperature: add ambient.temp_c (a constant {value: 21} for a lab at steady conditions)",
    "pressure_pa": "no air pressure: add baro.pressure_pa or ambient.pressure_pa (a constant {value: 101325} for a lab)",
    "rh_pct": "no humidity: add ambient.rh_pct (a constant {value: 40} if unmeasured)",
    "motor_temp_c": "no motor temperature: add motor_temp.temp_c (a constant for a short cold run)",
}


def label_input_gaps(df: pd.DataFrame, kind: str) -> list[str]:
    """One sentence per label input the frame lacks entirely (a column absent or null throughout)."""
    if len(df) == 0:
        return []
    out = [why for col, why in LABEL_INPUTS.items() if not _has_values(df, col)]
    bus = "battery_voltage_v" if kind == "flight" and _has_values(df, "battery_voltage_v") else "voltage_v"
    if not _has_values(df, bus):
        out.append("no bus voltage: add battery.voltage_v (flight) or stand.voltage_v (chamber)")
    return out


def _skip_reason(campaign: str, kind: str, df: pd.DataFrame, src: Path, paths: Paths,
                 entry: dict) -> tuple[str | None, float | None, str | None]:
    """(why the campaign cannot be labeled, every reason joined, or None; the flight's take-off mass m; the
    ledger note when labels are made despite a failed clock alignment, or None)."""
    missing = []                     # every reason, so the user can fix them all at once
    mass = None
    if len(df) == 0:                 # the first cause: nothing reached this stage
        missing.append(f"{src.name} has 0 rows (the ingest report and the prepare and fuse ledgers say why)")
    if kind == "flight":
        mass = _campaign_mass(campaign, paths, entry)
        if mass is None:
            missing.append("no vehicle.mass_kg in the manifest: no thrust source for flight labels")
    elif not _has_values(df, "thrust_n"):
        missing.append("no thrust_n (load cell) values")
    esc = [c for c in ("omega_rpm", "esc_input_current_a") if not _has_values(df, c)]
    if esc:
        missing.append(f"no ESC stream ({'/'.join(esc)} without values)")
    missing += label_input_gaps(df, kind)
    # issue 14: a campaign whose clock alignment failed is not labeled unless params allow it; the reason is
    # listed with every other one (the user fixes them all at once), and labels made anyway say so (ledger)
    failed_note = alignment_failed_note(paths, campaign, missing)
    skip = "; ".join(missing) if missing else None
    return skip, mass, failed_note


def alignment_failed_note(paths: Paths, campaign: str, missing: list[str]) -> str | None:
    """Read ``prepare/alignment_verdict.json``: when the alignment is ``failed`` and labels are not allowed,
    append the skip reason to ``missing``; when they are allowed (``align.label_if_failed: true``), return
    the ledger note that the labels were made despite a failed alignment. None otherwise.

    A missing or unreadable verdict file fails closed (the gate cannot tell ``ok`` from ``failed``): the campaign is
    skipped with a reason naming the file, whatever ``align.label_if_failed`` says (the prepare stage always writes it)."""
    verdict_file = paths.interim(campaign) / "prepare" / "alignment_verdict.json"
    if not verdict_file.is_file():
        missing.append(f"no clock alignment verdict ({paths.rel(verdict_file)} is missing): run the prepare stage "
                       f"(dvc repro prepare@{campaign})")
        return None
    try:
        v = json.loads(verdict_file.read_text(encoding="utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:       # a damaged file fails closed too, saying which and why
        missing.append(f"clock alignment verdict {paths.rel(verdict_file)} is not readable JSON ({exc}): "
                       f"rerun the prepare stage (dvc repro prepare@{campaign} --force)")
        return None
    bad = [s for s, x in (v.get("streams") or {}).items() if x == "failed"]
    if not v.get("labels_allowed", True):
        missing.append(f"clock alignment verdict failed (streams {', '.join(bad)}); "
                       "set align.label_if_failed: true to label it anyway")
        return None
    if v.get("verdict") == "failed":
        return (f"labeled despite a FAILED clock alignment (streams {', '.join(bad) or '?'}): "
                "align.label_if_failed: true")
    return None


def _grid_period_ns(params: dict, campaign: str) -> float:
    """The tick period of the campaign's prepared frame: ``NS_PER_S / align.rate_hz`` (params.yaml, with the
    campaign's own ``align`` override; ``timebase.DEFAULT_GRID_RATE_HZ`` when omitted, as for the resampler)."""
    rate = campaign_section(params, campaign, "align").get("rate_hz", DEFAULT_GRID_RATE_HZ)
    if not float(rate) > 0:
        raise LabelError(f"params.yaml align.rate_hz: {rate!r}; the label stage needs the prepared grid's rate")
    return NS_PER_S / float(rate)


def _skipped(campaign: str, n_rows: int, reason: str, notes: tuple[str, ...] = ()) -> tuple[Ledger, pd.DataFrame]:
    """A fresh ledger saying why the campaign's ``n_rows`` rows were not labeled, and the empty labeled frame."""
    ledger = Ledger(campaign, "label").start(n_rows)
    for note in notes:
        ledger.note(note)
    ledger.skip(reason)
    ledger.remove("campaign_skipped", n_rows)
    ledger.finish(0)
    return ledger, pd.DataFrame(columns=LABEL_COLUMNS + EXTRA_COLUMNS)


def run_stage(campaign: str, root: Path | None = None) -> dict:
    """label@<campaign>: label the campaign's fused (else aligned) frame on its vehicle's plant; writes
    data/labeled/<campaign>/{labeled.parquet, label_metrics.json, ledger}; returns the metrics."""
    paths = Paths(root)
    params = load_params(paths.root / "params.yaml")
    entry = (params.get("campaigns") or {}).get(campaign)
    if entry is None:
        raise LabelError(f"params.yaml campaigns: no campaign {campaign!r}")
    kind = entry.get("kind", "flight")
    config = LabelConfig.from_params(params.get("labels"))
    src = paths.interim(campaign) / ("fused.parquet" if (paths.interim(campaign) / "fused.parquet").is_file()
                                     else "aligned.parquet")
    vehicle_name, plant_params, plant_note, calibrated = campaign_plant(campaign, params, paths)
    if not src.is_file():
        skip = f"{src.relative_to(paths.root) if paths.root in src.parents else src} does not exist (no fused frame)"
        df, mass, failed_note = pd.DataFrame(), None, None
    else:
        df = pd.read_parquet(src)
        skip, mass, failed_note = _skip_reason(campaign, kind, df, src, paths, entry)
    t0 = time.perf_counter()
    stats: dict = {}
    if skip:
        ledger, labeled = _skipped(campaign, len(df), skip, (plant_note,))
    else:
        ledger = Ledger(campaign, "label")
        ledger.note(plant_note)
        if failed_note:
            ledger.note(failed_note)
        try:
            t_table = time.perf_counter()
            table, table_source = stage_table(paths, vehicle_name, plant_params, config)
            t_table = time.perf_counter() - t_table
            grid = _grid_period_ns(params, campaign)
            labeled, stats = label_frame(df, plant_params, config, kind, mass, ledger, where=str(src),
                                         progress=True, table=table, grid_period_ns=grid)
            stats.update(table_seconds=t_table, table_source=table_source)
        except (LabelError, ValueError, ArithmeticError) as exc:   # an input the checks did not foresee:
            skip = str(exc).replace(str(paths.root) + "/", "")     # skip with the reason, never crash
            if not isinstance(exc, LabelError):
                skip = f"the label search failed on this campaign's inputs ({type(exc).__name__}: {skip})"
            ledger, labeled = _skipped(campaign, len(df), skip, (plant_note,))
    seconds = time.perf_counter() - t0
    labeled = labeled.copy()
    labeled["vehicle"] = pd.Series([vehicle_name] * len(labeled), index=labeled.index, dtype=object)
    metrics = label_metrics(labeled, stats, config, seconds, kind)
    metrics.update(campaign=campaign, skipped=skip, vehicle=vehicle_name, plant_calibrated=calibrated,
                   plant=plant_note, source=str(src.relative_to(paths.root)) if src.is_absolute()
                   and paths.root in src.parents else str(src))
    out_dir = paths.labeled(campaign)
    atomicio.write_parquet(out_dir / "labeled.parquet", labeled)
    atomicio.write_json(out_dir / "label_metrics.json", metrics)
    ledger.write(out_dir / "ledger")     # inside this stage's own output (DVC: no writes into others' outs)
    return metrics


def run_table_stage(vehicle_name: str, root: Path | None = None) -> dict:
    """label_table@<vehicle>: the rotor table of the vehicle's calibrated rotor, built once for all of its
    campaigns' label stages (it depends on the rotor and :data:`TABLE_FIELDS` only, not on a campaign's data)."""
    paths = Paths(root)
    params = load_params(paths.root / "params.yaml")
    config = LabelConfig.from_params(params.get("labels"))
    path = calibrated_path(vehicle_name, paths.root)
    if not path.is_file():
        raise LabelError(f"{path}: missing; run `dvc repro calibrate@{vehicle_name}` first")
    rotor_params = PlantParams.from_dict(json.loads(path.read_text(encoding="utf-8"))["plant"]).rotor
    t0 = time.perf_counter()
    table = build_rotor_table(rotor_params, config, threads=max(1, int(config.workers)))
    seconds = time.perf_counter() - t0
    out = save_rotor_table(label_table_path(paths, vehicle_name), table, table_key(rotor_params, config))
    return {"vehicle": vehicle_name, "shape": list(table.shape), "table_seconds": seconds,
            "path": str(out.relative_to(paths.root))}
