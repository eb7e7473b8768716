"""Backward substitution: the one routine behind every backward (CROWN-family) bound.

``mu . h_k + c`` is rewritten towards the input, through each ReLU by ``ReluRelaxation.backward`` and
through each affine layer exactly, as ``coef . x + const``: an upper bound on the box the relaxations
hold on (Zhang et al., CROWN, NeurIPS 2018). CROWN, alpha- and beta-CROWN differ only in what they pass.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from colonverify.bounds.relu import ReluRelaxation
from colonverify.network import Affine, FloatArray, Network


@dataclass(frozen=True, eq=False)
class Substitution:
    """``coef . x + const`` (coef (..., n_in), const (...)) bounding the substituted function from above."""

    coef: FloatArray
    const: FloatArray
    mus: list[FloatArray]
    """With ``keep``: per hidden layer ``k`` the coefficients on ReLU ``k``'s output ``h_k``, (..., n_k)."""


def affine_backward(layer: Affine, mu: FloatArray, const: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The backward rule of ``z = W h + b``: ``mu . z + const = (mu W) . h + (const + mu . b)``."""
    flat = mu.reshape(-1, mu.shape[-1])  # one matrix product for every row of every box
    const = const + (flat @ layer.b).reshape(mu.shape[:-1])
    return (flat @ layer.W).reshape(*mu.shape[:-1], -1), const


def substitute(
    net: Network, upto: int, relax: Sequence[ReluRelaxation], mu: FloatArray, const: FloatArray,
    z_terms: Sequence[FloatArray] | None = None, keep: bool = False,
) -> Substitution:  # fmt: skip
    """Substitute ``mu . h + const``, ``h`` ReLU ``upto - 1``'s output (the input if ``upto == 0``), to ``x``.

    ``relax[k]`` is ReLU ``k``'s relaxation, shaped like the coefficients at that layer or one axis
    fewer (see ``ReluRelaxation.backward``). ``z_terms[k]``, if given, is added to the coefficients on
    ``z_k`` after the ReLU (beta-CROWN's ``sign * beta``: zero on the domain's feasible set, or better).
    """
    mus: list[FloatArray] = [mu] * upto if keep else []
    for k in range(upto - 1, -1, -1):
        if keep:
            mus[k] = mu
        coef_z, relu_const = relax[k].backward(mu)
        const = const + relu_const
        if z_terms is not None:
            coef_z = coef_z + z_terms[k]
        mu, const = affine_backward(net.layers[k], coef_z, const)
    return Substitution(mu, const, mus)


def box_upper(coef: FloatArray, const: FloatArray, lo: FloatArray, hi: FloatArray) -> FloatArray:
    """The maximum of ``coef . x + const`` over the box ``[lo, hi]`` (``coef`` (B, R, n) or (R, n) rows)."""
    if coef.ndim == 3:  # rows sharing a box
        center = ((lo + hi) / 2)[:, :, None]
        radius = ((hi - lo) / 2)[:, :, None]
        return const + np.matmul(coef, center)[:, :, 0] + np.matmul(np.abs(coef), radius)[:, :, 0]
    center, radius = (lo + hi) / 2, (hi - lo) / 2
    return const + np.einsum("rn,rn->r", coef, center) + np.einsum("rn,rn->r", np.abs(coef), radius)


def relaxed_forward(
    net: Network, relax: Sequence[ReluRelaxation], mus: Sequence[FloatArray], x: FloatArray
) -> tuple[list[FloatArray], FloatArray]:
    """Push ``x`` forwards through the lines the coefficients ``mus`` chose (``ReluRelaxation.lines``).

    Returns every hidden layer's pre-activation values and the outputs: at the maximising vertex, the
    bound's derivatives in the lines' parameters (Danskin).
    """
    z_hats = []
    g = x
    for layer, r, mu in zip(net.layers[:-1], relax, mus):
        z_hat = g @ layer.W.T + layer.b
        z_hats.append(z_hat)
        slope, bias = r.lines(mu)
        g = slope * z_hat + bias
    last = net.layers[-1]
    return z_hats, g @ last.W.T + last.b
