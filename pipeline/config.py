"""Repository paths and ``params.yaml`` loading.

Every stage finds the repository root the same way (the folder holding ``dvc.yaml``), so stages work
from DVC's temporary experiment folders as well as from the checkout.
"""
from __future__ import annotations

import dataclasses
import difflib
import os
from pathlib import Path, PurePosixPath
from typing import Any

import yaml


def repo_root(start: Path | None = None) -> Path:
    """Return the nearest folder at or above ``start`` (default: cwd) that holds ``dvc.yaml``.

    ``HAARN_ROOT`` overrides the search (tests use it to point at a temporary copy).
    """
    env = os.environ.get("HAARN_ROOT")
    if env:
        return Path(env).resolve()
    here = (start or Path.cwd()).resolve()
    for folder in (here, *here.parents):
        if (folder / "dvc.yaml").is_file():
            return folder
    # Installed package used outside a checkout: fall back to the source tree.
    return Path(__file__).resolve().parent.parent


def load_params(path: Path | None = None) -> dict[str, Any]:
    """Load ``params.yaml`` (from the repository root unless ``path`` is given)."""
    path = path or repo_root() / "params.yaml"
    with open(path, encoding="utf-8") as fh:
        data = yaml.safe_load(fh) or {}
    check_params(data, str(path.name) if Path(path).parent == repo_root() else str(path))
    return data


def campaign_section(params: dict[str, Any], campaign: str, section: str) -> dict[str, Any]:
    """``params[section]`` with ``campaigns.<campaign>.<section>`` laid over it (the per-campaign override rule)."""
    entry = (params.get("campaigns") or {}).get(campaign) or {}
    return {**(params.get(section) or {}), **(entry.get(section) or {})}


class Paths:
    """The data layout of docs/CONTRACTS.md, relative to a repository root."""

    #: the simulator's raw campaigns, relative to the root (the ``raw`` of a simulated campaign's entry is under it)
    SIM_RAW = PurePosixPath("data", "raw", "sim")

    def __init__(self, root: Path | None = None):
        self.root = Path(root) if root else repo_root()

    @property
    def data(self) -> Path:
        return self.root / "data"

    def raw(self, campaign: str) -> Path:
        return self.data / "raw" / campaign

    @property
    def sim_raw(self) -> Path:
        """``data/raw/sim``: the simulator's raw campaigns (one DVC output)."""
        return self.root / self.SIM_RAW

    @property
    def truth_root(self) -> Path:
        return self.data / "truth"

    def truth(self, campaign: str) -> Path:
        return self.truth_root / campaign

    def interim(self, campaign: str) -> Path:
        return self.data / "interim" / campaign

    def labeled(self, campaign: str) -> Path:
        return self.data / "labeled" / campaign

    def label_table(self, vehicle: str) -> Path:
        """``data/label_tables/<vehicle>.npz``: the label_table@<vehicle> stage's rotor table (not under
        data/interim, which calibrate@ depends on as a whole: that would be a cycle)."""
        return self.data / "label_tables" / f"{vehicle}.npz"

    def campaign_raw(self, entry: dict | None, campaign: str) -> Path:
        """A registered campaign's raw folder: ``root/<entry['raw']>`` when its params.yaml entry names one, else
        ``data/raw/<id>``."""
        raw = (entry or {}).get("raw")
        return self.root / raw if raw else self.raw(campaign)

    @staticmethod
    def sim_campaign_raw(campaign: str) -> str:
        """``data/raw/sim/<id>``, relative to the root: the ``raw`` a simulated campaign's registry entry holds."""
        return (Paths.SIM_RAW / campaign).as_posix()

    @staticmethod
    def is_sim_raw(raw: str | Path) -> bool:
        """Whether a registry entry's ``raw`` (relative to the root) lies under ``data/raw/sim/``."""
        parts = PurePosixPath(str(raw).replace("\\", "/")).parts
        return len(parts) > len(Paths.SIM_RAW.parts) and parts[:len(Paths.SIM_RAW.parts)] == Paths.SIM_RAW.parts

    def rel(self, path: Path) -> str:
        """``path`` relative to the root, POSIX-spelled (how dvc.yaml/dvc.lock and the metrics name outputs)."""
        return Path(path).relative_to(self.root).as_posix()

    def quality_report(self, campaign: str) -> Path:
        """``reports/quality/<id>.md``: the fuse stage's quality report of a campaign."""
        return self.reports / "quality" / f"{campaign}.md"

    def quality_figures(self, campaign: str) -> Path:
        """``reports/quality/<id>/``: the figures of that report."""
        return self.reports / "quality" / campaign

    def campaign_outputs(self, campaign: str) -> list[Path]:
        """Every output the per-campaign stages of dvc.yaml write for a campaign (ingest@, prepare@, fuse@ under
        data/interim/<id>/ and reports/quality/, label@ under data/labeled/<id>/): what removing it deletes."""
        return [self.interim(campaign), self.labeled(campaign), self.quality_report(campaign),
                self.quality_figures(campaign)]

    def code_fingerprint(self, stage: str) -> Path:
        """``data/code/<stage>.json``: the code_<stage> stage's fingerprint of the modules ``pipeline.stages.<stage>``
        runs (the per-campaign ``<stage>@<id>`` stages depend on it instead of on the modules)."""
        return self.data / "code" / f"{stage}.json"

    @property
    def evaluation_baselines(self) -> Path:
        """``data/evaluation/baselines.pkl``: the evaluate_baselines stage's recorded runs (read by evaluate)."""
        return self.data / "evaluation" / "baselines.pkl"

    @property
    def dataset(self) -> Path:
        return self.data / "processed" / "dataset"

    @property
    def models(self) -> Path:
        return self.root / "models"

    @property
    def reports(self) -> Path:
        return self.root / "reports"

    def metrics(self, stage: str) -> Path:
        return self.metrics_dir / f"{stage}.json"

    @property
    def metrics_dir(self) -> Path:
        """``reports/metrics``: every stage's ``<stage>.json`` (and ``headline/`` of the summary stage)."""
        return self.root / "reports" / "metrics"

    @property
    def figures(self) -> Path:
        return self.root / "reports" / "figures"


def shared_dir() -> Path:
    """The team's read-only ``shared/`` folder (reference docs, real sample logs), beside the checkout.

    ``HAARN_SHARED`` overrides it; CI lays a copy of ``shared/`` next to the clone, as on a developer's machine.
    """
    env = os.environ.get("HAARN_SHARED")
    if env:
        return Path(env).resolve()
    for candidate in (repo_root().parent / "shared", Path(__file__).resolve().parents[2] / "shared"):
        if candidate.is_dir():
            return candidate
    return repo_root().parent / "shared"


def real_data_dir() -> Path:
    """``shared/data/real``: small real PX4, ArduPilot and test-stand files for the reader tests.

    Without ``shared/`` beside the checkout, the licence-clear copies in ``tests/data/real/`` (same layout).
    """
    shared = shared_dir() / "data" / "real"
    return shared if shared.is_dir() else vendored_real_dir()


def vendored_real_dir() -> Path:
    """``tests/data/real``: the licence-clear real files vendored into the repository (SOURCES.md there)."""
    return Path(__file__).resolve().parent.parent / "tests" / "data" / "real"


def nearest_key(key: str, known) -> str | None:
    """The known key closest to a misspelt ``key`` (difflib ratio >= 0.6), or None."""
    hits = difflib.get_close_matches(str(key), sorted(str(k) for k in known), n=1, cutoff=0.6)
    return hits[0] if hits else None


def unknown_key_sentence(where: str, key: str, known) -> str:
    """``<where>: unknown key 'vehicel' (did you mean 'vehicle'?; valid: ...)``."""
    near = nearest_key(key, known)
    hint = f" (did you mean {near!r}?)" if near else ""
    return f"{where}: unknown key {key!r}{hint}; valid keys: {', '.join(sorted(str(k) for k in known))}"


def reject_unknown_keys(section: dict, cls, where: str, error: type[Exception] = ValueError,
                        exclude: tuple[str, ...] = ()) -> None:
    """Raise ``error`` naming ``where``, the key and the nearest valid key, when ``section`` has keys that are
    not fields of dataclass ``cls``.

    Every params section is read into a dataclass; a misspelt key must fail loudly, not fall back to a default.
    """
    known = set(cls.__dataclass_fields__) - set(exclude)
    unknown = sorted(set(section) - known)
    if unknown:
        raise error("; ".join(unknown_key_sentence(where, k, known) for k in unknown))


# Top-level sections of params.yaml and the keys a campaigns.<id> entry may hold.
PARAMS_SECTIONS = ("seed", "simulation", "vehicles", "campaigns", "align", "filters", "fusion", "calibrate", "labels",
                   "dataset", "train", "quantize", "evaluate", "tracking")
CAMPAIGN_KEYS = ("kind", "raw", "source", "description", "align", "filters", "fusion", "vehicle")


class ParamsError(ValueError):
    """params.yaml holds a key no stage reads (a misspelling): one sentence per key, with the nearest one."""


def check_params(params: dict[str, Any], where: str = "params.yaml") -> None:
    """Reject unknown top-level sections and unknown ``campaigns.<id>`` keys (stages check their own sections)."""
    errors = [unknown_key_sentence(where, k, PARAMS_SECTIONS) for k in params if k not in PARAMS_SECTIONS]
    for cid, entry in (params.get("campaigns") or {}).items():
        if not isinstance(entry, dict):
            errors.append(f"{where}: campaigns.{cid}: expected a mapping like {{kind: flight, raw: data/raw/{cid}}}")
            continue
        errors += [unknown_key_sentence(f"{where}: campaigns.{cid}", k, CAMPAIGN_KEYS)
                   for k in entry if k not in CAMPAIGN_KEYS]
        if entry.get("kind") not in (None, "flight", "chamber"):
            errors.append(f"{where}: campaigns.{cid}.kind: {entry['kind']!r} is not flight or chamber")
        vehicles = params.get("vehicles")
        if isinstance(vehicles, dict) and entry.get("vehicle") is not None and entry["vehicle"] not in vehicles:
            errors.append(f"{where}: campaigns.{cid}.vehicle: {entry['vehicle']!r} is not registered under vehicles "
                          f"({', '.join(sorted(vehicles))}); `haarn vehicle new {entry['vehicle']}` adds it")
    if errors:
        raise ParamsError("\n".join(errors))


def dataclass_from_dict(cls, section: dict | None, where: str, error: type[Exception] = ValueError):
    """``cls(**section)`` with the unknown-key check at every level: a field whose default is itself a dataclass
    is read the same way from its sub-mapping (``where.field``), so a misspelt nested key fails with the nearest
    valid one, never falls back to a default. Missing keys take the field's default."""
    if section is not None and not isinstance(section, dict):
        raise error(f"{where}: expected a mapping, got {type(section).__name__}")
    section = dict(section or {})
    reject_unknown_keys(section, cls, where, error)
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in section:
            continue
        v = section[f.name]
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default) and not isinstance(default, type):
            if v is not None and not isinstance(v, dict):
                raise error(f"{where}.{f.name}: expected a mapping like {dataclasses.asdict(default)}, got {v!r}")
            # missing sub-keys: this field's own default (which may differ from the sub-class's defaults)
            v = dataclass_from_dict(type(default), {**dataclasses.asdict(default), **(v or {})}, f"{where}.{f.name}",
                                    error)
        kwargs[f.name] = v
    return cls(**kwargs)
