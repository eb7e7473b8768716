"""Symbolic (linear-relaxation) bounds by backward substitution, batched over many boxes.

Every unstable ReLU ``h = max(z, 0)`` with ``l < 0 < u`` is enclosed by two lines: the triangle chord
``h <= u (z - l) / (u - l)`` above and ``h >= a z`` below, with the adaptive slope ``a = 1`` if
``u >= -l`` else ``0`` (Zhang et al., "Efficient neural network robustness certification with general
activation functions" (CROWN), NeurIPS 2018; Singh et al., "An abstract domain for certifying neural
networks" (DeepPoly), POPL 2019). The pre-activation bounds of layer ``i`` are found by substituting
these lines backwards from layer ``i`` to the input, choosing the upper or lower line by the sign of each
coefficient, and concretising the resulting linear function of ``x`` over the box. Each layer's bounds
are intersected with interval propagation of the already-tightened previous layer, so the result is
never looser than ``interval_bounds``.

A batch of ``B`` boxes is one ``(B * rows, n) @ (n, m)`` matrix product per layer step. Upper and lower
bounds share that product: the lower bound of ``c . z`` is minus the upper bound of ``-c . z``.
Float64 rounding (relative ~1e-13 per step) is absorbed by the verdict tolerance
(``colonverify.verify.common.DEFAULT_TOLERANCE`` = 1e-6).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from colonverify.bounds.interval import affine_interval
from colonverify.bounds.layer_bounds import LayerBounds
from colonverify.network import FloatArray, Network


@dataclass(frozen=True, eq=False)
class Relaxation:
    """Linear bounds ``low_slope * z <= relu(z) <= up_slope * z + up_bias`` for one layer, shape (B, n)."""

    up_slope: FloatArray
    up_bias: FloatArray
    low_slope: FloatArray


@dataclass(frozen=True, eq=False)
class LinearBounds:
    """Output bounds as linear functions of the input.

    ``lower_coef x + lower_const <= y <= upper_coef x + upper_const`` on each box.

    Coefficients have shape (B, m, n_in), constants (B, m); ``lower``/``upper`` are the concretised values
    over each box, (B, m). The split engine uses the coefficients to choose which input to split and
    where to look for counterexamples.
    """

    lower: FloatArray
    upper: FloatArray
    lower_coef: FloatArray
    lower_const: FloatArray
    upper_coef: FloatArray
    upper_const: FloatArray
    influence: FloatArray
    """(B, m, n_in): how much of each upper bound's looseness each input's width accounts for (see
    ``_output_backward``); the split engine bisects the input with the largest share."""


def relu_relaxation(lo: FloatArray, hi: FloatArray) -> Relaxation:
    """CROWN's ReLU relaxation for pre-activation bounds ``[lo, hi]`` (stable ReLUs are exact)."""
    active = lo >= 0
    unstable = (lo < 0) & (hi > 0)
    width = np.where(unstable, hi - lo, 1.0)
    chord = np.where(unstable, hi / width, 0.0)
    up_slope = np.where(active, 1.0, chord)
    up_bias = np.where(unstable, -chord * lo, 0.0)
    low_slope = np.where(active, 1.0, np.where(unstable & (hi >= -lo), 1.0, 0.0))
    return Relaxation(up_slope, up_bias, low_slope)


def _upper_backward(
    net: Network, upto: int, lam: FloatArray, const: FloatArray, box: np.ndarray, relax: list[Relaxation],
    lo: FloatArray, hi: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:  # fmt: skip
    """Upper bounds of ``R`` linear functions ``lam[r] . h + const[r]`` of layer ``upto - 1``'s ReLU output.

    Row ``r`` belongs to box ``box[r]`` of the batch, so only the rows that matter are carried (no
    padding to the batch's widest row set); ``h`` is the network input if ``upto == 0``. Returns
    (values (R,), coefficients on x (R, n_in), constants (R,)).
    """
    const = np.array(const, dtype=np.float64)
    for k in range(upto - 1, -1, -1):
        r = relax[k]
        up_slope = r.up_slope[box]
        low_slope = r.low_slope[box]
        pos = np.maximum(lam, 0.0)
        # positive coefficients take the upper line, negative ones the lower line
        lam_z = lam * low_slope + pos * (up_slope - low_slope)
        const += np.einsum("rn,rn->r", pos, r.up_bias[box])
        prev = net.layers[k]
        const += lam_z @ prev.b
        lam = lam_z @ prev.W
    center = ((lo + hi) / 2)[box]
    radius = ((hi - lo) / 2)[box]
    values = const + np.einsum("rn,rn->r", lam, center) + np.einsum("rn,rn->r", np.abs(lam), radius)
    return values, lam, const


def _batch(lo: npt.ArrayLike, hi: npt.ArrayLike) -> tuple[FloatArray, FloatArray, bool]:
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    single = lo.ndim == 1
    return np.atleast_2d(lo), np.atleast_2d(hi), single


def _refine_unstable(
    net: Network, i: int, relax: list[Relaxation], lo: FloatArray, hi: FloatArray,
    z_lo: FloatArray, z_hi: FloatArray,
) -> tuple[FloatArray, FloatArray]:  # fmt: skip
    """Tighten layer ``i``'s bounds by backward substitution, only for the (box, neuron) pairs still unstable.

    Stable neurons are relaxed exactly whatever their bounds, so only unstable ones are worth the
    O(layers) backward pass; on small boxes they are a few percent of all neurons.
    """
    b_idx, n_idx = np.nonzero((z_lo < 0) & (z_hi > 0))
    n_pairs = b_idx.size
    if n_pairs == 0:
        return z_lo, z_hi
    layer = net.layers[i]
    W_sel = layer.W[n_idx]
    lam = np.concatenate([W_sel, -W_sel])
    const = np.concatenate([layer.b[n_idx], -layer.b[n_idx]])
    up, _, _ = _upper_backward(net, i, lam, const, np.concatenate([b_idx, b_idx]), relax, lo, hi)
    z_lo, z_hi = z_lo.copy(), z_hi.copy()
    z_hi[b_idx, n_idx] = np.minimum(z_hi[b_idx, n_idx], up[:n_pairs])
    z_lo[b_idx, n_idx] = np.maximum(z_lo[b_idx, n_idx], -up[n_pairs:])
    return z_lo, z_hi


def _hidden_bounds(
    net: Network, lo: FloatArray, hi: FloatArray, backward: bool
) -> tuple[list[tuple[FloatArray, FloatArray]], list[Relaxation], list[FloatArray]]:
    """Pre-activation bounds and relaxations of every hidden layer, for a (B, n_in) batch.

    Each layer's bounds are the tightest of three sound ones: interval propagation of the previous
    layer's (tightened) bounds; symbolic intervals pushed forwards (Wang et al., "Efficient formal
    safety analysis of neural networks" (Neurify), NeurIPS 2018), in which every neuron carries a lower
    and an upper linear function of ``x`` stored as (n, B, n_in + 1), constant last, so a layer is one
    (n', n) @ (n, B (n_in + 1)) product; and, when ``backward``, CROWN backward substitution for the rows
    still unstable. Forward alone is much cheaper for narrow inputs but looser on deep networks.
    Also returns, per layer, ``|coefficient| x width`` of each neuron's mean symbolic interval on each
    input, (B, n, n_in): which inputs its pre-activation range comes from.
    """
    B, n_in = lo.shape
    center = (lo + hi) / 2
    radius = (hi - lo) / 2
    pre: list[tuple[FloatArray, FloatArray]] = []
    relax: list[Relaxation] = []
    spread: list[FloatArray] = []
    width = hi - lo
    h_lo, h_hi = lo, hi
    n_hidden = len(net.layers) - 1
    up = low = np.empty(0)
    for i in range(n_hidden):
        layer = net.layers[i]
        z_lo, z_hi = affine_interval(layer.W, layer.b, h_lo, h_hi)
        if i == 0:  # layer 0 is affine in x: the interval image is already exact
            affine = np.concatenate([layer.W, layer.b[:, None]], axis=1)
            up = low = np.broadcast_to(affine[:, None, :], (layer.out_dim, B, n_in + 1))
        else:
            Wp = np.maximum(layer.W, 0.0)
            Wn = np.minimum(layer.W, 0.0)
            n_prev = layer.in_dim
            flat_up = up.reshape(n_prev, -1)
            flat_low = low.reshape(n_prev, -1)
            up = (Wp @ flat_up + Wn @ flat_low).reshape(layer.out_dim, B, n_in + 1)
            low = (Wp @ flat_low + Wn @ flat_up).reshape(layer.out_dim, B, n_in + 1)
            up[:, :, -1] += layer.b[:, None]
            low[:, :, -1] += layer.b[:, None]
            u_c, l_c = up[:, :, :-1], low[:, :, :-1]
            u_val = np.einsum("nbk,bk->bn", u_c, center) + np.einsum("nbk,bk->bn", np.abs(u_c), radius)
            l_val = np.einsum("nbk,bk->bn", l_c, center) - np.einsum("nbk,bk->bn", np.abs(l_c), radius)
            z_hi = np.minimum(z_hi, u_val + up[:, :, -1].T)
            z_lo = np.maximum(z_lo, l_val + low[:, :, -1].T)
            # one layer behind the first hidden layer, CROWN substitutes the same lines as the forward
            # symbolic intervals (upper line for positive weights, lower for negative): nothing to refine
            if backward and i > 1:
                z_lo, z_hi = _refine_unstable(net, i, relax, lo, hi, z_lo, z_hi)
        pre.append((z_lo, z_hi))
        spread.append(np.abs(up[:, :, :-1] + low[:, :, :-1]).transpose(1, 0, 2) * (width / 2)[:, None, :])
        r = relu_relaxation(z_lo, z_hi)
        relax.append(r)
        if i + 1 < n_hidden:  # the last hidden layer's symbolic intervals are not needed
            up = up * r.up_slope.T[:, :, None]
            up[:, :, -1] += r.up_bias.T
            low = low * r.low_slope.T[:, :, None]
        h_lo, h_hi = np.maximum(z_lo, 0.0), np.maximum(z_hi, 0.0)
    return pre, relax, spread


def _output_backward(
    net: Network, relax: list[Relaxation], lo: FloatArray, hi: FloatArray, lower: bool,
    pre: list[tuple[FloatArray, FloatArray]], spread: list[FloatArray],
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:  # fmt: skip
    """CROWN upper bounds of the output rows ``W`` (and ``-W`` if ``lower``) on every box of the batch.

    The same rows are bounded on every box, so the relaxations broadcast over a (B, R, n) block instead
    of being gathered row by row as in ``_upper_backward``. Returns values (B, R), coefficients on x
    (B, R, n_in) and constants (B, R), with R = m or 2m (upper rows first).

    The fourth result is the influence of each input on each upper row's looseness, (B, m, n_in): the
    linear term's spread ``|coef| x width``, plus each unstable ReLU's relaxation gap (the chord's intercept
    times its positive coefficient, or ``min(u, -l)`` times its negative one, for the lower line) shared out
    among the inputs in proportion to that neuron's symbolic spread on each (``_hidden_bounds``). Splitting
    the input that carries most of it tightens the bound most (a ReluVal/Neurify "smear" that also sees
    the hidden layers, which ``|coef| x width`` alone misses when the bound is mostly intercepts).
    """
    last = net.layers[-1]
    B = lo.shape[0]
    rows = np.vstack([last.W, -last.W]) if lower else last.W
    cst = np.concatenate([last.b, -last.b]) if lower else last.b
    R = rows.shape[0]
    lam = np.broadcast_to(rows, (B, R, rows.shape[1]))
    const = np.broadcast_to(cst, (B, R)).copy()
    m = last.out_dim
    gap_share = np.zeros((B, m, lo.shape[1]))
    for k in range(len(net.layers) - 2, -1, -1):
        r = relax[k]
        pos = np.maximum(lam, 0.0)
        z_lo, z_hi = pre[k]
        unstable = (z_lo < 0) & (z_hi > 0)
        low_gap = np.where(unstable, np.minimum(z_hi, -z_lo), 0.0)
        gap = pos[:, :m] * r.up_bias[:, None, :] + np.maximum(-lam[:, :m], 0.0) * low_gap[:, None, :]
        share = spread[k] / np.maximum(spread[k].sum(axis=2, keepdims=True), 1e-300)  # (B, n_k, n_in)
        gap_share += np.matmul(gap, share)
        # positive coefficients take the upper line, negative ones the lower line
        lam_z = lam * r.low_slope[:, None, :] + pos * (r.up_slope - r.low_slope)[:, None, :]
        const += np.matmul(pos, r.up_bias[:, :, None])[:, :, 0]
        prev = net.layers[k]
        flat = lam_z.reshape(B * R, -1)
        const += (flat @ prev.b).reshape(B, R)
        lam = (flat @ prev.W).reshape(B, R, -1)
    center = ((lo + hi) / 2)[:, :, None]
    radius = ((hi - lo) / 2)[:, :, None]
    values = const + np.matmul(lam, center)[:, :, 0] + np.matmul(np.abs(lam), radius)[:, :, 0]
    influence = np.abs(lam[:, :m]) * (hi - lo)[:, None, :] + gap_share
    return values, lam, const, influence


CHUNK = 192
"""Boxes per internal block of ``linear_output_bounds``: larger blocks fall out of cache (measured on
16-64-64-5 nets: ~95 us/box at 128 boxes, ~145 us/box at 1024)."""


def linear_output_bounds(
    net: Network, lo: npt.ArrayLike, hi: npt.ArrayLike, intermediate: str = "backward",
    lower: bool = True,
) -> tuple[LayerBounds, LinearBounds]:  # fmt: skip
    """All pre-activation bounds plus the output bounds as linear functions of ``x``, for (B, n_in) boxes.

    ``intermediate`` picks how hidden-layer bounds are found: ``"backward"`` (forward symbolic intervals
    refined by CROWN on unstable rows, the default) or ``"forward"`` (symbolic intervals only: cheaper,
    looser). The output layer is always bounded by backward substitution. With ``lower=False`` the
    output lower bounds are interval bounds only and ``lower_coef``/``lower_const`` are NaN (half the
    output-layer work, for callers that only need upper bounds).
    """
    lo, hi, _ = _batch(lo, hi)
    if intermediate not in ("forward", "backward"):
        raise ValueError(f"intermediate must be forward or backward, got {intermediate!r}")
    if lo.shape[0] > CHUNK:
        parts = [
            linear_output_bounds(net, lo[s : s + CHUNK], hi[s : s + CHUNK], intermediate, lower)
            for s in range(0, lo.shape[0], CHUNK)
        ]
        pre = tuple(
            (np.concatenate([p[0].pre[i][0] for p in parts]), np.concatenate([p[0].pre[i][1] for p in parts]))
            for i in range(len(parts[0][0].pre))
        )
        fields = ("lower", "upper", "lower_coef", "lower_const", "upper_coef", "upper_const", "influence")
        cat = {f: np.concatenate([getattr(p[1], f) for p in parts]) for f in fields}
        return LayerBounds(pre), LinearBounds(**cat)
    pre, relax, spread = _hidden_bounds(net, lo, hi, backward=intermediate == "backward")
    last = net.layers[-1]
    m = last.out_dim
    up, coef, const, influence = _output_backward(net, relax, lo, hi, lower, pre, spread)
    if pre:
        h_lo, h_hi = np.maximum(pre[-1][0], 0.0), np.maximum(pre[-1][1], 0.0)
    else:
        h_lo, h_hi = lo, hi
    i_lo, i_hi = affine_interval(last.W, last.b, h_lo, h_hi)
    y_hi = np.minimum(i_hi, up[:, :m])
    if lower:
        y_lo = np.maximum(i_lo, -up[:, m:])
        lower_coef, lower_const = -coef[:, m:], -const[:, m:]
    else:
        y_lo = i_lo
        lower_coef, lower_const = np.full_like(coef, np.nan), np.full_like(const, np.nan)
    pre.append((y_lo, y_hi))
    linear = LinearBounds(
        lower=y_lo,
        upper=y_hi,
        lower_coef=lower_coef,
        lower_const=lower_const,
        upper_coef=coef[:, :m],
        upper_const=const[:, :m],
        influence=influence,
    )
    return LayerBounds(tuple(pre)), linear


def symbolic_bounds(
    net: Network, lo: npt.ArrayLike, hi: npt.ArrayLike, intermediate: str = "backward"
) -> LayerBounds:
    """Sound pre-activation bounds of every layer over the box(es) ``[lo, hi]`` ((n_in,) or (B, n_in)).

    Never looser than ``interval_bounds`` on the same boxes; arrays come back with the input's batch shape.
    """
    lo2, hi2, single = _batch(lo, hi)
    lb, _ = linear_output_bounds(net, lo2, hi2, intermediate)
    if single:
        return LayerBounds(tuple((z_lo[0], z_hi[0]) for z_lo, z_hi in lb.pre))
    return lb
