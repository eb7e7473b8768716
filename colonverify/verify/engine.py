"""What an engine hands back to the ``verify`` facade, before replay."""

from __future__ import annotations

from dataclasses import dataclass, field

from colonverify.network import FloatArray
from colonverify.proof.certificate import RegionProof
from colonverify.verify.verdict import Stats, Status


@dataclass
class EngineResult:
    """An engine's raw answer. ``Status.SAT`` here means "candidate found": the facade replays it.

    Both margins are of the exact Network, in the engine's arithmetic; the facade replays ``best_x`` on
    the deployed model and accounts for its rounding.
    """

    status: Status
    best_x: FloatArray | None = None
    """The input with the largest margin the engine saw (the candidate when SAT); ``None`` if none."""
    margin_upper: float | None = None
    """A proved upper bound on the largest margin over the precondition; ``None`` when not proved."""
    reason: str = ""
    stats: Stats = field(default_factory=Stats)
    violation: dict[str, float] | None = None
    rounding: float | None = None
    """Where the engine bounded rounding itself (split, per box): what rounding adds to ``margin_upper``
    (their sum bounds the deployed model's margin); ``None``: the facade's bound over each region box,
    already in the tolerance the engine was given."""
    proof: list[RegionProof] | None = None
    """With UNSAT from an engine that writes certificates (split): per property region, its leaves and
    their proofs, for the independent checker (``colonverify.proof``); ``None``: no certificate."""
