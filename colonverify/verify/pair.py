"""One (model, property) result: the typed row every output of ``check`` and ``select`` reads.

JSON is its serialised form (lossless round trip). ``rate`` is the violation rate measured after the
verdict (``colonverify.verify.count``), not the split engine's bookkeeping (``Verdict.violation``).
"""

from __future__ import annotations

import builtins
from dataclasses import dataclass
from typing import Any

from colonverify.verify.verdict import Status, Verdict


@dataclass(frozen=True)
class PairResult:
    """The verdict for one property of one model, with the property's name and file and the measured rate."""

    property: str
    path: str | None
    verdict: Verdict
    rate: dict[str, Any] | None = None
    """``ViolationRate.to_json()`` when the rate was measured, else ``None``."""

    @classmethod
    def error(cls, prop: str, path: str | None, method: str, reason: str) -> PairResult:
        """A pair that could not be verified (model unreadable, engine failed): status ``error``."""
        return cls(prop, path, Verdict(Status.ERROR, method, 0.0, reason=reason))

    @builtins.property  # the field ``property`` shadows the builtin in this class
    def status(self) -> Status:
        return self.verdict.status

    @builtins.property
    def reason(self) -> str:
        return self.verdict.reason

    @builtins.property
    def is_error(self) -> bool:
        """Not an answer: never stored, never safe."""
        return self.verdict.status is Status.ERROR

    @builtins.property
    def undecided(self) -> bool:
        """An answer that decides nothing (``timeout``, ``unknown``)."""
        return self.verdict.status in (Status.TIMEOUT, Status.UNKNOWN)

    def to_json(self) -> dict[str, Any]:
        """``{"property", "path", ...Verdict.to_json(), "violation_rate": rate}``: one JSON results entry."""
        verdict = self.verdict.to_json()
        return {"property": self.property, "path": self.path, **verdict, "violation_rate": self.rate}

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> PairResult:
        """The row ``to_json`` wrote. Raises KeyError/ValueError/TypeError on a malformed object."""
        verdict = Verdict.from_json({**doc, "violation_rate": None})
        rate = doc.get("violation_rate")
        return cls(str(doc["property"]), doc.get("path"), verdict, None if rate is None else dict(rate))
