"""Stage ``prepare``: canonical streams -> clock alignment -> 20 Hz resampling -> filters -> aligned frame.

``python -m pipeline.stages.prepare --campaign ID`` reads ``data/interim/<id>/streams/*.parquet`` and writes
``data/interim/<id>/aligned.parquet`` (CONTRACTS §6) and ``data/interim/<id>/prepare/``:
``ledger.json`` (ticks: in = out + removed), ``ledger_streams.json`` (messages per stream, same identity),
``alignment.json`` (clock fit per stream and channel: error bound, steps, outliers, congestion, verdict),
``alignment_verdict.json`` (the campaign's verdict ok/degraded/failed, read by the label stage and
``haarn campaign list``), ``quality.json`` (gaps, GPS gate, SOC range) and ``aligned_stamps.parquet`` (every
kept message's sender stamp and aligned time: stream, session, t_sensor_ns, t_ns; the fuse stage's quality
report compares them with the simulator's true instants instead of re-running the alignment).

Order, and why: timestamps are cleaned first (a duplicate or a corrupt stamp would distort the clock fit),
then values (NaN rows, physical ranges), then each stream is put on the FC clock (``pipeline.prep.align``),
resampled onto the session grid (``pipeline.prep.resample``), gated (GPS) and filtered (SOC) per tick
(``pipeline.prep.filters``). Params: ``align`` and ``filters`` sections, overridden per campaign by
``campaigns.<id>.align`` / ``campaigns.<id>.filters``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import atomicio
from .align import TICK_CHECK_SETTING, AlignParams, align_stream, campaign_verdict, cross_check
from ..config import campaign_section
from .filters import FilterParams, gps_gate, mark_soc_window, timestamp_filter, value_filter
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
        if len(df):
            df, rep = align_stream(df, name, ap)
            # Alignment re-stamps; two messages landing on one aligned instant are one sample twice.
            keys = ["session", *(["motor"] if "motor" in df.columns else []), "t_ns"]
            dup = df.duplicated(keys, keep="first").to_numpy()
            led.remove("duplicate_aligned_timestamp", int(dup.sum()))
            df = df[~dup].reset_index(drop=True)
        else:
            rep = {"stream": name, "n": 0, "channels": {}, "jumps": 0, "outliers": 0, "verdict": "ok",
                   "alignment_bound_p99_ms": None, "verdict_reasons": []}
            led.remove("duplicate_aligned_timestamp", 0)
        led.finish(len(df))
        aligned[name], ledgers[name], report[name] = df, led, rep
    cross_check(aligned, report, ap)       # shared physical events: relative latency vs the declared floors
    for rep in report.values():            # a tick-check disagreement names where to turn the check off
        rep["verdict_reasons"] = [why + (f" (params.yaml `campaigns.{campaign}.align`; the command log: "
                                         f"data/interim/{campaign}/streams/command.parquet)"
                                         if TICK_CHECK_SETTING in why else "")
                                  for why in rep.get("verdict_reasons", [])]
    return aligned, ledgers, report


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
                       if r.get("verdict", "ok") != "ok"})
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
    required = [s for s in rp.required_streams if s in usable and len(usable[s])]
    use = required or [s for s in usable if len(usable[s])]
    parts = _split_sessions(usable)
    sessions = sorted(set().union(*(set(parts[s]) for s in use))) if use else []
    empty = {name: df.iloc[:0] for name, df in usable.items()}
    grids: dict[str, np.ndarray] = {}
    frames = []
    for sess in sessions:
        sub = {name: parts[name].get(sess, empty[name]) for name in usable}
        if all(len(sub[s]) for s in use):
            grids.update(session_grids({s: sub[s] for s in use}, rp))
        else:
            grids[sess] = np.zeros(0, dtype=np.int64)
        one = {sess: grids[sess]}
        frame = pd.DataFrame({"session": sess, "t_ns": grids[sess]})
        for name in sorted(usable):
            res = resample_stream(sub[name], name, one, rp)
            for c in res.columns:
                if c not in ("session", "t_ns"):
                    frame[c] = res[c].to_numpy()
        frames.append(frame)
    if not frames:
        return grids, pd.DataFrame({"session": [], "t_ns": np.zeros(0, np.int64)})
    return grids, pd.concat(frames, ignore_index=True)


def build_aligned_frame(streams: dict[str, pd.DataFrame], campaign: str, rp: ResampleParams,
                        fp: FilterParams, kind: str = "flight") -> tuple[pd.DataFrame, Ledger, dict[str, Any]]:
    """Resample aligned streams to the grid, gate GPS, mark the SOC window; returns (frame, tick ledger, quality)."""
    usable = {k: v for k, v in streams.items() if k in STREAM_COLUMNS and len(v)}
    grids, frame = resample_by_session(usable, rp)
    base = frame[["session", "t_ns"]]
    gap_cols = [f"gap_{name}" for name in sorted(usable) if name not in GAP_EXEMPT]
    if "amb_pressure_pa" in frame.columns and "baro" not in usable:
        frame["pressure_pa"] = frame.pop("amb_pressure_pa")     # chamber: its pressure is the ambient one
    columns = ALIGNED_COLUMNS + (CHAMBER_COLUMNS if kind == "chamber" or "stand" in usable else [])
    for c in columns:
        if c not in frame.columns and c != "gps_ok":
            frame[c] = np.nan
    frame["gap"] = frame[gap_cols].any(axis=1) if gap_cols else False
    frame, gps_counts = gps_gate(frame, fp)
    led = Ledger(campaign, "prepare").start(len(frame))
    soc = frame["soc_pct"].to_numpy(dtype=float)
    soc_range = [float(np.nanmin(soc)), float(np.nanmax(soc))] if np.isfinite(soc).any() else None
    frame = mark_soc_window(frame, fp)          # removed after fusion, in the fuse stage (filters docstring)
    if "battery" not in usable:
        led.note("soc window: not applicable (no battery stream)")
    if "gps" not in usable:
        led.note("gps gate: not applicable (no gps stream)")
    quality = {
        "ticks_in": int(len(base)), "ticks_out": int(len(frame)), "rate_hz": rp.rate_hz,
        "sessions": {s: int(len(t)) for s, t in grids.items()},
        "gap_ticks": {c[4:]: int(frame[c].sum()) for c in frame.columns if c.startswith("gap_")},
        "gap_ticks_any": int(frame["gap"].sum()),
        "gps_gate": gps_counts, "soc_range_pct": soc_range,
        "soc_window_pct": [fp.soc_center_pct - fp.soc_halfwidth_pct, fp.soc_center_pct + fp.soc_halfwidth_pct],
        "soc_outside_window_ticks": int((~frame["soc_ok"]).sum()),
        "streams_absent": sorted(set(STREAM_COLUMNS) - set(usable) - {"stand" if kind == "flight" else "baro"}),
    }
    for stream, n in quality["gap_ticks"].items():
        led.note(f"ticks with a {stream} gap (kept, marked): {n}")
    led.finish(len(frame))
    extra = [c for c in frame.columns if c.startswith("gap_")]
    keep = [c for c in columns if c in frame.columns] + ["gap", "soc_ok"] + extra
    frame = frame[keep]
    frame["gps_ok"] = frame["gps_ok"].astype(bool)
    frame["gap"] = frame["gap"].astype(bool)
    return frame.reset_index(drop=True), led, quality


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
    parts = [pd.DataFrame({"stream": name, "session": df["session"].astype(str).to_numpy(),
                           "t_sensor_ns": df["t_sensor_ns"].to_numpy(np.int64), "t_ns": df["t_ns"].to_numpy(np.int64)})
             for name, df in sorted(aligned.items()) if "t_sensor_ns" in df.columns and len(df)]
    if not parts:
        return pd.DataFrame({"stream": pd.Series([], dtype=object), "session": pd.Series([], dtype=object),
                             "t_sensor_ns": np.zeros(0, np.int64), "t_ns": np.zeros(0, np.int64)})
    return pd.concat(parts, ignore_index=True)[STAMP_COLUMNS]


def write_outputs(result: dict[str, Any], interim: Path) -> None:
    out = Path(interim) / "prepare"
    atomicio.write_parquet(Path(interim) / "aligned.parquet", result["frame"])
    atomicio.write_json(out / "ledger.json", result["ledger"].to_dict())
    atomicio.write_json(out / "ledger_streams.json", {k: v.to_dict() for k, v in result["stream_ledgers"].items()})
    atomicio.write_json(out / "alignment.json", result["alignment"])
    atomicio.write_json(out / "quality.json", result["quality"])
    atomicio.write_parquet(out / "aligned_stamps.parquet", aligned_stamps(result["aligned_streams"]))
    if "alignment_verdict" in result:
        atomicio.write_json(out / "alignment_verdict.json", result["alignment_verdict"])
