"""Cheap falsification for the split engine: evaluate the property margin and climb it by gradient.

The engines work on a property-folded network whose outputs are the slacks ``s_k = b_k - A_k y`` of
every unsafe polytope of a region, stacked; ``groups`` lists each polytope's columns. The margin of an
input is ``max_p min_{k in p} s_k`` (>= 0: violated), as in ``Property.margin``. The network is piecewise
linear, so the gradient of the binding slack is a product of masked weight matrices; projected
sign-gradient ascent (Madry et al., "Towards deep learning models resistant to adversarial attacks",
ICLR 2018) inside each point's own box finds violations quickly. Any point found here is only a
candidate: the ``verify`` facade replays it on the original model.
"""

from __future__ import annotations

import numpy as np

from colonverify.network import FloatArray, Network

Groups = tuple[tuple[int, ...], ...]


def _reduce(S: FloatArray, groups: Groups) -> tuple[FloatArray, np.ndarray]:
    """``max_p min_{k in p}`` of the slacks ``S`` (N, K) per row, and the binding slack's column."""
    per_group = np.stack([S[:, list(g)].min(axis=1) for g in groups], axis=1)
    arg_in = [np.array(g)[S[:, list(g)].argmin(axis=1)] for g in groups]
    best = per_group.argmax(axis=1)
    cols = np.stack(arg_in, axis=1)[np.arange(len(S)), best]
    return per_group.max(axis=1), cols


def margins(folded: Network, groups: Groups, X: FloatArray) -> tuple[FloatArray, np.ndarray]:
    """Margin of every row of ``X`` (N, n_in) and the column of the binding slack (N,)."""
    return _reduce(folded.forward(X), groups)


def _forward_with_masks(folded: Network, X: FloatArray) -> tuple[FloatArray, list[np.ndarray]]:
    """The slacks at ``X`` and every hidden layer's active-ReLU mask (what ``_gradient`` needs)."""
    masks = []
    h = X
    for layer in folded.layers[:-1]:
        z = h @ layer.W.T + layer.b
        masks.append(z > 0)
        h = np.maximum(z, 0.0)
    last = folded.layers[-1]
    return h @ last.W.T + last.b, masks


def _gradient(folded: Network, masks: list[np.ndarray], cols: np.ndarray) -> FloatArray:
    """Gradient of slack ``cols[i]`` on the linear piece that ``masks`` (row ``i``'s phases) select."""
    g = folded.layers[-1].W[cols]
    for layer, mask in zip(reversed(folded.layers[:-1]), reversed(masks), strict=True):
        g = (g * mask) @ layer.W
    return g


def pgd(
    folded: Network, groups: Groups, X: FloatArray, lo: FloatArray, hi: FloatArray, steps: int
) -> tuple[FloatArray, FloatArray]:
    """Projected sign-gradient ascent on the margin from each row of ``X``, inside its box ``[lo, hi]``.

    Keeps going after the margin crosses zero (a candidate deeper inside the unsafe set survives
    float32 replay); returns the best point and margin seen per row. One forward pass per step: the
    pass that scores a point also gives the ReLU phases of its gradient.
    """
    x = np.clip(X, lo, hi)
    S, masks = _forward_with_masks(folded, x)
    best_m, cols = _reduce(S, groups)
    best_x = x.copy()
    width = hi - lo
    for t in range(steps):
        step = width * (0.1 * (0.9**t) + 0.002)
        x = np.clip(x + step * np.sign(_gradient(folded, masks, cols)), lo, hi)
        S, masks = _forward_with_masks(folded, x)
        m, cols = _reduce(S, groups)
        better = m > best_m
        best_m = np.where(better, m, best_m)
        best_x[better] = x[better]
    return best_x, best_m
