"""The tables of a selection, in one place: which rows and columns each has, for every renderer.

The terminal (``cli/select.py``, Rich), the HTML report (``select/report.py``) and the CSV files take
their rows from here and only format the cells: the per-pair table (``select --csv``), Table II, the
ranked safe models and why the others are not safe.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from typing import Any

from colonverify.paths import display_path
from colonverify.select.ranking import ModelResult, ranked_safe
from colonverify.verify.pair import PairResult

PAIR_COLUMNS = (
    "model", "group", "property", "status", "method", "time_s", "margin",
    "rate_violated", "rate_holds", "rate_undecided", "rate_method", "rate_confidence", "safe", "reason",
)  # fmt: skip
"""The CSV's header; the rate columns are empty where no rate was measured."""


def pair_rows(results: list[ModelResult]) -> list[list[str]]:
    """One row of ``PAIR_COLUMNS`` per (model, property), in pool then property order."""
    rows = []
    for m in results:
        for r in m.results:
            rate = r.rate or {}

            def num(key: str, rate: dict = rate) -> str:
                return "" if rate.get(key) is None else f"{rate[key]:.6g}"

            v = r.verdict
            rows.append(
                [
                    display_path(m.model.path), m.model.group, r.property, v.status.value, v.method,
                    f"{v.time_s:.4f}", "" if v.margin is None else f"{v.margin:.6g}",
                    num("violated"), num("holds"), num("undecided"), str(rate.get("method", "")),
                    num("confidence"), str(int(m.safe)), v.reason or "",
                ]
            )  # fmt: skip
    return rows


def pairs_csv(results: list[ModelResult]) -> str:
    """``select --csv``: the header and ``pair_rows``."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(PAIR_COLUMNS)
    writer.writerows(pair_rows(results))
    return buf.getvalue()


METRICS = ("success_rate", "mean_contacts", "mean_path_ratio", "normalized_distance")
"""The navigation metrics a safe model is shown with (the ranking's keys, ``select.ranking.rank_key``)."""
METRIC_DIGITS = {"mean_contacts": 1}
"""Decimals of a metric in a table (others: 3)."""
TABLE_TWO_TAIL = ("undecided", "errors", "safe", "total")
"""Table II's columns after one column per property."""


def table_two_rows(table: dict[str, dict[str, int]], names: list[str]) -> list[list[Any]]:
    """Table II (``ranking.table_two``) as rows: group, one count per property, then ``TABLE_TWO_TAIL``."""
    return [[g, *[row[n] for n in names], *[row[k] for k in TABLE_TWO_TAIL]] for g, row in table.items()]


def safe_rows(results: list[ModelResult], top: int | None = None) -> list[tuple[int, ModelResult, list[Any]]]:
    """The safe models best first (at most ``top``): rank, model, its ``METRICS`` values (None: missing)."""
    best = ranked_safe(results)[: top or None]
    return [(i, m, [m.model.metrics.get(k) for k in METRICS]) for i, m in enumerate(best, 1)]


@dataclass(frozen=True)
class NotSafe:
    """Why one model is not safe: its violations, the measured rates, and the answers that decide nothing."""

    model: ModelResult
    violated: list[PairResult]
    rated: list[PairResult]
    """The violated or undecided pairs with a measured violation rate."""
    undecided: list[PairResult]
    errors: list[PairResult]


def not_safe_rows(results: list[ModelResult]) -> list[NotSafe]:
    """Every model that is not safe, in pool order."""
    return [
        NotSafe(m, m.violated, [r for r in m.violated + m.undecided if r.rate], m.undecided, m.errors)
        for m in results
        if not m.safe
    ]
