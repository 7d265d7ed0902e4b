"""What ``haarn campaign add`` / ``check`` print: the readable summary of a campaign's ingest report
(``pipeline.prep.ingest.ingest_campaign``) for the terminal. A writer of text, no computation of its own; the
registry (``pipeline.campaigns``) knows nothing of it."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from ..config import repo_root


def verdict(usable: dict[str, dict[str, Any]]) -> str:
    """``usable for fusion, not for labels, training`` from the ingest report's ``usable`` section."""
    ready = [use for use, v in usable.items() if v.get("ok")]
    not_ready = [use for use, v in usable.items() if not v.get("ok")]
    if not ready:
        return "usable for nothing downstream yet (see 'Ready for' above)"
    return "usable for " + ", ".join(ready) + (", not for " + ", ".join(not_ready) if not_ready else "")


def _size(n: int) -> str:
    return f"{n / 1e6:.2f} MB" if n >= 1e5 else f"{n / 1e3:.1f} kB"


def format_report(report: dict[str, Any], folder: str, notes: list[str] | None = None) -> str:
    """The readable summary of an ingest report (``pipeline.prep.ingest.ingest_campaign``) for the terminal."""
    from schemas.streams import STREAM_COLUMNS   # lazy: schemas loads pandera (seconds); `haarn --help` must not

    raw = Path(report.get("raw", folder))
    if not raw.is_absolute():
        raw = repo_root() / raw
    lines = [f"Campaign {report['campaign']!r} ({report['kind']}) in {folder}", "", "Files:"]
    for f in report["files"]:
        size = (raw / f["file"]).stat().st_size if (raw / f["file"]).is_file() else 0
        status = "" if f["status"] == "ok" else f", {f['status']}"
        lines.append(f"  {f['file']}  [{f['format']}, {_size(size)}{status}]")
    for q in report.get("quarantined", []):
        lines.append(f"  {q['file']}  [{q['format']}, QUARANTINED: {q['reason']}]")
    lines += ["", "Streams found:"]
    streams = report.get("streams", {})
    if streams:
        lines.append(f"  {'stream':<11}{'rows':>8}{'sessions':>10}{'duration':>11}{'rate':>11}   columns with data")
        for name, s in streams.items():
            rows = s["rows"]
            unmapped = set(s.get("unmapped_columns", []))
            nulls = s.get("nan_counts", {})
            cols = [c for c in STREAM_COLUMNS[name] if c != "motor"]
            have = [c for c in cols if c not in unmapped and nulls.get(c, 0) < rows]
            empty = [c for c in cols if c not in have]
            if s.get("motors"):
                have.insert(0, f"motors {','.join(str(m) for m in s['motors'])}")
            rate = f"{s.get('rate_hz', 0.0):.1f} Hz" if s.get("rate_hz") else "-"
            lines.append(f"  {name:<11}{rows:>8}{len(s.get('sessions', [])):>10}{s.get('duration_s', 0.0):>9.1f} s"
                         f"{rate:>11}   {', '.join(have) or '(none)'}")
            if empty:
                lines.append(f"  {'':<51}no data: {', '.join(empty)}")
    else:
        lines.append("  (none)")
    lines += ["", "Ready for:"]
    for use, v in report.get("usable", {}).items():
        lines.append(f"  {use:<13}" + ("yes" if v.get("ok") else "no - missing " + ", ".join(v.get("lacks", []))))
    messages = list(notes or []) + list(report.get("warnings", []))
    if messages:
        lines += ["", "Notes:"] + [f"  {m}" for m in dict.fromkeys(messages)]
    lines += ["", f"=> {verdict(report.get('usable', {}))}."]
    return "\n".join(lines)
