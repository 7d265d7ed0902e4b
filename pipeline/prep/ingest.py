"""Stage ``ingest@<campaign>``: raw campaign files -> canonical streams (docs/CONTRACTS.md section 4).

``python -m pipeline.stages.ingest --campaign ID`` reads ``params.yaml: campaigns.ID.raw`` (default
``data/raw/ID``) and writes, under ``data/interim/ID/``:

- ``streams/<stream>.parquet`` — canonical streams, all sessions, sorted by (session, t_ns), validated
  against ``schemas.streams`` (dtype/column/order failures are fatal; physical-range failures are
  reported and the rows kept — the filter stage removes them with a ledger reason);
- ``ingest/ledger.json`` — rows in (canonical rows produced by the readers) = rows out + removed by reason
  (``unparseable`` payloads, ``unparseable_time`` CSV rows, ``no_sensor_time``, ``other_instance``);
  duplicated and backwards timestamps are *kept* (the filter stage removes them) and counted in the report;
- ``ingest/report.json`` — per file and stream: rows, sessions, duration, rate, largest gap, nulls,
  duplicates/backwards steps, unit conversions, unmapped columns, range failures; salvaged and
  quarantined files; and whether the campaign is usable for fusion, labels, calibration and training;
- ``ingest/quarantine.json`` — files that could not be read, each with its reason (``data/raw`` is never
  modified). A quarantined file does not stop the others.

A missing or invalid manifest, an empty folder, or a campaign from which no stream could be read ends the
stage with a one-sentence error (exit status 2); each campaign is its own DVC stage, so others go on.

Memory: chunked (:func:`ingest_campaign`). Each file's frames go to a scratch folder as the file is read and
each stream is written one Parquet row group (1,048,576 rows) at a time, so the peak RSS is bounded by the
interpreter and imports (~0.19 GB), one file's decoded streams (~0.34 GB per hour of that file) and ~3 row
groups of the widest stream (~0.3 GB), not by the campaign's length: measured 594 MB at 2.1 flight hours
(48 files) and 666 MB at 8.4 (192 files), against 918 MB and (by its slope) ~3.1 GB when every stream was
held whole (docs/scaling.md). The files are byte-identical to the whole-frame write (tests/test_ingest_chunked.py).
"""
from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from schemas.report import SchemaValidationError, validate
from schemas.streams import STREAM_MODELS
from .. import atomicio
from ..io import READERS, FileRead, ManifestError, ReaderError, load_manifest
from ..io.canonical import ManifestFieldError
from ..io.units import UnitError
from ..ledger import Ledger
from ..config import repo_root

# What each use of a campaign needs, by campaign kind: (stream, column) pairs. The thrust source of
# labels (a stand for chamber runs, the vehicle mass for flights) is checked in _usable.
REQUIREMENTS: dict[str, dict[str, tuple[tuple[str, str], ...]]] = {
    "flight": {
        "fusion": (("baro", "pressure_pa"), ("gps", "alt_m")),
        "labels": (("esc", "omega_rpm"), ("esc", "esc_input_current_a"), ("ambient", "temp_c")),
        "training": (("baro", "pressure_pa"), ("gps", "alt_m"), ("esc", "omega_rpm"), ("esc", "esc_input_current_a"),
                     ("ambient", "temp_c"), ("ambient", "rh_pct"), ("motor_temp", "temp_c")),
    },
    "chamber": {
        "labels": (("stand", "thrust_n"), ("stand", "omega_rpm"), ("stand", "voltage_v"), ("ambient", "temp_c"),
                   ("ambient", "rh_pct"), ("motor_temp", "temp_c")),
        # calibrate@<vehicle>: a torque-less stand fits the rotor's thrust level and the drag/loss terms through
        # the bus power (pipeline/calibration/fit.py); with a torque cell the rotor and motor are fitted apart.
        "calibration": (("stand", "thrust_n"), ("stand", "omega_rpm"), ("stand", "esc_input_current_a"),
                        ("stand", "voltage_v"), ("ambient", "temp_c")),
        "torque fit": (("stand", "torque_nm"),),
    },
}
GAP_REPORT_S = 1.0  # gaps longer than this are listed (a GPS outage, a dropped logger)
#: Rows of one Parquet row group of a stream file: pyarrow's default (``DataFrame.to_parquet`` of the whole
#: stream writes row groups of this size), so the stream written chunk by chunk is byte-identical to it.
ROW_GROUP_ROWS = 1024 * 1024


def _display(path: Path) -> str:
    """``path`` relative to the repository root when inside it (reports never hold machine paths)."""
    try:
        return str(Path(path).resolve().relative_to(repo_root().resolve()))
    except ValueError:
        return str(path)


class IngestError(RuntimeError):
    """The campaign cannot be ingested; the message is a sentence naming the folder or file."""


def _summary_parts(df: pd.DataFrame) -> dict[str, Any]:
    """The per-session pieces of :func:`_stream_summary` for ``df`` (whole sessions): sessions, durations,
    rates, largest gaps and motors, in session order; the pieces of consecutive chunks concatenate."""
    parts: dict[str, Any] = {"sessions": sorted(df["session"].unique().tolist()), "durations": [], "rates": [],
                             "gaps": [], "motors": set()}
    for _s, g in df.groupby("session", sort=True):
        t = g["t_ns"].to_numpy()
        if "motor" in g and g["motor"].nunique() > 1:
            t = g.loc[g["motor"] == g["motor"].iloc[0], "t_ns"].to_numpy()
        parts["durations"].append((t[-1] - t[0]) / 1e9 if len(t) > 1 else 0.0)
        if len(t) > 1:
            dt = np.diff(t) / 1e9
            pos = dt[dt > 0]
            parts["rates"].append(1.0 / float(np.median(pos)) if len(pos) else 0.0)
            parts["gaps"].append(float(dt.max()))
    if "motor" in df:
        parts["motors"] = {int(m) for m in df["motor"].unique()}
    return parts


def _merge_parts(a: dict[str, Any] | None, b: dict[str, Any]) -> dict[str, Any]:
    if a is None:
        return b
    return {"sessions": a["sessions"] + b["sessions"], "durations": a["durations"] + b["durations"],
            "rates": a["rates"] + b["rates"], "gaps": a["gaps"] + b["gaps"], "motors": a["motors"] | b["motors"]}


def _summary_of(rows: int, parts: dict[str, Any], has_motor: bool) -> dict[str, Any]:
    out: dict[str, Any] = {"rows": int(rows), "sessions": parts["sessions"]}
    if not rows:
        return out
    durations, rates, gaps = parts["durations"], parts["rates"], parts["gaps"]
    out["duration_s"] = float(np.sum(durations))
    out["rate_hz"] = float(np.median(rates)) if rates else 0.0
    out["max_gap_s"] = float(np.max(gaps)) if gaps else 0.0
    if has_motor:
        out["motors"] = sorted(parts["motors"])
    return out


def _stream_summary(df: pd.DataFrame) -> dict[str, Any]:
    return _summary_of(len(df), _summary_parts(df), "motor" in df)


def _with_values(df: pd.DataFrame) -> set[str]:
    """The columns of ``df`` with at least one non-null value (what :func:`_usable` asks of a stream)."""
    return {c for c in df.columns if bool(df[c].notna().any())}


def _usable(manifest, streams: dict[str, set[str]]) -> dict[str, dict[str, Any]]:
    """``streams``: per stream read, its columns with a value (:func:`_with_values`)."""
    def has(stream: str, col: str) -> bool:
        return col in streams.get(stream, ())

    out: dict[str, dict[str, Any]] = {}
    for use, needs in REQUIREMENTS[manifest.kind].items():
        lacks = [f"{s}.{c}" if s in streams else f"{s} stream" for s, c in needs if not has(s, c)]
        lacks = list(dict.fromkeys(lacks))
        if use in ("labels", "training") and manifest.kind == "flight" and "mass_kg" not in manifest.vehicle:
            lacks.append("thrust source (vehicle.mass_kg in the manifest)")
        out[use] = {"ok": not lacks, "lacks": lacks}
    return out


def _summary_sentence(campaign: str, usable: dict[str, dict[str, Any]]) -> str:
    ok = [u for u, v in usable.items() if v["ok"]]
    not_ok = [f"{u} (lacks {', '.join(v['lacks'])})" for u, v in usable.items() if not v["ok"]]
    parts = [f"usable for {', '.join(ok)}" if ok else "usable for nothing downstream"]
    if not_ok:
        parts.append("not for " + "; ".join(not_ok))
    return f"{campaign}: " + "; ".join(parts)


@dataclass
class _Accumulator:
    """What the per-file loop of :func:`ingest_campaign` collects: frames per stream, reports, warnings."""

    raw: Path
    ledger: Ledger
    parts: dict[str, list[pd.DataFrame]] = field(default_factory=dict)
    file_reports: list[dict[str, Any]] = field(default_factory=list)
    stream_acc: dict[str, dict[str, Any]] = field(default_factory=dict)
    quarantine: list[dict[str, str]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    found_somewhere: set[str] = field(default_factory=set)
    reasons_seen: dict[str, int] = field(default_factory=lambda: {"unparseable": 0})
    spill: Path | None = None        # a scratch folder: each file's frames go to disk as read (chunked ingest)
    row_group_rows: int = ROW_GROUP_ROWS
    n_spilled: int = 0


@dataclass
class _Spilled:
    """One file's frame of one stream, pickled in the scratch folder (exact round trip of the frame)."""

    path: Path
    rows: int
    session: str | None      # its one session when its rows are that session's, in time order; else None

    def load(self) -> pd.DataFrame:
        return pd.read_pickle(self.path)


def _spill(df: pd.DataFrame, acc: _Accumulator) -> _Spilled:
    acc.n_spilled += 1
    path = acc.spill / f"part{acc.n_spilled:06d}.pkl"
    df.to_pickle(path)
    s, t = df["session"], df["t_ns"].to_numpy()
    single = len(df) and not (s.iloc[0] != s).any() and not (len(t) > 1 and (np.diff(t) < 0).any())
    return _Spilled(path, int(len(df)), str(s.iloc[0]) if single else None)


def _read_file(path: Path, fmt: str, manifest, acc: _Accumulator) -> FileRead | None:
    """One file through its reader; None (and a quarantine entry) when it cannot be read."""
    rel = str(path.relative_to(acc.raw))
    try:
        return READERS[fmt](path, manifest)
    except ManifestFieldError as e:
        raise IngestError(str(e).replace(str(acc.raw) + "/", f"{manifest.path.parent.name}/")) from None
    except (ReaderError, UnitError, OSError) as e:
        reason = str(e).replace(str(acc.raw) + "/", "")
    except Exception as e:  # noqa: BLE001 - one bad file must not stop the campaign
        reason = f"{rel}: unexpected reader failure ({type(e).__name__}: {e})"
    acc.quarantine.append({"file": rel, "format": fmt, "reason": reason})
    acc.warnings.append(f"quarantined {rel}: {reason}")
    return None


def _add_stream(rel: str, name: str, sr, frep: dict[str, Any], acc: _Accumulator) -> None:
    """Count one stream of one file into the ledger, the file report and the per-stream accumulator."""
    acc.found_somewhere.add(name)
    acc.ledger.start(sr.rows_in)
    for reason, n in sr.removed.items():
        acc.ledger.remove(reason, n)
        acc.reasons_seen[reason] = acc.reasons_seen.get(reason, 0) + n
    acc.parts.setdefault(name, []).append(_spill(sr.frame, acc) if acc.spill is not None else sr.frame)
    frep["streams"][name] = {"rows_in": sr.rows_in, "rows_out": int(len(sr.frame)), "removed": sr.removed,
                             "units": sr.units, "unmapped_columns": sr.unmapped_columns,
                             "missing_fields": sr.missing_fields, "nan_counts": sr.nan_counts,
                             "sentinels_to_null": sr.sentinels, "duplicate_t": sr.duplicate_t,
                             "backwards_t": sr.backwards_t, "nonfinite": sr.nonfinite,
                             "signs": sr.signs}
    for c, n in sr.nonfinite.items():
        acc.warnings.append(f"{rel}: stream {name}: column {c}: {n} infinite value(s), stored null (bad values)")
    for c, sg in sr.signs.items():
        if sg["sign"] < 0 or sg["rows_disagreeing"]:
            acc.warnings.append(f"{rel}: {c} sign {sg['sign']:+d} for this session ({sg['decided_by']}); "
                                f"{sg['rows_disagreeing']} row(s) disagree with it (kept, counted)")
    sa = acc.stream_acc.setdefault(name, {"duplicate_t": 0, "backwards_t": 0, "nan_counts": {},
                                          "unmapped_columns": set(), "files": []})
    sa["duplicate_t"] += sr.duplicate_t
    sa["backwards_t"] += sr.backwards_t
    sa["files"].append(rel)
    sa["unmapped_columns"].update(sr.unmapped_columns)
    for c, n in sr.nan_counts.items():
        sa["nan_counts"][c] = sa["nan_counts"].get(c, 0) + n
    if sr.backwards_t:
        acc.warnings.append(f"{rel}: stream {name}: {sr.backwards_t} backwards timestamp step(s) "
                            f"(rows kept, re-sorted; the filter stage decides)")


def _add_file(path: Path, fmt: str, fr: FileRead, acc: _Accumulator) -> None:
    """The file report of one read file, its streams counted (:func:`_add_stream`), its warnings."""
    rel = str(path.relative_to(acc.raw))
    frep: dict[str, Any] = {"file": rel, "format": fmt, "session": fr.session,
                            "status": "salvaged" if fr.salvaged else "ok", "info": fr.info,
                            "streams": {}, "missing_streams": fr.missing_streams,
                            "ignored_sources": fr.ignored_sources}
    if fr.salvaged:
        frep["salvaged"] = fr.salvaged
        acc.warnings.append(f"salvaged {rel}: {fr.salvaged.get('reason')}; "
                            f"{fr.salvaged.get('messages_recovered', 'some')} messages recovered")
        acc.ledger.note(f"{rel}: salvaged ({fr.salvaged.get('reason')}); rows after the cut are unrecoverable "
                        f"and not counted")
    for name, sr in fr.streams.items():
        _add_stream(rel, name, sr, frep, acc)
    for name, why in fr.missing_streams.items():
        acc.warnings.append(str(why).replace(str(acc.raw) + "/", ""))
    for key, why in sorted((fr.info.get("all_zero") or {}).items()):
        acc.warnings.append(f"{rel}: {key}: {why}")
    for key, why in sorted((fr.info.get("esc_slots") or {}).items()):
        acc.warnings.append(f"{rel}: {why}")
    acc.warnings.extend(fr.info.get("warnings", []))  # reader's sentences (e.g. ROS 2: ellipsoidal altitude)
    acc.file_reports.append(frep)


def _concat_sorted(frames: list[pd.DataFrame]) -> pd.DataFrame:
    """The frames concatenated and stably sorted by (session, t_ns).

    The usual case — each file one session, sessions distinct, each file's rows already in time order (the
    readers sort) — is sorted by putting the files in session order: the same rows in the same order as the
    stable sort, without its O(n log n) pass and its extra copy of the stream. Anything else (a session split
    over files, a backwards step) takes the stable sort."""
    keyed: list | None = []
    for df in frames:
        s, t = df["session"], df["t_ns"].to_numpy()
        if not len(df) or (s.iloc[0] != s).any() or (len(t) > 1 and (np.diff(t) < 0).any()):
            keyed = None     # an empty frame too: its dtypes take part in the concat's, keep that path
            break
        keyed.append((str(s.iloc[0]), df))
    if keyed is not None and len({k for k, _ in keyed}) == len(keyed):
        return pd.concat([df for _, df in sorted(keyed, key=lambda kv: kv[0])], ignore_index=True)
    df = pd.concat(frames, ignore_index=True)
    return df.sort_values(["session", "t_ns"], kind="stable").reset_index(drop=True)


@dataclass
class _Assembled:
    """One stream, assembled and written to ``path`` (in the scratch or the output folder)."""

    path: Path
    rows: int
    with_values: set[str]
    report: dict[str, Any]


def _check(manifest, name: str, df: pd.DataFrame):
    try:
        return validate(STREAM_MODELS[name], df, source=f"{manifest.id}/streams/{name}", fatal_ranges=False)
    except SchemaValidationError as e:
        raise IngestError(f"{manifest.id}: stream {name} is malformed after reading (a reader bug or an "
                          f"unreadable source):\n{e}") from None


def _stream_report(manifest, name: str, summary: dict[str, Any], ranges: list, acc: _Accumulator) -> dict[str, Any]:
    sa = acc.stream_acc[name]
    rep = dict(summary)
    rep.update({"files": sa["files"], "duplicate_t": sa["duplicate_t"], "backwards_t": sa["backwards_t"],
                "nan_counts": sa["nan_counts"], "unmapped_columns": sorted(sa["unmapped_columns"]),
                "range_failures": [f.__dict__ for f in ranges]})
    for f in ranges:
        acc.warnings.append(f.sentence(f"{manifest.id}/streams/{name}") + " (kept; the filter stage removes them)")
    if rep.get("max_gap_s", 0) > GAP_REPORT_S:
        acc.warnings.append(f"{manifest.id}: stream {name}: largest gap {rep['max_gap_s']:.2f} s")
    return rep


def _assemble_whole(manifest, name: str, parts: list, target: Path, acc: _Accumulator) -> _Assembled:
    """The stream as one frame: concatenated, sorted by (session, t_ns), validated, summarised, written."""
    df = _concat_sorted([p.load() if isinstance(p, _Spilled) else p for p in parts])
    df, vrep = _check(manifest, name, df)
    atomicio.write_parquet(target, df)
    return _Assembled(target, int(len(df)), _with_values(df), _stream_report(manifest, name, _stream_summary(df),
                                                                              vrep.ranges, acc))


def _assemble_chunked(manifest, name: str, parts: list[_Spilled], target: Path, acc: _Accumulator,
                      ) -> _Assembled | None:
    """The stream streamed to Parquet file by file in session order, validated and summarised one batch of
    whole sessions (about ``row_group_rows`` rows) at a time: the same rows, summary and file as
    :func:`_assemble_whole` without holding the stream. None (the caller takes the whole path) where a batch
    fails a check (the whole frame's failure report names its rows) or the files' Arrow schemas differ."""
    order = sorted(parts, key=lambda p: p.session)
    summary, present, rows = None, set(), 0
    writer, schema, buf, buf_rows = None, None, [], 0

    def flush(tables: list, final: bool) -> None:
        nonlocal buf, buf_rows
        whole = pa.concat_tables(tables)
        n_full = len(whole) // acc.row_group_rows
        for i in range(n_full):
            writer.write_table(whole.slice(i * acc.row_group_rows, acc.row_group_rows).combine_chunks())
        rest = whole.slice(n_full * acc.row_group_rows)
        if final and len(rest):
            writer.write_table(rest.combine_chunks())
            rest = rest.slice(len(rest))
        buf, buf_rows = [rest], len(rest)

    try:
        i = 0
        while i < len(order):
            batch, n = [], 0
            while i < len(order) and (not batch or n + order[i].rows <= acc.row_group_rows):
                batch.append(order[i].load())
                n += order[i].rows
                i += 1
            df = batch[0] if len(batch) == 1 else pd.concat(batch, ignore_index=True)
            del batch
            try:
                df, vrep = validate(STREAM_MODELS[name], df, source=f"{manifest.id}/streams/{name}",
                                    fatal_ranges=False)
            except SchemaValidationError:
                return None
            if vrep.failures:
                return None
            summary = _merge_parts(summary, _summary_parts(df))
            present |= _with_values(df)
            rows += len(df)
            table = pa.Table.from_pandas(df, preserve_index=False)
            del df
            if schema is None:
                schema = table.schema
                writer = pq.ParquetWriter(target, schema, compression="snappy")
            elif not table.schema.equals(schema, check_metadata=True):
                return None
            buf.append(table)
            buf_rows += len(table)
            if buf_rows >= acc.row_group_rows:
                flush(buf, final=False)
        flush(buf, final=True)
    finally:
        if writer is not None:
            writer.close()
    has_motor = "motor" in schema.names
    return _Assembled(target, rows, present, _stream_report(manifest, name, _summary_of(rows, summary, has_motor),
                                                            [], acc))


def _assemble_streams(manifest, acc: _Accumulator, scratch: Path) -> dict[str, _Assembled]:
    """Per stream: the files' frames concatenated, sorted by (session, t_ns), validated, summarised and
    written to ``scratch`` (moved into place by :func:`_write_ingest` once every stream is good).

    Chunked (``acc.spill``: the files' frames are on disk) when every file holds one session of the stream in
    time order and no two files the same session — each file of a flight campaign is one session; anything
    else takes the whole-frame path."""
    out: dict[str, _Assembled] = {}
    for name in list(acc.parts):
        parts = acc.parts.pop(name)     # popped: the per-file frames are freed once concatenated
        target = scratch / f"{name}.parquet"
        done = None
        sessions = [p.session for p in parts if isinstance(p, _Spilled)]
        if len(sessions) == len(parts) and None not in sessions and len(set(sessions)) == len(sessions):
            done = _assemble_chunked(manifest, name, parts, target, acc)
        out[name] = done or _assemble_whole(manifest, name, parts, target, acc)
    return out


def _missing_streams(manifest, acc: _Accumulator) -> dict[str, str]:
    """Why each stream the manifest names was not read: the readers' own sentences (never "found in no
    file" for a source the file holds but could not be used)."""
    why_missing: dict[str, list[str]] = {}
    for f in acc.file_reports:
        for n, why in f["missing_streams"].items():
            why_missing.setdefault(n, []).append(str(why).replace(str(acc.raw) + "/", ""))
    return {n: ("; ".join(dict.fromkeys(why_missing[n])) if n in why_missing else
                f"stream {n!r} (source {s.source!r}) is named in {manifest.path.name} but found in no file"
                + (" (the only files were quarantined)" if acc.quarantine and not acc.file_reports else ""))
            for n, s in manifest.streams.items() if n not in acc.found_somewhere}


def _write_ingest(out: Path, streams: dict[str, _Assembled], report: dict[str, Any],
                  quarantine: list[dict[str, str]], ledger: Ledger) -> None:
    """Write: stale stream files from an earlier run are removed so the folder matches this report; the
    streams' files are moved in from the scratch folder (each an atomic rename)."""
    stream_dir = out / "streams"
    stream_dir.mkdir(parents=True, exist_ok=True)
    for old in stream_dir.glob("*.parquet"):
        if old.stem not in streams:
            old.unlink()
    for name, st in streams.items():
        with atomicio.atomic_path(stream_dir / f"{name}.parquet") as tmp:
            os.replace(st.path, tmp)
    atomicio.write_json(out / "ingest" / "report.json", report)
    atomicio.write_json(out / "ingest" / "quarantine.json", quarantine)
    atomicio.write_json(out / "ingest" / "ledger.json", ledger.to_dict())


def ingest_campaign(raw: str | Path, out: str | Path, show_progress: bool | None = None, chunked: bool = True,
                    row_group_rows: int = ROW_GROUP_ROWS) -> dict[str, Any]:
    """Ingest the campaign in ``raw`` into ``out`` (see module docstring); return the report.

    Memory (``chunked``, the default): each file's frames are pickled to a scratch folder in ``out`` as the
    file is read, and each stream is written to Parquet one row group at a time (``row_group_rows``, pyarrow's
    default: the same bytes as writing the whole stream), validated and summarised per batch of whole
    sessions. The peak RSS is then bounded by one file's decoded streams plus ~3 row groups of one stream
    (docs/scaling.md states the measured bound), not by the campaign's length. A campaign whose files do not
    each hold distinct sessions (a session split over files, two sessions in a file, a backwards step), or a
    stream with a schema failure (its report names rows of the whole frame), takes the whole-frame path for
    that stream. ``chunked=False``: every stream as one frame in memory (the reference the tests compare with)."""
    raw, out = Path(raw), Path(out)
    try:
        manifest = load_manifest(raw)
    except ManifestError as e:
        raise IngestError(str(e)) from None
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".ingest-scratch-", dir=out) as scratch:
        return _ingest(raw, out, manifest, Path(scratch), show_progress, chunked, row_group_rows)


def _ingest(raw: Path, out: Path, manifest, scratch: Path, show_progress: bool | None, chunked: bool,
            row_group_rows: int) -> dict[str, Any]:
    files = manifest.resolve_files()
    ledger = Ledger(manifest.id, "ingest")
    acc = _Accumulator(raw=raw, ledger=ledger, spill=scratch if chunked else None, row_group_rows=row_group_rows)
    for path, fmt in tqdm(files, desc=f"ingest {manifest.id}", disable=show_progress is False or None):
        fr = _read_file(path, fmt, manifest, acc)
        if fr is not None:
            _add_file(path, fmt, fr, acc)
    for r in acc.reasons_seen:
        if r not in ledger.removed:
            ledger.remove(r, 0)
    for q in acc.quarantine:
        ledger.note(f"{q['file']}: quarantined, no rows read ({q['reason']})")

    streams = _assemble_streams(manifest, acc, scratch)
    stream_reports = {name: st.report for name, st in streams.items()}
    missing = _missing_streams(manifest, acc)
    # a retired canonical name in campaign.yaml: one sentence each, the file named as reports name files
    warnings = [d.replace(str(manifest.path), _display(manifest.path), 1) for d in manifest.deprecations]
    warnings += acc.warnings
    warnings.extend(f"{manifest.id}: {m}" for m in missing.values())
    usable = _usable(manifest, {name: st.with_values for name, st in streams.items()})
    n_out = sum(st.rows for st in streams.values())
    ledger.finish(n_out)
    file_reports, quarantine = acc.file_reports, acc.quarantine
    report: dict[str, Any] = {"campaign": manifest.id, "kind": manifest.kind, "raw": _display(raw), "files": file_reports,
              "streams": stream_reports, "missing_streams": missing, "quarantined": quarantine,
              "salvaged": [f["file"] for f in file_reports if f["status"] == "salvaged"],
              "usable": usable, "summary": _summary_sentence(manifest.id, usable), "warnings": warnings,
              "rows_in": ledger.rows_in, "rows_out": n_out}
    report["skipped"] = no_stream_sentence(report, manifest_notes(manifest.path) if not manifest.streams else [])
    if report["skipped"]:
        ledger.skip(report["skipped"])
        report["summary"] = f"{manifest.id}: {report['skipped']}"
    _write_ingest(out, streams, report, quarantine, ledger)
    return report


def manifest_notes(path: Path) -> list[str]:
    """The proposal's notes kept as ``# note:`` comments in campaign.yaml that say why a stream is absent."""
    try:
        lines = Path(path).read_text(encoding="utf-8").splitlines()
    except OSError:
        return []
    keys = ("is 0 (or empty)", "could not be inspected", "no such field")
    return [ln.split("# note:", 1)[1].strip() for ln in lines if "# note:" in ln and any(k in ln for k in keys)]


def no_stream_sentence(report: dict[str, Any], notes: list[str] | None = None) -> str | None:
    """Why a campaign yielded no stream at all (None when it has streams): one sentence for list and reports."""
    if report.get("streams"):
        return None
    parts = [f"{q['file']} quarantined ({q['reason']})" for q in report.get("quarantined", [])]
    parts += list(report.get("missing_streams", {}).values())
    if notes:
        parts.append("campaign.yaml maps no stream: " + "; ".join(notes[:4]))
    return ("no stream could be read from " + f"{len(report.get('files', [])) + len(report.get('quarantined', []))} "
            "file(s)" + (": " + "; ".join(parts) if parts else ""))
