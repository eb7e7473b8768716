"""What an engine hands back to the ``verify`` facade, before replay."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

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


def timeout_reason(searched: int, what: str, bound: float | None, scope: str = "") -> str:
    """One line for a search stopped by its time limit: how much it searched and the best proved bound.

    ``searched`` counts the ``what`` (``box``, ``domain``) bounded; ``bound`` is the largest proved bound
    on the margin left when it stopped (the property holds once it is below 0 up to the tolerance), over
    ``scope`` when that is not the whole precondition (``on the 2 of 4 polytopes reached``).
    """
    words = what if searched == 1 else f"{what}es" if what.endswith("x") else f"{what}s"
    line = f"time limit reached after {searched:,} {words} searched"
    if bound is None or not np.isfinite(bound):
        return f"{line}; no proved bound on the margin yet"
    return f"{line}; best bound: margin <= {bound:.3g}{' ' + scope if scope else ''} (needs < 0 to prove)"
