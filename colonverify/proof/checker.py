"""The independent checker: a "holds" stands only if this module accepts its certificate.

It re-derives everything from the weights, the deployed arithmetic's description, the property and the
certificate, and imports nothing from the rest of colonverify. Per region of the property:

1. **Coverage.** The leaves tile the region's box (the bisection / phase-split tree is rebuilt).
2. **Each leaf's bound.** Per unsafe polytope ``{y : A y <= b}``: an upper bound of ``lam . (b - A f(x))``
   by backward substitution with the certificate's weights and slopes, on hidden bounds the checker
   computes itself. Every product carries Higham's ``gamma_n |A| |B|`` on its own float64 rounding, so
   each bound holds over the reals whatever order BLAS sums in.
3. **The deployed arithmetic.** The runtime's error on the leaf by the forward error bound
   (``colonverify.rounding``); a leaf where a value may overflow is rejected.
4. ``bound + |lam A| e_out < 0`` on every leaf and polytope.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from colonverify.proof.certificate import Certificate, RegionProof

U = 2.0**-53
"""Unit roundoff of the checker's own float64 arithmetic."""
FLOAT_MAX = {"float32": float(np.finfo(np.float32).max), "float64": float(np.finfo(np.float64).max)}
CHUNK_ELEMENTS = 1 << 22
"""Most float64 coefficients of one batch of leaves' backward pass (32 MiB)."""
CARRY_FLOPS = 1 << 28
"""Most multiply-adds per leaf and layer for carrying the rounding error to every hidden layer; a wider
network is checked with the error carried to its outputs only."""

Layers = Sequence[tuple[np.ndarray, np.ndarray]]
Regions = Sequence[tuple[np.ndarray, np.ndarray, Sequence[tuple[np.ndarray, np.ndarray]]]]


class Rejected(Exception):
    """The certificate does not prove the property; the message says where it fails."""


@dataclass(frozen=True)
class CheckReport:
    """The checker's answer: ``accepted``, why not, leaves checked, and the largest proved margin bound."""

    accepted: bool
    reason: str
    leaves: int
    worst: float
    seconds: float = 0.0


def _gamma(n: int) -> float:
    """A generous ``gamma_n`` (n-term dot product): also covers rounding in the error terms themselves."""
    return 2.0 * (n + 2) * U / (1.0 - 2.0 * (n + 2) * U)


def _up(v: np.ndarray) -> np.ndarray:
    """``v`` moved up past the rounding of the one operation that made it."""
    return v + 2 * U * np.abs(v) + 1e-300


def _down(v: np.ndarray) -> np.ndarray:
    """``v`` moved down past the rounding of the one operation that made it."""
    return v - 2 * U * np.abs(v) - 1e-300


def _digest(parts: list[Any]) -> str:
    h = hashlib.sha256()
    for p in parts:
        if isinstance(p, np.ndarray):
            a = np.ascontiguousarray(p, dtype=np.float64) + 0.0
            h.update(f"a{a.shape}".encode())
            h.update(a.tobytes())
        else:
            h.update(f"s{p!r};".encode())
    return h.hexdigest()


def network_digest(layers: Layers, deployed: Any) -> str:
    """SHA-256 of the weights and of the deployed arithmetic's description (what a proof is about)."""
    parts: list[Any] = ["net", len(layers)]
    for W, b in layers:
        parts += [np.asarray(W), np.asarray(b)]
    parts += [deployed.dtype, float(deployed.input_u), float(deployed.input_tiny)]
    for rl in deployed.layers:
        parts += [np.asarray(rl.abs_W), np.asarray(rl.abs_b), float(rl.gamma), np.asarray(rl.tiny, float)]
        parts += [float(rl.peak[0]), float(rl.peak[1])]
    return _digest(parts)


def property_digest(n_outputs: int, regions: Regions) -> str:
    """SHA-256 of a property's regions (boxes and unsafe polytopes)."""
    parts: list[Any] = ["prop", n_outputs, len(regions)]
    for lo, hi, polys in regions:
        parts += [np.asarray(lo), np.asarray(hi), len(polys)]
        for A, b in polys:
            parts += [np.asarray(A), np.asarray(b)]
    return _digest(parts)


def _affine_interval(
    W: np.ndarray, b: np.ndarray, l: np.ndarray, h: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Proved bounds of ``W v + b`` for ``l <= v <= h`` (B, n)."""
    Wp, Wn = np.maximum(W, 0.0), np.minimum(W, 0.0)
    up = h @ Wp.T + l @ Wn.T + b
    low = l @ Wp.T + h @ Wn.T + b
    err = _gamma(2 * W.shape[1] + 1) * (np.maximum(np.abs(l), np.abs(h)) @ np.abs(W).T + np.abs(b))
    err = err + 4 * U * (np.abs(up) + np.abs(low)) + 1e-300
    return low - err, up + err


@dataclass
class _Relax:
    """One hidden layer (B, n): proved bounds ``zl <= z <= zh`` and ``low z <= relu(z) <= up z + t``."""

    zl: np.ndarray
    zh: np.ndarray
    up: np.ndarray
    t: np.ndarray
    low: np.ndarray

    @property
    def free(self) -> np.ndarray:
        """Unstable neurons (the only ones whose lower slope is a choice)."""
        return (self.zl < 0) & (self.zh > 0)

    @property
    def zmag(self) -> np.ndarray:
        """Bounds ``|z|``."""
        return np.maximum(np.abs(self.zl), np.abs(self.zh))

    @property
    def amag(self) -> np.ndarray:
        """Bounds ``relu(z)`` (which is never negative)."""
        return np.maximum(self.zh, 0.0)

    def take(self, idx: np.ndarray) -> _Relax:
        """The lines of the boxes ``idx``."""
        return _Relax(self.zl[idx], self.zh[idx], self.up[idx], self.t[idx], self.low[idx])

    def with_slopes(self, alpha: np.ndarray) -> _Relax:
        """The same lines with the lower slopes of unstable neurons set to ``alpha`` (NaN: unchanged)."""
        low = np.where(self.free & ~np.isnan(alpha), alpha, self.low)
        return _Relax(self.zl, self.zh, self.up, self.t, low)


def _relax(zl: np.ndarray, zh: np.ndarray) -> _Relax:
    """CROWN's lines: the chord above an unstable neuron, slope 1 below if ``zh >= -zl`` else 0."""
    active, inactive = zl >= 0, zh <= 0
    free = ~active & ~inactive
    s = np.clip(np.where(free, zh / np.where(free, zh - zl, 1.0), 0.0), 0.0, 1.0)
    # the line s z + t is above relu at both ends of [zl, zh], hence (relu is convex) on all of it
    t = np.where(free, np.maximum(-s * zl, (1.0 - s) * zh) * (1 + 8 * U) + 1e-300, 0.0)
    up = np.where(active, 1.0, s)
    low = np.where(active, 1.0, np.where(free & (zh >= -zl), 1.0, 0.0))
    return _Relax(zl, zh, up, t, low)


def _upper(
    layers: Layers, top: int, lam: np.ndarray, const: np.ndarray, relax: list[_Relax], lo: np.ndarray,
    hi: np.ndarray, fresh: list[np.ndarray] | None = None, beta: list[np.ndarray] | None = None,
) -> np.ndarray:  # fmt: skip
    """Proved upper bound of ``lam . z_top + const`` over each box (lam (B, R, n_top), const (B, R)).

    With ``fresh``, of the deployed computation: each ``z_j`` (and the input) carries its own rounding
    error ``|eps_j| <= fresh[j + 1]`` (``fresh[0]``), which reaches the bound through ``|lam|``; ``relax``
    must then be sound for the deployed values. With ``beta`` (per hidden layer (B, n_k), the multiplier
    times the phase), ``beta . z_k`` is added at each hidden layer: on a leaf's domain each phase
    constraint makes it non-negative, so the bound still holds there (beta-CROWN)."""
    err = np.zeros_like(const)
    xmag = np.maximum(np.abs(lo), np.abs(hi))
    for j in range(top, -1, -1):
        W, b = layers[j]
        n_in = W.shape[1]
        mag = xmag if j == 0 else relax[j - 1].amag  # bounds |a_{j-1}|, what lam W multiplies
        abs_lam = np.abs(lam)
        if fresh is not None:
            err = err + np.einsum("brn,bn->br", abs_lam, fresh[j + 1])
        const = const + lam @ b
        err = err + _gamma(b.size) * (abs_lam @ np.abs(b)) + 2 * U * np.abs(const)
        err = err + _gamma(W.shape[0]) * np.einsum("brn,bn->br", abs_lam, mag @ np.abs(W).T)
        B, R, n = lam.shape
        lam = (lam.reshape(B * R, n) @ W).reshape(B, R, n_in)  # one GEMM for the whole batch
        if j == 0:
            break
        r = relax[j - 1]
        pos, neg = np.maximum(lam, 0.0), np.minimum(lam, 0.0)
        coef = pos * r.up[:, None, :] + neg * r.low[:, None, :]
        offset = np.einsum("brn,bn->br", pos, r.t)
        const = const + offset
        err = err + _gamma(n_in) * offset + 2 * U * np.abs(const)
        if beta is not None:
            coef = coef + beta[j - 1][:, None, :]
        err = err + 4 * U * np.einsum("brn,bn->br", np.abs(coef), r.zmag)
        lam = coef
    pos, neg = np.maximum(lam, 0.0), np.minimum(lam, 0.0)
    conc = np.einsum("brn,bn->br", pos, hi) + np.einsum("brn,bn->br", neg, lo)
    err = err + _gamma(2 * lo.shape[1]) * np.einsum("brn,bn->br", np.abs(lam), xmag)
    if fresh is not None:
        err = err + np.einsum("brn,bn->br", np.abs(lam), fresh[0])
    total = const + conc
    return total + (err * (1 + 1e-6) + 8 * U * (np.abs(const) + np.abs(conc)) + 1e-300)


def _row_interval(
    W: np.ndarray, b: np.ndarray, c: np.ndarray, const: np.ndarray, h_lo: np.ndarray, h_hi: np.ndarray,
    fresh: np.ndarray,
) -> np.ndarray:  # fmt: skip
    """Interval bound of ``c . (W h + b + eps) + const`` on ``[h_lo, h_hi]``, ``|eps| <= fresh`` (B,)."""
    v = c @ W
    cb = c @ b
    up = (np.maximum(v, 0.0) * h_hi + np.minimum(v, 0.0) * h_lo).sum(axis=1) + cb + const
    hmag = np.maximum(np.abs(h_lo), np.abs(h_hi))
    abs_c = np.abs(c)
    err = _gamma(W.shape[0]) * ((abs_c @ np.abs(W)) * hmag).sum(axis=1) + _gamma(b.size) * (abs_c @ np.abs(b))
    err = err + _gamma(2 * W.shape[1]) * (np.abs(v) * hmag).sum(axis=1) + (abs_c * fresh).sum(axis=1)
    return up + err * (1 + 1e-6) + 8 * U * (np.abs(up) + np.abs(cb) + np.abs(const)) + 1e-300


def _concretise(A: np.ndarray, c: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Proved upper bound of ``A x + c`` over each box (A (n, B, n_in), c (B, n))."""
    mid = (lo + hi) / 2  # x = mid + d with |d| <= rad, rad covering the rounding of mid and of itself
    rad = (hi - lo) / 2 + 2 * U * (np.abs(lo) + np.abs(hi))
    abs_A = np.abs(A)
    val = np.einsum("nbk,bk->bn", A, mid) + np.einsum("nbk,bk->bn", abs_A, rad) + c
    err = _gamma(2 * lo.shape[1] + 1) * (np.einsum("nbk,bk->bn", abs_A, np.abs(mid) + rad) + np.abs(c))
    return val + err * (1 + 1e-6) + 4 * U * np.abs(val) + 1e-300


class _Symbolic:
    """Forward symbolic intervals: per box ``L(x) <= z <= U(x)``, coefficients (n, B, n_in) and
    constants (B, n) that already hold their rounding."""

    def __init__(self, W: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        B = lo.shape[0]
        self.xmag = np.maximum(np.abs(lo), np.abs(hi))
        self.A_u = np.broadcast_to(W[:, None, :], (W.shape[0], B, W.shape[1]))
        self.A_l = self.A_u
        self.c_u = np.broadcast_to(b, (B, b.size)).copy()
        self.c_l = self.c_u.copy()

    def through(self, r: _Relax, W: np.ndarray, b: np.ndarray) -> None:
        """The functions of ``W relu(z) + b``, through the lines ``r`` of ``relu(z)``."""
        su, sl = self.A_u * r.up.T[:, :, None], self.A_l * r.low.T[:, :, None]  # h <= up U + t, h >= low L
        cu, cl = self.c_u * r.up + r.t, self.c_l * r.low
        # |error| of each new coefficient times |x|, and of each new constant (sums of n products, then
        # the half sum and half difference below)
        mag = np.einsum("nbk,bk->bn", np.abs(su) + np.abs(sl), self.xmag) + np.abs(cu) + np.abs(cl)
        err = _gamma(W.shape[1] + 6) * (mag @ np.abs(W).T) + _gamma(2) * np.abs(b)
        n, B, k = su.shape
        m = W.shape[0]
        # U' = W+ su + W- sl and L' = W+ sl + W- su from two products: U' + L' = W (su + sl) and
        # U' - L' = |W| (su - sl)
        total = (W @ (su + sl).reshape(n, B * k)).reshape(m, B, k)
        spread = (np.abs(W) @ (su - sl).reshape(n, B * k)).reshape(m, B, k)
        self.A_u, self.A_l = (total + spread) / 2, (total - spread) / 2
        c_total, c_spread = (cu + cl) @ W.T, (cu - cl) @ np.abs(W).T
        self.c_u = (c_total + c_spread) / 2 + b + err
        self.c_l = (c_total - c_spread) / 2 + b - err

    def bounds(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Proved bounds of the pre-activations over each box."""
        up = _concretise(self.A_u, self.c_u, lo, hi)
        return -_concretise(-self.A_l, -self.c_l, lo, hi), up


def _hidden(
    layers: Layers, lo: np.ndarray, hi: np.ndarray, refine: bool = True, sign: list[np.ndarray] | None = None,
    rows: tuple | None = None,
) -> list[_Relax]:  # fmt: skip
    """Each hidden layer's proved bounds on the boxes and CROWN's lines on them: the tightest of interval
    propagation, forward symbolic intervals and (``refine``, two ReLU layers deep or more) CROWN's
    backward substitution of the rows still unstable."""
    # with phases: the box's own bounds first (the certificate's rows were optimised there), then each
    # leaf's domain within them
    root = _hidden(layers, lo, hi, refine, None, rows) if sign is not None and rows is not None else None
    relax: list[_Relax] = []
    a_lo, a_hi = lo, hi
    sym: _Symbolic | None = None
    for k in range(len(layers) - 1):
        W, b = layers[k]
        zl, zh = _affine_interval(W, b, a_lo, a_hi)
        if sym is None:
            sym = _Symbolic(W, b, lo, hi)
        else:
            sym.through(relax[-1], W, b)
            s_lo, s_hi = sym.bounds(lo, hi)
            zl, zh = np.maximum(zl, s_lo), np.minimum(zh, s_hi)
        # one ReLU layer deep, CROWN substitutes the same lines as the symbolic intervals: nothing to gain
        if k > 1 and refine:  # CROWN on each box's rows still unstable
            zl, zh = _refine(layers, k, relax, lo, hi, zl, zh)
        if root is not None:
            zl, zh = np.maximum(zl, root[k].zl), np.minimum(zh, root[k].zh)
        elif rows is not None and rows[k][0].size:  # the certificate's optimised rows, re-derived
            zl, zh = _optimised_rows(layers, k, rows[k], relax, lo, hi, zl, zh)
        if sign is not None:  # on the leaf's domain a phase clamps its neuron's bounds at 0
            zl = np.where(sign[k] > 0, np.maximum(zl, 0.0), zl)
            zh = np.where(sign[k] < 0, np.minimum(zh, 0.0), zh)
        relax.append(_relax(zl, zh))
        a_lo, a_hi = np.maximum(zl, 0.0), np.maximum(zh, 0.0)
    return relax


REFINE_BLOCK = 1 << 16
"""Coefficients per block of ``_refine``'s backward passes (512 KiB: the block stays in a core's cache)."""


def _refine(
    layers: Layers, k: int, relax: list[_Relax], lo: np.ndarray, hi: np.ndarray, zl: np.ndarray,
    zh: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Layer ``k``'s bounds tightened by CROWN on each box's unstable rows, boxes with as many unstable
    neurons side by side (each block pads its rows to its own largest count) in cache-sized blocks."""
    free = (zl < 0) & (zh > 0)
    counts = free.sum(axis=1)
    widest = max(W.shape[1] for W, _ in layers[: k + 1])
    order = np.argsort(counts, kind="stable")
    zl, zh = zl.copy(), zh.copy()
    start = 0
    while start < order.size:
        stop = start + 1
        while stop < order.size and (stop - start + 1) * 2 * counts[order[stop]] * widest <= REFINE_BLOCK:
            stop += 1
        blk = order[start:stop]
        start = stop
        R = int(counts[blk].max(initial=0))
        if R == 0:
            continue
        B = blk.size
        which = np.argsort(~free[blk], axis=1, kind="stable")[:, :R]  # each box's unstable neurons first
        bi, ri = np.nonzero(np.arange(R)[None, :] < counts[blk][:, None])
        unit = np.zeros((B, 2 * R, layers[k][0].shape[0]))
        unit[bi, ri, which[bi, ri]] = 1.0
        unit[bi, R + ri, which[bi, ri]] = -1.0
        up = _upper(layers, k, unit, np.zeros((B, 2 * R)), [r.take(blk) for r in relax], lo[blk], hi[blk])
        sel = (blk[bi], which[bi, ri])
        zh[sel] = np.minimum(zh[sel], up[bi, ri])
        zl[sel] = np.maximum(zl[sel], -up[bi, R + ri])
    return zl, zh


def _optimised_rows(
    layers: Layers, k: int, rows: tuple, relax: list[_Relax], lo: np.ndarray, hi: np.ndarray, zl: np.ndarray,
    zh: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """Layer ``k``'s bounds intersected with each certificate row's: the bound of ``side * z_j`` by a
    backward pass with the row's own lower slopes for the layers before (any slopes are sound)."""
    neurons, sides, slopes = rows
    B, R = lo.shape[0], neurons.size
    box, rr = np.repeat(np.arange(B), R), np.tile(np.arange(R), B)
    lam = np.zeros((B * R, 1, layers[k][0].shape[0]))
    lam[np.arange(B * R), 0, neurons[rr]] = sides[rr]
    lines = [relax[i].take(box).with_slopes(slopes[i][rr]) for i in range(k)]
    up = _upper(layers, k, lam, np.zeros((B * R, 1)), lines, lo[box], hi[box])[:, 0].reshape(B, R)
    zl, zh = zl.copy(), zh.copy()
    top, bottom = sides > 0, sides < 0
    zh[:, neurons[top]] = np.minimum(zh[:, neurons[top]], up[:, top])
    zl[:, neurons[bottom]] = np.maximum(zl[:, neurons[bottom]], -up[:, bottom])
    return zl, zh


def _deployed(
    deployed: Any, lo: np.ndarray, hi: np.ndarray, relax: list[_Relax], layers: Layers | None = None
) -> tuple[list, list]:
    """Per box: each step's own rounding error (the input cast, then every layer's chain) and each
    pre-activation's total error (runtime against exact value, hidden layers then the outputs), by the
    forward error bound, and with ``layers`` also by the earlier steps' errors carried to each layer
    through the interval Jacobian (``_output_error``), the smaller kept; inf where a value may overflow."""
    top = FLOAT_MAX[deployed.dtype]
    m = np.maximum(np.abs(lo), np.abs(hi))
    e = deployed.input_u * m + deployed.input_tiny
    e[m.max(axis=1) >= top / 2] = np.inf
    fresh: list[np.ndarray] = [e * (1 + 1e-9)]
    total: list[np.ndarray] = []
    m = m + e
    for i, rl in enumerate(deployed.layers):
        abs_W = np.asarray(rl.abs_W, dtype=np.float64)
        new = rl.gamma * (m @ abs_W.T + np.asarray(rl.abs_b, dtype=np.float64)) + rl.tiny
        new[rl.peak[0] + rl.peak[1] * m.max(axis=1) >= 0.5] = np.inf
        fresh.append(np.where(np.isnan(new), np.inf, new) * (1 + 1e-9))
        e_z = e @ abs_W.T + fresh[-1]
        e_z = np.where(np.isnan(e_z), np.inf, e_z) * (1 + 1e-9)
        if layers is not None and i > 0:
            carried = _output_error(layers, fresh, total, relax, top=i)
            e_z = np.minimum(e_z, np.where(np.isnan(carried), np.inf, carried))
        total.append(e_z)
        if i == len(deployed.layers) - 1:
            return fresh, total
        dead = relax[i].zh + e_z < 0  # exact and runtime value both below 0: both give 0
        e = np.where(dead, 0.0, e_z)
        m = relax[i].amag + e
    raise Rejected("the deployed arithmetic has no layers")


def _carry_cost(layers: Layers) -> int:
    """Multiply-adds per leaf of the most expensive per-layer carrying pass (the top hidden layer's)."""
    top = len(layers) - 2
    return sum(layers[top][0].shape[0] * W.shape[0] * W.shape[1] for W, _ in layers[: top + 1])


def _output_error(
    layers: Layers, fresh: list, total: list, base: list[_Relax], top: int | None = None
) -> np.ndarray:
    """Per box and output (of layer ``top``: the last by default), ``|runtime(x) - f(x)|`` bounded by each
    step's own error carried there through the weights, the smaller of two bounds per output: (1) an
    interval Jacobian, per ReLU the slope of the secant between the exact and the runtime value (1 where
    both are positive, 0 where both are negative, else anywhere in [0, 1]); (2) the exact Jacobian through
    the ReLUs where both values agree on the phase, each other ReLU's output moving by at most its input's
    error (``total``), added there as a fresh error. ``total`` must bound the errors of the layers below
    ``top``."""
    top = len(layers) - 1 if top is None else top
    B, m = fresh[top + 1].shape
    Gc = np.broadcast_to(np.eye(m), (B, m, m)).copy()
    Gr = np.zeros_like(Gc)
    Jc, Jr = Gc.copy(), Gr.copy()  # (2): the Jacobian and the radius of this checker's own rounding
    err = fresh[top + 1].copy()
    cut = err.copy()
    # (2) equals (1) where every ReLU's side is known in both arithmetics: then only (1) is computed
    unsure_any = any(np.any(~(base[k].zl - total[k] > 0) & ~(base[k].zh + total[k] < 0)) for k in range(top))
    for k in range(top, -1, -1):
        W = layers[k][0]
        absW = np.abs(W)
        rounding = _gamma(W.shape[0]) * ((np.abs(Gc) + Gr) @ absW)
        Gc, Gr = Gc @ W, Gr @ absW + rounding
        if unsure_any:
            rounding = _gamma(W.shape[0]) * ((np.abs(Jc) + Jr) @ absW)
            Jc, Jr = Jc @ W, Jr @ absW + rounding
        if k > 0:  # the ReLU in front of layer k
            r, e = base[k - 1], total[k - 1]
            alive = (r.zl - e > 0)[:, None, :]
            dead = (r.zh + e < 0)[:, None, :]
            g_lo, g_hi = Gc - Gr, Gc + Gr
            g_lo = np.where(alive, g_lo, np.minimum(g_lo, 0.0))
            g_hi = np.where(alive, g_hi, np.maximum(g_hi, 0.0))
            g_lo, g_hi = np.where(dead, 0.0, g_lo), np.where(dead, 0.0, g_hi)
            Gc, Gr = (g_lo + g_hi) / 2, (g_hi - g_lo) / 2 + 2 * U * (np.abs(g_lo) + np.abs(g_hi))
            if unsure_any:
                unsure = ~alive & ~dead
                cut = cut + np.einsum("bon,bn->bo", np.abs(Jc) + Jr, np.where(unsure[:, 0, :], e, 0.0))
                Jc, Jr = np.where(alive, Jc, 0.0), np.where(alive, Jr, 0.0)
        err = err + np.einsum("bon,bn->bo", np.abs(Gc) + Gr, fresh[k])
        if unsure_any:
            cut = cut + np.einsum("bon,bn->bo", np.abs(Jc) + Jr, fresh[k])
        else:
            cut = err
    err, cut = (np.where(np.isnan(v), np.inf, v) for v in (err, cut))  # 0 * inf: unbounded
    return np.minimum(err, cut) * (1 + 1e-9)


def _coverage(
    box_lo: np.ndarray, box_hi: np.ndarray, lo: np.ndarray, hi: np.ndarray, sign: np.ndarray
) -> None:
    """Raise unless the leaves (boxes ``lo``/``hi`` (L, n), phases ``sign`` (L, N)) cover the box: the
    checker rebuilds the tree, each node split at the midpoint of one input or on the phase of one neuron
    (``z >= 0`` or ``z <= 0``: together every input), every leaf inside one child, both children
    non-empty, down to nodes that are exactly one leaf."""
    if np.any(lo < box_lo) or np.any(hi > box_hi) or np.any(lo > hi):
        raise Rejected("a leaf box is empty or leaves the region's box")
    if np.any(np.abs(sign) > 1):
        raise Rejected("a phase is not +1, -1 or 0")
    stack = [(box_lo, box_hi, np.zeros(sign.shape[1], dtype=np.int8), np.arange(lo.shape[0]))]
    while stack:
        n_lo, n_hi, n_sign, idx = stack.pop()
        where = ((n_lo + n_hi) / 2).round(6).tolist()
        if idx.size == 0:
            raise Rejected(f"part of the region is covered by no leaf (in the box around {where})")
        if idx.size == 1 and np.array_equal(lo[idx[0]], n_lo) and np.array_equal(hi[idx[0]], n_hi):
            if np.array_equal(sign[idx[0]], n_sign):
                continue
        mid = (n_lo + n_hi) / 2
        left, right = hi[idx] <= mid, lo[idx] >= mid
        ok = (left | right).all(axis=0) & (n_lo < mid) & (mid < n_hi) & left.any(axis=0) & ~left.all(axis=0)
        dims = np.flatnonzero(ok)
        if dims.size:
            d = int(dims[0])
            go_left = left[:, d]
            l_hi, r_lo = n_hi.copy(), n_lo.copy()
            l_hi[d] = r_lo[d] = mid[d]
            stack += [(n_lo, l_hi, n_sign, idx[go_left]), (r_lo, n_hi, n_sign, idx[~go_left])]
            continue
        s_idx = sign[idx]
        free = (
            (n_sign == 0) & np.all(s_idx != 0, axis=0) & np.any(s_idx > 0, axis=0) & np.any(s_idx < 0, axis=0)
        )
        neurons = np.flatnonzero(free)
        if neurons.size == 0:
            one_side = ((left.all(axis=0) | right.all(axis=0)) & (n_lo < mid) & (mid < n_hi)).any()
            if one_side or idx.size == 1:
                raise Rejected(f"part of the region is covered by no leaf (in the box around {where})")
            raise Rejected(
                f"leaf domains overlap or do not follow bisections or phase splits (around {where})"
            )
        j = int(neurons[0])
        for phase in (1, -1):
            child = n_sign.copy()
            child[j] = phase
            stack.append((n_lo, n_hi, child, idx[s_idx[:, j] == phase]))


def _check_region(layers: Layers, deployed: Any, n_in: int, polys: list, proof: RegionProof) -> float:
    """The largest proved deployed bound over a proof's leaves (raises ``Rejected`` if one is >= 0)."""
    hidden = [W.shape[0] for W, _ in layers[:-1]]
    L = proof.n_leaves
    if proof.lo.shape != (L, n_in) or proof.hi.shape != (L, n_in) or L == 0:
        raise Rejected(f"leaf boxes must be (leaves, {n_in}) arrays")
    if len(proof.lam) != len(polys) or len(proof.alpha) != len(polys):
        raise Rejected(f"a proof per unsafe polytope is needed ({len(polys)}), got {len(proof.lam)}")
    for (A, _), lam, alphas in zip(polys, proof.lam, proof.alpha):
        if A.shape[0] == 0:
            raise Rejected("an unsafe set is the whole output space")
        if lam.shape != (L, A.shape[0]) or not np.all(np.isfinite(lam)) or np.any(lam < 0):
            raise Rejected("row weights must be finite, non-negative, one row per leaf")
        if len(alphas) != len(hidden) or any(a.shape != (L, n) for a, n in zip(alphas, hidden)):
            raise Rejected("slopes must give every hidden neuron of every leaf")
        if any(np.any((a < 0) | (a > 1)) for a in alphas):  # NaN compares false: adaptive
            raise Rejected("a lower ReLU slope outside [0, 1]")
    if (proof.sign is None) != (proof.beta is None):
        raise Rejected("phases and their multipliers come together")
    if proof.sign is not None and proof.beta is not None:
        if len(proof.sign) != len(hidden) or any(sg.shape != (L, n) for sg, n in zip(proof.sign, hidden)):
            raise Rejected("phases must give every hidden neuron of every leaf")
        for betas in proof.beta:
            if len(betas) != len(hidden) or any(bt.shape != (L, n) for bt, n in zip(betas, hidden)):
                raise Rejected("multipliers must give every hidden neuron of every leaf")
            if not all(np.all(np.isfinite(bt)) and np.all(bt >= 0) for bt in betas):
                raise Rejected("a phase multiplier is negative or not finite")
        if len(proof.beta) != len(polys):
            raise Rejected("multipliers per unsafe polytope are needed")
    if proof.rows is not None:
        if len(proof.rows) != len(hidden):
            raise Rejected("optimised rows must be given per hidden layer")
        for k, (neurons, sides, slopes) in enumerate(proof.rows):
            R = neurons.shape[0] if neurons.ndim == 1 else -1
            if R < 0 or sides.shape != (R,) or np.any(np.abs(sides) != 1) or len(slopes) != k:
                raise Rejected(f"optimised rows of hidden layer {k} are malformed")
            if R and (neurons.min() < 0 or neurons.max() >= hidden[k]):
                raise Rejected(f"an optimised row names no neuron of hidden layer {k}")
            for i, a in enumerate(slopes):
                if a.shape != (R, hidden[i]) or np.any((a < 0) | (a > 1)):
                    raise Rejected(f"an optimised row's slopes of layer {i} are malformed or outside [0, 1]")
    # coverage is checked by the caller, over every proof of the same region and unsafe set
    if len(deployed.layers) != len(layers):
        raise Rejected("the deployed arithmetic does not describe this network's layers")
    widest = max(W.shape[0] * W.shape[1] for W, _ in layers)
    step = max(1, CHUNK_ELEMENTS // (2 * widest))
    bounds = np.empty((L, len(polys)))
    # interval hidden bounds first (cheap); CROWN on the hidden rows only for the leaves that need it, then
    # for those still not proved the rounding carried layer by layer (a backward pass per layer)
    todo = np.arange(L)
    stages = [(False, False, False)]
    if len(layers) >= 4:  # CROWN refines from the third hidden layer on
        stages.append((True, False, False))
    if len(layers) >= 3 and _carry_cost(layers) <= CARRY_FLOPS:  # no gain below the second hidden layer
        stages.append((stages[-1][0], True, False))
    if len(layers) >= 3:  # the runtime's own hidden bounds on the leaves' hull, derived once
        stages.append((stages[-1][0], stages[-1][1], True))
    runtime = None
    for refine, carry, on_hull in stages:
        if on_hull:
            hull_lo, hull_hi = proof.lo.min(axis=0)[None], proof.hi.max(axis=0)[None]
            runtime = _runtime_hidden(layers, deployed, hull_lo, hull_hi, proof.rows)
            if runtime is None:
                break
        for s in range(0, todo.size, step):
            idx = todo[s : s + step]
            bounds[idx] = _leaf_bounds(layers, deployed, proof, idx, polys, refine, carry, runtime)
        todo = np.flatnonzero(~np.all(bounds < 0, axis=1))
        if todo.size == 0:
            break
    if todo.size:
        i, p = int(todo[0]), int(np.argmax(bounds[todo[0]]))
        why = (
            "a value may overflow there"
            if not np.isfinite(bounds[i, p])
            else f"its bound is {bounds[i, p]:.3g}"
        )
        raise Rejected(f"leaf {i} is not proved for unsafe set {p}: {why}, not below 0")
    # in margin units: a bound on ``lam . s`` over the sum of the weights bounds the smallest slack (any
    # positive scale of ``lam`` proves the same, and would scale the number reported)
    weight = np.stack([lam.sum(axis=1) for lam in proof.lam], axis=1)
    return float(np.where(weight > 0, bounds / np.where(weight > 0, weight, 1.0), bounds).max())


def _runtime_hidden(
    layers: Layers, deployed: Any, lo: np.ndarray, hi: np.ndarray, rows: tuple | None
) -> list[tuple[np.ndarray, np.ndarray]] | None:
    """Proved bounds of the runtime's hidden pre-activations on one box (1, n), per layer: the exact ones
    widened by their error, each neuron still unstable then re-bounded by backward substitution of the
    deployed computation (``_upper`` with every step's own error) on the layers below; None where a value
    may overflow. They hold on every box within this one, whatever a leaf's phases (they bound the runtime's
    values, not the exact network's)."""
    base = _hidden(layers, lo, hi, True, None, rows)
    fresh, total = _deployed(deployed, lo, hi, base, layers if _carry_cost(layers) <= CARRY_FLOPS else None)
    if not all(np.all(np.isfinite(v)) for v in fresh + total):
        return None
    out: list[tuple[np.ndarray, np.ndarray]] = []
    wide: list[_Relax] = []
    for k in range(len(layers) - 1):
        zl, zh = _down(base[k].zl - total[k]), _up(base[k].zh + total[k])
        n = layers[k][0].shape[0]
        todo = np.flatnonzero((zl[0] < 0) & (zh[0] > 0)) if k > 0 else np.zeros(0, dtype=np.int64)
        for start in range(0, todo.size, 128):
            j = todo[start : start + 128]
            R = j.size
            lam = np.zeros((1, 2 * R, n))
            lam[0, np.arange(R), j] = 1.0
            lam[0, R + np.arange(R), j] = -1.0
            up = _upper(layers, k, lam, np.zeros((1, 2 * R)), wide, lo, hi, fresh)[0]
            zh[0, j] = np.minimum(zh[0, j], up[:R])
            zl[0, j] = np.maximum(zl[0, j], -up[R:])
        out.append((zl, zh))
        wide.append(_relax(zl, zh))
    return out


def _leaf_bounds(
    layers: Layers, deployed: Any, proof: RegionProof, idx: np.ndarray, polys, refine: bool, carry: bool,
    runtime: list[tuple[np.ndarray, np.ndarray]] | None = None,
) -> np.ndarray:  # fmt: skip
    """Per leaf ``idx`` and polytope, the proved upper bound of ``lam . (b - A y)`` for the deployed model
    (with ``runtime``, the runtime's hidden bounds on a box holding every leaf, ``_runtime_hidden``)."""
    lo, hi = proof.lo[idx], proof.hi[idx]
    sign = None if proof.sign is None else [np.asarray(sg[idx], dtype=np.float64) for sg in proof.sign]
    base = _hidden(layers, lo, hi, refine, sign, proof.rows)
    empty = np.zeros(idx.size, dtype=bool)  # the phases leave no input: nothing to prove there
    for r in base:
        empty |= np.any(r.zl > r.zh, axis=1)
    fresh, total = _deployed(deployed, lo, hi, base, layers if carry else None)
    finite = np.all(np.isfinite(np.concatenate(fresh, axis=1)), axis=1)
    fresh = [np.where(finite[:, None], f, 0.0) for f in fresh]
    total = [np.where(finite[:, None], e, 0.0) for e in total]
    # two proved bounds of the deployed margin, the smaller kept: (1) every step's rounding carried
    # through the bound's own backward pass, on lines that hold for the runtime's values (good for shallow
    # nets); (2) the exact network's bound plus the output error (deep nets, whose forward error bound
    # widens the lines too much)
    e_out = np.minimum(total[-1], _output_error(layers, fresh, total, base))
    total = total[:-1]
    # the deployed pre-activations lie within their error of the exact ones: the lines must hold there
    ok = finite[:, None]
    wide_lo = [np.where(ok, _down(r.zl - e), -1.0) for r, e in zip(base, total)]
    wide_hi = [np.where(ok, _up(r.zh + e), 1.0) for r, e in zip(base, total)]
    if runtime is not None:
        wide_lo = [np.maximum(w, r_lo) for w, (r_lo, _) in zip(wide_lo, runtime)]
        wide_hi = [np.minimum(w, r_hi) for w, (_, r_hi) in zip(wide_hi, runtime)]
    wide = [_relax(zl, zh) for zl, zh in zip(wide_lo, wide_hi)]
    W_L, b_L = layers[-1]
    top = len(layers) - 1
    h_lo, h_hi = (
        (np.maximum(wide[-1].zl, 0.0), wide[-1].amag) if wide else (_down(lo - fresh[0]), _up(hi + fresh[0]))
    )
    y_lo, y_hi = _affine_interval(W_L, b_L, h_lo, h_hi)
    ymag = np.maximum(np.abs(y_lo), np.abs(y_hi)) + fresh[-1]
    out = np.empty((idx.size, len(polys)))
    for p, ((A, b), lam_all, alphas) in enumerate(zip(polys, proof.lam, proof.alpha)):
        lam = lam_all[idx]
        relax = [r.with_slopes(a[idx]) for r, a in zip(wide, alphas)]
        c = -(lam @ A)  # the row: lam . (b - A y) = c . y + lam . b
        const = lam @ b
        row, row_const = c[:, None, :], const[:, None]
        slack = _gamma(A.shape[0]) * ((lam @ np.abs(A)) * ymag).sum(axis=1)
        slack += _gamma(A.shape[0]) * (lam @ np.abs(b)) + 4 * U * np.abs(const)
        beta = None if sign is None or proof.beta is None else [
            sg * bt[idx] for sg, bt in zip(sign, proof.beta[p])
        ]  # fmt: skip
        ub = _upper(layers, top, row, row_const, relax, lo, hi, fresh, beta)[:, 0]
        if beta is not None:  # a phase holds for the exact value; the runtime's is within its error of it
            ub = _up(ub + sum((np.abs(bt) * e).sum(axis=1) for bt, e in zip(beta, total)) * (1 + 1e-9))
        ub = np.minimum(ub, _row_interval(W_L, b_L, c, const, h_lo, h_hi, fresh[-1]))
        exact = [r.with_slopes(a[idx]) for r, a in zip(base, alphas)]
        ub_exact = _upper(layers, top, row, row_const, exact, lo, hi, None, beta)[:, 0]
        e_lo, e_hi = (np.maximum(base[-1].zl, 0.0), base[-1].amag) if base else (lo, hi)
        zero = np.zeros_like(fresh[-1])
        ub_exact = np.minimum(ub_exact, _row_interval(W_L, b_L, c, const, e_lo, e_hi, zero))
        moved = (np.abs(c) + _gamma(A.shape[0]) * (lam @ np.abs(A))) * e_out  # |c_true| |y' - y|
        ub = np.minimum(ub, _up(ub_exact + moved.sum(axis=1))) + slack
        out[:, p] = np.where(finite & ~np.isnan(ub), ub + 4 * U * np.abs(ub), np.inf)
    out[empty] = -np.inf
    return out


def check_certificate(
    layers: Layers, deployed: Any, n_outputs: int, regions: Regions, cert: Certificate
) -> CheckReport:
    """Check ``cert`` against the network ``layers`` (float64 ``(W, b)`` pairs, a ReLU between), its
    deployed arithmetic ``deployed`` (``dtype``, ``input_u``, ``input_tiny``, per layer ``abs_W``,
    ``abs_b``, ``gamma``, ``tiny``, ``peak``) and the property ``regions`` (box, unsafe ``(A, b)``)."""
    layers = [(np.asarray(W, dtype=np.float64), np.asarray(b, dtype=np.float64)) for W, b in layers]
    start = time.perf_counter()
    try:
        if cert.network != network_digest(layers, deployed):
            raise Rejected("the certificate is for another network")
        if cert.property != property_digest(n_outputs, regions):
            raise Rejected("the certificate is for another property")
        worst = -np.inf
        covered: list[set[int]] = [set() for _ in regions]
        leaves: dict[tuple[int, int], list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
        n_hidden = sum(W.shape[0] for W, _ in layers[:-1])
        for i, proof in enumerate(cert.regions):
            r = proof.region if proof.region >= 0 else i
            if r >= len(regions):
                raise Rejected(f"a proof names region {r}; the property has {len(regions)}")
            lo, _, all_polys = regions[r]
            which = list(range(len(all_polys))) if proof.polys is None else list(proof.polys)
            if any(not 0 <= p < len(all_polys) for p in which) or len(set(which)) != len(which):
                raise Rejected(f"a proof names unsafe sets {which} of region {r}, which has {len(all_polys)}")
            polys = [(np.asarray(all_polys[p][0], float), np.asarray(all_polys[p][1], float)) for p in which]
            with np.errstate(over="ignore", invalid="ignore"):
                worst = max(worst, _check_region(layers, deployed, np.asarray(lo, float).size, polys, proof))
            covered[r] |= set(which)
            signs = np.zeros((proof.n_leaves, n_hidden), dtype=np.int8)
            if proof.sign:
                signs = np.concatenate(proof.sign, axis=1)
            for p in which:
                leaves.setdefault((r, p), []).append((proof.lo, proof.hi, signs))
        for r, (lo, hi, all_polys) in enumerate(regions):
            if covered[r] != set(range(len(all_polys))):
                missing = sorted(set(range(len(all_polys))) - covered[r])
                raise Rejected(f"region {r}: no proof for unsafe set(s) {missing}")
            for p in range(len(all_polys)):  # the leaves of all proofs of this unsafe set cover the box
                parts = leaves[(r, p)]
                lo_l, hi_l, sg_l = (np.concatenate([part[j] for part in parts]) for j in range(3))
                _coverage(np.asarray(lo, float), np.asarray(hi, float), lo_l, hi_l, sg_l)
        return CheckReport(True, "", cert.n_leaves, worst, time.perf_counter() - start)
    except Rejected as e:
        return CheckReport(False, str(e), cert.n_leaves, np.inf, time.perf_counter() - start)
    except (ValueError, TypeError, IndexError, KeyError, AttributeError) as e:  # arrays of the wrong make
        why = f"the certificate is malformed ({type(e).__name__}: {e})"
        return CheckReport(False, why, cert.n_leaves, np.inf, time.perf_counter() - start)
