"""Interval bound propagation (IBP; Gowal et al., 2018): the simplest sound pre-activation bounds.

Float64 rounding is far below the verdict tolerance (``colonverify.verify.common.DEFAULT_TOLERANCE``).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from colonverify.bounds.layer_bounds import LayerBounds
from colonverify.network import FloatArray, Network


def affine_interval(
    W: FloatArray, b: FloatArray, lo: FloatArray, hi: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Interval image of ``[lo, hi]`` (shape (..., in)) under ``x -> W x + b``; returns (..., out) arrays."""
    Wp = np.maximum(W, 0.0)
    Wn = np.minimum(W, 0.0)
    z_lo = lo @ Wp.T + hi @ Wn.T + b
    z_hi = hi @ Wp.T + lo @ Wn.T + b
    return z_lo, z_hi


def interval_bounds(net: Network, lo: npt.ArrayLike, hi: npt.ArrayLike) -> LayerBounds:
    """Pre-activation bounds of every layer for the input box(es) ``[lo, hi]``, (n_in,) or (B, n_in)."""
    pre = []
    h_lo, h_hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    for layer in net.layers:
        z_lo, z_hi = affine_interval(layer.W, layer.b, h_lo, h_hi)
        pre.append((z_lo, z_hi))
        h_lo, h_hi = np.maximum(z_lo, 0.0), np.maximum(z_hi, 0.0)  # the ReLU (unused after the last layer)
    return LayerBounds(tuple(pre))
