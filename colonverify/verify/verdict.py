"""Typed verification results: a Status, an optional replayed Counterexample and statistics."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

import numpy as np

from colonverify.engines import METHODS
from colonverify.network import FloatArray
from colonverify.proof.certificate import Certificate
from colonverify.proof.checker import CheckReport


def finite_or_none(v: Any) -> Any:
    """``v`` as a plain JSON value: a non-finite float becomes ``None`` (JSON has no Infinity or NaN)."""
    if isinstance(v, dict):
        return {k: finite_or_none(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [finite_or_none(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    return v


class Status(str, Enum):
    """Answer to "does a violating input exist?" (VNN-LIB convention)."""

    SAT = "sat"  # violated: a counterexample exists and was replayed on the original model
    UNSAT = "unsat"  # holds: proved safe with margin beyond the tolerance
    TIMEOUT = "timeout"
    UNKNOWN = "unknown"  # undecided (near-zero margin, replay failure, incomplete method)
    ERROR = "error"  # the pair could not be verified at all (model unreadable, engine failure): not an answer

    @property
    def holds(self) -> bool:
        """Proved safe."""
        return self is Status.UNSAT


Method = Enum("Method", [(m.upper().replace("-", "_"), m) for m in METHODS], type=str)  # type: ignore[misc]
Method.__doc__ = "Verification methods (``auto`` and every engine of ``colonverify.engines``)."


@dataclass(frozen=True, eq=False)
class Counterexample:
    """A violating input ``x`` and the output ``y`` that the ORIGINAL model file computes for it."""

    x: FloatArray
    y: FloatArray
    margin: float  # property margin of (x, y): >= 0 means violated

    def to_json(self) -> dict[str, Any]:
        """``{"input": [...], "output": [...]}`` (a non-finite output is ``null``)."""
        return {"input": [finite_or_none(v) for v in self.x], "output": [finite_or_none(v) for v in self.y]}

    @classmethod
    def from_json(cls, doc: dict[str, Any], margin: float | None) -> Counterexample:
        """The counterexample ``to_json`` wrote (its margin is the verdict's: JSON keeps it there)."""
        as_float = lambda v: np.nan if v is None else float(v)  # noqa: E731 - a null output was non-finite
        x = np.array([as_float(v) for v in doc["input"]], dtype=np.float64)
        y = np.array([as_float(v) for v in doc["output"]], dtype=np.float64)
        return cls(x, y, float("nan") if margin is None else float(margin))


@dataclass(frozen=True)
class Stats:
    """What an engine did: solver calls, boxes, nodes; free-form counters go in ``extra``."""

    boxes: int = 0
    bound_evals: int = 0
    solver_calls: int = 0
    nodes: int = 0
    extra: dict[str, Any] = field(default_factory=dict)

    @staticmethod
    def summed(parts: list[Stats], extra: dict[str, Any]) -> Stats:
        """The counters of ``parts`` added up, with ``extra`` as the free-form counters."""
        return Stats(
            boxes=sum(p.boxes for p in parts),
            bound_evals=sum(p.bound_evals for p in parts),
            solver_calls=sum(p.solver_calls for p in parts),
            nodes=sum(p.nodes for p in parts),
            extra=extra,
        )


@dataclass(frozen=True, eq=False)
class Verdict:
    """The answer for one (model, property) pair.

    The property margin is ``max_x min_k (b_k - A_k f(x))`` over the precondition: ``>= 0`` means violated
    by that much, negative means safe by that much.

    - ``margin_lower``: the DEPLOYED model's margin at a real input (replayed on the original runtime).
    - ``margin_upper``: a proved upper bound on the exact Network's margin; ``None`` when not proved.
    - ``rounding_bound``: what the deployed arithmetic (and the engines' float64) can add to
      ``margin_upper``; UNSAT needs ``margin_upper + rounding_bound < -tolerance``.
    - ``margin``: ``margin_lower`` for SAT, ``margin_upper`` for UNSAT, ``None`` otherwise.

    ``violation``: the split engine's volume bookkeeping (``{"violated", "holds", "undecided"}``).
    """

    status: Status
    method: str
    time_s: float
    counterexample: Counterexample | None = None
    margin: float | None = None
    reason: str = ""
    stats: Stats = field(default_factory=Stats)
    violation: dict[str, float] | None = None
    margin_lower: float | None = None
    margin_upper: float | None = None
    rounding_bound: float = 0.0
    certificate: Certificate | None = field(default=None, repr=False)
    """For UNSAT: the certificate the independent checker accepted (``colonverify.proof``); a "holds"
    never stands without one."""
    checked: CheckReport | None = None
    """What the checker said of ``certificate``."""
    proof_engine: str | None = None
    """The engine that wrote the checked certificate, for a verdict read back from JSON (which keeps the
    checker's report, not the certificate)."""

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> Verdict:
        """The verdict ``to_json`` wrote (``from_json(v.to_json()).to_json() == v.to_json()``); the
        certificate itself and non-finite numbers stay empty. Raises KeyError/ValueError/TypeError."""
        stats = dict(doc.get("stats") or {})
        known = {k: int(stats.pop(k, 0)) for k in ("boxes", "bound_evals", "solver_calls", "nodes")}
        proof = doc.get("proof")
        checked = None
        if proof is not None:
            worst = proof.get("certified_margin")
            checked = CheckReport(
                accepted=bool(proof["checked"]),
                reason="",
                leaves=int(proof["leaves"]),
                worst=float("nan") if worst is None else float(worst),
                seconds=float(proof.get("check_s") or 0.0),
            )
        cex = doc.get("counterexample")
        margin = doc.get("margin")
        return cls(
            status=Status(doc["status"]),
            method=str(doc["method"]),
            time_s=float(doc.get("time_s") or 0.0),
            counterexample=None if cex is None else Counterexample.from_json(cex, margin),
            margin=margin,
            reason=str(doc.get("reason") or ""),
            stats=Stats(**known, extra=stats),
            violation=None if doc.get("violation_rate") is None else dict(doc["violation_rate"]),
            margin_lower=doc.get("margin_lower"),
            margin_upper=doc.get("margin_upper"),
            rounding_bound=float(doc.get("rounding_bound") or 0.0),
            checked=checked,
            proof_engine=None if proof is None else str(proof["engine"]),
        )

    def detached(self) -> Verdict:
        """This verdict as JSON holds it, without the engine's volume bookkeeping: what a worker sends back,
        a store keeps and every output of a selection shows."""
        return replace(Verdict.from_json(self.to_json()), violation=None)

    def to_json(self) -> dict[str, Any]:
        """JSON-ready fields (property name and path are added by the caller); never Infinity or NaN."""
        return finite_or_none(
            {
                "status": self.status.value,
                "counterexample": None if self.counterexample is None else self.counterexample.to_json(),
                "method": self.method,
                "time_s": round(float(self.time_s), 6),
                "margin": self.margin,
                "margin_lower": self.margin_lower,
                "margin_upper": self.margin_upper,
                "rounding_bound": self.rounding_bound,
                "reason": self.reason,
                "violation_rate": None if self.violation is None else dict(self.violation),
                "proof": None
                if self.checked is None or (self.certificate is None and self.proof_engine is None)
                else {
                    "checked": self.checked.accepted,
                    "engine": self.certificate.engine if self.certificate is not None else self.proof_engine,
                    "leaves": self.checked.leaves,
                    "certified_margin": self.checked.worst,
                    "check_s": round(self.checked.seconds, 6),
                },
                "stats": {
                    "boxes": self.stats.boxes,
                    "bound_evals": self.stats.bound_evals,
                    "solver_calls": self.stats.solver_calls,
                    "nodes": self.stats.nodes,
                    **self.stats.extra,
                },
            }
        )
