"""What every engine shares: options, tolerances, ReLU stability masks and counterexample replay.

Soundness rules (one place, used by all engines):
- UNSAT is claimed only when the largest property margin of the exact Network over the precondition is
  proved to be below ``-(tolerance + rounding)``, where ``rounding`` (``margin_rounding``) bounds how far
  the deployed model's floating-point arithmetic, and the engines' own float64, can move the margin;
  answers inside that band stay UNKNOWN. The facade runs every engine with the widened tolerance
  (``engine_options``).
- SAT is claimed only for a point that, replayed on the original model file, gives a margin ``>= 0``
  (``replay_point``); an engine's own float64 arithmetic is never enough.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from colonverify.bounds import LayerBounds, symbolic_bounds
from colonverify.network import FloatArray, Network
from colonverify.properties.property import Property
from colonverify.rounding import RoundingModel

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
    """``auto``: seconds given to its first engine before the MILP (default: 80% of the timeout for ``split``,
    all of it for ``relu-split``, which falls back to the MILP by itself)."""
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


def margin_rounding(net: Network, prop: Property, deployed: RoundingModel) -> float:
    """A bound on ``|margin of the deployed model - margin of net|`` at every input of the precondition.

    Per region, ``e`` bounds the output error of the deployed arithmetic plus that of the engines'
    float64 (so huge weights cannot fake a proof); a slack ``b_k - A_k y`` then moves by at most
    ``|A_k| . e``, and the margin (a max of mins of slacks) by the largest of these. ``inf`` when the
    arithmetic can overflow.
    """
    both = deployed.plus(RoundingModel.plain(net, "float64"))
    worst = 0.0
    for region in prop.regions:
        lo, hi = region.box.lo, region.box.hi
        pre = list(symbolic_bounds(net, lo, hi).pre)
        e = both.output_error(net, lo, hi, pre)
        for hs in region.unsafe:
            if hs.n_constraints:
                terms = np.where(hs.A != 0, np.abs(hs.A) * e[None, :], 0.0)  # no 0 * inf
                worst = max(worst, float(np.max(terms.sum(axis=1))))
    return worst


def engine_options(options: VerifyOptions, rounding: float) -> VerifyOptions:
    """``options`` with the tolerance widened by the rounding bound (capped: engines need a finite one)."""
    return replace(options, tolerance=min(options.tolerance + rounding, sys.float_info.max))


Replay = Callable[[np.ndarray], np.ndarray]


def replay_point(
    prop: Property, net: Network, x: FloatArray, replay: Replay | None
) -> tuple[FloatArray, FloatArray, float] | None:
    """Run one input on the original model: ``(x, y, margin)``, or ``None`` if ``x`` is malformed.

    The input is first clipped into the closest region box (engines may overshoot a bound by solver
    tolerance). The output is the ORIGINAL runtime's (``replay``), or the float64 Network's when no
    runtime is given (library use on in-memory networks); ``margin >= 0`` makes it a counterexample.
    """
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    if x.shape[0] != prop.n_inputs or not np.all(np.isfinite(x)):
        return None
    best_x, best_gap = None, np.inf
    for region in prop.regions:
        gap = float(np.max(np.maximum(region.box.lo - x, 0) + np.maximum(x - region.box.hi, 0)))
        if gap < best_gap:
            best_x, best_gap = region.box.clip(x), gap
    assert best_x is not None
    y = replay(best_x[None, :])[0] if replay is not None else net.forward(best_x)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    return best_x, y, float(prop.margin(best_x, y))
