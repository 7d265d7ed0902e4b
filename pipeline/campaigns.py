"""The campaign registry: which raw campaigns the pipeline knows, where their files live, how DVC tracks them.

A campaign is registered by one entry under ``campaigns:`` in ``params.yaml``
(``<id>: {kind: flight|chamber, raw: data/raw/<id>}``); the per-campaign DVC stages are ``foreach`` over
that mapping, so adding an entry adds exactly that campaign's stages. This module edits ``params.yaml``
by a targeted text insertion (the file's comments and layout are the team's documentation and must
survive), checks the edit by a YAML round trip, copies a user's files into ``data/raw/<id>/`` and tracks
them with ``dvc add``. It knows nothing about file formats: that is ``pipeline.io``.
"""
from __future__ import annotations

import hashlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from . import atomicio
from .config import Paths

#: Names a campaign may not take: folders the pipeline already uses for other things.
RESERVED_NAMES = frozenset({"sim", "dataset", "truth", "interim", "processed", "raw"})
_NAME_RE = re.compile(r"^[a-z][a-z0-9_]{0,63}$")
_TOP_KEY_RE = re.compile(r"^campaigns\s*:(?P<rest>.*)$")


class CampaignError(ValueError):
    """A user error about a campaign (bad name, already registered, missing folder): a sentence to print."""


# --------------------------------------------------------------------------------------------- names

def slugify(text: str) -> str:
    """Turn a file or folder name into a campaign id: lower case, ``[a-z0-9_]``, starting with a letter.

    DVC names the per-campaign stages ``ingest@<id>`` and reads ``campaigns.<id>`` as a params path, so
    dots, dashes, slashes and ``@`` are replaced by ``_``.
    """
    slug = re.sub(r"[^a-z0-9]+", "_", text.lower()).strip("_")
    if not slug:
        slug = "campaign"
    if not slug[0].isalpha():
        slug = "c_" + slug
    return slug[:64].rstrip("_")


def default_name(path: Path) -> str:
    """The id ``haarn campaign add`` proposes for ``path``: the slug of the folder name or the file's stem."""
    path = Path(path)
    return slugify(path.name if path.is_dir() else path.stem)


def validate_name(name: str) -> str:
    if not _NAME_RE.match(name):
        raise CampaignError(
            f"campaign name {name!r} is not allowed: use lower-case letters, digits and '_', starting with a "
            f"letter (for example {slugify(name)!r}).")
    if name in RESERVED_NAMES:
        raise CampaignError(f"campaign name {name!r} is reserved by the pipeline's folders; choose another "
                            f"with --name.")
    return name


# ----------------------------------------------------------------------------------- params.yaml

def registered(params_path: Path) -> dict[str, dict[str, Any]]:
    """The ``campaigns`` mapping of ``params.yaml`` (empty when the key is missing or empty)."""
    data = _load_yaml(params_path)
    campaigns = data.get("campaigns") or {}
    if not isinstance(campaigns, dict):
        raise CampaignError(f"{params_path}: field 'campaigns' must be a mapping of campaign id to "
                            f"{{kind, raw}}, found {type(campaigns).__name__}.")
    return campaigns


def _load_yaml(path: Path) -> dict[str, Any]:
    try:
        with open(path, encoding="utf-8") as fh:
            return yaml.safe_load(fh) or {}
    except FileNotFoundError:
        raise CampaignError(f"{path}: file not found (is this the repository root?).") from None
    except yaml.YAMLError as exc:
        raise CampaignError(f"{path}: not valid YAML ({exc}).") from None


def inline_yaml(value: Any) -> str:
    """One-line YAML (flow style) for a campaign entry."""
    return yaml.safe_dump(value, default_flow_style=True, sort_keys=False, width=10_000).strip()


def _split_comment(rest: str) -> tuple[str, str]:
    """Split the text after ``campaigns:`` into its value and its trailing ``# comment``."""
    m = re.search(r"\s+#.*$", rest)
    if m:
        return rest[: m.start()].strip(), rest[m.start():]
    return rest.strip(), ""


def insert_campaign_text(text: str, name: str, entry: dict[str, Any]) -> str:
    """Return ``text`` (a params.yaml) with ``campaigns.<name>: entry`` added, everything else untouched.

    Handles ``campaigns: {}`` (becomes a block mapping), a block mapping (the entry is appended after its
    last child line), a one-line flow mapping (rewritten as a block) and a missing key (appended at the
    end). Comments and the other sections keep their bytes.
    """
    lines = text.splitlines(keepends=True)
    newline = "\r\n" if lines and lines[0].endswith("\r\n") else "\n"
    index = next((i for i, line in enumerate(lines) if _TOP_KEY_RE.match(line.rstrip("\r\n"))), None)
    if index is None:
        tail = "" if not text or text.endswith(("\n", "\r")) else newline
        return text + tail + f"{newline}campaigns:{newline}  {name}: {inline_yaml(entry)}{newline}"

    value, comment = _split_comment(_TOP_KEY_RE.match(lines[index].rstrip("\r\n"))["rest"])
    if value in ("", "{}", "null", "~"):
        children: list[str] = []
        end = index + 1
        indent = "  "
        last_child = index
        for j in range(index + 1, len(lines)):
            raw = lines[j].rstrip("\r\n")
            if not raw.strip():
                continue
            if raw[0] in " \t":
                if not raw.lstrip().startswith("#"):
                    if not children:
                        indent = raw[: len(raw) - len(raw.lstrip())]
                    children.append(raw)
                last_child = j
                continue
            break  # the next top-level key or a top-level comment: the block ends before it
        end = last_child + 1
        if value in ("{}", "null", "~") and children:
            raise CampaignError("params.yaml: field 'campaigns' is '{}' but has indented lines under it; "
                                "fix the file by hand.")
        head = f"campaigns:{comment}{newline}"
        new_line = f"{indent}{name}: {inline_yaml(entry)}{newline}"
        if not lines[end - 1].endswith(("\n", "\r")):
            lines[end - 1] += newline
        return "".join(lines[:index] + [head] + lines[index + 1:end] + [new_line] + lines[end:])

    # A one-line flow mapping such as `campaigns: {a: {...}}`: rewrite as a block of one line per entry.
    try:
        existing = yaml.safe_load(value) or {}
    except yaml.YAMLError as exc:
        raise CampaignError(f"params.yaml: field 'campaigns' is not valid YAML ({exc}).") from None
    if not isinstance(existing, dict):
        raise CampaignError("params.yaml: field 'campaigns' must be a mapping of campaign id to {kind, raw}.")
    existing[name] = entry
    block = [f"campaigns:{comment}{newline}"] + [f"  {k}: {inline_yaml(v)}{newline}" for k, v in existing.items()]
    return "".join(lines[:index] + block + lines[index + 1:])


def remove_campaign_text(text: str, name: str) -> str:
    """Return ``text`` without the line(s) of ``campaigns.<name>`` (a block child and its deeper lines)."""
    lines = text.splitlines(keepends=True)
    index = next((i for i, line in enumerate(lines) if _TOP_KEY_RE.match(line.rstrip("\r\n"))), None)
    if index is None:
        raise CampaignError(f"params.yaml has no 'campaigns' section, so campaign {name!r} is not registered.")
    child_re = re.compile(rf"^(?P<indent>[ \t]+){re.escape(name)}\s*:")
    for j in range(index + 1, len(lines)):
        raw = lines[j].rstrip("\r\n")
        if raw.strip() and raw[0] not in " \t":
            break
        m = child_re.match(raw)
        if m:
            depth = len(m["indent"])
            k = j + 1
            while k < len(lines):
                nxt = lines[k].rstrip("\r\n")
                if nxt.strip() and (len(nxt) - len(nxt.lstrip())) <= depth:
                    break
                k += 1
            # Keep blank lines that separate the section from the next one.
            while k > j + 1 and not lines[k - 1].strip():
                k -= 1
            rest = lines[:j] + lines[k:]
            has_children = False
            for ln in rest[index + 1:]:
                if ln.strip() and ln[0] not in " \t":
                    break
                if ln.strip() and not ln.lstrip().startswith("#"):
                    has_children = True
            if not has_children:
                _, comment = _split_comment(_TOP_KEY_RE.match(rest[index].rstrip("\r\n"))["rest"])
                rest[index] = f"campaigns: {{}}{comment}" + ("\r\n" if rest[index].endswith("\r\n") else "\n")
            return "".join(rest)
    raise CampaignError(f"params.yaml: campaign {name!r} is not a line of its own under 'campaigns:'; "
                        f"remove it by hand.")


def _checked_write(params_path: Path, new_text: str, expected: dict[str, Any]) -> None:
    try:
        got = yaml.safe_load(new_text) or {}
    except yaml.YAMLError as exc:  # pragma: no cover - a bug in the text edit, never the user's fault
        raise RuntimeError(f"editing {params_path} would produce invalid YAML ({exc}); file left unchanged")
    if got != expected:
        raise RuntimeError(f"editing {params_path} would change more than the one entry; file left "
                           f"unchanged (add the entry by hand)")
    atomicio.write_text(params_path, new_text)


def register(params_path: Path, name: str, entry: dict[str, Any]) -> None:
    """Add ``campaigns.<name>: entry`` to ``params.yaml`` keeping its comments; refuse a duplicate."""
    params_path = Path(params_path)
    before = _load_yaml(params_path)
    campaigns = before.get("campaigns") or {}
    if name in campaigns:
        raise CampaignError(f"{params_path}: campaign {name!r} is already registered under 'campaigns' "
                            f"(choose another --name, or `haarn campaign remove {name}` first).")
    text = params_path.read_text(encoding="utf-8")
    expected = dict(before)
    expected["campaigns"] = {**campaigns, name: entry}
    _checked_write(params_path, insert_campaign_text(text, name, entry), expected)


def unregister(params_path: Path, name: str) -> None:
    params_path = Path(params_path)
    before = _load_yaml(params_path)
    campaigns = dict(before.get("campaigns") or {})
    if name not in campaigns:
        raise CampaignError(f"{params_path}: campaign {name!r} is not registered under 'campaigns'.")
    campaigns.pop(name)
    expected = dict(before)
    expected["campaigns"] = campaigns
    text = remove_campaign_text(params_path.read_text(encoding="utf-8"), name)
    listed = (before.get("dataset") or {}).get("train_campaigns")
    if isinstance(listed, list) and name in listed:      # a later campaign of the same id starts held out again
        expected["dataset"] = {**before["dataset"], "train_campaigns": [c for c in listed if c != name]}
        text = train_campaigns_text(text, lambda names: [c for c in names if c != name])
    _checked_write(params_path, text, expected)


_TRAIN_KEY_RE = re.compile(r"^(?P<indent>[ \t]+)train_campaigns:(?P<rest>.*)$")


def train_campaign_text(text: str, name: str) -> str:
    """``text`` of params.yaml with ``name`` appended to ``dataset.train_campaigns`` (a flow list, possibly over
    several lines, rewritten wrapped at 110 columns with the same indent); every other line as it was."""
    return train_campaigns_text(text, lambda names: [*names, name])


def train_campaigns_text(text: str, change) -> str:
    """``text`` of params.yaml with ``dataset.train_campaigns`` replaced by ``change(current list)``."""
    lines = text.splitlines(keepends=True)
    start = next((i for i, ln in enumerate(lines) if ln.rstrip("\r\n") == "dataset:" or
                  ln.startswith("dataset:")), None)
    key = None
    for j in range(start + 1 if start is not None else len(lines), len(lines)):
        raw = lines[j].rstrip("\r\n")
        if raw and raw[0] not in " \t#":
            break
        if _TRAIN_KEY_RE.match(raw):
            key = j
            break
    if key is None:
        raise CampaignError("params.yaml: dataset.train_campaigns is missing (every campaign is trained on already).")
    m = _TRAIN_KEY_RE.match(lines[key].rstrip("\r\n"))
    end, body = key, m["rest"]
    while "]" not in body.split("#")[0] and end + 1 < len(lines):
        end += 1
        body += " " + lines[end].strip()
    value, comment = _split_comment(body)
    try:
        names = yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise CampaignError(f"params.yaml: dataset.train_campaigns is not valid YAML ({exc}).") from None
    if names is None:
        raise CampaignError("params.yaml: dataset.train_campaigns is null: every campaign is trained on already.")
    if not isinstance(names, list):
        raise CampaignError("params.yaml: dataset.train_campaigns must be a list of campaign ids.")
    names = change(names)
    indent = m["indent"]
    head = f"{indent}train_campaigns: ["
    out, line = [], head
    if not names:
        out.append(head + "]" + (comment or "") + "\n")
        return "".join(lines[:key] + out + lines[end + 1:])
    for k, item in enumerate(names):
        piece = str(item) + (", " if k < len(names) - 1 else "]")
        if len(line) + len(piece) > 110 and line.strip() not in ("train_campaigns: [",):
            out.append(line.rstrip() + "\n")
            line = " " * len(head)
        line += piece
    out.append(line + (comment or "") + "\n")
    return "".join(lines[:key] + out + lines[end + 1:])


def train_on(params_path: Path, name: str) -> bool:
    """Append campaign ``name`` to ``dataset.train_campaigns`` in params.yaml (comments kept). False when it is
    trained on already (listed, or the list is null: every campaign)."""
    params_path = Path(params_path)
    before = _load_yaml(params_path)
    if name not in (before.get("campaigns") or {}):
        raise CampaignError(f"{params_path}: campaign {name!r} is not registered under 'campaigns' "
                            f"(`haarn campaign list` shows the registered ones).")
    section = before.get("dataset") or {}
    listed = section.get("train_campaigns")
    if "train_campaigns" not in section or listed is None:
        return False
    if not isinstance(listed, list):
        raise CampaignError(f"{params_path}: dataset.train_campaigns must be a list of campaign ids (or null), "
                            f"got {listed!r}.")
    if name in listed:
        return False
    expected = dict(before)
    expected["dataset"] = {**section, "train_campaigns": [*listed, name]}
    _checked_write(params_path, train_campaign_text(params_path.read_text(encoding="utf-8"), name), expected)
    return True



def insert_vehicle_text(text: str, name: str, file: str) -> str:
    """``text`` of params.yaml with ``vehicles.<name>: {file: ...}`` appended to its ``vehicles:`` section (a new
    section at the end if none), every other line as it was."""
    lines = text.splitlines(keepends=True)
    line = f"  {name}: {{file: {file}}}\n"
    idx = next((i for i, ln in enumerate(lines) if ln.rstrip() == "vehicles:"), None)
    if idx is None:
        return text + ("" if text.endswith("\n") else "\n") + "vehicles:\n" + line
    end = idx + 1
    while end < len(lines) and lines[end].startswith("  "):
        end += 1
    return "".join(lines[:end] + [line] + lines[end:])


def register_vehicle(params_path: Path, name: str, file: str) -> None:
    """Add ``vehicles.<name>: {file: ...}`` to params.yaml keeping its comments (a new section if none); refuse
    a duplicate."""
    params_path = Path(params_path)
    before = _load_yaml(params_path)
    vehicles = before.get("vehicles") or {}
    if name in vehicles:
        raise CampaignError(f"{params_path}: vehicle {name!r} is already registered under 'vehicles'.")
    expected = dict(before)
    expected["vehicles"] = {**vehicles, name: {"file": file}}
    _checked_write(params_path, insert_vehicle_text(params_path.read_text(encoding="utf-8"), name, file), expected)

# ----------------------------------------------------------------------------------------- files

def copy_into(source: Path, dest: Path) -> list[Path]:
    """Copy a file or a folder's tree into ``dest`` (created); return the copied files, relative to ``dest``.

    Hidden files and ``__pycache__`` are left behind; the user's originals are never moved or changed.
    """
    source, dest = Path(source), Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    if source.is_file():
        shutil.copy2(source, dest / source.name)
        return [Path(source.name)]
    copied = []
    for path in sorted(source.rglob("*")):
        rel = path.relative_to(source)
        if any(part.startswith(".") or part == "__pycache__" for part in rel.parts):
            continue
        if path.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(path, dest / rel)
            copied.append(rel)
    if not copied:
        raise CampaignError(f"{source}: the folder holds no files to add.")
    return copied


def staging_folder(raw_root: Path, name: str) -> Path:
    """A fresh temporary folder beside ``data/raw/<name>`` (same file system, so the final rename is atomic)."""
    raw_root.mkdir(parents=True, exist_ok=True)
    return Path(tempfile.mkdtemp(prefix=f".{name}.adding.", dir=raw_root))


# ------------------------------------------------------------------------------------------- DVC

@dataclass
class DvcResult:
    ok: bool
    message: str
    tracked: list[str]


def _dvc_command() -> list[str]:
    exe = Path(sys.executable).with_name("dvc")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "dvc"]


def dvc(args: list[str], root: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "DVC_NO_ANALYTICS": "1"}
    return subprocess.run(_dvc_command() + args, cwd=root, capture_output=True, text=True, env=env,
                          timeout=timeout)


def dvc_track(root: Path, rel_folder: str) -> DvcResult:
    """``dvc add <rel_folder>``: writes ``<rel_folder>.dvc`` and a ``.gitignore`` entry beside it."""
    if not (root / ".dvc").is_dir():
        return DvcResult(False, f"{root} is not a DVC repository (no .dvc/ folder): files not tracked; "
                                f"run `dvc init` then `dvc add {rel_folder}`.", [])
    proc = dvc(["add", "--quiet", rel_folder], root)
    if proc.returncode != 0:
        detail = (proc.stderr or proc.stdout).strip().splitlines()
        return DvcResult(False, f"`dvc add {rel_folder}` failed: {detail[-1] if detail else 'no message'}", [])
    folder = Path(rel_folder)
    tracked = [str(folder.with_name(folder.name + ".dvc")), str(folder.parent / ".gitignore")]
    return DvcResult(True, f"tracked by DVC: {tracked[0]}", tracked)


def dvc_untrack(root: Path, rel_folder: str) -> DvcResult:
    folder = Path(rel_folder)
    dvc_file = folder.with_name(folder.name + ".dvc")
    if not (root / dvc_file).is_file():
        return DvcResult(True, f"{dvc_file} not present: nothing to untrack", [])
    proc = dvc(["remove", str(dvc_file)], root)
    if proc.returncode != 0:
        detail = (proc.stderr or proc.stdout).strip().splitlines()
        return DvcResult(False, f"`dvc remove {dvc_file}` failed: {detail[-1] if detail else 'no message'}", [])
    return DvcResult(True, f"untracked: removed {dvc_file} and its .gitignore entry", [str(dvc_file)])


def is_simulated(entry: dict[str, Any]) -> bool:
    """A campaign written by the simulator lives under ``data/raw/sim/``."""
    return Paths.is_sim_raw(entry.get("raw", "")) or entry.get("source") == "sim"


# ------------------------------------------------------------------------------ content hashes

def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _data_files(folder: Path) -> list[Path]:
    if folder.is_file():
        return [folder]
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.name != "campaign.yaml"
                  and not any(part.startswith(".") or part == "__pycache__" for part in p.relative_to(folder).parts))


def content_holder(root: Path, source: Path) -> str | None:
    """A sentence naming the registered campaign that already holds a file of ``source`` (same SHA-256), or None.

    Only real campaigns are compared (simulated ones are rewritten by ``dvc repro``); the same bytes added twice
    would enter the dataset twice under two ids and leak between the splits.
    """
    root = Path(root)
    new = {}
    for p in _data_files(Path(source)):
        new.setdefault(file_sha256(p), p)
    if not new:
        return None
    try:
        campaigns = registered(root / "params.yaml")
    except CampaignError:
        return None
    for cid, entry in sorted(campaigns.items()):
        entry = entry or {}
        if is_simulated(entry) or not entry.get("raw"):
            continue
        folder = Paths(root).campaign_raw(entry, cid)
        if not folder.is_dir():
            continue
        for held in _data_files(folder):
            digest = file_sha256(held)
            if digest in new:
                return (f"{new[digest]}: the same content (sha256 {digest[:12]}) is already in campaign {cid!r} as "
                        f"{held.relative_to(root)}; adding it again would count its rows twice. Use that campaign "
                        f"(`haarn campaign check {cid}`), or `haarn campaign remove {cid}` first.")
    return None
