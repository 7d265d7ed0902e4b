"""Stage ``prepare``: canonical streams -> clock alignment -> 20 Hz resampling -> filters -> aligned frame.

``python -m pipeline.stages.prepare --campaign ID`` reads ``data/interim/<id>/streams/*.parquet`` and writes
``data/interim/<id>/aligned.parquet`` (CONTRACTS §6) and ``data/interim/<id>/prepare/``:
``ledger.json`` (ticks: in = out + removed), ``ledger_streams.json`` (messages per stream, same identity),
``alignment.json`` (clock fit per stream and channel: error bound, steps, outliers, congestion, verdict),
``alignment_verdict.json`` (the campaign's verdict ok/degraded/failed, or unchecked when no stream has a sender
clock; read by the label stage and ``haarn campaign list``), ``quality.json`` (gaps, GPS gate, SOC range) and ``aligned_stamps.parquet`` (every
kept message's sender stamp and aligned time: stream, session, t_sensor_ns, t_ns; the fuse stage's quality
report compares them with the simulator's true instants instead of re-running the alignment).

Order, and why: timestamps are cleaned first (a duplicate or a corrupt stamp would distort the clock fit),
then values (NaN rows, physical ranges), then each stream is put on the FC clock (``pipeline.prep.align``),
resampled onto the session grid (``pipeline.prep.resample``), gated (GPS) and filtered (SOC) per tick
(``pipeline.prep.filters``). Params: ``align`` and ``filters`` sections, overridden per campaign by
``campaigns.<id>.align`` / ``campaigns.<id>.filters``.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from .. import atomicio
from .align import TICK_CHECK_SETTING, AlignParams, align_stream, campaign_verdict, cross_check
from ..config import campaign_section
from .filters import KEY_COLUMNS, FilterParams, gps_gate, mark_soc_window, timestamp_filter, value_filter
from ..ledger import Ledger
from .resample import STREAM_COLUMNS, ResampleParams, resample_stream, session_grids

#: Columns of the aligned frame, in order (CONTRACTS §6); chamber adds thrust_n, torque_nm.
ALIGNED_COLUMNS = ["session", "t_ns", "pressure_pa", "baro_temp_c", "gps_alt_m", "hdop", "fix", "sats", "gps_ok",
                   "amb_temp_c", "rh_pct", "battery_voltage_v", "battery_current_a", "soc_pct", "omega_rpm",
                   "esc_input_current_a", "voltage_v", "motor_temp_c", "pitch_deg"]
CHAMBER_COLUMNS = ["thrust_n", "torque_nm"]
#: Streams whose gap makes the tick a ``gap`` row. GPS outages are not: the EKF bridges them (gps_ok).
GAP_EXEMPT = {"gps", "command"}


class PrepareError(RuntimeError):
    """A campaign whose streams cannot be prepared (named file and reason)."""


def merged_params(params: dict[str, Any], campaign: str) -> tuple[AlignParams, ResampleParams, FilterParams]:
    align = campaign_section(params, campaign, "align")
    known = set(AlignParams.__dataclass_fields__) | set(ResampleParams.__dataclass_fields__)
    unknown = sorted(set(align) - known)
    if unknown:      # the section is shared by the clock fit and the resampler: a key neither knows is a typo
        raise PrepareError(f"params.yaml align (campaign {campaign}): unknown key(s) {unknown}; known: {sorted(known)}")
    filt = campaign_section(params, campaign, "filters")
    return AlignParams.from_dict(align), ResampleParams.from_dict(align), FilterParams.from_dict(filt)


def load_streams(folder: Path) -> dict[str, pd.DataFrame]:
    folder = Path(folder)
    if not folder.is_dir():
        raise PrepareError(f"{folder}: streams folder missing (run the ingest stage first)")
    out = {}
    for path in sorted(folder.glob("*.parquet")):
        df = pd.read_parquet(path)
        for col in ("t_ns", "session"):
            if col not in df.columns:
                raise PrepareError(f"{path}: column {col!r} missing (CONTRACTS §4 canonical stream)")
        out[path.stem] = df
    if not out:
        if (folder.parent / "ingest" / "report.json").is_file():
            return {}   # ingest ran and read no stream (its report says why): 0 ticks flow on, counted
        raise PrepareError(f"{folder}: no stream Parquet files")
    return out


def clean_and_align(streams: dict[str, pd.DataFrame], campaign: str, ap: AlignParams, fp: FilterParams,
                    consume: bool = False) -> tuple[dict[str, pd.DataFrame], dict[str, Ledger], dict[str, Any]]:
    """Per stream: timestamp and value filters (counted), then clock alignment. ``consume``: each stream is
    popped from ``streams`` as it is filtered, so the raw frame is freed before the next stream is aligned
    (the stage's memory: the raw and the aligned streams are never all held at once; the result is the same)."""
    aligned, ledgers, report = {}, {}, {}
    for name in sorted(streams):
        df = streams.pop(name) if consume else streams[name]
        led = Ledger(campaign, f"prepare:{name}").start(len(df))
        df = timestamp_filter(df, name, led)
        df = value_filter(df, name, fp, led)
        df, rep = _align_filtered(df, name, ap, led)
        aligned[name], ledgers[name], report[name] = df, led, rep
    _finish_reports(aligned, report, ap, campaign)
    return aligned, ledgers, report


def _align_filtered(df: pd.DataFrame, name: str, ap: AlignParams, led: Ledger) -> tuple[pd.DataFrame, dict[str, Any]]:
    """A filtered stream put on the FC clock (``align_stream``) without the messages that land twice on one
    aligned instant; ``led`` counts them and is finished."""
    if len(df):
        df, rep = align_stream(df, name, ap)
        # Alignment re-stamps; two messages landing on one aligned instant are one sample twice.
        dup = aligned_duplicates(df)
        led.remove("duplicate_aligned_timestamp", int(dup.sum()))
        df = df[~dup].reset_index(drop=True)
    else:
        rep = {"stream": name, "n": 0, "channels": {}, "jumps": 0, "outliers": 0, "verdict": "ok",
               "alignment_bound_p99_ms": None, "verdict_reasons": []}
        led.remove("duplicate_aligned_timestamp", 0)
    led.finish(len(df))
    return df, rep


def _channel_codes(df: pd.DataFrame) -> np.ndarray | None:
    """One int64 per row naming its channel (session, and motor where the stream has one), equal codes for equal
    channels; None when a key is not a plain integer or categorical column (the caller takes the general path)."""
    s = df["session"]
    if isinstance(s.dtype, pd.CategoricalDtype):
        code = s.cat.codes.to_numpy().astype(np.int64)
    elif s.dtype == object or pd.api.types.is_string_dtype(s.dtype):
        code = pd.factorize(s, use_na_sentinel=False)[0].astype(np.int64)
    else:
        return None
    if "motor" in df.columns:
        m = df["motor"]
        if not pd.api.types.is_integer_dtype(m.dtype) or isinstance(m.dtype, pd.api.extensions.ExtensionDtype):
            return None
        mv = m.to_numpy().astype(np.int64)
        lo, hi = (int(mv.min()), int(mv.max())) if len(mv) else (0, 0)
        code = code * (hi - lo + 1) + (mv - lo)
    return code


def aligned_duplicates(df: pd.DataFrame) -> np.ndarray:
    """``df.duplicated(["session", ("motor",) "t_ns"], keep="first")`` as a bool array, in linear time where the
    aligned order holds: ``align_stream`` returns each channel's rows together and in ascending aligned time, so
    a duplicate is the row after an equal one. The general hash-based ``duplicated`` of pandas (its hash tables
    outgrow the caches on a long stream: 6x the CPU for 4x the messages, docs/scaling.md 2026-12-24) runs where
    that order does not hold or a key is not a plain integer/categorical column. The same mask either way."""
    keys = ["session", *(["motor"] if "motor" in df.columns else []), "t_ns"]
    code = _channel_codes(df) if len(df) > 1 and df["t_ns"].dtype == np.int64 else None
    if code is not None:
        t = df["t_ns"].to_numpy()
        same = np.diff(code) == 0
        # channels contiguous (a channel's code never comes back after another's) and time ascending inside one
        new_channel = np.flatnonzero(~same) + 1
        contiguous = len(np.unique(code[np.r_[0, new_channel]])) == len(new_channel) + 1
        if contiguous and not (same & (np.diff(t) < 0)).any():
            return np.r_[False, same & (np.diff(t) == 0)]
    return df.duplicated(keys, keep="first").to_numpy()


def _finish_reports(aligned: dict[str, pd.DataFrame], report: dict[str, Any], ap: AlignParams, campaign: str) -> None:
    """The cross-checks between the aligned streams folded into ``report``, and where to turn a tick check off."""
    cross_check(aligned, report, ap)       # shared physical events: relative latency vs the declared floors
    for rep in report.values():            # a tick-check disagreement names where to turn the check off
        rep["verdict_reasons"] = [why + (f" (params.yaml `campaigns.{campaign}.align`; the command log: "
                                         f"data/interim/{campaign}/streams/command.parquet)"
                                         if TICK_CHECK_SETTING in why else "")
                                  for why in rep.get("verdict_reasons", [])]


def alignment_verdict(alignment: dict[str, Any], ap: AlignParams, campaign: str) -> dict[str, Any]:
    """``prepare/alignment_verdict.json``: the campaign's verdict (its worst stream's), per stream verdicts,
    bounds and reasons, the cross-checks, and whether the label stage may label it (``labels_allowed``:
    not when ``failed``, unless ``align.label_if_failed``)."""
    v = campaign_verdict(alignment)
    checks = {}
    for r in alignment.values():
        for other, res in (r.get("cross_checks") or {}).items():
            checks["~".join(res["streams"])] = res
    v.update(campaign=campaign, goal_ms=ap.goal_ms, failed_ms=ap.failed_ms, cross_checks=dict(sorted(checks.items())),
             labels_allowed=bool(v["verdict"] != "failed" or ap.label_if_failed),
             messages={s: alignment_message(s, r, campaign) for s, r in sorted(alignment.items())
                       if r.get("verdict", "ok") not in ("ok", "unchecked")})
    return v


def _worst_channel(report: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    chans = report.get("channels") or {}
    if not chans:
        return "", {}
    name = max(chans, key=lambda c: (chans[c].get("bound_p99_ms") or 0.0, len(chans[c].get("ambiguous") or [])))
    return name, chans[name]


def alignment_message(stream: str, report: dict[str, Any], campaign: str) -> str:
    """One sentence for a stream whose alignment is not ``ok``: the file, the stream and its channel (session,
    motor) and stamp column, the log time where the bound exceeds the goal, and why."""
    name, ch = _worst_channel(report)
    span = ch.get("over_goal_ns")
    if span is None and ch.get("ambiguous"):
        span = [ch["ambiguous"][0]["start_ns"], ch["ambiguous"][0]["stop_ns"]]
    where = ""
    if span is not None:
        t0 = ch.get("t_log_first_ns")
        rel = f" ({(span[0] - t0) / 1e9:.3f}-{(span[1] - t0) / 1e9:.3f} s after the channel's first message)" \
            if t0 is not None else ""
        where = f" at log time t_ns {span[0]}-{span[1]}{rel}"
    why = "; ".join(report.get("verdict_reasons") or []) or "no reason recorded"
    return (f"alignment of stream {stream!r} (data/interim/{campaign}/streams/{stream}.parquet, sender stamps "
            f"t_sensor_ns, channel {name or '-'}) {report.get('verdict')}{where}: {why}")


def _split_sessions(streams: dict[str, pd.DataFrame]) -> dict[str, dict[str, pd.DataFrame]]:
    """{stream: {session: that session's rows}}, one pass over each stream (``groupby``)."""
    return {name: {str(k): g for k, g in df.groupby(df["session"].astype(str), sort=False)}
            for name, df in streams.items()}


def resample_by_session(usable: dict[str, pd.DataFrame], rp: ResampleParams,
                        ) -> tuple[dict[str, np.ndarray], pd.DataFrame]:
    """(grids, frame): ``session_grids`` and ``resample_stream`` of every stream, applied one session at a time.

    The same result as calling them on the whole campaign (tested), in linear time: called on the whole
    campaign they select each session with a boolean mask over all rows (sessions x rows, quadratic in the
    campaign's length: issue 15's super-linear prepare). Here the streams are split by session once and each
    call sees one session's rows. The grid's session set and rule are the campaign-level ones: the sessions of
    the streams the grid is built on (the required streams present, else all), and an empty grid for a session
    missing one of them."""
    use = grid_streams(usable, rp)
    parts = _split_sessions(usable)
    sessions = sorted(set().union(*(set(parts[s]) for s in use))) if use else []
    empty = {name: df.iloc[:0] for name, df in usable.items()}
    grids: dict[str, np.ndarray] = {}
    frames = [resample_session(sess, {name: parts[name].get(sess, empty[name]) for name in usable}, use, rp, grids)
              for sess in sessions]
    if not frames:
        return grids, empty_ticks()
    return grids, pd.concat(frames, ignore_index=True)


def grid_streams(usable: dict[str, Any], rp: ResampleParams) -> list[str]:
    """The streams the grid is built on: the required streams present, else all (``usable``: name -> rows)."""
    required = [s for s in rp.required_streams if s in usable and len(usable[s])]
    return required or [s for s in usable if len(usable[s])]


def empty_ticks() -> pd.DataFrame:
    """The tick frame of a campaign without a session."""
    return pd.DataFrame({"session": [], "t_ns": np.zeros(0, np.int64)})


def resample_session(sess: str, sub: dict[str, pd.DataFrame], use: list[str], rp: ResampleParams,
                     grids: dict[str, np.ndarray]) -> pd.DataFrame:
    """One session's ticks and every stream's columns on them (``sub``: each usable stream's rows of the
    session, in aligned order); its grid is added to ``grids``."""
    if all(len(sub[s]) for s in use):
        grids.update(session_grids({s: sub[s] for s in use}, rp))
    else:
        grids[sess] = np.zeros(0, dtype=np.int64)
    one = {sess: grids[sess]}
    frame = pd.DataFrame({"session": sess, "t_ns": grids[sess]})
    for name in sorted(sub):
        res = resample_stream(sub[name], name, one, rp)
        for c in res.columns:
            if c not in ("session", "t_ns"):
                frame[c] = res[c].to_numpy()
    return frame


def build_aligned_frame(streams: dict[str, pd.DataFrame], campaign: str, rp: ResampleParams,
                        fp: FilterParams, kind: str = "flight") -> tuple[pd.DataFrame, Ledger, dict[str, Any]]:
    """Resample aligned streams to the grid, gate GPS, mark the SOC window; returns (frame, tick ledger, quality)."""
    usable = {k: v for k, v in streams.items() if k in STREAM_COLUMNS and len(v)}
    grids, frame = resample_by_session(usable, rp)
    frame, stats = finish_ticks(frame, sorted(usable), fp, kind)
    led, quality = tick_report(stats, {s: len(t) for s, t in grids.items()}, sorted(usable), campaign, rp, fp, kind)
    return frame, led, quality


def finish_ticks(frame: pd.DataFrame, usable: list[str], fp: FilterParams, kind: str,
                 ) -> tuple[pd.DataFrame, dict[str, Any]]:
    """Resampled ticks -> aligned-frame rows: the CONTRACTS §6 columns (NaN where no stream fills one), the
    ``gap`` flag, the GPS gate and the SOC mark; and the counts the quality report sums (:func:`tick_report`).
    Row by row: applied to consecutive parts of the ticks it gives the parts of the whole result, and counts
    that add up to the whole's (the stage applies it to batches of whole sessions)."""
    gap_cols = [f"gap_{name}" for name in usable if name not in GAP_EXEMPT]
    if "amb_pressure_pa" in frame.columns and "baro" not in usable:
        frame["pressure_pa"] = frame.pop("amb_pressure_pa")     # chamber: its pressure is the ambient one
    columns = ALIGNED_COLUMNS + (CHAMBER_COLUMNS if kind == "chamber" or "stand" in usable else [])
    for c in columns:
        if c not in frame.columns and c != "gps_ok":
            frame[c] = np.nan
    frame["gap"] = frame[gap_cols].any(axis=1) if gap_cols else False
    frame, gps_counts = gps_gate(frame, fp)
    soc = frame["soc_pct"].to_numpy(dtype=float)
    soc_range = [float(np.nanmin(soc)), float(np.nanmax(soc))] if np.isfinite(soc).any() else None
    frame = mark_soc_window(frame, fp)          # removed after fusion, in the fuse stage (filters docstring)
    stats = {"ticks": int(len(frame)), "gap_ticks": {c[4:]: int(frame[c].sum()) for c in frame.columns
                                                     if c.startswith("gap_")},
             "gap_ticks_any": int(frame["gap"].sum()), "gps_gate": gps_counts, "soc_range_pct": soc_range,
             "soc_outside_window_ticks": int((~frame["soc_ok"]).sum())}
    extra = [c for c in frame.columns if c.startswith("gap_")]
    keep = [c for c in columns if c in frame.columns] + ["gap", "soc_ok"] + extra
    frame = frame[keep]
    frame["gps_ok"] = frame["gps_ok"].astype(bool)
    frame["gap"] = frame["gap"].astype(bool)
    return frame.reset_index(drop=True), stats


def add_tick_stats(a: dict[str, Any] | None, b: dict[str, Any]) -> dict[str, Any]:
    """The counts of :func:`finish_ticks` of two consecutive parts, as those of the two together."""
    if a is None:
        return b
    ra, rb = a["soc_range_pct"], b["soc_range_pct"]
    soc = rb if ra is None else ra if rb is None else [min(ra[0], rb[0]), max(ra[1], rb[1])]
    gps = {k: (a["gps_gate"][k] or b["gps_gate"][k]) if k == "applicable" else a["gps_gate"][k] + b["gps_gate"][k]
           for k in a["gps_gate"]}
    return {"ticks": a["ticks"] + b["ticks"], "gap_ticks": {k: v + b["gap_ticks"][k] for k, v in a["gap_ticks"].items()},
            "gap_ticks_any": a["gap_ticks_any"] + b["gap_ticks_any"], "gps_gate": gps, "soc_range_pct": soc,
            "soc_outside_window_ticks": a["soc_outside_window_ticks"] + b["soc_outside_window_ticks"]}


def tick_report(stats: dict[str, Any], sessions: dict[str, int], usable: list[str], campaign: str,
                rp: ResampleParams, fp: FilterParams, kind: str) -> tuple[Ledger, dict[str, Any]]:
    """The tick ledger and ``quality.json`` from the counts of :func:`finish_ticks` (``sessions``: ticks per
    session's grid)."""
    led = Ledger(campaign, "prepare").start(stats["ticks"])
    if "battery" not in usable:
        led.note("soc window: not applicable (no battery stream)")
    if "gps" not in usable:
        led.note("gps gate: not applicable (no gps stream)")
    quality = {
        "ticks_in": stats["ticks"], "ticks_out": stats["ticks"], "rate_hz": rp.rate_hz, "sessions": sessions,
        "gap_ticks": stats["gap_ticks"], "gap_ticks_any": stats["gap_ticks_any"],
        "gps_gate": stats["gps_gate"], "soc_range_pct": stats["soc_range_pct"],
        "soc_window_pct": [fp.soc_center_pct - fp.soc_halfwidth_pct, fp.soc_center_pct + fp.soc_halfwidth_pct],
        "soc_outside_window_ticks": stats["soc_outside_window_ticks"],
        "streams_absent": sorted(set(STREAM_COLUMNS) - set(usable) - {"stand" if kind == "flight" else "baro"}),
    }
    for stream, n in quality["gap_ticks"].items():
        led.note(f"ticks with a {stream} gap (kept, marked): {n}")
    led.finish(stats["ticks"])
    return led, quality


def prepare_campaign(streams: dict[str, pd.DataFrame], params: dict[str, Any], campaign: str,
                     consume: bool = False) -> dict[str, Any]:
    """The whole stage as a pure function: returns frame, ledgers, alignment and quality reports.
    ``consume``: ``streams`` is emptied as its frames are used (:func:`clean_and_align`; the stage's memory)."""
    ap, rp, fp = merged_params(params, campaign)
    kind = ((params.get("campaigns") or {}).get(campaign) or {}).get("kind", "flight")
    aligned, stream_ledgers, alignment = clean_and_align(streams, campaign, ap, fp, consume=consume)
    frame, ledger, quality = build_aligned_frame(aligned, campaign, rp, fp, kind)
    return {"frame": frame, "ledger": ledger, "stream_ledgers": stream_ledgers, "alignment": alignment,
            "quality": quality, "aligned_streams": aligned,
            "alignment_verdict": alignment_verdict(alignment, ap, campaign)}


#: Columns of ``prepare/aligned_stamps.parquet``.
STAMP_COLUMNS = ["stream", "session", "t_sensor_ns", "t_ns"]


def aligned_stamps(aligned: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Every kept message's sender stamp and aligned time, per stream (streams without ``t_sensor_ns`` have
    no sender clock and are left out), in the aligned streams' row order."""
    parts = [pd.DataFrame({"stream": name, "session": _session_strings(df["session"]),
                           "t_sensor_ns": df["t_sensor_ns"].to_numpy(np.int64), "t_ns": df["t_ns"].to_numpy(np.int64)})
             for name, df in sorted(aligned.items()) if "t_sensor_ns" in df.columns and len(df)]
    if not parts:
        return pd.DataFrame({"stream": pd.Series([], dtype=object), "session": pd.Series([], dtype=object),
                             "t_sensor_ns": np.zeros(0, np.int64), "t_ns": np.zeros(0, np.int64)})
    return pd.concat(parts, ignore_index=True)[STAMP_COLUMNS]


def _session_strings(s: pd.Series) -> np.ndarray:
    """``s.astype(str).to_numpy()``; of a categorical (the streamed stage's stamps) by its codes, without a
    string per row through pandas."""
    if isinstance(s.dtype, pd.CategoricalDtype):
        codes = s.cat.codes.to_numpy()
        if len(codes) and codes.min() >= 0:
            return s.cat.categories.astype(str).to_numpy(dtype=object)[codes]
    return s.astype(str).to_numpy()


def write_outputs(result: dict[str, Any], interim: Path) -> None:
    out = Path(interim) / "prepare"
    atomicio.write_parquet(Path(interim) / "aligned.parquet", result["frame"])
    atomicio.write_parquet(out / "aligned_stamps.parquet", aligned_stamps(result["aligned_streams"]))
    _write_reports(result, interim)


def _write_reports(result: dict[str, Any], interim: Path) -> None:
    """The JSON outputs: ledgers, alignment report and verdict, quality."""
    out = Path(interim) / "prepare"
    atomicio.write_json(out / "ledger.json", result["ledger"].to_dict())
    atomicio.write_json(out / "ledger_streams.json", {k: v.to_dict() for k, v in result["stream_ledgers"].items()})
    atomicio.write_json(out / "alignment.json", result["alignment"])
    atomicio.write_json(out / "quality.json", result["quality"])
    if "alignment_verdict" in result:
        atomicio.write_json(out / "alignment_verdict.json", result["alignment_verdict"])


# ----------------------------------------------------------------------------------------------- streamed
#: Rows per row group of the Parquet outputs: pyarrow's default, so that the streamed files are the bytes
#: ``DataFrame.to_parquet`` writes for the whole frame.
ROW_GROUP_ROWS = 1_048_576
#: Messages per batch of the value filter (a row-by-row filter: any batch size gives the same rows).
VALUE_BATCH_ROWS = 262_144
#: Ticks (whole sessions) gathered before the GPS gate, the SOC mark, the schema check and the write.
TICK_BATCH_ROWS = 65_536
#: The columns besides (session, motor, t_ns, clock_outlier) that ``align.cross_check`` reads of each stream
#: it compares (``align._pair_series``, ``align.tick_grid``): the streamed stage keeps only these of them.
CROSS_CHECK_COLUMNS = {"esc": ("esc_input_current_a",), "battery": ("battery_current_a",), "baro": ("pressure_pa",),
                       "gps": ("alt_m",), "command": ()}
_ROW = "__file_row"        # a message's row in its stream file, carried through the filters and the alignment


class FrameRejected(PrepareError):
    """The streamed path stopped, nothing written: a batch of the aligned frame failed its schema check, or two
    batches of one output differ in their Arrow schema (the file would not be the whole frame's). The stage then
    runs the whole-frame path, whose schema report names the rows of the whole frame."""


class _RowGroupWriter:
    """Frames appended to one Parquet file in row groups of ``rows`` rows (the last one shorter): with ``rows`` =
    :data:`ROW_GROUP_ROWS`, the bytes ``DataFrame.to_parquet(index=False)`` writes for their concatenation (the
    same schema and row groups; tested). A file that gets no row is written from the last empty frame given
    (else ``empty``) by ``to_parquet``, as the whole-frame path writes it."""

    def __init__(self, path: Path, rows: int = ROW_GROUP_ROWS):
        self.path, self.rows, self.writer, self.buf, self.n_buf, self.last_empty = path, rows, None, [], 0, None

    def append(self, df: pd.DataFrame) -> None:
        if not len(df):
            self.last_empty = df
            return
        table = pa.Table.from_pandas(df, preserve_index=False)
        if self.writer is None:
            self.writer = pq.ParquetWriter(self.path, table.schema, compression="snappy")
        elif not table.schema.equals(self.writer.schema, check_metadata=True):
            raise FrameRejected(f"{self.path.name}: a batch's Arrow schema differs from the first batch's")
        self.buf.append(table)
        self.n_buf += len(table)
        if self.n_buf >= self.rows:
            self._flush(final=False)

    def _flush(self, final: bool) -> None:
        whole = pa.concat_tables(self.buf)
        n_full = len(whole) // self.rows
        for i in range(n_full):
            self.writer.write_table(whole.slice(i * self.rows, self.rows).combine_chunks())
        rest = whole.slice(n_full * self.rows)
        if final and len(rest):
            self.writer.write_table(rest.combine_chunks())
            rest = rest.slice(len(rest))
        self.buf, self.n_buf = [rest], len(rest)

    def close(self, empty: pd.DataFrame | None = None) -> None:
        if self.writer is None:
            (self.last_empty if self.last_empty is not None else empty).to_parquet(self.path, index=False)
            return
        self._flush(final=True)
        self.writer.close()


class _RowReader:
    """Columns of a stream file at given rows, read one row group at a time; holds only the row groups the
    last request touched (a session's rows and the group it shares with the next session)."""

    def __init__(self, path: Path, columns: list[str]):
        self.pf = pq.ParquetFile(path)
        md = self.pf.metadata
        self.starts = np.cumsum([0] + [md.row_group(i).num_rows for i in range(md.num_row_groups)])
        self.columns, self.cache = columns, {}

    def take(self, rows: np.ndarray) -> dict[str, np.ndarray]:
        g = np.searchsorted(self.starts, rows, side="right") - 1
        need = [int(k) for k in np.unique(g)]
        self.cache = {k: v for k, v in self.cache.items() if k in need}
        for k in need:
            if k not in self.cache:
                t = self.pf.read_row_group(k, columns=self.columns).to_pandas()
                self.cache[k] = {c: t[c].to_numpy() for c in self.columns}
        out = {}
        for c in self.columns:
            dtype = np.result_type(*(self.cache[k][c].dtype for k in need)) if need else np.float64
            arr = np.empty(len(rows), dtype=dtype)
            for k in need:
                m = g == k
                arr[m] = self.cache[k][c][rows[m] - self.starts[k]]
            out[c] = arr
        return out


@dataclass
class _StreamIndex:
    """One stream after its filters and its clock alignment, without its values: the file row of each kept
    message in aligned order (sorted by session, [motor,] aligned t_ns), its aligned time, and per session its
    positions in that order (a slice when contiguous, as the aligned order makes them)."""

    path: Path
    rows: np.ndarray
    t_ns: np.ndarray
    sessions: dict[str, Any]
    columns: list[str]

    def __len__(self) -> int:
        return len(self.rows)


def _stream_paths(folder: Path) -> dict[str, Path]:
    """The stream files of ``folder`` (the checks of :func:`load_streams`, on the files' schemas)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise PrepareError(f"{folder}: streams folder missing (run the ingest stage first)")
    out = {}
    for path in sorted(folder.glob("*.parquet")):
        names = pq.ParquetFile(path).schema_arrow.names
        for col in ("t_ns", "session"):
            if col not in names:
                raise PrepareError(f"{path}: column {col!r} missing (CONTRACTS §4 canonical stream)")
        out[path.stem] = path
    if not out and not (folder.parent / "ingest" / "report.json").is_file():
        raise PrepareError(f"{folder}: no stream Parquet files")
    return out


#: ``value_filter`` reads no column of ``filters.KEY_COLUMNS``: a batch's row positions ride in this one through it
#: (so the streamed stage keeps ``filters.py``, a dependency of ``simulate`` and ``fuse@*`` in dvc.yaml, unchanged)
_POSITION = "t_log_ns"
assert _POSITION in KEY_COLUMNS


def _value_keep(path: Path, rows: np.ndarray, name: str, fp: FilterParams, led: Ledger) -> np.ndarray:
    """The rows ``value_filter`` keeps of the file rows ``rows`` (ascending), the file read in batches of all its
    columns. The filter works row by row: its rows and counts over the batches are those over the whole stream."""
    def kept(part: pd.DataFrame) -> np.ndarray:
        part[_POSITION] = np.arange(len(part), dtype=np.int64)
        mask = np.zeros(len(part), dtype=bool)
        mask[value_filter(part, name, fp, led)[_POSITION].to_numpy()] = True
        return mask

    pf = pq.ParquetFile(path)
    masks, lo, start = [], 0, 0
    for batch in pf.iter_batches(batch_size=VALUE_BATCH_ROWS):
        hi = int(np.searchsorted(rows, start + batch.num_rows))
        part = pa.Table.from_batches([batch], schema=pf.schema_arrow).to_pandas()
        masks.append(kept(part.iloc[rows[lo:hi] - start].reset_index(drop=True)))
        lo, start = hi, start + batch.num_rows
    if not masks:                      # no row: the filter still records its (zero) counts
        masks.append(kept(pf.schema_arrow.empty_table().to_pandas()))
    return np.concatenate(masks)


def _align_file(path: Path, name: str, campaign: str, ap: AlignParams, fp: FilterParams,
                ) -> tuple[pd.DataFrame, Ledger, dict[str, Any]]:
    """:func:`clean_and_align` of one stream file, holding its stamp columns only: the timestamp filter and
    the clock fit read (session, motor, t_ns, t_sensor_ns); the value filter reads the file in batches. Returns
    the aligned stamps (with each message's file row), the stream's ledger and its alignment report."""
    names = pq.ParquetFile(path).schema_arrow.names
    keys = [c for c in ("session", "motor", "t_ns", "t_sensor_ns") if c in names]
    df = pd.read_parquet(path, columns=keys)
    # 1 byte per message instead of ~18 (a string each), and the motor in the smallest integer that holds it: the
    # filters, the fit and the cross-checks only group by them (the resampler reads the motor from the file)
    df["session"] = df["session"].astype("category")
    if "motor" in df.columns and len(df) and pd.api.types.is_integer_dtype(df["motor"]):
        df["motor"] = df["motor"].astype(np.result_type(np.min_scalar_type(int(df["motor"].min())),
                                                        np.min_scalar_type(int(df["motor"].max()))))
    led = Ledger(campaign, f"prepare:{name}").start(len(df))
    df[_ROW] = np.arange(len(df), dtype=np.int32 if len(df) < 2**31 else np.int64)
    df = timestamp_filter(df, name, led)
    df = df[_value_keep(path, df[_ROW].to_numpy(), name, fp, led)].reset_index(drop=True)
    df, rep = _align_filtered(df, name, ap, led)
    return df, led, rep


def _stream_index(path: Path, aligned: pd.DataFrame) -> _StreamIndex:
    groups = aligned.groupby(_session_strings(aligned["session"]), sort=False).indices if len(aligned) else {}
    sessions = {str(k): (slice(int(ix[0]), int(ix[-1]) + 1) if ix[-1] - ix[0] + 1 == len(ix) else ix)
                for k, ix in groups.items()}
    # copies: a column's array is a view of the frame's block of all its int64 columns, which it would keep alive
    return _StreamIndex(path, aligned[_ROW].to_numpy(np.int64, copy=True) if len(aligned) else np.zeros(0, np.int64),
                        aligned["t_ns"].to_numpy(np.int64, copy=True) if len(aligned) else np.zeros(0, np.int64),
                        sessions, pq.ParquetFile(path).schema_arrow.names)


def _cross_frame(name: str, aligned: pd.DataFrame, path: Path) -> pd.DataFrame:
    """The columns of an aligned stream that ``cross_check`` reads (:data:`CROSS_CHECK_COLUMNS`)."""
    if not len(aligned):
        return aligned
    keep = [c for c in ("session", "motor", "t_ns", "clock_outlier") if c in aligned.columns]
    out = aligned[keep].copy()
    names = pq.ParquetFile(path).schema_arrow.names
    cols = [c for c in CROSS_CHECK_COLUMNS[name] if c in names]
    if cols:
        vals = _RowReader(path, cols).take(aligned[_ROW].to_numpy(np.int64))
        for c in cols:
            out[c] = vals[c]
    return out


def _align_files(paths: dict[str, Path], campaign: str, ap: AlignParams, fp: FilterParams, stamps: _RowGroupWriter,
                 ) -> tuple[dict[str, _StreamIndex], dict[str, Ledger], dict[str, Any]]:
    """Every stream filtered and aligned one at a time (:func:`_align_file`), its stamps appended to
    ``aligned_stamps.parquet``; then the cross-checks on the columns they read. Returns the streams' indexes,
    ledgers and the alignment report (:func:`clean_and_align`'s ledgers and report)."""
    index, ledgers, report, cross = {}, {}, {}, {}
    for name in sorted(paths):
        df, ledgers[name], report[name] = _align_file(paths[name], name, campaign, ap, fp)
        for a in range(0, len(df), VALUE_BATCH_ROWS):      # row by row: the parts concatenate to the whole's
            stamps.append(aligned_stamps({name: df.iloc[a:a + VALUE_BATCH_ROWS]}))
        index[name] = _stream_index(paths[name], df)
        if name in CROSS_CHECK_COLUMNS:
            cross[name] = _cross_frame(name, df, paths[name])
        del df
    _finish_reports(cross, report, ap, campaign)
    return index, ledgers, report


def _session_rows(ix: _StreamIndex, reader: _RowReader, sess: str) -> pd.DataFrame:
    """A stream's rows of one session in aligned order: the columns the resampler reads (session, motor,
    aligned t_ns, the stream's value columns), no row if the stream has none in that session."""
    pos = ix.sessions.get(sess)
    rows = ix.rows[pos] if pos is not None else np.zeros(0, np.int64)
    vals = reader.take(rows)
    return pd.DataFrame({"session": sess, **({"motor": vals.pop("motor")} if "motor" in vals else {}),
                         "t_ns": ix.t_ns[pos] if pos is not None else np.zeros(0, np.int64), **vals})


def _resample_files(index: dict[str, _StreamIndex], rp: ResampleParams, fp: FilterParams, kind: str,
                    out: _RowGroupWriter, check) -> tuple[dict[str, int], dict[str, Any], list[str]]:
    """:func:`build_aligned_frame` one session at a time, the sessions' rows read from the stream files, the
    finished ticks checked (``check(frame)``, the frame indexed by its rows in the whole frame) and appended to
    ``out`` in batches of whole sessions. Returns the ticks per session, the tick counts and the usable streams."""
    usable = [n for n in sorted(index) if n in STREAM_COLUMNS and len(index[n])]
    use = grid_streams({n: index[n] for n in usable}, rp)
    sessions = sorted(set().union(*(set(index[s].sessions) for s in use))) if use else []
    readers = {n: _RowReader(index[n].path, [c for c in ["motor", *STREAM_COLUMNS[n]] if c in index[n].columns])
               for n in usable}
    grids, stats, buf, n_buf, offset = {}, None, [], 0, 0

    def flush(frames: list[pd.DataFrame]) -> None:
        nonlocal stats, offset
        frame, part = finish_ticks(pd.concat(frames, ignore_index=True) if len(frames) > 1 else frames[0],
                                   usable, fp, kind)
        stats = add_tick_stats(stats, part)
        if check is not None and len(frame):
            check(frame.set_axis(pd.RangeIndex(offset, offset + len(frame))))
        offset += len(frame)
        out.append(frame)

    for sess in sessions:
        frame = resample_session(sess, {n: _session_rows(index[n], readers[n], sess) for n in usable}, use, rp, grids)
        buf.append(frame)
        n_buf += len(frame)
        if n_buf >= TICK_BATCH_ROWS:
            flush(buf)
            buf, n_buf = [], 0
    if buf or not sessions:
        flush(buf or [empty_ticks()])
    return {s: len(t) for s, t in grids.items()}, stats, usable


def prepare_files(folder: Path, params: dict[str, Any], campaign: str, interim: Path, check=None,
                  row_group_rows: int = ROW_GROUP_ROWS) -> dict[str, Any]:
    """The stage without holding the campaign: :func:`prepare_campaign` and :func:`write_outputs` of the stream
    files in ``folder`` (the same files: tested), with the values read one batch or one session at a time.

    What it holds: per stream in turn, the stamp columns of that stream (the timestamp filter and the clock
    fit need the whole stream: the alignment report's percentiles are over all its messages); after it, per
    message its file row and aligned time (16 bytes), and the five streams the cross-checks compare, reduced to
    their stamps and one value; per session, the rows of that session and the row groups they fall in. Nothing
    of the resampling, the GPS gate or the SOC window spans two sessions, so a session is never cut: row-group
    boundaries inside a filter window or an interpolation interval change nothing. ``check(frame)``: called on
    each batch of the aligned frame before it is written (the stage's schema check; it raises to abort, nothing
    is written)."""
    ap, rp, fp = merged_params(params, campaign)
    kind = ((params.get("campaigns") or {}).get(campaign) or {}).get("kind", "flight")
    paths = _stream_paths(folder)
    out = Path(interim) / "prepare"
    with atomicio.atomic_path(Path(interim) / "aligned.parquet") as tmp_frame, \
            atomicio.atomic_path(out / "aligned_stamps.parquet") as tmp_stamps:
        stamps = _RowGroupWriter(tmp_stamps, row_group_rows)
        index, stream_ledgers, alignment = _align_files(paths, campaign, ap, fp, stamps)
        stamps.close(empty=aligned_stamps({}))
        frame_out = _RowGroupWriter(tmp_frame, row_group_rows)
        sessions, stats, usable = _resample_files(index, rp, fp, kind, frame_out, check)
        frame_out.close()
    ledger, quality = tick_report(stats, sessions, usable, campaign, rp, fp, kind)
    result = {"ledger": ledger, "stream_ledgers": stream_ledgers, "alignment": alignment, "quality": quality,
              "alignment_verdict": alignment_verdict(alignment, ap, campaign)}
    _write_reports(result, interim)
    return result
