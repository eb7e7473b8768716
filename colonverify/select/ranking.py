"""Table II (per group, the models violating each property, and the safe models) and the ranking.

A model is *safe* (the paper's "completely safe") when every property is ``unsat``; with a ``timeout`` or
``unknown`` answer and no violation, *undecided*; an ``error`` is no answer (a model whose every pair is
one is *broken*). The ranking of the safe models: ``rank_key``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from colonverify.paths import display_path
from colonverify.pool import PoolModel
from colonverify.verify.pair import PairResult
from colonverify.verify.verdict import Status


@dataclass
class ModelResult:
    """One model with its per-property results, in property order."""

    model: PoolModel
    results: list[PairResult]
    sha256: str | None = None
    """The file's SHA-256 at discovery (None: unreadable); every non-error result is about these bytes."""

    @property
    def safe(self) -> bool:
        """Every property proved to hold."""
        return bool(self.results) and all(r.status is Status.UNSAT for r in self.results)

    @property
    def violated(self) -> list[PairResult]:
        """The results with status ``sat``."""
        return [r for r in self.results if r.status is Status.SAT]

    @property
    def undecided(self) -> list[PairResult]:
        """The answers that decide nothing (``timeout``, ``unknown``); errors are not among them."""
        return [r for r in self.results if r.undecided]

    @property
    def errors(self) -> list[PairResult]:
        """The pairs that could not be verified (status ``error``)."""
        return [r for r in self.results if r.is_error]

    @property
    def broken(self) -> bool:
        """Nothing about this model was verified: every pair is an error."""
        return bool(self.results) and all(r.is_error for r in self.results)


def rank_key(metrics: dict[str, Any]) -> tuple[float, float, float, float]:
    """Sort key, smallest best: (-success, contacts, path ratio, -progress); a missing metric sorts last."""

    def val(key: str, sign: float) -> float:
        v = metrics.get(key)
        return sign * float(v) if isinstance(v, (int, float)) and math.isfinite(v) else math.inf

    return (
        val("success_rate", -1),
        val("mean_contacts", 1),
        val("mean_path_ratio", 1),
        val("normalized_distance", -1),
    )


def ranked_safe(models: list[ModelResult]) -> list[ModelResult]:
    """The safe models, best first (ties by relative path)."""
    return sorted((m for m in models if m.safe), key=lambda m: (rank_key(m.model.metrics), m.model.rel))


def table_two(models: list[ModelResult], properties: list[str]) -> dict[str, dict[str, int]]:
    """``{group: {property: SAT count, ..., "safe", "undecided", "errors", "total": n}}``, groups sorted; a
    model counts at most once per property name."""
    table: dict[str, dict[str, int]] = {}
    for m in sorted(models, key=lambda m: m.model.group):
        row = table.setdefault(
            m.model.group, {**{p: 0 for p in properties}, "safe": 0, "undecided": 0, "errors": 0, "total": 0}
        )
        for name in dict.fromkeys(r.property for r in m.violated):
            row[name] = row.get(name, 0) + 1
        row["safe"] += m.safe
        row["errors"] += bool(m.errors) and not m.violated
        row["undecided"] += bool(m.undecided) and not m.violated and not m.errors
        row["total"] += 1
    return table


def violation_rate(result: PairResult) -> float | None:
    """The lower bound on the violating fraction of a result's precondition (None when not measured; the
    whole measurement is ``result.rate``)."""
    return None if not result.rate else result.rate.get("violated")


def selection_json(models: list[ModelResult], properties: list[str], top: int | None) -> dict[str, Any]:
    """The ``select --json`` document (without run statistics)."""
    best = ranked_safe(models)[:top]
    return {
        "models": [
            {
                "path": display_path(m.model.path),
                "group": m.model.group,
                "sha256": m.sha256,
                "safe": m.safe,
                "broken": m.broken,
                "metrics": m.model.metrics,
                "violated": [r.property for r in m.violated],
                "results": [r.to_json() for r in m.results],
            }
            for m in models
        ],
        "properties": properties,
        "table": table_two(models, properties),
        "selected": [display_path(m.model.path) for m in best],
    }
