"""Readable validation reports: pandera's failure cases grouped into sentences a person can act on.

``validate(model, df, source=...)`` runs a pandera model lazily (every check, every column) and turns
``SchemaErrors.failure_cases`` into a :class:`ValidationReport`: one :class:`Failure` per
(column, check) with the number of failing rows, a few example values and the rows/times where they
occur. Failures are *fatal* (wrong dtype, missing column, unsorted time, null time) or *range*
(a physical-range check: ``in_range``, ``ge``, ``le``...). Callers decide what range failures mean: ingest
reports them and keeps the rows (the filter stage removes them, counted by reason); the later frames
treat every failure as fatal (``fatal_ranges=True``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import pandas as pd
import pandera.pandas as pa
from pandera.errors import SchemaError, SchemaErrors

RANGE_CHECKS = ("in_range", "greater_than", "less_than", "greater_than_or_equal_to",
                "less_than_or_equal_to", "ge", "le", "gt", "lt")
N_EXAMPLES = 5


@dataclass
class Failure:
    column: str
    check: str
    count: int
    examples: list[Any]
    rows: list[Any]
    severity: str  # "fatal" | "range"

    def sentence(self, source: str) -> str:
        ex = ", ".join(repr(_plain(v)) for v in self.examples)
        rows = ", ".join(str(_plain(r)) for r in self.rows)
        where = f" at rows {rows}" if rows else ""
        return (f"{source}: column {self.column!r} fails {self.check} in {self.count} row(s){where}; "
                f"examples: {ex}")


@dataclass
class ValidationReport:
    source: str
    schema: str
    n_rows: int
    failures: list[Failure] = field(default_factory=list)

    @property
    def fatal(self) -> list[Failure]:
        return [f for f in self.failures if f.severity == "fatal"]

    @property
    def ranges(self) -> list[Failure]:
        return [f for f in self.failures if f.severity == "range"]

    @property
    def ok(self) -> bool:
        return not self.failures

    def text(self) -> str:
        if not self.failures:
            return f"{self.source}: {self.schema}: {self.n_rows} rows valid"
        head = f"{self.source}: {self.schema}: {len(self.failures)} failing check(s) in {self.n_rows} rows"
        return "\n".join([head] + ["  " + f.sentence(self.source) for f in self.failures])

    def to_dict(self) -> dict[str, Any]:
        return {"source": self.source, "schema": self.schema, "n_rows": self.n_rows,
                "failures": [{"column": f.column, "check": f.check, "count": f.count,
                              "examples": [_plain(v) for v in f.examples],
                              "rows": [_plain(r) for r in f.rows], "severity": f.severity}
                             for f in self.failures]}


class SchemaValidationError(ValueError):
    """A frame failed its schema; ``.report`` holds the :class:`ValidationReport`; str() is readable."""

    def __init__(self, report: ValidationReport):
        self.report = report
        super().__init__(report.text())


def _plain(v: Any) -> Any:
    if hasattr(v, "item"):
        try:
            return v.item()
        except (ValueError, AttributeError):
            pass
    if v is None or (isinstance(v, float) and v != v):
        return None if v is None else "nan"
    if isinstance(v, (int, float, str, bool)):
        return v
    return str(v)


def _severity(check: str) -> str:
    name = str(check).split("(")[0].strip()
    return "range" if name in RANGE_CHECKS else "fatal"


def report_from_failure_cases(cases: pd.DataFrame, source: str, schema: str, n_rows: int) -> ValidationReport:
    """Group pandera's ``failure_cases`` frame into one :class:`Failure` per (column, check)."""
    rep = ValidationReport(source, schema, n_rows)
    cases = cases.copy()
    cases["column"] = cases["column"].astype(str)
    cases["check"] = cases["check"].astype(str)
    for (column, check), grp in cases.groupby(["column", "check"], sort=True, dropna=False):
        idx = grp["index"].dropna() if "index" in grp else pd.Series([], dtype=object)
        # One failing row counts once even if pandera lists it for several columns.
        count = int(idx.nunique()) if len(idx) else int(len(grp))
        if column == schema and check == "column_in_dataframe":
            for missing in grp["failure_case"]:
                rep.failures.append(Failure(str(missing), "column_in_dataframe (missing column)", 1,
                                            [], [], "fatal"))
            continue
        rep.failures.append(Failure(column, check, count, list(grp["failure_case"].head(N_EXAMPLES)),
                                    list(idx.head(N_EXAMPLES)), _severity(check)))
    return rep


def validate(model: type[pa.DataFrameModel], df: pd.DataFrame, source: str,
             fatal_ranges: bool = True) -> tuple[pd.DataFrame, ValidationReport]:
    """Validate ``df`` lazily against ``model``.

    Returns ``(validated_df, report)``. Raises :class:`SchemaValidationError` if any fatal failure
    is found, or any failure at all when ``fatal_ranges`` is true. ``source`` names the file or frame
    in every sentence.
    """
    name = model.__name__
    try:
        out = model.validate(df, lazy=True)
        return out, ValidationReport(source, name, len(df))
    except SchemaErrors as err:
        rep = report_from_failure_cases(err.failure_cases, source, name, len(df))
    except SchemaError as err:  # non-lazy paths (e.g. a failing dataframe-wide parser)
        rep = ValidationReport(source, name, len(df),
                               [Failure(str(getattr(err, "column_name", "") or "?"), str(err), 1, [], [], "fatal")])
    if rep.fatal or (fatal_ranges and rep.failures):
        raise SchemaValidationError(rep)
    return df, rep
