"""Per-campaign fusion quality report: ``reports/quality/<id>.md`` and its PNGs in ``reports/quality/<id>/``.

Contents: the prepare ledgers (ticks and messages: in = out + removed by reason), clock alignment residuals
per stream (estimated latency above the declared floor, p50/p99) and, on simulated campaigns, the alignment
error against the simulator's true clocks; the HDOP histogram and GPS gate counts; the SOC range; raw
barometric, raw GPS, fused and (where known) true altitude; and the RMSE of the fused altitude against GPS
alone and barometer alone (the paper reports -68 % RMSE against GPS alone, §5).

Validation definitions (simulated campaigns only, truth read through ``pipeline.truth``):

* alignment error of a message = aligned time t̂ (``prepare/aligned_stamps.parquet``, written by the prepare
  stage, never recomputed here) - true sample instant, with the true instant looked up in
  ``stamps.parquet`` for messages whose clock the simulator faulted, else recovered
  exactly from its ``publish_time`` by inverting the simulator's clock ``c(t) = t + offset + drift·1e-6·(t -
  t_ref)``; ``alignment_p99_ms`` = p99 of |error| per stream.
* RMSE against the true altitude interpolated at each tick, over the ticks where fused, GPS, barometer and
  truth all have a value (the same ticks for all three). "Barometer alone" = ISA pressure altitude minus the
  session's initial bias calibration against GPS (``pipeline.prep.fusion.initial_bias_m``); "GPS alone" = the GPS
  altitude at the tick, whatever its HDOP.
"""
from __future__ import annotations

import json
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .. import atomicio, paper
from ..config import Paths
from ..prep.fusion import FusionParams, initial_bias_m
from ..prep.timebase import NS_PER_S


def _rms(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x * x))) if len(x) else None


def baro_alone_m(fused: pd.DataFrame, bias_init_s: float) -> np.ndarray:
    """Barometric altitude with the session's initial GPS calibration of its bias (the 'baro alone' case)."""
    out = np.full(len(fused), np.nan)
    # the columns as arrays once, then each session's positions: ``fused.iloc[ix]`` per session took from the whole
    # frame's arrow-backed columns each time (O(sessions x rows); docs/scaling.md, "Fuse: ..." of issue 15)
    t_ns = fused["t_ns"].to_numpy(np.int64)
    baro = fused["alt_baro_m"].to_numpy(float)
    gps = fused["gps_alt_m"].to_numpy(float)
    gps_ok = fused["gps_ok"].to_numpy(bool)
    for _, ix in fused.groupby("session", sort=True).indices.items():
        t = t_ns[ix]
        b, _ = initial_bias_m((t - int(t[0])) / NS_PER_S, baro[ix], gps[ix], gps_ok[ix], bias_init_s)
        out[ix] = baro[ix] - b
    return out


def truth_altitude_at_ticks(fused: pd.DataFrame, truth: pd.DataFrame) -> np.ndarray:
    """True altitude interpolated at the ticks, per session (NaN outside the truth's span)."""
    out = np.full(len(fused), np.nan)
    if "alt_m" not in truth.columns:
        return out
    truth_sessions = truth["session"].astype(str).to_numpy()
    # each session's truth rows (positions in file order, as a boolean mask would select them), found once: a
    # mask per session was O(sessions x rows), ~0.5 CPU s for a 90-session chamber campaign
    rows_of = pd.Series(truth_sessions).groupby(truth_sessions, sort=False).indices
    # columns as arrays once (not ``truth.iloc[pos]`` per session: O(sessions x rows) through the arrow columns)
    t_fused = fused["t_ns"].to_numpy(np.int64)
    t_truth = truth["t_ns"].to_numpy(np.int64)
    alt_truth = truth["alt_m"].to_numpy(float)
    for sess, ix in fused.groupby("session", sort=True).indices.items():
        pos = rows_of.get(str(sess))
        if pos is None or len(pos) < 2:
            continue
        pos = pos[np.argsort(t_truth[pos], kind="stable")]     # the session's truth rows in time order
        t = t_fused[ix]
        tt = t_truth[pos]
        v = np.interp((t - tt[0]).astype(float), (tt - tt[0]).astype(float), alt_truth[pos])
        v[(t < tt[0]) | (t > tt[-1])] = np.nan
        out[ix] = v
    return out


def altitude_errors(fused: pd.DataFrame, truth_alt: np.ndarray, bias_init_s: float) -> dict[str, Any]:
    baro = baro_alone_m(fused, bias_init_s)
    fz = fused["alt_fused_m"].to_numpy(float)
    gps = fused["gps_alt_m"].to_numpy(float)
    common = np.isfinite(fz) & np.isfinite(truth_alt) & np.isfinite(baro)
    has_gps = np.isfinite(gps).any()
    if has_gps:
        common &= np.isfinite(gps)
    out = {"rmse_ticks": int(common.sum()),
           "rmse_fused_m": _rms((fz - truth_alt)[common]),
           "rmse_gps_m": _rms((gps - truth_alt)[common]) if has_gps else None,
           "rmse_baro_m": _rms((baro - truth_alt)[common]),
           "rmse_fused_all_ticks_m": _rms(fz - truth_alt)}
    if out["rmse_fused_m"] is not None and out["rmse_gps_m"]:
        out["rmse_reduction_vs_gps_pct"] = 100.0 * (out["rmse_fused_m"] / out["rmse_gps_m"] - 1.0)
    if None not in (out["rmse_fused_m"], out["rmse_gps_m"], out["rmse_baro_m"]):
        out["fused_beats_both"] = bool(out["rmse_fused_m"] < min(out["rmse_gps_m"], out["rmse_baro_m"]))
    return out


def true_sample_time_ns(publish_ns: np.ndarray, clock: dict[str, Any]) -> np.ndarray:
    """Invert ``publish = t + offset + drift·1e-6·(t - t_ref)`` for the true instant t (int64 ns)."""
    d = float(clock.get("drift_ppm", 0.0)) * 1e-6
    t_ref = int(clock.get("t_ref_ns", 0))
    u = (np.asarray(publish_ns, np.int64) - t_ref - int(clock.get("offset_ns", 0))).astype(np.float64)
    return t_ref + np.rint(u / (1.0 + d)).astype(np.int64)


#: Rows per batch when ``aligned_stamps.parquet`` is streamed (for the error computation at 16× the default
#: flight hours: a 1,048,576-row batch held +380 MB, 65,536 rows ~+110 MB: arrow's buffers scale with the batch).
STAMP_BATCH_ROWS = 1 << 16


def _faulted_tables(stamps: pd.DataFrame | None) -> dict[tuple[str, str], pd.Series]:
    """Per (session, stream) of ``stamps.parquet``: t_true_ns indexed by publish_ns (first of duplicates)."""
    faulted = {}
    if stamps is not None and len(stamps):
        for (sess, stream), g in stamps.groupby(["session", "stream"], sort=True):
            g = g.drop_duplicates("publish_ns")
            faulted[(str(sess), str(stream))] = pd.Series(g["t_true_ns"].to_numpy(np.int64),
                                                          index=g["publish_ns"].to_numpy(np.int64))
    return faulted


def _chunk_errors_ms(part: pd.DataFrame, clock: dict, table: pd.Series | None) -> np.ndarray:
    """|t̂ - t_true| in ms of one session's messages (any slice of them: the error is per message)."""
    pub = part["t_sensor_ns"].to_numpy(np.int64)
    t_ns = part["t_ns"].to_numpy(np.int64)
    if table is not None:
        pos = table.index.get_indexer(pub)        # exact int64 lookup; -1 = not a faulted message's stamp
        ok = pos >= 0
        return np.abs((t_ns[ok] - table.to_numpy(np.int64)[pos[ok]]) / 1e6)
    return np.abs((t_ns - true_sample_time_ns(pub, clock)) / 1e6)


def _stream_errors(name: str, rows: int, chunks: Iterable[pd.DataFrame], sessions: dict, faulted: dict,
                   ) -> dict | None:
    """p50/p99/max/n of one stream's |error| over its chunks (each: session, t_sensor_ns, t_ns rows; ``rows``
    in all). The errors fill one preallocated float64 array (8 bytes per message of this stream: the exact
    percentiles need them all) and the percentiles partition it in place: no second copy."""
    e = np.empty(rows, np.float64)
    n = 0
    for chunk in chunks:
        for sess, part in chunk.groupby("session", sort=True):
            clock = (sessions.get(str(sess), {}).get("clocks", {}) or {}).get(name)
            if clock is not None:
                err = _chunk_errors_ms(part, clock, faulted.get((str(sess), name)))
                e[n:n + len(err)] = err
                n += len(err)
    if n == 0:
        return None
    e = e[:n]
    return {"p50_ms": float(np.percentile(e, 50, overwrite_input=True)),
            "p99_ms": float(np.percentile(e, 99, overwrite_input=True)), "max_ms": float(e.max()), "n": n}


def alignment_errors_ms(aligned_streams: Mapping[str, pd.DataFrame] | Iterable[tuple[str, int, Iterable[pd.DataFrame]]],
                        meta: dict[str, Any], stamps: pd.DataFrame | None = None) -> dict[str, dict]:
    """Per stream: p50/p99/max of |t̂ - t_true| in ms over all messages of all sessions.

    ``aligned_streams``: {stream: frame} (whole streams), or triples (stream, its row count, its chunks) in
    stream order, as ``iter_stamp_streams`` yields them (one stream's chunks at a time; a stream's result only
    depends on its messages, not on how they are chunked). ``stamps`` (``data/truth/<id>/stamps.parquet``:
    session, stream, publish_ns, t_true_ns) gives the true instant of messages whose clock the simulator faulted
    (their stamps no longer follow the clock formula); a message of such a session absent from it is left out."""
    sessions = meta.get("sessions", {})
    faulted = _faulted_tables(stamps)
    parts = ((n, len(df), [df]) for n, df in sorted(aligned_streams.items())) \
        if isinstance(aligned_streams, Mapping) else aligned_streams
    out = {}
    for name, rows, chunks in parts:
        r = _stream_errors(name, rows, chunks, sessions, faulted)
        if r is not None:
            out[name] = r
    return out


def _figures(cid: str, fused: pd.DataFrame, truth_alt: np.ndarray | None, baro: np.ndarray, folder: Path,
             ) -> list[str]:
    # matplotlib here, not at module top: the Agg backend is chosen before pyplot loads, and only the stage draws
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: matplotlib costs ~0.7 s to import; only drawing a figure needs it

    names = []
    sessions = list(fused["session"].astype(str).unique())
    if sessions:
        sess = sessions[0]
        m = (fused["session"].astype(str) == sess).to_numpy()
        t = (fused["t_ns"].to_numpy(np.int64)[m] - int(fused["t_ns"].to_numpy(np.int64)[m][0])) / NS_PER_S
        fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
        ax = axes[0]
        ax.plot(t, fused["alt_baro_m"].to_numpy(float)[m], lw=0.6, color="tab:orange", label="raw baro (ISA)")
        ax.plot(t, baro[m], lw=0.6, color="tab:brown", label="baro, GPS-calibrated")
        ax.plot(t, fused["gps_alt_m"].to_numpy(float)[m], ".", ms=1.2, color="tab:green", label="raw GPS")
        ax.plot(t, fused["alt_fused_m"].to_numpy(float)[m], lw=1.0, color="tab:blue", label="fused H_fusion")
        if truth_alt is not None and np.isfinite(truth_alt[m]).any():
            ax.plot(t, truth_alt[m], lw=0.8, color="k", ls="--", label="truth")
        ax.set_ylabel("altitude [m]")
        ax.set_title(f"{cid} / {sess}: altitude")
        ax.legend(fontsize=7, ncol=3)
        ax = axes[1]
        if truth_alt is not None and np.isfinite(truth_alt[m]).any():
            ax.plot(t, fused["gps_alt_m"].to_numpy(float)[m] - truth_alt[m], lw=0.5, color="tab:green", label="GPS - truth")
            ax.plot(t, baro[m] - truth_alt[m], lw=0.5, color="tab:brown", label="baro - truth")
            ax.plot(t, fused["alt_fused_m"].to_numpy(float)[m] - truth_alt[m], lw=0.8, color="tab:blue", label="fused - truth")
            ax.set_ylabel("error [m]")
        else:
            ax.plot(t, fused["gps_alt_m"].to_numpy(float)[m] - fused["alt_fused_m"].to_numpy(float)[m], lw=0.5,
                    color="tab:green", label="GPS - fused")
            ax.set_ylabel("difference [m]")
        ax.set_xlabel("time in session [s]")
        ax.legend(fontsize=7, ncol=3)
        atomicio.save_figure(folder / "altitude.png", fig)
        names.append("altitude.png")
    hd = fused["hdop"].to_numpy(float)
    fig, ax = plt.subplots(figsize=(5, 3))
    if np.isfinite(hd).any():
        ax.hist(hd[np.isfinite(hd)], bins=40, color="tab:green")
        ax.axvline(2.0, color="r", ls="--", lw=1, label="HDOP gate 2.0")
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "no GPS", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("HDOP")
    ax.set_ylabel("ticks")
    ax.set_title(f"{cid}: HDOP")
    atomicio.save_figure(folder / "hdop.png", fig)
    names.append("hdop.png")
    return names


def _fmt(v: Any, nd: int = 3) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def _md_inputs_and_ledgers(prepare: dict) -> list[str]:
    """Input files (ingest), the 20 Hz ledger, the SOC window's ledger."""
    L: list[str] = []
    ing = prepare.get("ingest") or {}
    inputs = [f"- skipped: {ing['skipped']}"] if ing.get("skipped") else []
    inputs += [f"- salvaged {f['file']}: {f['salvaged'].get('reason')}; "
               f"{f['salvaged'].get('messages_recovered', '?')} messages recovered"
               for f in ing.get("files", []) if f.get("salvaged")]
    inputs += [f"- quarantined {q['file']}: {q['reason']}" for q in ing.get("quarantined", [])]
    inputs += [f"- absent (all zero): {k}: {v}" for f in ing.get("files", [])
               for k, v in sorted(((f.get("info") or {}).get("all_zero") or {}).items())]
    if inputs:
        L += ["## Input files (ingest)", "", *inputs, ""]
    led = prepare.get("ledger")
    if led:
        L += ["## Ledger (20 Hz ticks)", "", f"rows in {led['rows_in']} = rows out {led['rows_out']} + removed "
              f"{led['removed_total']}", ""]
        if led["removed"]:
            L += ["| reason | rows |", "|---|---|", *[f"| {k} | {v} |" for k, v in led["removed"].items()], ""]
        L += [f"- {n}" for n in led.get("notes", [])]
        L.append("")
    fl = prepare.get("fuse_ledger")
    if fl:
        L += ["## SOC window (after fusion)", "", f"rows in {fl['rows_in']} = rows out {fl['rows_out']} + removed "
              f"{fl['removed_total']} ({', '.join(f'{k} {v}' for k, v in fl['removed'].items())}). The altitude "
              "errors below are over whole flights; fused.parquet keeps the window only.", ""]
        L += [f"- {n}" for n in fl.get("notes", [])]
        L.append("")
    return L


def _md_stream_ledger(prepare: dict) -> list[str]:
    """Messages per stream before resampling, one column per check that removed any."""
    L: list[str] = []
    sl = prepare.get("ledger_streams") or {}
    if sl:
        checks = sorted({r for d in sl.values() for r in d["removed"]})
        reasons = [r for r in checks if any(d["removed"].get(r, 0) for d in sl.values())]
        L += ["## Ledger (messages per stream, before resampling)", "",
              f"Checks run (zero where not shown): {', '.join(checks)}.", "",
              "| " + " | ".join(["stream", "in", "out", *reasons]) + " |", "|---" * (3 + len(reasons)) + "|"]
        for s, d in sorted(sl.items()):
            L.append("| " + " | ".join([s, str(d["rows_in"]), str(d["rows_out"]),
                                        *(str(d["removed"].get(r, 0)) for r in reasons)]) + " |")
        L.append("")
    return L


def _md_alignment(metrics: dict, prepare: dict) -> list[str]:
    """Clock alignment per stream: verdict, bound, error against truth, reasons, cross-checks."""
    L: list[str] = []
    al = prepare.get("alignment") or {}
    if al:
        err = metrics.get("alignment_error") or {}
        verdict = prepare.get("alignment_verdict") or {}
        L += ["## Clock alignment", "",
              f"Campaign verdict: **{verdict.get('verdict', '—')}** (goal ±{_fmt(verdict.get('goal_ms'), 1)} ms). "
              "Bound = truth-free p99 error bound from the residuals (pipeline/prep/align.py). Residual = estimated "
              "latency above the declared floor (ms). Error = aligned time − true sample time (simulated "
              "campaigns only; it must stay below the bound). n/a = not fitted (no sender clock: the logger's "
              "time is taken as it is; no bound). Steps, outliers and congestion are counted per stream (each "
              "distinct clock fit once: six motors on one bus share one); re-stamped = corrupt stamps given their "
              "grid slot.", "",
              "| stream | verdict | bound p99 ms | error p99 ms | floor ms | steps | outliers early/late "
              "(re-stamped) | congestion | stamp noise ms | pieces | residual p99 |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
        for s, r in sorted(al.items()):
            fitted = r.get("method") != ["none"]
            bound = _fmt(r.get("alignment_bound_p99_ms")) if fitted else "n/a (not fitted)"
            L.append(f"| {s} | {r.get('verdict', '—')} | {bound} | "
                     f"{_fmt((err.get(s) or {}).get('p99_ms'), 4)} | {_fmt(r.get('latency_floor_ms'), 2)} | "
                     f"{r.get('jumps', 0)} | {r.get('outliers_early', 0)}/{r.get('outliers_late', 0)} "
                     f"({r.get('outliers_restamped', 0)}) | "
                     f"{r.get('congestion_bursts', 0)} | {_fmt(r.get('stamp_noise_ms'))} | {r.get('pieces_max', '—')} | "
                     f"{_fmt(r.get('residual_p99_ms'))} |")
        L.append("")
        for s, why in (verdict.get("reasons") or {}).items():
            L.append(f"- {s}: {'; '.join(why)}")
        for pair, c in (verdict.get("cross_checks") or {}).items():
            L.append(_md_cross_check(pair, c))
        L.append("")
    return L


def alignment_bound_metrics(alignment: dict[str, Any]) -> dict[str, float | None]:
    """Per stream the truth-free bound for ``fusion.json``; null for a stream with nothing fitted (no sender
    clock, ``method: none``): it has no bound, which is not a verified 0 ms."""
    return {s: (None if r.get("method") == ["none"] else r.get("alignment_bound_p99_ms"))
            for s, r in alignment.items()}


def _md_cross_check(pair: str, c: dict) -> str:
    """One cross-check's line: its lag, or "no peak" where the best lag lies at the search edge (the data
    have no maximum inside the search: nothing is measured, and nothing was checked)."""
    if c.get("peak_at_search_edge"):
        return (f"- cross-check {pair}: no peak (the best lag, {_fmt(c.get('relative_latency_ms'), 2)} ms, lies at "
                f"the search edge: no relative latency measured, the declared floors not checked)")
    what = f"correlation {_fmt(c.get('correlation'), 2)}" if c.get("correlation") is not None \
        else f"{c.get('method', 'tick check')}"
    return (f"- cross-check {pair}: relative latency {_fmt(c.get('relative_latency_ms'), 2)} ms "
            f"(resolution ±{_fmt(c.get('resolution_ms'), 1)} ms, {what})"
            f"{' — disagrees with the declared floors' if c.get('disagreement') else ''}")


def _md_gps_and_altitude(metrics: dict, prepare: dict) -> list[str]:
    """GPS gate and SOC; the altitude error against truth (simulated campaigns)."""
    L: list[str] = []
    q = prepare.get("quality") or {}
    if q:
        g = q.get("gps_gate", {})
        L += ["## GPS gate and SOC", "",
              f"- GPS ticks ok {g.get('gps_ok')}, no value {g.get('no_gps_value')}, fix rejected "
              f"{g.get('fix_rejected')}, HDOP rejected {g.get('hdop_rejected')} (rows kept, GPS update skipped)",
              f"- EKF: GPS used {metrics.get('gps_used_ticks')}, gated (innovation) {metrics.get('gps_gated_ticks')}, "
              f"filter restarts {metrics.get('filter_restarts')}",
              f"- SOC range before filtering {q.get('soc_range_pct')} %, window {q.get('soc_window_pct')} %",
              f"- gap ticks per stream: {q.get('gap_ticks')}", ""]
    L += ["## Altitude error", ""]
    if metrics.get("truth_available"):
        L += ["| | RMSE vs truth [m] |", "|---|---|",
              f"| fused (H_fusion) | {_fmt(metrics.get('rmse_fused_m'))} |",
              f"| GPS alone | {_fmt(metrics.get('rmse_gps_m'))} |",
              f"| barometer alone (calibrated once) | {_fmt(metrics.get('rmse_baro_m'))} |", "",
              f"Fused vs GPS alone: {_fmt(metrics.get('rmse_reduction_vs_gps_pct'), 1)} % RMSE "
              f"(paper: {paper.FIGURES['fusion_rmse_vs_gps_pct']} % at {paper.FIGURES['fusion_rmse_alt_m']} m), over {metrics.get('rmse_ticks')} ticks.", ""]
    else:
        L += ["No truth for this campaign (a real one): RMSE against truth is not available.", ""]
    return L


def build_markdown(cid: str, metrics: dict, prepare: dict, figures: list[str]) -> str:
    """reports/quality/<id>.md from the fuse metrics, the prepare stage's outputs and the figure names."""
    L = [f"# Fusion quality: {cid}", "", *_md_inputs_and_ledgers(prepare), *_md_stream_ledger(prepare),
         *_md_alignment(metrics, prepare), *_md_gps_and_altitude(metrics, prepare)]
    L += [f"![{f}]({cid}/{f})" for f in figures]
    return "\n".join(L) + "\n"

def load_aligned_stamps(path: Path) -> dict[str, pd.DataFrame]:
    """``prepare/aligned_stamps.parquet`` (written by the prepare stage) as {stream: session, t_sensor_ns, t_ns}."""
    df = pd.read_parquet(path)
    missing = sorted({"stream", "session", "t_sensor_ns", "t_ns"} - set(df.columns))
    if missing:
        raise ValueError(f"{path}: column(s) {missing} missing (rerun the prepare stage)")
    return {str(name): g[["session", "t_sensor_ns", "t_ns"]].reset_index(drop=True)
            for name, g in df.groupby("stream", sort=True)}


def iter_stamp_streams(path: Path, batch_rows: int = STAMP_BATCH_ROWS,
                       ) -> Iterator[tuple[str, int, Iterator[pd.DataFrame]]]:
    """``aligned_stamps.parquet`` streamed: (stream, its row count, its chunks of session, t_sensor_ns, t_ns)
    in stream order.

    Each stream's chunks are read from the row groups that hold it (the ``stream`` column of one row group
    at a time tells which, and how many rows), ``batch_rows`` rows at a time: memory holds one batch, never the
    file. Consume a stream's chunks before asking for the next stream."""
    import pyarrow.parquet as pq  # lazy: only the streamed read needs pyarrow's file API
    import pyarrow.compute as pc  # lazy: as above

    pf = pq.ParquetFile(path)
    missing = sorted({"stream", "session", "t_sensor_ns", "t_ns"} - set(pf.schema_arrow.names))
    if missing:
        raise ValueError(f"{path}: column(s) {missing} missing (rerun the prepare stage)")
    groups: dict[str, list[int]] = {}
    rows: dict[str, int] = {}
    for i in range(pf.num_row_groups):
        counts = pc.value_counts(pf.read_row_group(i, columns=["stream"]).column("stream"))
        for s, k in zip(counts.field("values").to_pylist(), counts.field("counts").to_pylist()):
            groups.setdefault(str(s), []).append(i)
            rows[str(s)] = rows.get(str(s), 0) + int(k)

    def chunks(name: str, row_groups: list[int]) -> Iterator[pd.DataFrame]:
        for batch in pf.iter_batches(batch_size=batch_rows, row_groups=row_groups,
                                     columns=["stream", "session", "t_sensor_ns", "t_ns"]):
            sel = batch.filter(pc.equal(batch.column("stream"), name))
            if sel.num_rows:
                yield sel.select(["session", "t_sensor_ns", "t_ns"]).to_pandas()

    for name in sorted(groups):
        yield name, rows[name], chunks(name, groups[name])


def write_report(cid: str, fused: pd.DataFrame, counts: dict, fusion: FusionParams, paths: Paths | None = None,
                 fuse_ledger: dict | None = None) -> dict[str, Any]:
    """Compute the campaign's metrics, write the markdown and figures; return the metrics dict.

    ``fused`` is the whole fused frame (before the SOC window); ``fusion`` the campaign's EKF params (its
    ``bias_init_s`` calibrates 'baro alone'); ``fuse_ledger`` the SOC filter's ledger. Everything of the prepare
    stage is read from its outputs in ``data/interim/<id>/prepare/``, never recomputed.

    Memory (issue 15 item 6): ``aligned_stamps.parquet`` is streamed one stream and ``STAMP_BATCH_ROWS`` rows at
    a time (``iter_stamp_streams``) and the truth is read as ``t_ns, session, alt_m`` only, so the peak above
    the ``fused`` frame it is given is ~0.1 GB (parquet/arrow machinery, the figures) + 8 bytes per message of
    the largest stream (the exact percentiles keep its errors: ``esc``, ~9 MB per flight hour) + the three truth
    columns (~10 MB per flight hour) + a few float arrays of ``fused``'s length; never the whole stamps file nor
    the truth's 24 columns. Measured (``/proc/self/status`` VmHWM, in-process, before/after): at the default
    ``flight_4000m`` +100-107 MB whole-frame, +109-127 MB streamed (arrow's reader costs a fixed ~10-20 MB);
    at 16× (its stamps and truth replicated: 5.2 M stamps, 388 k truth rows) +704-733 MB whole-frame,
    +169-206 MB streamed. Faulted stamps are looked up in int64 (the whole-frame ``reindex`` went through
    float64 where a message was missing: ≤ 128 ns off; identical on ``flight_clockfault``).
    """
    paths = paths or Paths()
    interim = paths.interim(cid)
    prepare = {}
    for key, fname in (("ledger", "ledger.json"), ("ledger_streams", "ledger_streams.json"),
                       ("alignment", "alignment.json"), ("quality", "quality.json"),
                       ("alignment_verdict", "alignment_verdict.json")):
        f = interim / "prepare" / fname
        if f.is_file():
            prepare[key] = json.loads(f.read_text(encoding="utf-8"))
    if fuse_ledger is not None:
        prepare["fuse_ledger"] = fuse_ledger
    ingest_report = interim / "ingest" / "report.json"
    if ingest_report.is_file():
        prepare["ingest"] = json.loads(ingest_report.read_text(encoding="utf-8"))
    fp = fusion
    metrics: dict[str, Any] = {k: v for k, v in counts.items() if k != "sessions"}
    metrics["alignment_residual_p99_ms"] = {s: r.get("residual_p99_ms") for s, r in
                                            (prepare.get("alignment") or {}).items()}
    metrics["alignment_p99_ms"] = {s: None for s in metrics["alignment_residual_p99_ms"]}
    metrics["alignment_bound_p99_ms"] = alignment_bound_metrics(prepare.get("alignment") or {})
    metrics["alignment_verdict"] = (prepare.get("alignment_verdict") or {}).get("verdict")
    truth_alt = None
    try:
        from .. import truth as truth_mod  # validation path only
        meta, truth_frame = truth_mod.load_truth(cid, paths.root, columns=["alt_m"])
    except Exception as exc:  # noqa: BLE001 - a real campaign has no truth: say so, carry on
        meta, truth_frame = None, None
        metrics["truth_note"] = str(exc)
    metrics["truth_available"] = meta is not None
    if meta is not None:
        stamps_file = interim / "prepare" / "aligned_stamps.parquet"
        if stamps_file.is_file():
            err = alignment_errors_ms(iter_stamp_streams(stamps_file), meta, truth_mod.load_stamps(cid, paths.root))
            metrics["alignment_error"] = err
            metrics["alignment_p99_ms"] = {s: err[s]["p99_ms"] for s in err}
        truth_alt = truth_altitude_at_ticks(fused, truth_frame)
        metrics.update(altitude_errors(fused, truth_alt, fp.bias_init_s))
    else:
        metrics.update({"rmse_fused_m": None, "rmse_gps_m": None, "rmse_baro_m": None})
    baro = baro_alone_m(fused, fp.bias_init_s)
    fig_dir = paths.quality_figures(cid)
    figures = _figures(cid, fused, truth_alt, baro, fig_dir)
    atomicio.write_text(paths.quality_report(cid), build_markdown(cid, metrics, prepare, figures))
    return metrics
