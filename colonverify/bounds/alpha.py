"""Optimised output bounds (alpha-CROWN on the last layer, with Lagrangian weights over a polytope).

CROWN's lower ReLU line ``h >= a z`` is sound for any slope ``a`` in [0, 1] on an unstable neuron, and
the upper bound it yields is a piecewise-smooth function of those slopes; gradient descent on them
tightens it (Xu et al., "Fast and complete: enabling complete neural network verification with rapid
and massively parallel incomplete verifiers" (alpha-CROWN), ICLR 2021). Here only the output rows are
optimised, with the hidden-layer bounds held fixed: one row per box is a backward pass of a single
vector, so 20 steps cost a fraction of computing the hidden bounds themselves.

A polytope ``{s_k >= 0 for all k}`` is empty on a box if some ``lambda >= 0`` (summing to 1) has
``sup lambda . s < 0`` there, which is never harder to show than a single ``s_k < 0`` (``lambda`` a unit
vector) and often easier. The weights are optimised jointly with the slopes (softmax parameters).

Every iterate is a sound bound, so the smallest one seen is returned; the gradient comes from one
"relaxed" forward pass of the maximising input vertex through the chosen relaxation lines.
"""

from __future__ import annotations

import numpy as np

from colonverify.bounds.layer_bounds import LayerBounds
from colonverify.bounds.symbolic import relu_relaxation
from colonverify.network import FloatArray, Network


def _adam(step: int, grad: FloatArray, m: FloatArray, v: FloatArray, lr: float) -> FloatArray:
    """One Adam update direction (bias-corrected); ``m`` and ``v`` are updated in place."""
    m *= 0.9
    m += 0.1 * grad
    v *= 0.999
    v += 0.001 * grad * grad
    m_hat = m / (1 - 0.9**step)
    v_hat = v / (1 - 0.999**step)
    return lr * m_hat / (np.sqrt(v_hat) + 1e-12)


def optimised_upper(
    net: Network, pre: LayerBounds, lo: FloatArray, hi: FloatArray, box: np.ndarray, weights: FloatArray,
    mask: np.ndarray, steps: int = 20, lr: float = 0.25,
) -> FloatArray:  # fmt: skip
    """Upper bounds of ``min over lambda`` of ``sup lambda . y``, one per row, on box ``box[r]`` of the batch.

    ``pre`` holds the batch's pre-activation bounds (``linear_output_bounds``), ``lo``/``hi`` its boxes
    (B, n_in); ``weights`` (R, m) is the starting ``lambda`` (non-negative, zero outside ``mask``, summing to
    1) and ``mask`` (R, m) the outputs ``lambda`` may use. Returns (R,): a sound upper bound of
    ``lambda . y`` over the box for some admissible ``lambda``, never larger than that of ``weights``
    under CROWN's adaptive slopes.
    """
    layers = net.layers
    n_hidden = len(layers) - 1
    relax = [relu_relaxation(*pre.pre[k]) for k in range(n_hidden)]
    up_slope = [r.up_slope[box] for r in relax]
    up_bias = [r.up_bias[box] for r in relax]
    unstable = [(pre.pre[k][0][box] < 0) & (pre.pre[k][1][box] > 0) for k in range(n_hidden)]
    alpha = [r.low_slope[box].copy() for r in relax]
    x_lo, x_hi = lo[box], hi[box]
    theta = np.where(mask, np.log(np.maximum(weights, 1e-3)), -np.inf)
    a_m = [np.zeros_like(a) for a in alpha]
    a_v = [np.zeros_like(a) for a in alpha]
    t_m, t_v = np.zeros_like(weights), np.zeros_like(weights)
    best = np.full(box.size, np.inf)
    lam = weights
    for it in range(steps + 1):
        # backward substitution of lam . y under the current lines
        mu = lam @ layers[-1].W
        const = lam @ layers[-1].b
        mus = [mu] * n_hidden
        for k in range(n_hidden - 1, -1, -1):
            mus[k] = mu
            pos = mu > 0
            nu = np.where(pos, mu * up_slope[k], mu * alpha[k])
            const = const + np.einsum("rn,rn->r", np.where(pos, mu, 0.0), up_bias[k]) + nu @ layers[k].b
            mu = nu @ layers[k].W
        x_star = np.where(mu >= 0, x_hi, x_lo)
        value = const + np.einsum("rn,rn->r", mu, x_star)
        best = np.minimum(best, value)
        if it == steps:
            break
        # relaxed forward pass of the maximising vertex: the gradient of the bound in every line slope
        g = x_star
        grads = []
        for k in range(n_hidden):
            z_hat = g @ layers[k].W.T + layers[k].b
            grads.append(np.where(unstable[k], np.minimum(mus[k], 0.0) * z_hat, 0.0))
            g = np.where(mus[k] > 0, up_slope[k] * z_hat + up_bias[k], alpha[k] * z_hat)
        s_hat = g @ layers[-1].W.T + layers[-1].b
        for k in range(n_hidden):
            step = _adam(it + 1, grads[k], a_m[k], a_v[k], lr)
            alpha[k] = np.where(unstable[k], np.clip(alpha[k] - step, 0.0, 1.0), alpha[k])
        # softmax weights: d value / d theta = lam * (s_hat - lam . s_hat)
        g_theta = lam * (s_hat - np.einsum("rm,rm->r", lam, s_hat)[:, None])
        g_theta = np.where(mask, g_theta, 0.0)
        theta = np.where(mask, theta - _adam(it + 1, g_theta, t_m, t_v, lr * 4), -np.inf)
        e = np.exp(theta - theta.max(axis=1, keepdims=True))
        lam = e / e.sum(axis=1, keepdims=True)
    return best
