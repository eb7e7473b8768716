"""The tables of a selection, in one place: which rows and columns each has, for every renderer.

The terminal (``cli/select.py``), the HTML report (``select/report.py``) and the CSV files take their rows
from here and only format the cells.
"""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from colonverify.errors import UsageError
from colonverify.evaluation import summarize
from colonverify.paths import display_path
from colonverify.pool import group_of, read_sidecar
from colonverify.select.ranking import ModelResult, ranked_safe
from colonverify.verify.pair import PairResult

PAIR_COLUMNS = (
    "model", "group", "property", "status", "method", "time_s", "margin",
    "rate_violated", "rate_holds", "rate_undecided", "rate_method", "rate_confidence", "safe", "reason",
)  # fmt: skip
"""The CSV's header; the rate columns are empty where no rate was measured."""


def pairs_csv(results: list[ModelResult]) -> str:
    """``select --csv``: one row of ``PAIR_COLUMNS`` per (model, property), in pool then property order."""
    rows = []
    for m in results:
        for r in m.results:
            v, rate = r.verdict, r.rate or {}
            rows.append([
                display_path(m.model.path), m.model.group, r.property, v.status.value, v.method,
                f"{v.time_s:.4f}", _g6(v.margin), _g6(rate.get("violated")), _g6(rate.get("holds")),
                _g6(rate.get("undecided")), str(rate.get("method", "")), _g6(rate.get("confidence")),
                str(int(m.safe)), v.reason or "",
            ])  # fmt: skip
    return csv_text(PAIR_COLUMNS, rows)


def _g6(value: float | None) -> str:
    """A CSV number: 6 significant digits, '' when absent."""
    return "" if value is None else f"{value:.6g}"


def csv_text(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A table as CSV text (``\\n`` line ends)."""
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(headers)
    writer.writerows(rows)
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


EVAL_KEYS = ("algo", "colon", "success_rate", "mean_contacts", "normalized_distance")
"""Columns of a ``colonverify eval --csv`` file that Table I needs (``group`` too when there: older files
have none, see ``read_eval_csv``)."""


def read_eval_csv(path: Path) -> list[dict[str, Any]]:
    """The rows of a ``colonverify eval --csv`` file, numbers parsed, each with its ``group`` (for an old
    file without one: ``_old_row_group``). UsageError for a file that does not read, lacks a column of
    ``EVAL_KEYS`` or has a non-number."""
    try:
        with open(path, newline="") as fh:
            reader = csv.DictReader(fh)
            rows = [dict(r) for r in reader]
            header = reader.fieldnames or []
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise UsageError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
    absent = ", ".join(k for k in EVAL_KEYS if k not in header)
    if absent:
        raise UsageError(
            f"{path}: the evaluation CSV has no column {absent} (write it with colonverify eval --csv)"
        )
    for i, r in enumerate(rows, 2):
        missing = [k for k in EVAL_KEYS if r.get(k) in (None, "")]
        if missing:
            raise UsageError(f"{path}:{i}: no {', '.join(missing)} (write it with colonverify eval --csv)")
        for key in EVAL_KEYS[2:]:
            try:
                r[key] = float(r[key])
            except ValueError:
                raise UsageError(f"{path}:{i}: {key} {r[key]!r} is not a number") from None
        if not r.get("group"):
            r["group"] = _old_row_group(r, Path(path).parent)
    return rows


def _old_row_group(row: dict[str, Any], csv_folder: Path) -> str:
    """The group of a row of an eval CSV without a ``group`` column: ``group_of`` its model's sidecar when
    ``path`` (as typed when it was written: from the current folder, or the CSV's) finds the file, else
    its ``algo``."""
    typed = Path(row.get("path") or "")
    for model in (typed, csv_folder / typed) if row.get("path") else ():
        if model.is_file():
            return group_of(read_sidecar(model), model.resolve().parent.name or "pool")
    return str(row["algo"])


def table_one(results: list[ModelResult], eval_csv: Path | None) -> tuple[list[str], list[list[Any]], str]:
    """Table I: its headers, rows (per group and colon, mean ± std over the models of distance, success and
    contacts; the number alone for a group of one model) and where the numbers come from: the eval CSV,
    else the sidecars. Groups as Table II's (``PoolModel.group``; ``read_eval_csv`` for a CSV)."""
    if eval_csv is not None:
        rows = read_eval_csv(eval_csv)
        source = f"greedy evaluation ({eval_csv.name})"
    else:
        rows = [
            {**m.model.metrics, "group": m.model.group, "colon": m.model.metrics.get("colon", "?")}
            for m in results
            if {"success_rate", "mean_contacts", "normalized_distance"} <= m.model.metrics.keys()
        ]
        source = "training-colon evaluation in the sidecars"

    def spread(e: dict[str, Any], key: str, digits: int) -> str:
        mean = f"{e[key]:.{digits}f}"
        return mean if e["models"] == 1 else f"{mean} ± {e[key + '_std']:.{digits}f}"

    shown = (("normalized_distance", 3), ("success_rate", 3), ("mean_contacts", 1))
    body = [
        [e["group"], e["colon"], e["models"], *(spread(e, k, d) for k, d in shown)] for e in summarize(rows)
    ]
    return ["group", "colon", "models", "normalised distance", "success rate", "contacts"], body, source
