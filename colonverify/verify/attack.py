"""Cheap falsification: the margin ``max_p min_{k in p} s_k`` of a property-folded network and its ascent.

The folded outputs are the slacks ``s_k = b_k - A_k y`` of a region's polytopes; ``groups`` lists each
polytope's columns. ``pgd`` is projected sign-gradient ascent (Madry et al., ICLR 2018); ``piece_ascent``
climbs one linear piece (one small LP) at a time. Every point found is only a candidate for replay.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np

from colonverify.network import FloatArray, Network
from colonverify.properties.property import Box
from colonverify.verify.common import Deadline
from colonverify.verify.encoding import highs, new_solver, piece_lp

Groups = tuple[tuple[int, ...], ...]


@lru_cache(maxsize=64)
def _columns(groups: Groups) -> np.ndarray:
    """The groups as one padded (P, K_max) column array (short groups repeat their last column)."""
    width = max(len(g) for g in groups)
    return np.array([list(g) + [g[-1]] * (width - len(g)) for g in groups], dtype=np.int64)


def _reduce(S: FloatArray, groups: Groups) -> tuple[FloatArray, np.ndarray]:
    """``max_p min_{k in p}`` of the slacks ``S`` (N, K) per row, and the binding slack's column (two
    gathers over the padded ``_columns``: a repeated column does not change a group's minimum)."""
    cols = _columns(groups)
    r = np.arange(S.shape[0])
    if cols.shape[0] == 1:
        binding = cols[0][S[:, cols[0]].argmin(axis=1)]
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
    """Projected sign-gradient ascent on the margin from each row of ``X``, inside its box ``[lo, hi]``:
    the best point and margin seen per row (it goes on past zero: a deeper candidate survives replay)."""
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


def sample_and_climb(
    folded: Network, groups: Groups, lo: FloatArray, hi: FloatArray, rng: np.random.Generator, samples: int,
    starts: int, steps: int,
) -> tuple[FloatArray, FloatArray]:  # fmt: skip
    """The box centre, ``samples`` uniform random inputs, and ``steps`` of ``pgd`` from the best ``starts``
    of them: the candidates (N, n_in) and their margins (the engines' cheap first attack)."""
    X = np.vstack([(lo + hi) / 2, rng.uniform(lo, hi, (samples, lo.size))])
    m, _ = margins(folded, groups, X)
    top = np.argsort(-m)[:starts]
    L, H = np.broadcast_to(lo, (top.size, lo.size)), np.broadcast_to(hi, (top.size, lo.size))
    climbed, m_climbed = pgd(folded, groups, X[top], L, H, steps)
    return np.vstack([X, climbed]), np.concatenate([m, m_climbed])


PIECE_LP_ELEMENTS = 1 << 22
"""``piece_ascent`` builds a dense (hidden neurons x inputs) LP matrix; larger networks skip it."""


def _piece_lp(
    folded: Network, group: tuple[int, ...], x0: FloatArray, box: Box, solver: Any, deadline: Deadline
) -> FloatArray | None:
    """The maximiser of ``min_{k in group} s_k(x)`` over the box and the linear piece of ``x0`` (every
    ReLU's phase as at ``x0``: an LP in the inputs alone), or None if HiGHS finds none in time."""
    hp = highs()

    def phases(k: int, W_z: FloatArray, b_z: FloatArray) -> tuple[np.ndarray, FloatArray]:
        active = W_z @ x0 + b_z > 0  # every phase fixed as at x0
        return active, np.where(active, 1.0, -1.0)

    lp, _ = piece_lp(folded, box.lo, box.hi, phases, list(group))
    solver.setOptionValue("time_limit", max(deadline.left(), 1e-3))
    solver.passModel(lp)
    solver.run()
    if solver.getModelStatus() != hp.HighsModelStatus.kOptimal:
        return None
    return box.clip(np.asarray(solver.getSolution().col_value[: x0.size], dtype=np.float64))


def piece_ascent(
    folded: Network, groups: Groups, X: FloatArray, lo: FloatArray, hi: FloatArray, rounds: int,
    seconds: float,
) -> tuple[FloatArray, FloatArray]:  # fmt: skip
    """Exact ascent over linear pieces from each row of ``X`` (N, n_in), inside the box ``[lo, hi]``:
    the best point and margin per row, within ``seconds`` (networks over ``PIECE_LP_ELEMENTS``: unchanged).

    Each round solves the LP of the point's piece for its binding polytope, steps a little past its
    optimum and takes a few gradient steps, so the next round starts in a neighbouring piece.
    """
    deadline = Deadline(seconds)
    box = Box(lo, hi)
    best_x = box.clip(X)
    best_m, binding = margins(folded, groups, best_x)
    if sum(folded.hidden_sizes) * folded.input_dim > PIECE_LP_ELEMENTS:
        return best_x, best_m
    group_of = {c: g for g in groups for c in g}
    solver = new_solver(seconds)  # one quiet HiGHS instance, each piece's LP passed into it in turn
    # a start on a piece's boundary (a ReLU input exactly 0, as at a box corner with zero biases) may sit
    # on a piece of one point; a nudge towards the box centre moves it into a full-dimensional piece
    centre = box.center
    for i in range(best_x.shape[0]):
        x, m, col = best_x[i], best_m[i], int(binding[i])
        probe = x + 1e-6 * (centre - x)  # the point whose ReLU phases define the next LP's piece
        for _ in range(rounds if m < 0 else 0):
            if deadline.expired():
                return best_x, best_m
            x_lp = _piece_lp(folded, group_of[col], probe, box, solver, deadline)
            if x_lp is None:
                break
            # the LP's optimum lies on its piece's boundary, where some ReLU input is 0 up to rounding: its
            # phases there are arbitrary, so the next piece is the one just past it, along the LP's move
            x_next = box.clip(x_lp + 0.01 * (x_lp - x))
            x_pgd, _ = pgd(folded, groups, x_next[None], lo[None], hi[None], 4)
            cands = np.vstack([x_lp[None], x_pgd])
            m_c, cols = margins(folded, groups, cands)
            j = int(np.argmax(m_c))
            if not m_c[j] > m:
                break
            x, m, col = cands[j], float(m_c[j]), int(cols[j])
            probe = x_next if j == 0 else x
            best_x[i], best_m[i] = x, m
            if m >= 0:
                break
    return best_x, best_m
