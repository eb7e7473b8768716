"""How far the deployed model's floating-point arithmetic can stray from the exact ``Network``.

A proof covers the deployed model only if its margin exceeds the runtime's rounding error on the box.
The loaders record per layer the runtime's chain of operations: ``abs_W >= |W|`` and ``abs_b`` (products
of the chain's absolute matrices and offsets) and ``gamma``, the sum of its relative error factors
(``gamma_k = k u / (1 - k u)``; Higham, "Accuracy and Stability of Numerical Algorithms", ch. 3). Then

    e_out <= abs_W e_in + gamma (abs_W m_in + abs_b) + tiny

for any summation order, ``m_in`` bounding the exact input's magnitude. ``tiny`` covers underflow
(Higham 2.2); overflow has no bound, so a box where ``peak`` says a value may reach half the dtype's
largest number gets an infinite error. A ReLU proved inactive with room to spare passes no error.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from colonverify.network import FloatArray, Network

UNIT_ROUNDOFF = {"float32": 2.0**-24, "float64": 2.0**-53}
"""Unit roundoff ``u`` of the dtypes whose rounding is bounded (round to nearest)."""
SUBNORMAL = {"float32": 2.0**-149, "float64": 2.0**-1074}
"""The smallest subnormal number: at least the absolute error of a rounded result below the normal range."""
FLOAT_MAX = {"float32": float(np.finfo(np.float32).max), "float64": float(np.finfo(np.float64).max)}
"""The largest finite number: a value beyond it is infinite, and no error bound holds."""


def gamma(k: int, u: float) -> float:
    """``gamma_k = k u / (1 - k u)``: relative error bound of a k-term sum or dot product."""
    ku = k * u
    if ku >= 0.5:
        return float("inf")
    return ku / (1.0 - ku)


@dataclass(frozen=True, eq=False)
class LayerRounding:
    """The floating-point chain the runtime evaluates for one Network layer."""

    abs_W: FloatArray
    """(out, in), elementwise ``>= |W|``: product of the chain's absolute matrices."""
    abs_b: FloatArray
    """(out,): the chain's absolute offsets."""
    gamma: float
    """Sum of the chain's relative error factors."""
    tiny: FloatArray | float = 0.0
    """(out,) or a scalar: the absolute error underflow can add in the chain."""
    peak: tuple[float, float] = (0.0, 0.0)
    """Any intermediate value of the chain is at most ``(peak[0] + peak[1] max(m_in))`` times the dtype's
    largest finite number."""


@dataclass(frozen=True, eq=False)
class RoundingModel:
    """The arithmetic a model file is deployed in, layer by layer (see the module docstring)."""

    dtype: str
    """Arithmetic of the runtime's input (``float32`` or ``float64``)."""
    input_u: float
    """Relative rounding of the input cast (the runtime receives ``x`` in ``dtype``)."""
    layers: tuple[LayerRounding, ...]
    input_tiny: float = 0.0
    """Absolute rounding of the input cast (a value below the dtype's normal range)."""

    @staticmethod
    def plain(net: Network, dtype: str = "float64") -> RoundingModel:
        """A runtime that evaluates ``net`` as written, layer by layer, in ``dtype``."""
        u, eta, top = UNIT_ROUNDOFF[dtype], SUBNORMAL[dtype], FLOAT_MAX[dtype]
        layers = []
        for layer in net.layers:
            abs_W, abs_b = np.abs(layer.W), np.abs(layer.b)
            with np.errstate(over="ignore"):  # an infinite peak: every box may overflow
                peak = (float(abs_b.max(initial=0.0)) / top, float(abs_W.sum(axis=1).max(initial=0.0)) / top)
            g = gamma(layer.in_dim + 1, u)
            layers.append(LayerRounding(abs_W, abs_b, g, 2 * layer.in_dim * eta, peak))
        cast = dtype != "float64"
        return RoundingModel(dtype, u if cast else 0.0, tuple(layers), eta if cast else 0.0)

    def plus(self, other: RoundingModel) -> RoundingModel:
        """One model bounding the sum of both errors (e.g. the deployed float32 plus our own float64)."""
        if len(self.layers) != len(other.layers):
            raise ValueError("rounding models of different depths cannot be combined")
        layers = tuple(
            LayerRounding(
                np.maximum(a.abs_W, b.abs_W),
                np.maximum(a.abs_b, b.abs_b),
                a.gamma + b.gamma,
                np.asarray(a.tiny) + np.asarray(b.tiny),
                (max(a.peak[0], b.peak[0]), max(a.peak[1], b.peak[1])),
            )  # fmt: skip
            for a, b in zip(self.layers, other.layers)
        )
        return RoundingModel(
            self.dtype, self.input_u + other.input_u, layers, self.input_tiny + other.input_tiny
        )

    def output_error(
        self,
        net: Network,
        lo: npt.ArrayLike,
        hi: npt.ArrayLike,
        pre: list[tuple[FloatArray, FloatArray]],
        tight: bool = True,
        per_layer: bool = True,
    ) -> FloatArray:
        """Per output, a bound on ``|runtime(x) - net(x)|`` for every ``x`` in ``[lo, hi]``.

        ``pre``: sound pre-activation bounds of ``net`` on the box(es) (``LayerBounds.pre``); ``lo``/``hi``
        one box (n,) or a batch (B, n). Per layer, the smaller of a crude forward bound (errors through
        ``abs_W``) and every earlier step's fresh error carried to that layer through the Jacobian of
        ``net`` (``_carried``; ``tight=False``: the forward bound alone, several times cheaper). Carrying
        to every hidden layer, not only to the outputs (``per_layer=False``: a backward pass per box
        instead of one per layer), keeps the crude bound from declaring ReLU phases unknown on deep nets,
        which would make the Jacobian as loose as the crude bound (benchmarks/rounding_bound.py).
        """
        lo = np.asarray(lo, dtype=np.float64)
        single = lo.ndim == 1
        _, totals = self.layer_errors(net, lo, hi, pre, tight, per_layer)
        return totals[-1][0] if single else totals[-1]

    def layer_errors(
        self, net: Network, lo: npt.ArrayLike, hi: npt.ArrayLike, pre: list[tuple[FloatArray, FloatArray]],
        tight: bool = True, per_layer: bool = True,
    ) -> tuple[list[FloatArray], list[FloatArray]]:  # fmt: skip
        """``output_error``'s steps, per box (B, n) arrays: ``fresh`` (the input cast's error, then each
        layer's own rounding: ``runtime z_k = W_k h_k' + b_k + delta_k``, ``|delta_k| <= fresh[k + 1]``) and
        ``totals`` (each layer's ``|runtime z_k - exact z_k|``, the outputs last); NaN read as inf."""
        lo2 = np.atleast_2d(np.asarray(lo, dtype=np.float64))
        hi2 = np.atleast_2d(np.asarray(hi, dtype=np.float64))
        pre2 = [(np.atleast_2d(a), np.atleast_2d(b)) for a, b in pre]
        with np.errstate(over="ignore", invalid="ignore"):
            fresh, totals = self._forward(lo2, hi2, pre2, net if tight else None, per_layer)
        clean = [[np.where(np.isnan(v), np.inf, v) for v in vs] for vs in (fresh, totals)]
        return clean[0], clean[1]

    def _forward(
        self, lo: FloatArray, hi: FloatArray, pre: list[tuple[FloatArray, FloatArray]], net: Network | None,
        per_layer: bool,
    ) -> tuple[list[FloatArray], list[FloatArray]]:  # fmt: skip
        """The errors, layer by layer: each step's fresh rounding error (input cast first), the
        pre-activation error it adds up to, and from that which ReLUs pass an error (slope 1), stop it (0)
        or may do either (the secant slope between runtime and exact value, anywhere in [0, 1])."""
        m = np.maximum(np.abs(lo), np.abs(hi))
        e = self.input_u * m + self.input_tiny
        e[m.max(axis=1, initial=0.0) >= FLOAT_MAX[self.dtype] / 2] = np.inf  # the input cast may overflow
        fresh = [e]
        m = m + e
        slopes: list[tuple[FloatArray, FloatArray]] = []
        totals: list[FloatArray] = []  # each hidden layer's pre-activation error bound
        for i, (rl, (z_lo, z_hi)) in enumerate(zip(self.layers, pre)):
            new = rl.gamma * (m @ rl.abs_W.T + rl.abs_b) + rl.tiny
            overflow = rl.peak[0] + rl.peak[1] * m.max(axis=1, initial=0.0) >= 0.5
            new[overflow] = np.inf
            fresh.append(new)
            e_z = e @ rl.abs_W.T + new
            e_z = np.where(np.isnan(e_z), np.inf, e_z)
            z_lo, z_hi = np.asarray(z_lo, dtype=np.float64), np.asarray(z_hi, dtype=np.float64)
            last = i == len(self.layers) - 1
            # layer 0's Jacobian is its W: no gain there; a layer too wide to carry to keeps the crude bound
            if net is not None and i > 0 and (last or (per_layer and carry_cost(net, i) <= CARRY_FLOPS)):
                carried = _carried(net, i, fresh, slopes, totals)
                e_z = np.minimum(e_z, np.where(np.isnan(carried), np.inf, carried))
            totals.append(e_z)
            if last:
                return fresh, totals
            dead = z_hi + e_z < 0  # runtime and exact value both clamp to 0
            alive = z_lo - e_z > 0  # both pass through unchanged
            slopes.append((np.where(alive, 1.0, 0.0), np.where(dead, 0.0, 1.0)))
            e = np.where(dead, 0.0, e_z)
            m = np.maximum(z_hi, 0.0) + e  # magnitude of the runtime's value (second-order term included)
        raise AssertionError("unreachable: a Network has at least one layer")


CARRY_FLOPS = 1 << 28
"""Most multiply-adds per box for carrying the error to one hidden layer (a 784-256x6 net's layers fit, a
2048-wide layer does not: it keeps the crude bound, as the checker does)."""


def carry_cost(net: Network, top: int) -> int:
    """Multiply-adds per box of the interval Jacobian pass from layer ``top`` down to the input."""
    n = net.layers[top].out_dim
    return sum(n * layer.in_dim * layer.out_dim for layer in net.layers[: top + 1])


def _carried(
    net: Network, top: int, fresh: list[FloatArray], slopes: list[tuple[FloatArray, FloatArray]],
    totals: list[FloatArray],
) -> FloatArray:  # fmt: skip
    """Layer ``top``'s pre-activation error bound: each step k <= top's fresh error carried to layer ``top``
    through the weights, two ways, the smaller kept per neuron (errors that cancel through the weights are
    not counted twice):

    - an interval Jacobian, each ReLU's secant slope in ``slopes`` (1 or 0 where both arithmetics agree on
      the phase, anywhere in [0, 1] else): keeps the correlation of paths through uncertain ReLUs (wide
      boxes, where many are);
    - a cut at each uncertain ReLU: its output moves by at most its input's error (``totals``, the bound
      already proved for that layer), which enters there as a fresh error, and the exact Jacobian through
      the ReLUs of known phase (leaf boxes and points of deep nets: no interval radius growing by ``|W|``
      per layer behind a few uncertain ReLUs).
    """
    B = fresh[0].shape[0]
    n = net.layers[top].out_dim
    Gc = np.broadcast_to(np.eye(n), (B, n, n)).copy()
    Gr = np.zeros_like(Gc)
    # with no uncertain ReLU the interval Jacobian is exact (no radius): the cut would repeat it
    cut = any(np.any((d_lo == 0) & (d_hi == 1)) for d_lo, d_hi in slopes[:top])
    G = Gc.copy() if cut else Gc  # the cut's exact Jacobian
    by_interval = fresh[top + 1].copy()  # layer top's own rounding
    by_cut = by_interval.copy()
    for k in range(top, -1, -1):
        W = net.layers[k].W
        Gc, Gr = Gc @ W, Gr @ np.abs(W)  # through layer k: now w.r.t. layer k's input
        if cut:
            G = G @ W
        if k > 0:  # the ReLU in front of layer k: slope 1 (kept), 0 (dropped) or anywhere in [0, 1]
            d_lo, d_hi = slopes[k - 1]
            uncertain = (d_lo == 0) & (d_hi == 1)
            free = uncertain[:, None, :]
            g_lo = np.where(free, np.minimum(Gc - Gr, 0.0), Gc - Gr)
            g_hi = np.where(free, np.maximum(Gc + Gr, 0.0), Gc + Gr)
            keep = d_hi[:, None, :]  # 0 where the neuron is off in both arithmetics
            Gc, Gr = (g_lo + g_hi) / 2 * keep, (g_hi - g_lo) / 2 * keep
            if cut:
                by_cut += np.einsum("boj,bj->bo", np.abs(G), np.where(uncertain, totals[k - 1], 0.0))
                G = G * d_lo[:, None, :]  # only where both pass the value on
        by_interval += np.einsum("boj,bj->bo", np.abs(Gc) + Gr, fresh[k])
        if cut:
            by_cut += np.einsum("boj,bj->bo", np.abs(G), fresh[k])
    if not cut:
        return np.where(np.isnan(by_interval), np.inf, by_interval)
    # 0 * inf (an overflowing error where a path carries nothing) is NaN: read as unbounded
    return np.minimum(*(np.where(np.isnan(v), np.inf, v) for v in (by_interval, by_cut)))
