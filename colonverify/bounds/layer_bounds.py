"""The result type of every bound method: pre-activation bounds per layer."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from colonverify.network import FloatArray


@dataclass(frozen=True, eq=False)
class LayerBounds:
    """``pre[i] = (lo, hi)`` bounds the input of ReLU ``i`` (for the last layer: the network outputs).

    Arrays have shape ``(n_i,)`` for one box or ``(B, n_i)`` for a batch of boxes.
    """

    pre: tuple[tuple[FloatArray, FloatArray], ...]

    @property
    def output(self) -> tuple[FloatArray, FloatArray]:
        return self.pre[-1]

    @property
    def hidden(self) -> tuple[tuple[FloatArray, FloatArray], ...]:
        """Bounds of the ReLU inputs (all layers but the last)."""
        return self.pre[:-1]

    def first(self) -> LayerBounds:
        """The first box's bounds of a batch, as one box's (n_i,) arrays."""
        return LayerBounds(tuple((lo[0], hi[0]) for lo, hi in self.pre))

    def n_unstable(self) -> int:
        """Number of ReLUs whose input bounds straddle zero (summed over a batch)."""
        return int(sum(np.sum((lo < 0) & (hi > 0)) for lo, hi in self.hidden))


def as_batch(lo: npt.ArrayLike, hi: npt.ArrayLike) -> tuple[FloatArray, FloatArray, bool]:
    """Float64 (B, n) boxes from (n,) or (B, n) bounds, and whether they were one box (``first()``)."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    return np.atleast_2d(lo), np.atleast_2d(hi), lo.ndim == 1
