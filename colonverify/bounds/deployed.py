"""Bounds of the deployed computation: the network as a runtime computes it, each layer adding an error.

A runtime rounds its input by ``|delta_0| <= fresh[0]`` and adds to each layer's pre-activations an error
``|delta_k| <= fresh[k + 1]`` (``colonverify.rounding.RoundingModel.layer_errors``): ``z'_k = W_k h'_{k-1} +
b_k + delta_k``, ``h'_k = relu(z'_k)``. Backward substitution bounds such a computation as it bounds the
exact one, on lines that hold for the runtime's values, with each error entering through the bound's own
coefficient on its pre-activation (``|nu_k| fresh[k + 1]``) instead of through products of ``|W|``: errors
that cancel through the weights are not counted twice, and an unstable ReLU passes its error at its
line's slope. ``runtime_bounds`` gives the runtime's hidden pre-activation bounds (CROWN of the deployed
computation), ``deployed_bound`` a domain's margin bound on them.
"""

from __future__ import annotations

import numpy as np

from colonverify.bounds.backward import Domains, lambda_weights
from colonverify.bounds.relu import ReluRelaxation, relu_relaxation
from colonverify.bounds.substitution import box_upper, substitute
from colonverify.network import FloatArray, Network


def _perturbation(
    relax: list[ReluRelaxation], mus: list[FloatArray], coef: FloatArray, fresh: list[FloatArray],
    z_terms: list[FloatArray] | None = None,
) -> FloatArray:  # fmt: skip
    """What the errors of the input and of the layers below add to a backward bound: ``|coef| fresh[0]`` plus,
    per hidden layer, ``|nu_k| fresh[k + 1]`` (``nu_k`` the coefficient on ``z_k``). Rows (..., n)."""
    add = (np.abs(coef) * _rows(fresh[0], coef)).sum(axis=-1)
    for k, (r, mu) in enumerate(zip(relax, mus)):
        nu = r.backward(mu)[0]
        if z_terms is not None:
            nu = nu + z_terms[k]
        add = add + (np.abs(nu) * _rows(fresh[k + 1], nu)).sum(axis=-1)
    return add


def _rows(per_box: FloatArray, like: FloatArray) -> FloatArray:
    """A (B, n) per-box array shaped to broadcast against (B, R, n) rows (or (B, n) as it is)."""
    return per_box[:, None, :] if like.ndim == 3 else per_box


def runtime_bounds(
    net: Network, x_lo: FloatArray, x_hi: FloatArray, pre: list[tuple[FloatArray, FloatArray]],
    fresh: list[FloatArray], errors: list[FloatArray],
) -> list[tuple[FloatArray, FloatArray]]:  # fmt: skip
    """Per hidden layer, (B, n) bounds of the runtime's pre-activations ``z'_k`` on each box.

    ``pre``: sound bounds of the exact ones; ``errors[k]`` bounds ``|z'_k - z_k|``, so ``pre`` widened by it
    bounds ``z'_k``. Every neuron that widening leaves unstable is refined by backward substitution of the
    deployed computation through the layers below (on their runtime bounds), the tighter kept."""
    out: list[tuple[FloatArray, FloatArray]] = []
    relax: list[ReluRelaxation] = []
    for k, layer in enumerate(net.layers[:-1]):
        z_lo, z_hi = pre[k][0] - errors[k], pre[k][1] + errors[k]
        b_idx, n_idx = np.nonzero((z_lo < 0) & (z_hi > 0))
        if k > 0 and b_idx.size:
            B = x_lo.shape[0]
            idx = np.unique(n_idx)  # the neurons unstable on some box: the same rows on every box
            R = idx.size
            rows = np.broadcast_to(np.vstack([layer.W[idx], -layer.W[idx]]), (B, 2 * R, layer.in_dim))
            const = np.broadcast_to(np.concatenate([layer.b[idx], -layer.b[idx]]), (B, 2 * R))
            sub = substitute(net, k, relax, rows, const, keep=True)
            up = box_upper(sub.coef, sub.const, x_lo, x_hi) + _perturbation(relax, sub.mus, sub.coef, fresh)
            up = up + np.concatenate([fresh[k + 1][:, idx]] * 2, axis=1)  # the layer's own rounding
            z_hi, z_lo = z_hi.copy(), z_lo.copy()
            z_hi[:, idx] = np.minimum(z_hi[:, idx], up[:, :R])
            z_lo[:, idx] = np.maximum(z_lo[:, idx], -up[:, R:])
        out.append((z_lo, z_hi))
        relax.append(relu_relaxation(z_lo, z_hi))
    return out


def deployed_bound(
    net: Network, dom: Domains, x_lo: FloatArray, x_hi: FloatArray, fresh: list[FloatArray],
    errors: list[FloatArray], out_rows: FloatArray,
) -> FloatArray:  # fmt: skip
    """(D,): an upper bound of ``lambda . s'(x)`` over each domain, ``s'`` the outputs as a runtime computes
    them that adds to each layer's pre-activations an error ``|delta_k| <= fresh[k + 1]`` (after rounding
    its input by ``fresh[0]``; ``out_rows @ delta`` at the last layer, which may be a property's rows folded
    onto a network's outputs), so that each hidden pre-activation is within ``errors[k]`` of the exact one.

    ``dom.lo``/``dom.hi`` must bound the runtime's pre-activations (the exact bounds widened by ``errors``):
    the lines are made on them, whatever the split phases, which hold for the exact values only. A phase
    ``sign z >= 0`` still enters with its multiplier: ``sign z' >= -errors`` for the runtime's ``z'``, so
    ``beta (sign z' + errors) >= 0``. Each error reaches the bound through the backward pass's own
    coefficient on its pre-activation (``|nu_k| fresh[k + 1]``), not through ``|W|`` products."""
    relax = [relu_relaxation(lo, hi, a) for lo, hi, a in zip(dom.lo, dom.hi, dom.alpha)]
    lam = lambda_weights(dom.theta) if dom.lam is None else dom.lam
    last = net.layers[-1]
    z_terms = [s * b for s, b in zip(dom.sign, dom.beta)]
    sub = substitute(net, len(relax), relax, lam @ last.W, lam @ last.b, z_terms, keep=True)
    x_star = np.where(sub.coef >= 0, x_hi, x_lo)
    bound = sub.const + (sub.coef * x_star).sum(axis=1)
    bound = bound + _perturbation(relax, sub.mus, sub.coef, fresh, z_terms)
    for zt, e in zip(z_terms, errors):  # each phase's multiplier pays for the runtime's distance to it
        bound = bound + (np.abs(zt) * e).sum(axis=1)
    return bound + (np.abs(lam @ out_rows) * fresh[-1]).sum(axis=1)
