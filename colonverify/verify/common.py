"""What every engine shares: options, tolerances, ReLU stability masks and counterexample replay.

Soundness rules (one place, used by all engines):
- UNSAT is claimed only when the largest property margin over the precondition is proved to be below
  ``-tolerance``; answers inside ``[-tolerance, 0)`` stay UNKNOWN ("near-zero margin").
- SAT is claimed only for a counterexample that, replayed on the original model file, gives a margin
  ``>= 0`` (``confirm``); an engine's own float64 arithmetic is never enough.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from colonverify.bounds import LayerBounds
from colonverify.network import FloatArray, Network
from colonverify.spec.property import Property
from colonverify.verify.verdict import Counterexample

DEFAULT_TOLERANCE = 1e-6
"""Absolute margin below which UNSAT is not claimed (covers float32 vs float64 and LP tolerances)."""


@dataclass(frozen=True)
class VerifyOptions:
    """Options shared by every engine."""

    method: str = "auto"
    """Engine: ``auto`` (split, then the exact MILP), ``split``, ``milp`` or ``smt``."""
    timeout: float = 60.0
    """Wall-clock seconds allowed per property."""
    tolerance: float = DEFAULT_TOLERANCE
    """UNSAT needs a proved margin below ``-tolerance``."""
    seed: int = 0
    """Seed of every random choice an engine makes (sampling, attacks)."""
    count: bool = False
    """Split engine: keep splitting after the verdict to measure the violation rate."""
    split_budget: float | None = None
    """``auto``: seconds given to the split engine before falling back (default: half the timeout)."""
    exact_margin: bool = False
    """MILP: solve to optimality so the margin is the exact maximum (slower); default stops once decided."""


class Deadline:
    """A wall-clock budget shared by the sub-problems of one property."""

    def __init__(self, seconds: float) -> None:
        self.start = time.perf_counter()
        self.end = self.start + max(0.0, seconds)

    def left(self) -> float:
        """Seconds remaining (never negative)."""
        return max(0.0, self.end - time.perf_counter())

    def expired(self) -> bool:
        """Whether the budget is used up."""
        return time.perf_counter() >= self.end

    def elapsed(self) -> float:
        """Seconds since the start."""
        return time.perf_counter() - self.start


def relu_masks(layer_bounds: LayerBounds) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per hidden layer: boolean (active, inactive, unstable) masks from pre-activation bounds."""
    out = []
    for lo, hi in layer_bounds.hidden:
        active = lo >= 0
        inactive = hi <= 0
        out.append((active, inactive, ~(active | inactive)))
    return out


Replay = Callable[[np.ndarray], np.ndarray]


def confirm(
    prop: Property, net: Network, x: FloatArray, replay: Replay | None
) -> tuple[Counterexample | None, str]:
    """Replay a candidate on the original model; return the Counterexample if it really violates ``prop``.

    The candidate is first clipped into the closest region box it belongs to (engines may overshoot a
    bound by solver tolerance). The output is the ORIGINAL runtime's (``replay``), or the float64
    Network's when no runtime is given (library use on in-memory networks).
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    if x.shape[0] != prop.n_inputs or not np.all(np.isfinite(x)):
        return None, "candidate has the wrong size or is not finite"
    best_x, best_gap = None, np.inf
    for region in prop.regions:
        gap = float(np.max(np.maximum(region.box.lo - x, 0) + np.maximum(x - region.box.hi, 0)))
        if gap < best_gap:
            best_x, best_gap = region.box.clip(x), gap
    assert best_x is not None
    y = replay(best_x[None, :])[0] if replay is not None else net.forward(best_x)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    margin = prop.margin(best_x, y)
    if margin >= 0:
        return Counterexample(best_x, y, float(margin)), ""
    return None, f"candidate does not violate the property on replay (margin {margin:.3g})"
