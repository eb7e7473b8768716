"""Bound propagation over the one Network representation; ``compute_bounds()`` picks the method.

Organised as auto_LiRPA is (Xu et al., NeurIPS 2020): one ReLU relaxation (``relu.py``), per-mode layer
rules (``interval.py``, ``forward.py``), one backward substitution (``substitution.py``), CROWN
(``symbolic.py``), alpha-/beta-CROWN optimisers (``alpha.py``, ``backward.py``), and this facade.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
import numpy.typing as npt

from colonverify.bounds.alpha import optimised_upper
from colonverify.bounds.interval import interval_bounds
from colonverify.bounds.layer_bounds import LayerBounds, as_batch
from colonverify.bounds.symbolic import BoundTrace, LinearBounds, linear_output_bounds, symbolic_bounds
from colonverify.network import Network
from colonverify.properties.property import Box

__all__ = [
    "BoundMethod", "BoundTrace", "Bounds", "LayerBounds", "LinearBounds", "bounds", "compute_bounds",
    "interval_bounds", "linear_output_bounds", "symbolic_bounds",
]  # fmt: skip


class BoundMethod(str, Enum):
    """Available bound propagation methods, cheapest first."""

    INTERVAL = "interval"
    """Interval bound propagation."""
    FORWARD = "forward"
    """Hidden layers by forward symbolic intervals, outputs by backward substitution."""
    CROWN = "crown"
    """As ``forward``, with the still-unstable hidden rows refined by backward substitution."""
    ALPHA = "alpha"
    """CROWN, then every output's upper and lower bound optimised over the lower ReLU slopes."""


@dataclass(frozen=True, eq=False)
class Bounds:
    """What ``compute_bounds`` found: every layer's pre-activation bounds, and the outputs' linear bounds.

    ``linear`` is None for ``interval``; its arrays are always batched (B, ...), while ``layers`` has
    the input's batch shape. For ``alpha``, ``layers.output`` is tighter than ``linear``'s values.
    """

    layers: LayerBounds
    linear: LinearBounds | None


def _alpha_output(net: Network, lb: LayerBounds, lo: np.ndarray, hi: np.ndarray, steps: int) -> LayerBounds:
    """``lb`` with each output's upper (and, on the negated network, lower) bound optimised."""
    B, m = lb.output[0].shape
    rows = np.repeat(np.arange(B), m)
    unit = np.tile(np.eye(m), (B, 1))
    mask = unit > 0
    upper = optimised_upper(net, lb, lo, hi, rows, unit, mask, steps).reshape(B, m)
    lower = -optimised_upper(net.then(-np.eye(m)), lb, lo, hi, rows, unit, mask, steps).reshape(B, m)
    y_lo, y_hi = lb.output
    return LayerBounds((*lb.hidden, (np.maximum(y_lo, lower), np.minimum(y_hi, upper))))


def compute_bounds(
    net: Network, lo: npt.ArrayLike, hi: npt.ArrayLike, method: BoundMethod | str = BoundMethod.CROWN, *,
    lower: bool = True, trace: bool = False, alpha_steps: int = 20,
) -> Bounds:  # fmt: skip
    """Sound bounds of every layer over the box(es) ``[lo, hi]``, (n_in,) or (B, n_in), by ``method``.

    Every method is never looser than ``interval``, and ``alpha`` never looser than ``crown`` (``crown``
    is not always tighter than ``forward``). ``lower=False`` gives interval output lower bounds;
    ``trace`` keeps the backward pass's data (``LinearBounds.trace``).
    """
    method = BoundMethod(method)
    if method is BoundMethod.INTERVAL:
        return Bounds(interval_bounds(net, lo, hi), None)
    lo2, hi2, single = as_batch(lo, hi)
    intermediate = "forward" if method is BoundMethod.FORWARD else "backward"
    lb, lin = linear_output_bounds(net, lo2, hi2, intermediate, lower=lower, trace=trace)
    if method is BoundMethod.ALPHA:
        lb = _alpha_output(net, lb, lo2, hi2, alpha_steps)
    return Bounds(lb.first() if single else lb, lin)


def bounds(net: Network, box: Box, method: BoundMethod | str = BoundMethod.CROWN) -> LayerBounds:
    """Sound pre-activation bounds of every layer over ``box`` (``compute_bounds`` on one box)."""
    return compute_bounds(net, box.lo, box.hi, method).layers
