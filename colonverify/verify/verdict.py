"""Typed verification results: a Status, an optional replayed Counterexample and statistics."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from colonverify.network import FloatArray


class Status(str, Enum):
    """Answer to "does a violating input exist?" (VNN-LIB convention)."""

    SAT = "sat"  # violated: a counterexample exists and was replayed on the original model
    UNSAT = "unsat"  # holds: proved safe with margin beyond the tolerance
    TIMEOUT = "timeout"
    UNKNOWN = "unknown"  # undecided (near-zero margin, replay failure, incomplete method)

    @property
    def holds(self) -> bool:
        """Proved safe."""
        return self is Status.UNSAT


class Method(str, Enum):
    """Verification engines."""

    AUTO = "auto"
    SPLIT = "split"
    MILP = "milp"
    SMT = "smt"


@dataclass(frozen=True, eq=False)
class Counterexample:
    """A violating input ``x`` and the output ``y`` that the ORIGINAL model file computes for it."""

    x: FloatArray
    y: FloatArray
    margin: float  # property margin of (x, y): >= 0 means violated

    def to_json(self) -> dict[str, Any]:
        """``{"input": [...], "output": [...]}``."""
        return {"input": [float(v) for v in self.x], "output": [float(v) for v in self.y]}


@dataclass(frozen=True)
class Stats:
    """What an engine did: solver calls, boxes, nodes; free-form counters go in ``extra``."""

    boxes: int = 0
    bound_evals: int = 0
    solver_calls: int = 0
    nodes: int = 0
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Verdict:
    """The answer for one (model, property) pair.

    ``margin`` is the largest property margin over the precondition, ``max_x min_k (b_k - A_k f(x))``:
    positive means violated by that much, negative means safe by that much; ``None`` when the engine
    does not compute it. ``violation`` is the volume fraction bookkeeping of the split engine
    (``{"unsafe": p, "safe": q, "undecided": r}``) when it was computed.
    """

    status: Status
    method: str
    time_s: float
    counterexample: Counterexample | None = None
    margin: float | None = None
    reason: str = ""
    stats: Stats = field(default_factory=Stats)
    violation: dict[str, float] | None = None

    def to_json(self) -> dict[str, Any]:
        """JSON-ready fields (property name and path are added by the caller)."""

        def num(v: float | None) -> float | None:
            return None if v is None or not np.isfinite(v) else float(v)

        return {
            "status": self.status.value,
            "counterexample": None if self.counterexample is None else self.counterexample.to_json(),
            "method": self.method,
            "time_s": round(float(self.time_s), 6),
            "margin": num(self.margin),
            "reason": self.reason,
            "violation_rate": None if self.violation is None else dict(self.violation),
            "stats": {
                "boxes": self.stats.boxes,
                "bound_evals": self.stats.bound_evals,
                "solver_calls": self.stats.solver_calls,
                "nodes": self.stats.nodes,
                **self.stats.extra,
            },
        }
