"""Optimised output bounds (alpha-CROWN on the last layer, with Lagrangian weights over a polytope).

CROWN's lower ReLU line ``h >= a z`` is sound for any slope ``a`` in [0, 1] on an unstable neuron, and
the upper bound it yields is a piecewise-smooth function of those slopes; gradient descent on them
tightens it (Xu et al., "Fast and complete: enabling complete neural network verification with rapid
and massively parallel incomplete verifiers" (alpha-CROWN), ICLR 2021). Here only the output rows are
optimised, with the hidden-layer bounds held fixed: one row per box is a backward pass of a single
vector, so its steps cost a fraction of computing the hidden bounds themselves.

A polytope ``{s_k >= 0 for all k}`` is empty on a box if some ``lambda >= 0`` (summing to 1) has
``sup lambda . s < 0`` there, which is never harder to show than a single ``s_k < 0`` (``lambda`` a unit
vector) and often easier. The weights are optimised jointly with the slopes (softmax parameters).

Every iterate is a sound bound, so the smallest one seen is returned; the gradient comes from one
"relaxed" forward pass of the maximising input vertex through the chosen relaxation lines.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from colonverify.bounds.backward import Domains, optimise
from colonverify.bounds.layer_bounds import LayerBounds
from colonverify.bounds.relu import relu_relaxation
from colonverify.network import FloatArray, Network

WEIGHT_FLOOR = 0.1
"""Smallest starting weight of an admissible output in the optimised ``lambda`` (see ``optimised_upper``)."""


def optimised_upper(
    net: Network, pre: LayerBounds, lo: FloatArray, hi: FloatArray, box: np.ndarray, weights: FloatArray,
    mask: np.ndarray, steps: int = 10, lr: float = 0.25,
) -> FloatArray:  # fmt: skip
    """Upper bounds of ``min over lambda`` of ``sup lambda . y``, one per row, on box ``box[r]`` of the batch.

    ``pre`` holds the batch's pre-activation bounds (``linear_output_bounds``), ``lo``/``hi`` its boxes
    (B, n_in); ``weights`` (R, m) is the starting ``lambda`` (non-negative, zero outside ``mask``, summing to
    1) and ``mask`` (R, m) the outputs ``lambda`` may use. Returns (R,): a sound upper bound of
    ``lambda . y`` over the box for some admissible ``lambda``, never larger than that of ``weights``
    under CROWN's adaptive slopes (the first iterate).

    The optimiser is beta-CROWN's (``bounds/backward.py``) on domains without split constraints: each
    row is a domain whose hidden bounds are its box's.
    """
    return optimise_rows(net, pre, lo, hi, box, weights, mask, steps, lr)[0]


def optimise_rows(
    net: Network, pre: LayerBounds, lo: FloatArray, hi: FloatArray, box: np.ndarray, weights: FloatArray,
    mask: np.ndarray, steps: int = 10, lr: float = 0.25, start: Slopes | None = None,
) -> tuple[FloatArray, Slopes]:  # fmt: skip
    """``optimised_upper``, also returning the slopes and ``lambda`` parameters of each row's best iterate.

    ``start`` (rows of the same shapes) replaces the first iterate: a parent box's optimised slopes
    handed to its children, which then need fewer steps (any slopes in [0, 1] and any ``theta`` give a
    sound bound, so a warm start changes only how fast the bound falls).
    """
    hidden = pre.pre[:-1]
    lo_k = [z_lo[box] for z_lo, _ in hidden]
    hi_k = [z_hi[box] for _, z_hi in hidden]
    if start is None:
        # the first iterate is ``weights`` itself; the softmax parameters start from weights floored at
        # WEIGHT_FLOOR, so the other admissible outputs can enter within a few steps (a one-hot start with a
        # 1e-3 floor needed many more; measurements: benchmarks/README.md)
        theta = np.where(mask, np.log(np.maximum(weights, WEIGHT_FLOOR)), -np.inf)
        alpha = [relu_relaxation(z_lo, z_hi).low_slope for z_lo, z_hi in zip(lo_k, hi_k)]
        lam: FloatArray | None = weights
    else:
        theta = np.where(mask, start.theta.astype(np.float64), -np.inf)
        alpha = [np.clip(a.astype(np.float64), 0.0, 1.0) for a in start.alpha]
        lam = None
    dom = Domains(
        lo_k, hi_k, [np.zeros(z.shape, dtype=np.int8) for z in lo_k], alpha,
        [np.zeros(z.shape) for z in lo_k], theta, lam,
    )  # fmt: skip
    best, _, _ = optimise(
        net, dom, lo[box], hi[box], steps, lr_alpha=lr, lr_beta=0.0, lr_theta=4 * lr, restore_best=True
    )
    return best, Slopes(dom.alpha, dom.theta)


@dataclass(frozen=True, eq=False)
class Slopes:
    """Per row, the lower ReLU slopes of every hidden layer (R, n_k) and the ``lambda`` softmax parameters
    (R, m) of an optimised bound: what a child box inherits from its parent."""

    alpha: list[FloatArray]
    theta: FloatArray
