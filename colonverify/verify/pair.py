"""One (model, property) result: the typed row that goes from a worker to every output.

``check --json``'s ``results`` entries, ``select``'s store, ranking, tables, report, CSV and JSON all read
this one type; JSON is only its serialised form (``to_json`` / ``from_json`` round-trip losslessly). The
``rate`` is the violation rate measured after the verdict (``colonverify.verify.count``), never the split
engine's bookkeeping while deciding (that stays in ``Verdict.violation`` and is not written here).
"""

from __future__ import annotations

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
    """``ViolationRate.to_json()`` when ``--count`` measured it, else ``None``."""

    @classmethod
    def error(cls, prop: str, path: str | None, method: str, reason: str) -> PairResult:
        """A pair that could not be verified (model unreadable, engine failed): status ``error``."""
        return cls(prop, path, Verdict(Status.ERROR, method, 0.0, reason=reason))

    @property
    def status(self) -> Status:
        return self.verdict.status

    @property
    def reason(self) -> str:
        return self.verdict.reason

    @property
    def is_error(self) -> bool:
        """Not an answer: never stored, never safe."""
        return self.verdict.status is Status.ERROR

    @property
    def undecided(self) -> bool:
        """An answer that decides nothing (``timeout``, ``unknown``)."""
        return self.verdict.status in (Status.TIMEOUT, Status.UNKNOWN)

    def to_json(self) -> dict[str, Any]:
        """``{"property", "path", ...Verdict.to_json(), "violation_rate": rate}``: one check --json entry."""
        verdict = self.verdict.to_json()
        return {"property": self.property, "path": self.path, **verdict, "violation_rate": self.rate}

    @classmethod
    def from_json(cls, doc: dict[str, Any]) -> PairResult:
        """The row ``to_json`` wrote. Raises KeyError/ValueError/TypeError on a malformed object."""
        verdict = Verdict.from_json({**doc, "violation_rate": None})
        rate = doc.get("violation_rate")
        return cls(str(doc["property"]), doc.get("path"), verdict, None if rate is None else dict(rate))
