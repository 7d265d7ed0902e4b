"""Row accounting for every filter: rows in = rows out + rows removed, by reason, always.

A ``Ledger`` is opened per campaign and stage. Each filter that drops rows calls :meth:`Ledger.remove`
with a reason and a count; :meth:`Ledger.finish` refuses to close a ledger whose counts do not add up,
so a row can never disappear uncounted.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from . import atomicio


class LedgerError(RuntimeError):
    """Raised when a ledger's counts do not balance."""


@dataclass
class Ledger:
    campaign: str
    stage: str
    rows_in: int = 0
    rows_out: int | None = None
    removed: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    skipped: str | None = None

    def start(self, n_in: int) -> "Ledger":
        self.rows_in += int(n_in)
        return self

    def remove(self, reason: str, n: int) -> None:
        """Count ``n`` rows removed for ``reason`` (zero counts are kept: they show the check ran)."""
        if n < 0:
            raise LedgerError(f"{self.campaign}/{self.stage}: negative count {n} for {reason!r}")
        self.removed[reason] = self.removed.get(reason, 0) + int(n)

    def note(self, text: str) -> None:
        self.notes.append(text)

    def skip(self, reason: str) -> None:
        """Record that the stage skipped this campaign entirely (e.g. no ESC stream for labels)."""
        self.skipped = reason

    @property
    def removed_total(self) -> int:
        return sum(self.removed.values())

    def finish(self, n_out: int) -> "Ledger":
        self.rows_out = int(n_out)
        if self.rows_in != self.rows_out + self.removed_total:
            raise LedgerError(
                f"{self.campaign}/{self.stage}: rows in {self.rows_in} != rows out {self.rows_out} "
                f"+ removed {self.removed_total} {self.removed}")
        return self

    def to_dict(self) -> dict[str, Any]:
        if self.rows_out is None:
            raise LedgerError(f"{self.campaign}/{self.stage}: ledger not finished")
        return {"campaign": self.campaign, "stage": self.stage, "rows_in": self.rows_in,
                "rows_out": self.rows_out, "removed": dict(sorted(self.removed.items())),
                "removed_total": self.removed_total, "notes": list(self.notes), "skipped": self.skipped}

    def write(self, folder: str | Path) -> Path:
        return atomicio.write_json(Path(folder) / f"{self.stage}.json", self.to_dict())

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Ledger":
        led = cls(d["campaign"], d["stage"], d["rows_in"], d["rows_out"], dict(d["removed"]),
                  list(d.get("notes", [])), d.get("skipped"))
        return led.finish(d["rows_out"])
