"""What an engine hands back to the ``verify`` facade, before replay."""

from __future__ import annotations

from dataclasses import dataclass, field

from colonverify.network import FloatArray
from colonverify.verify.verdict import Stats, Status


@dataclass
class EngineResult:
    """An engine's raw answer. ``Status.SAT`` here means "candidate found": the facade replays it."""

    status: Status
    candidate: FloatArray | None = None
    margin: float | None = None
    reason: str = ""
    stats: Stats = field(default_factory=Stats)
    violation: dict[str, float] | None = None
