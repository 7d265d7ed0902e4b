"""The ``haarn`` command (also ``python -m pipeline``): add, check, list, train on, remove campaigns; the MLflow UI.

    haarn campaign add PATH --kind flight|chamber [--name NAME] [--site-alt M] [--mass-kg KG] [--dry-run] [--no-dvc]
    haarn campaign check NAME
    haarn campaign list
    haarn campaign train NAME      (train on a held-out campaign: dataset.train_campaigns)
    haarn campaign remove NAME
    haarn ui [--port 5000]

Exit codes: 0 success; 2 a usage or validation error (printed as sentences naming the file and the field,
never a traceback); 1 an unexpected failure (with the traceback, so it can be reported).
The commands only prepare and describe campaigns; the data flows through ``dvc repro``.

``add`` always helps: ``--dry-run -v`` prints the proposed manifest even when streams fail (each failed stream
commented with its reason), names the streams labels or fusion need and how to supply them, refuses a file
another campaign already holds (same SHA-256), and registers last, so Ctrl-C leaves nothing half-added.
``check`` validates every key of ``params.yaml`` (nearest valid key suggested). ``list`` shows the rows each
stage produced and why a stage produced none.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import traceback
from pathlib import Path
from typing import Any

import yaml

from . import atomicio
from . import campaigns as reg
from .calibration.inputs import input_dir as calibration_input_dir
from .config import ParamsError, Paths, load_params, repo_root
from .reports.campaign import format_report

# Imports inside the command functions below are on purpose: the readers, the ingest and the physics pull in
# numba and pandas (about 4 s), which `haarn --help`, `haarn ui` and `haarn campaign list` do not need (under 1 s).

EXIT_OK, EXIT_UNEXPECTED, EXIT_USER = 0, 1, 2


# ------------------------------------------------------------------------------------ errors

def _user_error_types() -> tuple[type[BaseException], ...]:
    """The project's error classes that describe bad input (printed as sentences, exit code 2)."""
    # The readers and the ingest pull in numba and pandas (the module comment above); a missing one is a bug.
    from pandera.errors import SchemaError, SchemaErrors  # lazy: see above
    from .prep.ingest import IngestError  # lazy: see above
    from .io.canonical import ReaderError  # lazy: see above
    from .io.manifest import ManifestError  # lazy: see above
    from .io.units import UnitError  # lazy: see above
    from .vehicles import VehicleError  # lazy: see above

    return (reg.CampaignError, ParamsError, ManifestError, ReaderError, UnitError, IngestError, VehicleError,
            SchemaError, SchemaErrors)


def describe_error(exc: BaseException) -> str:
    """A readable message; pandera's lazy ``SchemaErrors`` become one line per failed column and check."""
    cases = getattr(exc, "failure_cases", None)
    if cases is not None and hasattr(cases, "groupby") and len(cases):
        lines = [str(exc).splitlines()[0] if str(exc) else "schema validation failed:"]
        cols = [c for c in ("schema_context", "column", "check") if c in cases.columns]
        for key, part in cases.groupby(cols, dropna=False, sort=True):
            key = key if isinstance(key, tuple) else (key,)
            where = dict(zip(cols, key))
            examples = ", ".join(str(v) for v in part.get("failure_case", part.iloc[:, 0]).head(3))
            rows = ", ".join(str(v) for v in part.get("index", []).head(3)) if "index" in part else "?"
            lines.append(f"  column {where.get('column')!s}: check {where.get('check')!s} failed for "
                         f"{len(part)} row(s) (rows {rows}; values {examples})")
        return "\n".join(lines)
    return str(exc)


# ------------------------------------------------------------------------------------ reading

def inspect_folder(folder: Path, display: str) -> dict[str, Any]:
    """Run the ingest stage's own function (manifest, readers, schemas) on ``folder``, outputs thrown away.

    Returns the ingest report. Paths of ``folder`` in error messages are shown as ``display`` (the
    campaign's place in the repository, not a temporary folder).
    """
    from .prep.ingest import IngestError, ingest_campaign  # lazy: ingest pulls pandas at import; only this path needs it

    with tempfile.TemporaryDirectory(prefix="haarn-inspect-") as out:
        try:
            return ingest_campaign(folder, out, show_progress=False)
        except IngestError as exc:
            raise IngestError(str(exc).replace(str(folder), display)) from None


def _propose(folder: Path, kind: str, display: str) -> dict[str, Any]:
    from .io import propose_manifest  # lazy: io pulls pandas at import; only this path needs it
    from .io.units import UnitError  # lazy: io.units pulls pandas at import; only this path needs it

    try:
        return propose_manifest(folder, kind)
    except UnitError as exc:  # a unit in a file's header or log that no table knows
        files = ", ".join(sorted(p.name for p in folder.rglob("*") if p.is_file()))
        raise reg.CampaignError(f"{display} ({files}): cannot propose a stream mapping: {exc}") from None
    except ValueError as exc:  # no file with a known ending, or an unknown kind: the user's input
        raise reg.CampaignError(str(exc).replace(str(folder), display)) from None


def _commented(block: str, indent: str = "") -> list[str]:
    return [f"{indent}# {ln}" if ln.strip() else "#" for ln in block.rstrip().splitlines()]


AMBIENT_SUGGESTION = {"source": "csv", "fields": {"temp_c": {"value": 21.0}, "pressure_pa": {"value": 101325.0},
                                                  "rh_pct": {"value": 40.0}}}


def manifest_text(manifest: dict[str, Any], notes: list[str], source: Path,
                  failed: dict[str, tuple[Any, str]] | None = None) -> str:
    """The ``campaign.yaml`` to write: the proposal's notes become comments above the mapping.

    Streams that were proposed but could not be read (``failed``: stream -> (spec, reason)) stay in the file
    as commented blocks under ``streams:`` with their reason; a chamber campaign without ambient conditions
    gets a commented constant-conditions block to fill in (labels need the air temperature).
    """
    from .io.manifest import dump_manifest  # lazy: io.manifest pulls pandas at import; only this path needs it

    head = [f"# Proposed by `haarn campaign add` from {source.name}. Review the stream mapping, units and",
            "# signs, then run `haarn campaign check <id>` (docs/campaigns.md)."]
    head += [f"# note: {n}" for n in notes]
    body = dict(manifest)
    sign = body.pop("sign", None)
    extra: list[str] = []
    for name, (spec, why) in (failed or {}).items():
        extra.append(f"  # {name}: left out, it could not be read: {why}")
        if spec is not None:
            extra += _commented(dump_manifest({name: spec}), "  ")
    streams = body.get("streams") or {}
    if manifest.get("kind") == "chamber" and "ambient" not in streams:
        extra.append("  # ambient: the files hold no air temperature, pressure or humidity, which labels need. If the")
        extra.append("  # lab's conditions were constant, uncomment this block and put in the measured values:")
        extra += _commented(dump_manifest({"ambient": AMBIENT_SUGGESTION}), "  ")
    text = dump_manifest(body)
    if extra:
        if not streams:
            text = text.replace("streams: {}\n", "streams:\n")
            extra.append("  {}  # (no stream could be proposed; replace this line by a stream block)")
        text += "\n".join(extra) + "\n"
    if sign:
        text += dump_manifest({"sign": sign})
    return "\n".join(head) + "\n" + text


# ------------------------------------------------------------------------------------ commands

def _rel(path: Path, root: Path) -> str:
    try:
        return str(path.resolve().relative_to(root.resolve()))
    except ValueError:
        return str(path)


def _own_manifest(source: Path) -> tuple[Path | None, dict[str, Any] | None]:
    """The campaign.yaml the source folder brings (and its content), else (None, None)."""
    # lazy: io.manifest pulls pandas at import; only this path needs it
    from .io.manifest import MANIFEST_NAME, read_manifest_data
    own_manifest = source / MANIFEST_NAME if source.is_dir() and (source / MANIFEST_NAME).is_file() else None
    if own_manifest is None:
        return None, None
    return own_manifest, read_manifest_data(own_manifest) or {}


def _new_campaign(args: argparse.Namespace, root: Path, source: Path, own_manifest: Path | None,
                  prepared: dict[str, Any] | None) -> tuple[str, str, Path]:
    """(name, kind, destination folder) of the campaign to add; a user error if it clashes or is unclear."""
    name = args.name or (str(prepared["id"]) if prepared and prepared.get("id") else reg.default_name(source))
    reg.validate_name(name)
    kind = args.kind or (prepared or {}).get("kind")
    if kind not in ("flight", "chamber"):
        raise reg.CampaignError("--kind: give --kind flight or --kind chamber (what the files record).")
    if prepared and prepared.get("kind") not in (None, kind):
        raise reg.CampaignError(f"{own_manifest}: field 'kind' is {prepared.get('kind')!r} but --kind is {kind!r}.")
    params_path = root / "params.yaml"
    if name in reg.registered(params_path):
        raise reg.CampaignError(f"{params_path}: campaign {name!r} is already registered under 'campaigns'; "
                                f"choose another --name, or run `haarn campaign remove {name}` first.")
    dest = Paths(root).raw(name)
    if dest.exists():
        raise reg.CampaignError(f"{dest}: folder already exists; it would be overwritten. Choose another --name "
                                f"or remove the folder.")
    holder = reg.content_holder(root, source)
    if holder is not None:
        raise reg.CampaignError(holder)
    return name, kind, dest


def _apply_options(args: argparse.Namespace, manifest: dict[str, Any], kind: str, notes: list[str]) -> list[str]:
    """--description, --site-*, --mass-kg/--n-rotors into ``manifest``; returns the notes still true."""
    if args.description:
        manifest["description"] = args.description
    if args.site_alt is not None or args.site_name:
        site = dict(manifest.get("site") or {})
        if args.site_alt is not None:
            site["alt_m"] = float(args.site_alt)
        if args.site_name:
            site["name"] = args.site_name
        manifest["site"] = site
    if args.mass_kg is not None or args.n_rotors is not None:
        if kind != "flight":
            raise reg.CampaignError("--mass-kg/--n-rotors describe a vehicle: they apply to --kind flight only.")
        vehicle = dict(manifest.get("vehicle") or {})
        if args.mass_kg is not None:
            vehicle["mass_kg"] = float(args.mass_kg)
        if args.n_rotors is not None:
            vehicle["n_rotors"] = int(args.n_rotors)
        manifest["vehicle"] = vehicle
        notes = [n for n in notes if "mass_kg" not in n]
    return notes


def _campaign_manifest(args: argparse.Namespace, root: Path, staging: Path, source: Path, name: str, kind: str,
                       prepared: dict[str, Any] | None, display: str):
    """(manifest, notes, comments, vehicle name) of the campaign copied into ``staging``."""
    notes: list[str] = []
    if prepared:
        manifest = dict(prepared)
    else:
        manifest = _propose(staging, kind, display)
        notes = [str(n).replace(str(staging), display) for n in manifest.pop("notes", [])]
    manifest["id"] = name
    manifest["kind"] = kind
    notes = _apply_options(args, manifest, kind, notes)
    vehicle_name = _campaign_vehicle_choice(root, args.vehicle, (manifest.get("vehicle") or {}).get("name"))
    if not prepared or args.vehicle:      # a manifest of the user's own is kept byte for byte unless --vehicle
        manifest["vehicle"] = {"name": vehicle_name, **{k: v for k, v in (manifest.get("vehicle") or {}).items()
                                                        if k != "name"}}
    if not prepared and (not manifest.get("description") or "proposed from" in str(manifest["description"])):
        manifest["description"] = f"proposed by haarn campaign add from {source.name}"
    comments = list(notes)
    if kind == "flight" and not (manifest.get("vehicle") or {}).get("mass_kg"):
        notes = [n for n in notes if "mass_kg" not in n]  # the ingest report says it under 'Ready for'
        comments = notes + ["vehicle.mass_kg is unknown: the label stage will skip this campaign (no thrust "
                            "source); add it here (take-off mass in kg)"]
    return manifest, notes, comments, vehicle_name


def _show_manifest(text: str, prepared: dict[str, Any] | None) -> None:
    from .io.manifest import MANIFEST_NAME  # lazy: io.manifest pulls pandas at import; only this path needs it
    print(f"{'Your' if prepared else 'Proposed'} {MANIFEST_NAME}:")
    print("  " + text.rstrip().replace("\n", "\n  "))


def _stage_campaign(args: argparse.Namespace, root: Path, source: Path, staging: Path, name: str, kind: str,
                    prepared: dict[str, Any] | None, display: str) -> str:
    """Copy ``source`` into ``staging``, write its campaign.yaml, read it like ingest and print the report.

    Returns the vehicle name of the campaign."""
    from .prep.ingest import IngestError  # lazy: ingest pulls pandas at import; only this path needs it
    from .io.manifest import MANIFEST_NAME, dump_manifest  # lazy: io.manifest pulls pandas at import; only this path needs it
    copied = reg.copy_into(source, staging)
    manifest, notes, comments, vehicle_name = _campaign_manifest(args, root, staging, source, name, kind,
                                                                 prepared, display)
    if prepared and manifest == prepared:
        text = (staging / MANIFEST_NAME).read_text(encoding="utf-8")  # yours, byte for byte
    else:
        text = dump_manifest(manifest) if prepared else manifest_text(manifest, comments, source)
        (staging / MANIFEST_NAME).write_text(text, encoding="utf-8")
    try:
        report = inspect_folder(staging, display)
    except IngestError:
        if args.dry_run or args.verbose:
            _show_manifest(text, prepared)        # the manifest to edit, even when it cannot be read as is
        raise
    if not prepared and report.get("missing_streams"):
        # A stream proposed but unreadable is commented out with its reason, so the user can edit and retry.
        failed = {n: ((manifest.get("streams") or {}).pop(n, None), why)
                  for n, why in report["missing_streams"].items()}
        text = manifest_text(manifest, comments, source, failed=failed)
        (staging / MANIFEST_NAME).write_text(text, encoding="utf-8")
    where = "a temporary folder (dry run)" if args.dry_run else display
    print(f"Copied {len(copied)} file(s) from {source} into {where}.")
    if args.dry_run or args.verbose:
        _show_manifest(text, prepared)
    else:
        print(f"Wrote {display}/{MANIFEST_NAME} ({'yours, kept' if prepared else 'proposed from the files'}; "
              f"edit it, then run `haarn campaign check {name}`).")
    print()
    print(format_report(report, display, notes))
    if report.get("skipped"):
        print(f"\nNothing downstream can use this campaign as it is: {report['skipped']}")
    return vehicle_name


def _track_and_register(args: argparse.Namespace, root: Path, dest: Path, name: str,
                        entry: dict[str, Any]) -> tuple[str, bool, list[str]]:
    """DVC-track ``dest`` and register ``entry`` in params.yaml; rolls both back if either fails.

    Ctrl-C-safe order: files, then DVC tracking (the .dvc file), then the registration in params.yaml
    (one atomic write) last. Any interruption before the registration rolls back the folder and the .dvc
    file, so params.yaml never names a campaign without its files and .dvc file.
    Returns (DVC message, DVC ok, files for git add)."""
    to_git = ["params.yaml"]
    registered = False
    try:
        if args.no_dvc:
            dvc_message = f"Not tracked by DVC (--no-dvc): run `dvc add {_rel(dest, root)}` before committing."
            dvc_ok = True
        else:
            result = reg.dvc_track(root, _rel(dest, root))
            dvc_message, dvc_ok = result.message, result.ok
            to_git += result.tracked
        reg.register(root / "params.yaml", name, entry)
        registered = True
    finally:
        if not registered:
            if not args.no_dvc:
                try:
                    reg.dvc_untrack(root, _rel(dest, root))
                finally:
                    dvc_file = dest.with_name(dest.name + ".dvc")
                    if dvc_file.exists():
                        dvc_file.unlink()
            shutil.rmtree(dest, ignore_errors=True)
    return dvc_message, dvc_ok, to_git


def cmd_add(args: argparse.Namespace) -> int:
    root = repo_root()
    source = Path(args.path).expanduser()
    if not source.exists():
        raise reg.CampaignError(f"{source}: no such file or folder.")
    own_manifest, prepared = _own_manifest(source)
    name, kind, dest = _new_campaign(args, root, source, own_manifest, prepared)
    display = _rel(dest, root)
    staging = Path(tempfile.mkdtemp(prefix="haarn-add-")) / name if args.dry_run else \
        reg.staging_folder(dest.parent, name)
    try:
        vehicle_name = _stage_campaign(args, root, source, staging, name, kind, prepared, display)
        if args.dry_run:
            print("\nDry run: nothing was copied, registered or tracked.")
            return EXIT_OK
        os.replace(staging, dest)
    finally:
        if staging.exists():
            shutil.rmtree(staging, ignore_errors=True)
        if args.dry_run:
            shutil.rmtree(staging.parent, ignore_errors=True)
    entry = {"kind": kind, "raw": _rel(dest, root), "vehicle": vehicle_name}
    dvc_message, dvc_ok, to_git = _track_and_register(args, root, dest, name, entry)
    print(f"\nRegistered in params.yaml: campaigns.{name}: {reg.inline_yaml(entry)}")
    if not args.vehicle:
        print(f"Vehicle: {vehicle_name} (no --vehicle given). If these files are not that vehicle, its labels use "
              f"the wrong rotor, motor and limits: `haarn vehicle new NAME --from {vehicle_name}`, then set "
              f"vehicle.name in campaign.yaml and campaigns.{name}.vehicle in params.yaml.")
    print(dvc_message)
    if not dvc_ok:
        print(f"The campaign is registered; fix DVC and run `dvc add {_rel(dest, root)}`.", file=sys.stderr)
    listed = ((load_params(root / "params.yaml").get("dataset") or {}).get("train_campaigns"))
    if isinstance(listed, list) and name not in listed:
        print(f"Held out: the model is not retrained on it (params.yaml dataset.train_campaigns does not name it); "
              f"the `holdout` stage scores the models on its labels. To train on it: `haarn campaign train {name}`.")
    print("\nNext:")
    print(f"  git add {' '.join(to_git)}")
    print(f"  dvc repro label@{name}    # this campaign's stages (ingest, prepare, fuse, label)")
    print(f"  haarn campaign list       # rows per stage, and why a stage skipped it")
    return EXIT_OK


def _campaign_vehicle_choice(root: Path, given: str | None, declared: str | None) -> str:
    """--vehicle, else the manifest's vehicle.name, else the default; it must be a registered vehicle."""
    from . import vehicles as veh  # lazy: vehicles pulls numba at import; only this path needs it

    if given and declared and given != declared:
        raise reg.CampaignError(f"--vehicle {given!r} but the campaign's own campaign.yaml says vehicle.name "
                                f"{declared!r}; make them agree.")
    name = given or declared or veh.DEFAULT_VEHICLE
    veh.load_vehicle(name, load_params(root / "params.yaml"), root)     # registered and valid, or a clear error
    return name


def cmd_vehicle_new(args: argparse.Namespace) -> int:
    from . import vehicles as veh  # lazy: vehicles pulls numba at import; only this path needs it

    root = repo_root()
    name = veh.validate_name(args.name)
    params = load_params(root / "params.yaml")
    if name in veh.registered(params):
        raise veh.VehicleError(f"params.yaml vehicles: {name!r} is already registered")
    base = veh.load_vehicle(args.base, params, root)
    path = veh.vehicle_path(name, root)
    if path.exists():
        raise veh.VehicleError(f"{path}: already exists; edit it, or choose another name")
    atomicio.write_text(path, veh.scaffold(name, base))
    rel = _rel(path, root)
    reg.register_vehicle(root / "params.yaml", name, rel)
    print(f"Wrote {rel}: every field of {base.name}, each source marked CHECK. Replace the values with your "
          f"unit's datasheet or measurements (units are fixed by the field names), then:")
    print(f"Registered in params.yaml: vehicles.{name}: {{file: {rel}}}")
    print("\nNext:")
    print(f"  haarn campaign add FOLDER --kind chamber --vehicle {name}   # its stand / chamber runs: calibrate@{name}")
    print(f"  dvc repro calibrate@{name}")
    return EXIT_OK


def _entry(root: Path, name: str) -> dict[str, Any]:
    campaigns = reg.registered(root / "params.yaml")
    if name not in campaigns:
        known = ", ".join(sorted(campaigns)) or "none"
        raise reg.CampaignError(f"{root / 'params.yaml'}: campaigns.{name}: not registered (registered: {known}).")
    entry = campaigns[name] or {}
    if "raw" not in entry:
        raise reg.CampaignError(f"{root / 'params.yaml'}: campaigns.{name}.raw: missing (the campaign's folder).")
    return entry


def check_param_sections(params: dict[str, Any]) -> None:
    """Read each section of params.yaml (and each campaign's overrides) into its stage's typed config, so a
    misspelt key fails here with the nearest valid key rather than at ``dvc repro`` time."""
    from .prep.align import AlignParams  # lazy: align pulls numba, pandas at import; only this path needs it
    from .learn.dataset import DatasetConfig  # lazy: dataset pulls numba, pandas, scipy at import; only this path needs it
    from .prep.filters import FilterParams  # lazy: filters pulls numba, pandas at import; only this path needs it
    from .prep.fusion import FusionParams  # lazy: fusion pulls numba, pandas at import; only this path needs it
    from .labels.problem import LabelConfig  # lazy: labels pulls numba, pandas, scipy at import; only this path needs it
    from .prep.resample import ResampleParams  # lazy: resample pulls pandas, scipy at import; only this path needs it

    errors = []
    checks = [("align", lambda d: (AlignParams.from_dict(d), ResampleParams.from_dict(d))),
              ("filters", FilterParams.from_dict), ("fusion", FusionParams.from_dict),
              ("labels", LabelConfig.from_params), ("dataset", DatasetConfig.from_params)]
    for section, parse in checks:
        for where, d in [(section, params.get(section))] + [
                (f"campaigns.{cid}.{section}", {**(params.get(section) or {}), **((e or {}).get(section) or {})})
                for cid, e in (params.get("campaigns") or {}).items() if (e or {}).get(section)]:
            try:
                parse(d or {})
            except (ValueError, TypeError) as exc:
                errors.append(str(exc).replace(f"params.yaml {section}", f"params.yaml: {where}"))
    if errors:
        raise ParamsError("\n".join(errors))


def _check_vehicle(root: Path, name: str, entry: dict[str, Any], folder: Path, manifest_path: str) -> None:
    """The campaign's vehicle as the label and calibrate stages will see it: registered, the same name in
    params.yaml and campaign.yaml, and a valid vehicle file (each problem: one sentence, before any stage runs)."""
    from .io.manifest import ManifestError, load_manifest  # lazy: io.manifest pulls pandas at import; only this path needs it
    from .vehicles import DEFAULT_VEHICLE, VehicleError, load_vehicle  # lazy: vehicles pulls numba at import; only this path needs it

    params = load_params(root / "params.yaml")
    vehicle = str(entry.get("vehicle") or DEFAULT_VEHICLE)
    try:
        declared = (load_manifest(folder).vehicle or {}).get("name")
    except ManifestError:
        declared = None                     # inspect_folder has reported the manifest already
    if declared is not None and str(declared) != vehicle:
        from .vehicles import registered  # lazy: vehicles pulls numba at import; only this path needs it
        known = ", ".join(sorted(registered(params)))
        raise reg.CampaignError(f"{manifest_path}: vehicle.name {declared!r} but params.yaml campaigns.{name}.vehicle "
                                f"is {vehicle!r}; make them agree (registered vehicles: {known}; the label stage "
                                f"refuses the campaign otherwise).")
    try:
        load_vehicle(vehicle, params, root)
    except VehicleError as exc:
        raise reg.CampaignError(f"params.yaml campaigns.{name}.vehicle {vehicle!r}: {exc}") from None


def cmd_check(args: argparse.Namespace) -> int:
    root = repo_root()
    check_param_sections(load_params(root / "params.yaml"))  # every key of params.yaml, nearest valid key
    entry = _entry(root, args.name)
    folder = root / entry["raw"]
    report = inspect_folder(folder, entry["raw"])
    manifest_path = f"{entry['raw']}/campaign.yaml"
    if report["campaign"] != args.name:
        raise reg.CampaignError(f"{manifest_path}: field 'id' is {report['campaign']!r} but the campaign is "
                                f"registered as {args.name!r} in params.yaml; make them equal.")
    if entry.get("kind") not in (None, report["kind"]):
        raise reg.CampaignError(f"{manifest_path}: field 'kind' is {report['kind']!r} but params.yaml says "
                                f"campaigns.{args.name}.kind: {entry.get('kind')!r}; make them equal.")
    _check_vehicle(root, args.name, entry, folder, manifest_path)
    print(format_report(report, entry["raw"]))
    rel = entry["raw"]
    dvc_file = root / (rel.rstrip("/") + ".dvc")
    if not args.no_dvc and not reg.is_simulated(entry) and dvc_file.is_file():
        status = reg.dvc(["status", "--json", _rel(dvc_file, root)], root)
        changed = status.returncode == 0 and status.stdout.strip() not in ("", "{}")
        if changed:
            result = reg.dvc_track(root, rel)
            print(f"\nThe files changed since they were tracked; {result.message} (git add it).")
        else:
            print(f"\nDVC tracking is up to date ({_rel(dvc_file, root)}).")
    print(f"\nOK: {args.name} is valid.")
    return EXIT_OK


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _parquet_rows(path: Path) -> int | None:
    if not path.is_file():
        return None
    try:
        import pyarrow.parquet as pq  # lazy: pyarrow.parquet costs ~65 ms; `haarn --help` and most commands do not need it
        return int(pq.ParquetFile(path).metadata.num_rows)
    except Exception:  # noqa: BLE001 - a broken file shows as unknown, never as a traceback
        return None


def campaign_status(root: Path, name: str, entry: dict[str, Any]) -> dict[str, Any]:
    """Status of one campaign from the files on disk: rows each stage produced, and why a stage skipped it.

    ``rows`` holds, per stage, the rows of its output (``None``: not run yet); ``done`` is true only for a
    stage whose output holds rows, so an empty output written to keep DVC happy never shows as done.
    """
    paths = Paths(root)
    raw = paths.campaign_raw(entry, name)
    data = paths.data
    interim = paths.interim(name)
    ingest_rep = _read_json(interim / "ingest" / "report.json") or {}
    quality = _read_json(interim / "prepare" / "quality.json") or {}
    label_m = _read_json(paths.labeled(name) / "label_metrics.json") or {}
    rows: dict[str, int | None] = {
        "ingested": (ingest_rep.get("rows_out") if ingest_rep else None),
        "prepared": (quality.get("ticks_out") if quality else _parquet_rows(interim / "aligned.parquet")),
        "fused": _parquet_rows(interim / "fused.parquet"),
        "labeled": (label_m.get("samples") if label_m else _parquet_rows(paths.labeled(name) / "labeled.parquet")),
    }
    done = {"raw": (raw / "campaign.yaml").is_file(), **{k: bool(v) for k, v in rows.items()}}
    skipped: dict[str, str] = {}
    for ledger in sorted(data.glob(f"*/{name}/**/ledger*.json")) + sorted(data.glob(f"*/{name}/**/ledger/*.json")):
        content = _read_json(ledger)
        for led in (content.values() if isinstance(content, dict) and "stage" not in content else [content]):
            if isinstance(led, dict) and led.get("skipped"):
                skipped[str(led.get("stage", ledger.stem))] = str(led["skipped"])
    if label_m.get("skipped"):
        skipped["label"] = str(label_m["skipped"])
    if ingest_rep.get("skipped"):
        skipped["ingest"] = str(ingest_rep["skipped"])
    lacks = _declared_lacks(raw, entry.get("kind", "flight")) if done["raw"] else [
        "not simulated yet (run dvc repro)" if reg.is_simulated(entry) else f"{entry.get('raw')}/campaign.yaml missing"]
    notes = []
    for f in ingest_rep.get("files", []):
        if f.get("status") == "salvaged":
            notes.append(f"{f['file']} salvaged ({(f.get('salvaged') or {}).get('messages_recovered', '?')} messages)")
    for q in ingest_rep.get("quarantined", []):
        notes.append(f"{q['file']} quarantined")
    zero = sorted({k for f in ingest_rep.get("files", []) for k in ((f.get("info") or {}).get("all_zero") or {})})
    if zero:
        notes.append("all-zero (absent): " + ", ".join(zero))
    alignment, n_streams = None, None   # prepare's truth-free clock-alignment verdict, over how many streams
    vfile = interim / "prepare" / "alignment_verdict.json"
    if vfile.is_file():
        try:
            verdict_doc = json.loads(vfile.read_text())
            alignment, n_streams = verdict_doc.get("verdict"), len(verdict_doc.get("streams") or {})
        except (OSError, ValueError, AttributeError):
            alignment = None
    from .vehicles import DEFAULT_VEHICLE, calibrated_path  # lazy: vehicles pulls numba at import; only this path needs it

    vehicle = str(entry.get("vehicle") or DEFAULT_VEHICLE)
    cal = _read_json(calibrated_path(vehicle, root)) if vehicle else None
    fit = (cal or {}).get("fit") or {}
    from .vehicles import VehicleError, registered  # lazy: vehicles pulls numba at import; only this path needs it

    try:      # the raw file: one campaign naming an unknown vehicle must not hide the others' vehicles
        known = vehicle in registered(yaml.safe_load((root / "params.yaml").read_text(encoding="utf-8")) or {})
    except (VehicleError, OSError, yaml.YAMLError):
        known = False
    if not known:
        plant = (f"vehicle {vehicle}: not registered in params.yaml vehicles (haarn vehicle new {vehicle} "
                 f"--from {DEFAULT_VEHICLE}, or add {vehicle}: {{file: vehicles/{vehicle}.yaml}} for an existing file)")
    elif not cal:
        plant = f"vehicle {vehicle}: calibration not run yet (dvc repro calibrate@{vehicle})"
    elif fit.get("calibrated", True):
        plant = f"vehicle {vehicle}: calibrated from {', '.join(fit.get('campaigns', []))}"
    else:
        why = str(fit.get("reason") or "no chamber campaign names it: the labels use its datasheet values")
        plant = f"vehicle {vehicle}: NOT CALIBRATED: {why}"
    if label_m and label_m.get("plant_calibrated") is False and rows.get("labeled"):
        plant += "; these labels are on the uncalibrated datasheet plant"
    return {"id": name, "kind": entry.get("kind", "?"), "raw": entry.get("raw", "?"),
            "source": "sim" if reg.is_simulated(entry) else "real", "done": done, "rows": rows,
            "skipped": skipped, "lacks": lacks, "notes": notes, "alignment": alignment, "alignment_streams": n_streams,
            "vehicle": vehicle, "plant_calibrated": (bool(fit.get("calibrated", True)) if cal else None),
            "plant": plant}


def status_text(r: dict[str, Any]) -> str:
    """``ingested 2,441 → fused 0 → labeled 0 (no ESC stream ...)``: rows per stage, and why a stage gave none."""
    parts = [] if r["done"]["raw"] else ["raw missing"]
    for stage, key in (("ingested", "ingest"), ("fused", "fuse"), ("labeled", "label")):
        n = r["rows"].get(stage)
        text = f"{stage} {'-' if n is None else f'{n:,}'}"
        why = r["skipped"].get(key) or (r["skipped"].get("labels") if key == "label" else None)
        if why and not n:
            text += f" ({why})"
        parts.append(text)
    return " → ".join(parts)


def _declared_lacks(folder: Path, kind: str) -> list[str]:
    """What each use needs that the manifest does not map (cheap: reads the manifest only, no data).

    The needs are the ingest stage's own table (``pipeline.prep.ingest.REQUIREMENTS``); the data may still
    lack a mapped field, which ``haarn campaign check`` finds.
    """
    from .prep.ingest import REQUIREMENTS  # lazy: ingest pulls pandas at import; only this path needs it
    from .io.manifest import ManifestError, load_manifest  # lazy: io.manifest pulls pandas at import; only this path needs it

    try:
        m = load_manifest(folder)
    except ManifestError as exc:
        return [f"invalid manifest ({str(exc).splitlines()[0]})"]
    have = {(s, c) for s, spec in m.streams.items() for c in spec.fields}
    out = []
    for use, needs in REQUIREMENTS.get(kind, {}).items():
        miss = list(dict.fromkeys(f"{s}.{c}" for s, c in needs if (s, c) not in have))
        if use in ("labels", "training") and kind == "flight" and m.vehicle.get("mass_kg") is None:
            miss.append("vehicle.mass_kg")
        if miss:
            out.append(f"{use}: {', '.join(miss)}")
    return out


def training_role(r: dict[str, Any], dataset_section: dict[str, Any]) -> str:
    """Whether the model trains on the campaign (params.yaml ``dataset.vehicles`` and ``dataset.train_campaigns``)."""
    vehicles = dataset_section.get("vehicles") or [r.get("vehicle")]
    if r.get("vehicle") not in vehicles:
        return f"training: no (vehicle {r.get('vehicle')} is not in dataset.vehicles)"
    listed = dataset_section.get("train_campaigns")
    trained = listed is None or (isinstance(listed, list) and r["id"] in listed)
    if not (r.get("rows") or {}).get("labeled"):
        return ("training: no labeled rows, so none in the data set" + (" (listed in dataset.train_campaigns)"
                                                                        if trained and listed is not None else ""))
    if trained:
        return "training: trained on (train / val / test)"
    return (f"training: held out (scored in reports/metrics/holdout.json; `haarn campaign train {r['id']}` "
            "to train on it)")


def cmd_list(args: argparse.Namespace) -> int:
    root = repo_root()
    campaigns = reg.registered(root / "params.yaml")
    if not campaigns:
        print("No campaigns registered in params.yaml (run `dvc repro` to simulate the default ones, or "
              "`haarn campaign add PATH --kind flight`).")
        return EXIT_OK
    rows = [campaign_status(root, name, entry or {}) for name, entry in campaigns.items()]
    dataset_section = (yaml.safe_load((root / "params.yaml").read_text(encoding="utf-8")) or {}).get("dataset") or {}
    for r in rows:
        r["training"] = training_role(r, dataset_section)
    if args.json:
        print(json.dumps(rows, indent=2))
        return EXIT_OK
    w = max(len(r["id"]) for r in rows)
    print(f"{'id':<{w}} {'kind':<7} {'source':<6} rows per stage (- = not run yet)")
    print("-" * 100)
    for r in rows:
        print(f"{r['id']:<{w}} {r['kind']:<7} {r['source']:<6} {status_text(r)}")
        pad = " " * (w + 16)
        print(f"{pad}{r['plant']}")
        print(f"{pad}{r['training']}")
        if r.get("alignment") == "unchecked":
            why = "no streams" if r.get("alignment_streams") == 0 else \
                "no stream with a sender clock, times taken as logged"
            print(f"{pad}clock alignment unchecked: {why} (prepare/alignment_verdict.json)")
        elif r.get("alignment") and r["alignment"] != "ok":
            print(f"{pad}clock alignment {r['alignment']} (prepare/alignment_verdict.json)")
        for stage, why in r["skipped"].items():
            if stage not in ("label", "labels", "ingest", "fuse"):
                print(f"{pad}skipped by {stage}: {why}")
        if r["rows"].get("prepared") is not None:
            print(f"{pad}prepared {r['rows']['prepared']:,} tick(s) at 20 Hz")
        if r["lacks"]:
            print(f"{pad}manifest lacks: {'; '.join(r['lacks'])}")
        if r["notes"]:
            print(f"{pad}notes: {'; '.join(r['notes'])}")
    print(f"\n{len(rows)} campaign(s). Rows are those of each stage's output on disk (run `dvc repro` to "
          f"update); raw path: campaigns.<id>.raw in params.yaml.")
    return EXIT_OK


def cmd_remove(args: argparse.Namespace) -> int:
    root = repo_root()
    entry = _entry(root, args.name)
    if reg.is_simulated(entry):
        raise reg.CampaignError(f"{root / 'params.yaml'}: campaigns.{args.name} is simulated; change the "
                                f"'simulation' section instead of removing it.")
    rel = entry["raw"]
    if not args.no_dvc:
        result = reg.dvc_untrack(root, rel)
        print(result.message)
        if not result.ok:
            return EXIT_USER
    reg.unregister(root / "params.yaml", args.name)
    print(f"Removed campaigns.{args.name} from params.yaml.")
    paths = Paths(root)
    targets = paths.campaign_outputs(args.name) + [calibration_input_dir(paths, str(entry.get("kind")), args.name)]
    if not args.keep_files:
        targets.insert(0, root / rel)
    for target in targets:
        if target.is_dir():
            shutil.rmtree(target)
        elif target.exists():
            target.unlink()
        else:
            continue
        print(f"Deleted {_rel(target, root)}")
    print("Next: git add params.yaml (and the removed .dvc file), then `dvc repro`.")
    return EXIT_OK


def cmd_train(args: argparse.Namespace) -> int:
    """``haarn campaign train NAME``: train on a held-out campaign (append it to dataset.train_campaigns)."""
    root = repo_root()
    if not reg.train_on(root / "params.yaml", args.name):
        print(f"{args.name} is trained on already (dataset.train_campaigns lists it, or is null: every campaign).")
        return EXIT_OK
    print(f"Added {args.name} to dataset.train_campaigns in params.yaml: its sessions join train / val / test.")
    labeled = (_read_json(Paths(root).labeled(args.name) / "label_metrics.json") or {}).get("samples")
    if not labeled:
        print(f"It has no labeled rows {'yet (run `dvc repro`)' if labeled is None else '(`haarn campaign list` says why)'}: "
              "nothing retrains until it has some.")
    else:
        print(f"Next: `dvc repro` reruns dataset, then train, quantize, evaluate and track on its {labeled:,} labeled "
              "rows (a new model and MLflow run).")
    return EXIT_OK


def ui_command(port: int = 5000, host: str = "127.0.0.1") -> list[str]:
    """The MLflow UI command against the project's store (``pipeline.tracking.tracking_uri``)."""
    from .tracking import tracking_uri  # lazy: tracking costs ~18 ms to import; `haarn --help` does not need it

    exe = Path(sys.executable).with_name("mlflow")
    base = [str(exe)] if exe.exists() else [sys.executable, "-m", "mlflow"]
    return base + ["ui", "--backend-store-uri", tracking_uri(repo_root()), "--host", host,
                   "--port", str(port), "--workers", "1"]


def cmd_ui(args: argparse.Namespace) -> int:
    cmd = ui_command(args.port, args.host)
    print(f"MLflow UI on http://{args.host}:{args.port}  (store: {cmd[cmd.index('--backend-store-uri') + 1]}); "
          f"Ctrl-C stops it.", flush=True)
    os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")
    if args.print_only:
        print(" ".join(cmd))
        return EXIT_OK
    os.execv(cmd[0], cmd)
    return EXIT_UNEXPECTED  # pragma: no cover - execv does not return


def cmd_promote(args: argparse.Namespace) -> int:
    """``haarn promote RUN``: point the ``champion`` alias (of ``haarn`` and ``haarn_int8``) at RUN's models."""
    from .tracking import promote, tracking_uri  # lazy: tracking costs ~18 ms to import; `haarn --help` does not need it

    try:
        moved = promote(args.run, alias=args.alias, root=repo_root())
    except ValueError as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_USER
    for name, version in moved.items():
        print(f"{name}@{args.alias} -> version {version}")
    print(f"(store: {tracking_uri(repo_root())})")
    return EXIT_OK


# ------------------------------------------------------------------------------------ parser

def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="haarn", description="HAARN pipeline: campaigns and tracking. "
                                     "The data itself flows through `dvc repro`.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="{campaign,vehicle,ui,promote}")

    camp = sub.add_parser("campaign", help="add, check, list, train on or remove raw campaigns")
    csub = camp.add_subparsers(dest="action", required=True, metavar="{add,check,list,train,remove}")

    add = csub.add_parser("add", help="copy a log file or folder into data/raw/<name>/ and register it")
    add.add_argument("path", help="a log file (.ulg, .BIN, .mcap, .csv) or a folder of them")
    add.add_argument("--kind", choices=["flight", "chamber"], help="flight logs or a chamber/test-stand run")
    add.add_argument("--name", help="campaign id (default: from the file or folder name)")
    add.add_argument("--site-alt", type=float, metavar="M", help="site altitude above sea level [m]")
    add.add_argument("--site-name", help="site name for the manifest")
    add.add_argument("--mass-kg", type=float, metavar="KG", help="take-off mass (flight; needed for thrust labels)")
    add.add_argument("--n-rotors", type=int, help="number of rotors (flight)")
    add.add_argument("--vehicle", metavar="NAME", help="the vehicle the files record (vehicles/NAME.yaml, registered "
                     "in params.yaml vehicles; default haarn-hex-50kg, the paper's vehicle)")
    add.add_argument("--description", help="one line for the manifest")
    add.add_argument("--dry-run", action="store_true", help="only print the proposal; change nothing")
    add.add_argument("--no-dvc", action="store_true", help="do not run `dvc add` on the copied files")
    add.add_argument("-v", "--verbose", action="store_true", help="also print the manifest written")
    add.set_defaults(func=cmd_add)

    check = csub.add_parser("check", help="re-validate a registered campaign (after editing campaign.yaml)")
    check.add_argument("name")
    check.add_argument("--no-dvc", action="store_true", help="do not refresh the DVC tracking")
    check.set_defaults(func=cmd_check)

    lst = csub.add_parser("list", help="all registered campaigns and their status")
    lst.add_argument("--json", action="store_true", help="machine-readable output")
    lst.set_defaults(func=cmd_list)

    tr = csub.add_parser("train", help="train on a held-out campaign: add it to params.yaml dataset.train_campaigns")
    tr.add_argument("name")
    tr.set_defaults(func=cmd_train)

    rm = csub.add_parser("remove", help="unregister a campaign and delete its copied files and outputs")
    rm.add_argument("name")
    rm.add_argument("--keep-files", action="store_true", help="keep data/raw/<name>/")
    rm.add_argument("--no-dvc", action="store_true", help="do not run `dvc remove`")
    rm.set_defaults(func=cmd_remove)

    ui = sub.add_parser("ui", help="start the MLflow UI on the project's tracking store")
    ui.add_argument("--port", type=int, default=5000)
    ui.add_argument("--host", default="127.0.0.1")
    ui.add_argument("--print-only", action="store_true", help="print the command instead of running it")
    ui.set_defaults(func=cmd_ui)

    vehicle = sub.add_parser("vehicle", help="vehicles: datasheet files under vehicles/")
    vsub = vehicle.add_subparsers(dest="vehicle_command", required=True)
    vnew = vsub.add_parser("new", help="scaffold vehicles/NAME.yaml from another vehicle and register it")
    vnew.add_argument("name", metavar="NAME")
    vnew.add_argument("--from", dest="base", default="haarn-hex-50kg", help="the vehicle to copy (default haarn-hex-50kg)")
    vnew.set_defaults(func=cmd_vehicle_new)

    prom = sub.add_parser("promote", help="make a training run's models the champion (MLflow registry alias)")
    prom.add_argument("run", metavar="RUN", help="run id or run name (train fp32 ..., quantize int8 ... or their parent)")
    prom.add_argument("--alias", default="champion", help="the alias to move (default: champion)")
    prom.set_defaults(func=cmd_promote)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    user_errors = _user_error_types()
    try:
        return int(args.func(args) or 0)
    except user_errors as exc:
        print(f"haarn: error: {describe_error(exc)}", file=sys.stderr)
        return EXIT_USER
    except KeyboardInterrupt:
        print("haarn: interrupted", file=sys.stderr)
        return 130
    except Exception:  # a bug, not the user's input: show everything needed to report it
        traceback.print_exc()
        print("haarn: unexpected error (above); please report it with the command you ran.", file=sys.stderr)
        return EXIT_UNEXPECTED


if __name__ == "__main__":
    raise SystemExit(main())
