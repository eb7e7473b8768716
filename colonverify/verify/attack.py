"""Cheap falsification for the split engine: evaluate the property margin and climb it by gradient.

The engines work on a property-folded network whose outputs are the slacks ``s_k = b_k - A_k y`` of
every unsafe polytope of a region, stacked; ``groups`` lists each polytope's columns. The margin of an
input is ``max_p min_{k in p} s_k`` (>= 0: violated), as in ``Property.margin``. The network is piecewise
linear, so the gradient of the binding slack is a product of masked weight matrices; projected
sign-gradient ascent (Madry et al., "Towards deep learning models resistant to adversarial attacks",
ICLR 2018) inside each point's own box finds violations quickly. Where the violations are a thin sliver
(a margin of 1e-3 near a corner of the box) sign-gradient steps stall short of it; ``piece_ascent``
then climbs exactly: on the linear piece of the network around a point (its ReLU phases fixed), the
largest binding-polytope margin is one small LP, and its optimum is the start of the next piece. Any
point found here is only a candidate: the ``verify`` facade replays it on the original model.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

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


PIECE_LP_ELEMENTS = 1 << 22
"""``piece_ascent`` builds a dense (hidden neurons x inputs) LP matrix; larger networks skip it."""


def _piece_lp(
    folded: Network, group: tuple[int, ...], x0: FloatArray, lo: FloatArray, hi: FloatArray, solver: Any,
    seconds: float,
) -> FloatArray | None:  # fmt: skip
    """The maximiser of ``min_{k in group} s_k(x)`` over the box and the linear piece of ``x0`` (every
    ReLU's phase as at ``x0``), or None if HiGHS finds none in ``seconds``.

    On the piece the network is affine, ``s = S x + c``; each phase is one inequality on ``x``. So the
    LP is ``max t  s.t.  t <= S_k x + c_k (k in group), phases, lo <= x <= hi``.
    """
    from colonverify.verify.encoding import highs

    hp = highs()
    n = x0.size
    rows, rhs = [], []
    W_x, b_x = np.eye(n), np.zeros(n)  # the current layer's input as an affine function of x
    for layer in folded.layers[:-1]:
        W_z, b_z = layer.W @ W_x, layer.W @ b_x + layer.b
        active = W_z @ x0 + b_z > 0
        sign = np.where(active, -1.0, 1.0)  # active: -(W_z x + b_z) <= 0; inactive: W_z x + b_z <= 0
        rows.append(sign[:, None] * W_z)
        rhs.append(-sign * b_z)
        W_x, b_x = W_z * active[:, None], b_z * active
    last = folded.layers[-1]
    cols = list(group)
    S, c = (last.W @ W_x)[cols], (last.W @ b_x + last.b)[cols]
    phases = np.vstack(rows)
    A = np.vstack(
        [np.hstack([phases, np.zeros((phases.shape[0], 1))]), np.hstack([-S, np.ones((len(cols), 1))])]
    )
    b = np.concatenate([*rhs, c])
    lp = hp.HighsLp()
    lp.num_col_, lp.num_row_ = n + 1, A.shape[0]
    lp.col_cost_ = np.concatenate([np.zeros(n), [1.0]])
    lp.sense_ = hp.ObjSense.kMaximize
    lp.col_lower_ = np.concatenate([lo, [-hp.kHighsInf]])
    lp.col_upper_ = np.concatenate([hi, [hp.kHighsInf]])
    lp.row_lower_ = np.full(A.shape[0], -hp.kHighsInf)
    lp.row_upper_ = b
    r_idx, c_idx = np.nonzero(A)
    lp.a_matrix_.format_ = hp.MatrixFormat.kRowwise
    lp.a_matrix_.start_ = np.concatenate([[0], np.cumsum(np.bincount(r_idx, minlength=A.shape[0]))]).astype(
        np.int32
    )
    lp.a_matrix_.index_ = c_idx.astype(np.int32)
    lp.a_matrix_.value_ = A[r_idx, c_idx]
    lp.a_matrix_.num_col_, lp.a_matrix_.num_row_ = n + 1, A.shape[0]
    solver.setOptionValue("time_limit", max(seconds, 1e-3))
    solver.passModel(lp)
    solver.run()
    if solver.getModelStatus() != hp.HighsModelStatus.kOptimal:
        return None
    return np.clip(np.asarray(solver.getSolution().col_value[:n], dtype=np.float64), lo, hi)


def piece_ascent(
    folded: Network, groups: Groups, X: FloatArray, lo: FloatArray, hi: FloatArray, rounds: int,
    seconds: float,
) -> tuple[FloatArray, FloatArray]:  # fmt: skip
    """Exact ascent over linear pieces from each row of ``X`` (N, n_in), inside the box ``[lo, hi]``.

    Each round solves the LP of the point's piece for its binding polytope (``_piece_lp``), then steps a
    little past the LP optimum (which lies on the piece's boundary) and takes a few gradient steps, so
    the next round starts in a neighbouring piece; it stops when a round gains nothing. Returns the best
    point and margin per row. ``seconds`` bounds the whole call (networks too large for a dense LP,
    ``PIECE_LP_ELEMENTS``, get their points back unchanged).
    """
    import time

    from colonverify.verify.encoding import new_solver

    end = time.perf_counter() + seconds
    best_x = np.clip(X, lo, hi)
    best_m, _ = margins(folded, groups, best_x)
    if sum(folded.hidden_sizes) * folded.input_dim > PIECE_LP_ELEMENTS or np.all(best_m >= 0):
        return best_x, best_m
    solver = new_solver(seconds)  # one HiGHS instance, each LP passed into it in turn
    # a point on a piece's boundary (a ReLU input exactly 0, as at a box corner with zero biases) may sit
    # on a piece of one point; a nudge towards the box centre moves it into a full-dimensional piece
    centre = (lo + hi) / 2
    for i in range(best_x.shape[0]):
        x, m = best_x[i], best_m[i]
        for r in range(rounds if m < 0 else 0):
            left = end - time.perf_counter()
            if left <= 0:
                return best_x, best_m
            per_group = [min(folded.forward(x[None])[0, list(g)]) for g in groups]
            inside = x + 1e-6 * (centre - x) if r == 0 else x
            x_lp = _piece_lp(folded, groups[int(np.argmax(per_group))], inside, lo, hi, solver, left)
            if x_lp is None:
                break
            x_next = np.clip(x_lp + 0.01 * (x_lp - x), lo, hi)  # over the boundary the LP stopped at
            x_pgd, m_pgd = pgd(folded, groups, x_next[None], lo[None], hi[None], 4)
            cands = np.vstack([x_lp[None], x_pgd])
            m_c, _ = margins(folded, groups, cands)
            j = int(np.argmax(m_c))
            if not m_c[j] > m:
                break
            x, m = cands[j], float(m_c[j])
            best_x[i], best_m[i] = x, m
            if m >= 0:
                break
    return best_x, best_m
