"""What an engine hands back to the ``verify`` facade, before replay."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from colonverify.network import FloatArray
from colonverify.proof.certificate import RegionProof
from colonverify.verify.verdict import Stats, Status


@dataclass
class EngineResult:
    """An engine's raw answer on the exact Network. ``Status.SAT`` means "candidate found": the facade
    replays ``best_x`` on the deployed model and accounts for its rounding."""

    status: Status
    best_x: FloatArray | None = None
    """The input with the largest margin the engine saw (the candidate when SAT); ``None`` if none."""
    margin_upper: float | None = None
    """A proved upper bound on the largest margin over the precondition; ``None`` when not proved."""
    reason: str = ""
    stats: Stats = field(default_factory=Stats)
    violation: dict[str, float] | None = None
    rounding: float | None = None
    """Where the engine bounded rounding itself (split, per box): what rounding adds to ``margin_upper``;
    ``None``: the facade's bound over each region box, already in the engine's tolerance."""
    proof: list[RegionProof] | None = None
    """With UNSAT from a certifying engine: per region, its leaves and their proofs, for the independent
    checker (``colonverify.proof``); ``None``: no certificate."""


def timeout_reason(searched: int, what: str, bound: float | None, scope: str = "") -> str:
    """One line for a search stopped by its time limit: ``searched`` of ``what`` (``box``, ``domain``)
    bounded, and ``bound``, the largest proved margin bound left, over ``scope`` if not everything."""
    words = what if searched == 1 else f"{what}es" if what.endswith("x") else f"{what}s"
    line = f"time limit reached after {searched:,} {words} searched"
    if bound is None or not np.isfinite(bound):
        return f"{line}; no proved bound on the margin yet"
    return f"{line}; best bound: margin <= {bound:.3g}{' ' + scope if scope else ''} (needs < 0 to prove)"
