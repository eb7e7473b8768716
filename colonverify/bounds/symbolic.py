"""CROWN bounds: hidden layers by forward symbolic intervals refined backwards, outputs by substitution.

Per hidden layer the tightest of interval propagation, forward symbolic intervals and, for the (box,
neuron) pairs still unstable, backward substitution (Zhang et al., CROWN, NeurIPS 2018; Singh et al.,
DeepPoly, POPL 2019); never looser than ``interval_bounds``. The lower bound of ``c . z`` is minus the
upper bound of ``-c . z``. Float64 rounding is absorbed by ``verify.common.DEFAULT_TOLERANCE``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from colonverify.bounds.forward import SymbolicInterval
from colonverify.bounds.interval import affine_interval
from colonverify.bounds.layer_bounds import LayerBounds, as_batch
from colonverify.bounds.relu import ReluRelaxation, relu_relaxation
from colonverify.bounds.substitution import box_upper, substitute
from colonverify.network import FloatArray, Network


@dataclass(frozen=True, eq=False)
class BoundTrace:
    """What the output layer's backward pass saw, as plain data for branching heuristics.

    Per hidden layer ``k``: the ReLU's lines (B, n_k), each output's upper-bound coefficients on ReLU
    ``k``'s output (B, m, n_k), and ``SymbolicInterval.spread`` (B, n_k, n_in).
    """

    relax: list[ReluRelaxation]
    mus: list[FloatArray]
    spread: list[FloatArray]


@dataclass(frozen=True, eq=False)
class LinearBounds:
    """``lower_coef x + lower_const <= y <= upper_coef x + upper_const`` on each box.

    Coefficients (B, m, n_in), constants (B, m); ``lower``/``upper`` are the values over each box (B, m).
    """

    lower: FloatArray
    upper: FloatArray
    lower_coef: FloatArray
    lower_const: FloatArray
    upper_coef: FloatArray
    upper_const: FloatArray
    trace: BoundTrace | None = None
    """With ``linear_output_bounds(..., trace=True)``: the backward pass's data (``BoundTrace``)."""


REFINE_ELEMENTS = 1 << 23
"""Most float64 coefficients in one block of ``_refine_unstable``'s rows (64 MiB)."""
REFINE_BLOCK = 1 << 16
"""Coefficients per block when boxes share their relaxations: stays in cache (benchmarks/README.md)."""
REFINE_UNPADDED = 1 << 14
"""The same when each row carries its own box's relaxations (smaller: those rows copy them)."""


def _refine_unstable(
    net: Network, i: int, relax: list[ReluRelaxation], lo: FloatArray, hi: FloatArray,
    z_lo: FloatArray, z_hi: FloatArray,
) -> tuple[FloatArray, FloatArray]:  # fmt: skip
    """Tighten layer ``i``'s bounds by backward substitution, only for the (box, neuron) pairs still unstable.

    Each box's rows (``+W_j``, ``-W_j``) are padded to the batch's largest count and share the box's
    relaxations, unless padding would more than double the rows: then each row carries its own box's.
    """
    b_idx, n_idx = np.nonzero((z_lo < 0) & (z_hi > 0))
    n_pairs = b_idx.size
    if n_pairs == 0:
        return z_lo, z_hi
    layer = net.layers[i]
    B = lo.shape[0]
    counts = np.bincount(b_idx, minlength=B)
    R = int(counts.max())
    widest = max(net.layers[k].in_dim for k in range(i + 1))
    z_lo, z_hi = z_lo.copy(), z_hi.copy()
    up_hi, up_lo = np.empty(n_pairs), np.empty(n_pairs)
    if B * R <= 2 * n_pairs:  # rows grouped by box (np.nonzero lists them box by box)
        pos = np.arange(n_pairs) - np.repeat(np.cumsum(counts) - counts, counts)
        step = max(1, min(REFINE_ELEMENTS, REFINE_BLOCK) // (2 * R * widest))  # boxes per block
        for start in range(0, B, step):
            blk = slice(start, min(start + step, B))
            sel = slice(*np.searchsorted(b_idx, [blk.start, blk.stop]))  # pairs come box by box
            bb, pp, nn = b_idx[sel] - blk.start, pos[sel], n_idx[sel]
            rows = np.zeros((blk.stop - blk.start, 2 * R, layer.in_dim))
            const = np.zeros((blk.stop - blk.start, 2 * R))
            rows[bb, pp], rows[bb, R + pp] = layer.W[nn], -layer.W[nn]
            const[bb, pp], const[bb, R + pp] = layer.b[nn], -layer.b[nn]
            sub = substitute(net, i, [r.take(blk) for r in relax[:i]], rows, const)
            up = box_upper(sub.coef, sub.const, lo[blk], hi[blk])
            up_hi[sel], up_lo[sel] = up[bb, pp], up[bb, R + pp]
    else:
        step = max(1, min(REFINE_ELEMENTS, REFINE_UNPADDED) // (2 * widest))  # pairs per block
        for start in range(0, n_pairs, step):
            blk = slice(start, min(start + step, n_pairs))
            W_sel = layer.W[n_idx[blk]]
            lam = np.concatenate([W_sel, -W_sel])
            const = np.concatenate([layer.b[n_idx[blk]], -layer.b[n_idx[blk]]])
            box = np.concatenate([b_idx[blk], b_idx[blk]])
            sub = substitute(net, i, [r.take(box) for r in relax[:i]], lam, const)
            up = box_upper(sub.coef, sub.const, lo[box], hi[box])
            m = blk.stop - blk.start
            up_hi[blk], up_lo[blk] = up[:m], up[m:]
    z_hi[b_idx, n_idx] = np.minimum(z_hi[b_idx, n_idx], up_hi)
    z_lo[b_idx, n_idx] = np.maximum(z_lo[b_idx, n_idx], -up_lo)
    return z_lo, z_hi


def _hidden_bounds(
    net: Network, lo: FloatArray, hi: FloatArray, backward: bool, spread: bool = False
) -> tuple[list[tuple[FloatArray, FloatArray]], list[ReluRelaxation], list[FloatArray]]:
    """Pre-activation bounds and relaxations of every hidden layer, for a (B, n_in) batch.

    With ``backward``, CROWN refines the rows still unstable; with ``spread``, also each layer's
    ``SymbolicInterval.spread``.
    """
    center = (lo + hi) / 2
    radius = (hi - lo) / 2
    pre: list[tuple[FloatArray, FloatArray]] = []
    relax: list[ReluRelaxation] = []
    spreads: list[FloatArray] = []
    h_lo, h_hi = lo, hi
    sym: SymbolicInterval | None = None
    for i, layer in enumerate(net.layers[:-1]):
        z_lo, z_hi = affine_interval(layer.W, layer.b, h_lo, h_hi)
        if sym is None:  # layer 0 is affine in x: the interval image is already exact
            sym = SymbolicInterval.first(layer, lo.shape[0])
        else:
            sym = sym.affine(layer)
            s_lo, s_hi = sym.bounds(center, radius)
            z_hi = np.minimum(z_hi, s_hi)
            z_lo = np.maximum(z_lo, s_lo)
            # one layer behind the first hidden layer, CROWN substitutes the same lines as the forward
            # symbolic intervals (upper line for positive weights, lower for negative): nothing to refine
            if backward and i > 1:
                z_lo, z_hi = _refine_unstable(net, i, relax, lo, hi, z_lo, z_hi)
        pre.append((z_lo, z_hi))
        if spread:
            spreads.append(sym.spread(hi - lo))
        r = relu_relaxation(z_lo, z_hi)
        relax.append(r)
        if i + 2 < len(net.layers):  # the last hidden layer's symbolic intervals are not needed
            sym = sym.relu(r)
        h_lo, h_hi = np.maximum(z_lo, 0.0), np.maximum(z_hi, 0.0)
    return pre, relax, spreads


CHUNK = 192
"""Boxes per internal block of ``linear_output_bounds``: larger blocks fall out of cache."""


def _concat(parts: Sequence[Any]) -> Any:
    """One result from the results of consecutive blocks of boxes: arrays concatenated, containers and
    dataclasses field by field (``None`` stays ``None``)."""
    first = parts[0]
    if first is None:
        return None
    if isinstance(first, np.ndarray):
        return np.concatenate(parts)
    if isinstance(first, (list, tuple)):
        return type(first)(_concat(column) for column in zip(*parts))
    return type(first)(**{f.name: _concat([getattr(p, f.name) for p in parts]) for f in fields(first)})


def linear_output_bounds(
    net: Network, lo: npt.ArrayLike, hi: npt.ArrayLike, intermediate: str = "backward",
    lower: bool = True, trace: bool = False,
) -> tuple[LayerBounds, LinearBounds]:  # fmt: skip
    """All pre-activation bounds plus the output bounds as linear functions of ``x``, for (B, n_in) boxes.

    ``intermediate``: ``"backward"`` (symbolic intervals refined by CROWN) or ``"forward"`` (symbolic
    intervals only: cheaper, looser); outputs always by backward substitution. With ``lower=False`` the
    output lower bounds are interval ones and ``lower_coef``/``lower_const`` NaN. ``trace``: see
    ``BoundTrace``.
    """
    lo, hi, _ = as_batch(lo, hi)
    if intermediate not in ("forward", "backward"):
        raise ValueError(f"intermediate must be forward or backward, got {intermediate!r}")
    # a block's symbolic intervals (width, boxes, n_in + 1) stay within REFINE_ELEMENTS coefficients
    widest = max(layer.out_dim for layer in net.layers)
    chunk = max(1, min(CHUNK, REFINE_ELEMENTS // (widest * (lo.shape[1] + 1))))
    if lo.shape[0] > chunk:
        blocks = [(lo[s : s + chunk], hi[s : s + chunk]) for s in range(0, lo.shape[0], chunk)]
        return _concat([linear_output_bounds(net, *block, intermediate, lower, trace) for block in blocks])
    pre, relax, spread = _hidden_bounds(net, lo, hi, intermediate == "backward", spread=trace)
    last = net.layers[-1]
    m = last.out_dim
    B = lo.shape[0]
    rows = np.vstack([last.W, -last.W]) if lower else last.W
    cst = np.concatenate([last.b, -last.b]) if lower else last.b
    # the same rows on every box: the relaxations broadcast over a (B, R, n) block
    lam = np.broadcast_to(rows, (B, *rows.shape))
    sub = substitute(net, len(net.layers) - 1, relax, lam, np.broadcast_to(cst, (B, cst.size)), keep=trace)
    coef, const = sub.coef, sub.const
    up = box_upper(coef, const, lo, hi)
    h_lo, h_hi = (np.maximum(pre[-1][0], 0.0), np.maximum(pre[-1][1], 0.0)) if pre else (lo, hi)
    i_lo, i_hi = affine_interval(last.W, last.b, h_lo, h_hi)
    y_hi = np.minimum(i_hi, up[:, :m])
    if lower:
        y_lo = np.maximum(i_lo, -up[:, m:])
        lower_coef, lower_const = -coef[:, m:], -const[:, m:]
    else:
        y_lo = i_lo
        lower_coef, lower_const = np.full_like(coef, np.nan), np.full_like(const, np.nan)
    pre.append((y_lo, y_hi))
    bound_trace = BoundTrace(relax, [mu[:, :m] for mu in sub.mus], spread) if trace else None
    linear = LinearBounds(y_lo, y_hi, lower_coef, lower_const, coef[:, :m], const[:, :m], bound_trace)
    return LayerBounds(tuple(pre)), linear


def symbolic_bounds(
    net: Network, lo: npt.ArrayLike, hi: npt.ArrayLike, intermediate: str = "backward"
) -> LayerBounds:
    """Sound pre-activation bounds of every layer over the box(es) ``[lo, hi]``, shaped as the input."""
    lo2, hi2, single = as_batch(lo, hi)
    lb, _ = linear_output_bounds(net, lo2, hi2, intermediate)
    return lb.first() if single else lb
