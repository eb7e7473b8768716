"""Optimised output bounds: alpha-CROWN on the last layer, with Lagrangian weights over a polytope.

Any lower ReLU slope in [0, 1] is sound, so gradient descent on them tightens the bound (Xu et al.,
alpha-CROWN, ICLR 2021); only the output rows are optimised, the hidden bounds held fixed. A polytope
``{s_k >= 0}`` is empty if ``sup lambda . s < 0`` for some ``lambda`` of the simplex, optimised jointly
(softmax parameters). Every iterate is sound, so the smallest one seen is returned.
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

    ``pre`` holds the batch's pre-activation bounds, ``lo``/``hi`` its boxes (B, n_in); ``weights`` (R, m)
    is the starting ``lambda`` (non-negative, zero outside ``mask``, summing to 1) and ``mask`` (R, m) the
    outputs ``lambda`` may use. Returns (R,), never larger than the bound of ``weights`` under CROWN's
    adaptive slopes. The optimiser is beta-CROWN's (``bounds/backward.py``) without split constraints.
    """
    return optimise_rows(net, pre, lo, hi, box, weights, mask, steps, lr)[0]


def optimise_rows(
    net: Network, pre: LayerBounds, lo: FloatArray, hi: FloatArray, box: np.ndarray, weights: FloatArray,
    mask: np.ndarray, steps: int = 10, lr: float = 0.25, start: Slopes | None = None,
) -> tuple[FloatArray, Slopes]:  # fmt: skip
    """``optimised_upper``, also returning the slopes and ``lambda`` parameters of each row's best iterate.

    ``start`` replaces the first iterate (a parent box's slopes handed to its children: any slopes in
    [0, 1] and any ``theta`` are sound, so a warm start changes only how fast the bound falls).
    """
    lo_k = [z_lo[box] for z_lo, _ in pre.hidden]
    hi_k = [z_hi[box] for _, z_hi in pre.hidden]
    if start is None:
        # the first iterate is ``weights`` itself; the floor lets the other admissible outputs enter
        # within a few steps (benchmarks/README.md)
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
    """Per row, the lower ReLU slopes (R, n_k) and ``lambda`` softmax parameters (R, m) a child inherits."""

    alpha: list[FloatArray]
    theta: FloatArray
