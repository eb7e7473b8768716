"""Forward symbolic intervals (Neurify, Wang et al., NeurIPS 2018): per neuron a lower and an upper
linear function of the input, stored (n, B, n_in + 1), constant last, so a layer over B boxes is one
matrix product: cheaper than backward substitution for narrow inputs, looser on deep networks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from colonverify.bounds.relu import ReluRelaxation
from colonverify.network import Affine, FloatArray


@dataclass(frozen=True, eq=False)
class SymbolicInterval:
    """``low . [x, 1] <= z <= up . [x, 1]`` per neuron and box: arrays (n, B, n_in + 1)."""

    up: FloatArray
    low: FloatArray

    @staticmethod
    def first(layer: Affine, n_boxes: int) -> SymbolicInterval:
        """The first layer's pre-activations: affine in ``x``, so both functions are the layer itself."""
        affine = np.concatenate([layer.W, layer.b[:, None]], axis=1)
        both = np.broadcast_to(affine[:, None, :], (layer.out_dim, n_boxes, layer.in_dim + 1))
        return SymbolicInterval(both, both)

    def affine(self, layer: Affine) -> SymbolicInterval:
        """The affine rule: ``W c +- |W| r`` from the functions' mean ``c`` and half-difference ``r``."""
        shape = (layer.out_dim, *self.up.shape[1:])
        c = ((self.up + self.low) / 2).reshape(layer.in_dim, -1)
        r = ((self.up - self.low) / 2).reshape(layer.in_dim, -1)
        mid = (layer.W @ c).reshape(shape)
        half = (np.abs(layer.W) @ r).reshape(shape)
        mid[:, :, -1] += layer.b[:, None]
        return SymbolicInterval(mid + half, mid - half)

    def relu(self, relax: ReluRelaxation) -> SymbolicInterval:
        """The ReLU rule: each function through its line (sound: both slopes are non-negative)."""
        up = self.up * relax.up_slope.T[:, :, None]
        up[:, :, -1] += relax.up_bias.T
        low = self.low * relax.low_slope.T[:, :, None]
        return SymbolicInterval(up, low)

    def bounds(self, center: FloatArray, radius: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The functions' extrema over each box (centre, radius: (B, n_in)), as (B, n) lower and upper."""
        u_c, l_c = self.up[:, :, :-1], self.low[:, :, :-1]
        u_val = np.einsum("nbk,bk->bn", u_c, center) + np.einsum("nbk,bk->bn", np.abs(u_c), radius)
        l_val = np.einsum("nbk,bk->bn", l_c, center) - np.einsum("nbk,bk->bn", np.abs(l_c), radius)
        return l_val + self.low[:, :, -1].T, u_val + self.up[:, :, -1].T

    def spread(self, width: FloatArray) -> FloatArray:
        """``|coefficient| x width`` of each neuron's mean function on each input, (B, n, n_in)."""
        return np.abs(self.up[:, :, :-1] + self.low[:, :, :-1]).transpose(1, 0, 2) * (width / 2)[:, None, :]
