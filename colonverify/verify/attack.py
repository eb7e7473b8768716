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

from functools import lru_cache

import numpy as np

from colonverify.network import FloatArray, Network

Groups = tuple[tuple[int, ...], ...]


@lru_cache(maxsize=64)
def _columns(groups: Groups) -> tuple[np.ndarray, np.ndarray]:
    """The groups as one padded (P, K_max) column array (short groups repeat their last column) and a
    flat (P,) flag of whether there is only one group: ``_reduce`` then needs one ``min`` per call."""
    width = max(len(g) for g in groups)
    cols = np.array([list(g) + [g[-1]] * (width - len(g)) for g in groups], dtype=np.int64)
    return cols, np.array(len(groups) == 1)


def _reduce(S: FloatArray, groups: Groups) -> tuple[FloatArray, np.ndarray]:
    """``max_p min_{k in p}`` of the slacks ``S`` (N, K) per row, and the binding slack's column.

    Repeating a column of a group does not change its minimum, so every group is one row of a padded
    column array (``_columns``) and the whole reduction is two gathers (PGD calls it every step).
    """
    cols, single = _columns(groups)
    r = np.arange(S.shape[0])
    if single:
        arg = S[:, cols[0]].argmin(axis=1)
        binding = cols[0][arg]
        return S[r, binding], binding
    per = S[:, cols]  # (N, P, K_max)
    arg = per.argmin(axis=2)  # (N, P)
    per_group = np.take_along_axis(per, arg[:, :, None], axis=2)[:, :, 0]
    best = per_group.argmax(axis=1)
    return per_group[r, best], cols[best, arg[r, best]]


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
