"""The ReLU relaxation: the one place that decides each neuron's upper and lower line.

``low_slope z <= relu(z) <= up_slope z + up_bias`` on ``l <= z <= u``: exact for stable or split
neurons; for an unstable one the chord above and ``a z`` below, ``a`` in [0, 1] (CROWN's adaptive
``a = 1`` if ``u >= -l`` else 0, Zhang et al., NeurIPS 2018, or an optimiser's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from colonverify.network import FloatArray


@dataclass(frozen=True, eq=False)
class ReluRelaxation:
    """``low_slope * z <= relu(z) <= up_slope * z + up_bias`` per neuron, arrays of shape (..., n)."""

    up_slope: FloatArray
    up_bias: FloatArray
    low_slope: FloatArray

    def backward(self, mu: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The coefficients on ``z`` and the constant of an upper bound of ``mu . h`` (``mu``: (..., n)).

        A positive coefficient takes the upper line, a negative one the lower. ``mu`` may carry one axis
        more than the relaxation, (B, R, n) for (B, n): R rows on each of B boxes.
        """
        up, low, bias = self.up_slope, self.low_slope, self.up_bias
        pos = np.maximum(mu, 0.0)
        if mu.ndim == up.ndim + 1:  # rows sharing their box's relaxation
            coef = mu * low[:, None, :] + pos * (up - low)[:, None, :]
            return coef, np.matmul(pos, bias[:, :, None])[:, :, 0]
        coef = mu * low + pos * (up - low)
        return coef, np.einsum("...n,...n->...", pos, bias)

    def lines(self, mu: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The (slope, intercept) of the line each neuron's coefficient ``mu`` chose in ``backward``."""
        pos = mu > 0
        return np.where(pos, self.up_slope, self.low_slope), np.where(pos, self.up_bias, 0.0)

    def with_lower(self, slopes: FloatArray, free: np.ndarray) -> ReluRelaxation:
        """The same lines with the lower slopes of the ``free`` (unstable, unsplit) neurons replaced."""
        return ReluRelaxation(self.up_slope, self.up_bias, np.where(free, slopes, self.low_slope))

    def take(self, idx: np.ndarray | slice) -> ReluRelaxation:
        """The relaxation of the boxes (rows) ``idx``."""
        return ReluRelaxation(self.up_slope[idx], self.up_bias[idx], self.low_slope[idx])


def unstable(lo: FloatArray, hi: FloatArray) -> np.ndarray:
    """Neurons whose bounds straddle zero."""
    return (lo < 0) & (hi > 0)


def relu_relaxation(
    lo: FloatArray, hi: FloatArray, low_slope: FloatArray | None = None, split: np.ndarray | None = None
) -> ReluRelaxation:
    """The lines of every neuron with pre-activation bounds ``[lo, hi]``.

    ``low_slope`` (same shape, values in [0, 1]) replaces CROWN's adaptive lower slope on unstable
    neurons; ``split`` (+1 active, -1 inactive, 0 free) fixes a neuron's phase whatever its bounds.
    """
    active, inactive = lo >= 0, hi <= 0
    if split is not None:
        active, inactive = active | (split > 0), inactive | (split < 0)
    free = ~active & ~inactive
    width = np.where(free, hi - lo, 1.0)
    chord = np.where(free, hi / width, 0.0)
    up_slope = np.where(active, 1.0, chord)
    up_bias = np.where(free, -chord * lo, 0.0)
    adaptive = np.where(free & (hi >= -lo), 1.0, 0.0) if low_slope is None else np.where(free, low_slope, 0.0)
    low_slope = np.where(active, 1.0, adaptive)
    return ReluRelaxation(up_slope, up_bias, low_slope)
