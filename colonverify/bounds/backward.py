"""Backward (CROWN) bounds under ReLU split constraints, with optimised slopes and multipliers (beta-CROWN).

A *domain* is the input box plus phases ``sign_j z_j >= 0`` on some hidden neurons (+1 active, -1
inactive). Over a domain we bound ``sup lambda . s(x)`` (``s`` the outputs, ``lambda`` on the simplex):
a negative bound proves no input of the domain makes every ``s_k`` non-negative. Each phase enters with
a multiplier ``beta >= 0`` (Wang et al., beta-CROWN, NeurIPS 2021); ``lo``/``hi`` must be sound on the
domain. Every ``alpha``, ``beta``, ``lambda`` gives a sound bound, so projected Adam optimises them and
keeps the smallest value seen; the gradient is read off the relaxed forward pass of the maximising
vertex (Danskin's theorem), with no autodiff.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from colonverify.bounds.relu import ReluRelaxation, relu_relaxation, unstable
from colonverify.bounds.substitution import relaxed_forward, substitute
from colonverify.network import Affine, FloatArray, Network


class Expiring(Protocol):
    """Anything with ``expired()`` (``verify.common.Deadline``): the optimisers stop when it says so."""

    def expired(self) -> bool: ...


@dataclass(eq=False)
class Domains:
    """A batch of D domains of one input box, as per-hidden-layer (D, n_k) arrays.

    ``sign`` is +1 / -1 for a neuron split active / inactive, 0 otherwise; ``alpha``/``beta`` are the
    current slopes and multipliers; ``theta`` (D, m) parametrises ``lambda`` by softmax (``-inf``: output
    not used). ``lam``, if given, replaces ``softmax(theta)`` for the next backward pass only.
    """

    lo: list[FloatArray]
    hi: list[FloatArray]
    sign: list[np.ndarray]
    alpha: list[FloatArray]
    beta: list[FloatArray]
    theta: FloatArray
    lam: FloatArray | None = None

    def __len__(self) -> int:
        return int(self.theta.shape[0])

    def take(self, idx: np.ndarray) -> Domains:
        """The domains at ``idx`` (copies)."""
        layered = {name: [a[idx] for a in getattr(self, name)] for name in _LAYERED}
        return Domains(**layered, theta=self.theta[idx], lam=None if self.lam is None else self.lam[idx])

    @staticmethod
    def concat(parts: list[Domains]) -> Domains:
        """One batch from several (their ``lam`` is dropped: every domain is back on ``softmax(theta)``)."""
        layered = {f: [np.concatenate(k) for k in zip(*(getattr(p, f) for p in parts))] for f in _LAYERED}
        return Domains(**layered, theta=np.concatenate([p.theta for p in parts]), lam=None)


_LAYERED = ("lo", "hi", "sign", "alpha", "beta")  # the fields of Domains with one array per hidden layer


@dataclass(frozen=True, eq=False)
class BackwardResult:
    """One backward pass over a batch: the bound, its maximising vertex, and what branching needs."""

    bound: FloatArray
    """(D,): a sound upper bound of ``sup lambda . s`` over each domain."""
    x_star: FloatArray
    """(D, n_in): the box vertex where the linear bound is attained (a falsification candidate)."""
    mu: list[FloatArray]
    """Per hidden layer, (D, n_k): the coefficient of each ReLU output ``h`` in the bound."""
    grad_alpha: list[FloatArray]
    grad_beta: list[FloatArray]
    """Per hidden layer; empty when no domain of the batch has a split."""
    grad_theta: FloatArray


def lambda_weights(theta: FloatArray) -> FloatArray:
    """``lambda = softmax(theta)`` per row (``-inf`` entries get weight 0)."""
    e = np.exp(theta - theta.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def _lines(dom: Domains) -> tuple[list[ReluRelaxation], list[np.ndarray]]:
    """Each layer's relaxation under the domains' splits and current slopes, and its free neurons."""
    relax = [relu_relaxation(lo, hi, a, s) for lo, hi, a, s in zip(dom.lo, dom.hi, dom.alpha, dom.sign)]
    free = [unstable(lo, hi) & (s == 0) for lo, hi, s in zip(dom.lo, dom.hi, dom.sign)]
    return relax, free


def _bound(
    net: Network, dom: Domains, relax: list[ReluRelaxation], free: list[np.ndarray], split: bool,
    x_lo: FloatArray, x_hi: FloatArray,
) -> BackwardResult:  # fmt: skip
    """One backward substitution with ``relax`` (and ``sign * beta`` on ``z`` where ``split``), the bound
    at the maximising vertex, and the gradients from the relaxed forward pass of that vertex."""
    last = net.layers[-1]
    lam = lambda_weights(dom.theta) if dom.lam is None else dom.lam
    z_terms = [s * b for s, b in zip(dom.sign, dom.beta)] if split else None
    sub = substitute(net, len(relax), relax, lam @ last.W, lam @ last.b, z_terms, keep=True)
    x_star = np.where(sub.coef >= 0, x_hi, x_lo)
    bound = sub.const + np.einsum("dn,dn->d", sub.coef, x_star)
    z_hats, s_hat = relaxed_forward(net, relax, sub.mus, x_star)
    grad_alpha = [np.where(f, np.minimum(mu, 0.0) * z, 0.0) for f, mu, z in zip(free, sub.mus, z_hats)]
    grad_beta = [s * z for s, z in zip(dom.sign, z_hats)] if split else []
    grad_theta = lam * (s_hat - np.einsum("dm,dm->d", lam, s_hat)[:, None])
    grad_theta = np.where(np.isfinite(dom.theta), grad_theta, 0.0)
    return BackwardResult(bound, x_star, sub.mus, grad_alpha, grad_beta, grad_theta)


def backward(net: Network, dom: Domains, x_lo: FloatArray, x_hi: FloatArray) -> BackwardResult:
    """The bound of every domain of the batch under its current ``alpha``, ``beta`` and ``lambda``."""
    relax, free = _lines(dom)
    return _bound(net, dom, relax, free, any(np.any(s) for s in dom.sign), x_lo, x_hi)


class _Adam:
    """Projected Adam on one parameter array (bias-corrected; the caller projects)."""

    def __init__(self, shape: tuple[int, ...], lr: float) -> None:
        self.m = np.zeros(shape)
        self.v = np.zeros(shape)
        self.lr = lr

    def step(self, t: int, grad: FloatArray) -> FloatArray:
        self.m = 0.9 * self.m + 0.1 * grad
        self.v = 0.999 * self.v + 0.001 * grad * grad
        return self.lr * (self.m / (1 - 0.9**t)) / (np.sqrt(self.v / (1 - 0.999**t)) + 1e-12)


_Params = tuple[list[FloatArray], list[FloatArray], FloatArray]


def _where(improved: np.ndarray, dom: Domains, kept: _Params) -> _Params:
    """Per domain, ``dom``'s ``(alpha, beta, theta)`` where ``improved``, else ``kept``'s."""
    rows = improved[:, None]
    alpha = [np.where(rows, a, ka) for a, ka in zip(dom.alpha, kept[0])]
    beta = [np.where(rows, b, kb) for b, kb in zip(dom.beta, kept[1])]
    return alpha, beta, np.where(rows, dom.theta, kept[2])


def optimise(
    net: Network, dom: Domains, x_lo: FloatArray, x_hi: FloatArray, steps: int = 20,
    lr_alpha: float = 0.1, lr_beta: float = 0.05, lr_theta: float = 0.5, restore_best: bool = True,
    deadline: Expiring | None = None,
) -> tuple[FloatArray, FloatArray, BackwardResult]:  # fmt: skip
    """Minimise every domain's bound over ``alpha`` in [0, 1], ``beta >= 0`` and ``lambda``, in place.

    Returns the smallest bound seen per domain (each iterate is sound), the first iterate's maximising
    vertex (a falsification candidate) and the last backward pass. With ``restore_best``, ``dom`` ends at
    each domain's best iterate (else the last). With ``deadline``, stops once it has expired.
    """
    n_hidden = len(dom.lo)
    opt_a = [_Adam(a.shape, lr_alpha) for a in dom.alpha]
    opt_b = [_Adam(b.shape, lr_beta) for b in dom.beta]
    opt_t = _Adam(dom.theta.shape, lr_theta)
    best = np.full(len(dom), np.inf)
    keep = (list(dom.alpha), list(dom.beta), dom.theta.copy())
    split = any(np.any(s) for s in dom.sign)
    finite = np.isfinite(dom.theta)
    relax, free = _lines(dom)  # only the free neurons' lower slopes move
    result = _bound(net, dom, relax, free, split, x_lo, x_hi)
    dom.lam = None
    candidate = result.x_star
    for t in range(1, steps + 1):
        if deadline is not None and deadline.expired():
            break
        improved = result.bound < best
        best = np.where(improved, result.bound, best)
        if restore_best:
            keep = _where(improved, dom, keep)
        for k in range(n_hidden):
            moved = dom.alpha[k] - opt_a[k].step(t, result.grad_alpha[k])
            dom.alpha[k] = np.minimum(np.maximum(moved, 0.0), 1.0)
            if split:  # without split constraints every multiplier's gradient is 0
                dom.beta[k] = np.maximum(dom.beta[k] - opt_b[k].step(t, result.grad_beta[k]), 0.0)
        dom.theta = np.where(finite, dom.theta - opt_t.step(t, result.grad_theta), -np.inf)
        relax = [r.with_lower(a, f) for r, a, f in zip(relax, dom.alpha, free)]
        result = _bound(net, dom, relax, free, split, x_lo, x_hi)
    improved = result.bound < best
    best = np.where(improved, result.bound, best)
    if restore_best:
        dom.alpha, dom.beta, dom.theta = _where(improved, dom, keep)
    return best, candidate, result


INTERMEDIATE_BLOCK = 128
"""Unstable neurons whose bounds ``tighten_intermediate`` optimises together (2 x 128 objectives)."""


def tighten_intermediate(
    net: Network, dom: Domains, x_lo: FloatArray, x_hi: FloatArray, steps: int = 20, first: int = 1,
    deadline: Expiring | None = None, record: list | None = None,
) -> int:  # fmt: skip
    """Optimise the bounds of every unstable pre-activation of layers ``first..`` of each domain, in place.

    Each bound (``+W_j`` upper, ``-W_j`` lower) is its own objective over the layers before it, with
    their split constraints, layer by layer; bounds only shrink. Returns the number of rows optimised;
    with ``deadline``, stops once it has expired. ``record`` (one domain) receives per block
    ``(k, neurons, sides, slopes)``: what a certificate needs to re-derive those bounds.
    """
    rows_done = 0
    for k in range(max(first, 1), len(dom.lo)):
        lo, hi = dom.lo[k], dom.hi[k]
        d_all, j_all = np.nonzero((lo < 0) & (hi > 0) & (dom.sign[k] == 0))
        # blocks of rows: a block's lambda is (2 R, 2 R), quadratic in the unstable count
        for start in range(0, d_all.size, INTERMEDIATE_BLOCK):
            if deadline is not None and deadline.expired():
                return rows_done
            block = slice(start, start + INTERMEDIATE_BLOCK)
            d_idx, j_idx = d_all[block], j_all[block]
            R = d_idx.size
            W, b = net.layers[k].W[j_idx], net.layers[k].b[j_idx]
            # one output per row: the sub-network's last layer stacks every row's +W_j and -W_j
            last = Affine(np.vstack([W, -W]), np.concatenate([b, -b]))
            sub = Network((*net.layers[:k], last))
            pick = np.concatenate([d_idx, d_idx])
            layered = {name: [a[pick] for a in getattr(dom, name)[:k]] for name in _LAYERED}
            rows = Domains(**layered, theta=np.where(np.eye(2 * R, dtype=bool), 0.0, -np.inf), lam=None)
            box_lo = x_lo[pick] if x_lo.shape[0] > 1 else x_lo
            box_hi = x_hi[pick] if x_hi.shape[0] > 1 else x_hi
            best, _, _ = optimise(sub, rows, box_lo, box_hi, steps=steps, deadline=deadline)
            dom.hi[k][d_idx, j_idx] = np.minimum(hi[d_idx, j_idx], best[:R])
            dom.lo[k][d_idx, j_idx] = np.maximum(lo[d_idx, j_idx], -best[R:])
            if record is not None:
                sides = np.concatenate([np.ones(R), -np.ones(R)])
                record.append((k, np.concatenate([j_idx, j_idx]), sides, [a.copy() for a in rows.alpha]))
            rows_done += 2 * R
    return rows_done
