"""What every engine shares: options, tolerances, ReLU stability masks and counterexample replay.

Soundness rules (applied by the ``verify`` facade): UNSAT only with the exact Network's margin proved below
``-(tolerance + rounding)`` (``margin_rounding``, ``engine_options``); SAT only for a point whose margin is
``>= 0`` when replayed on the original model file (``replay_point``).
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
    """``auto`` or an engine of ``colonverify.engines``."""
    timeout: float = 60.0
    """Wall-clock seconds allowed per property."""
    tolerance: float = DEFAULT_TOLERANCE
    """UNSAT needs a proved margin below ``-tolerance``."""
    seed: int = 0
    """Seed of every random choice an engine makes (sampling, attacks)."""
    count: bool = False
    """Split engine: keep splitting after the verdict to measure the violation rate."""
    split_budget: float | None = None
    """``auto``: seconds given to its first engine before the MILP (default: ``verify.SPLIT_MILP_SHARE``)."""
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

    Per region, ``e`` bounds the output error of the deployed arithmetic plus the engines' float64; a slack
    ``b_k - A_k y`` moves by at most ``|A_k| . e``, the margin by the largest of these (``inf``: overflow).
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

    ``x`` is first clipped into the closest region box (solvers overshoot by their tolerance); ``y`` is the
    ORIGINAL runtime's (``replay``), else the float64 Network's; ``margin >= 0`` makes it a counterexample.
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
