"""Local patches: change a ReLU policy inside the property boxes it violates, and provably nowhere else.

A patch for a box ``[lo, hi]`` is a small ReLU network added next to the policy (REASSURE: Fu & Li, ICLR
2022): ``d(x) = sum_i relu(lo_i - x_i) + relu(x_i - hi_i)`` (hidden layer 1), ``s(x) = relu(1 - d(x) /
band)`` (hidden layer 2) and ``y'(x) = f(x) + s(x) * shift``. Beyond ``band`` of the patched boxes
``s = 0``, so the patched policy computes the original's scores there by construction; the shift lowers
the forbidden score inside. Policy and patches are one wider Linear/ReLU network, checked exactly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from colonverify.network import Affine, FloatArray, Network
from colonverify.properties.property import Box, HalfSpaces, Property
from colonverify.train.certificate import PolicyCertificate

BAND = 0.01
"""Default width of the transition band (L1 distance from a box) where a patch fades out."""


@dataclass(frozen=True, eq=False)
class Patch:
    """``shift`` (m,) added to the scores on ``box`` (fading to 0 within the band around it)."""

    box: Box
    shift: FloatArray


def _slack_upper(net: Network, box: Box, hs: HalfSpaces) -> FloatArray:
    """Sound upper bounds (k,) of every slack ``b_k - A_k f(x)`` over ``box`` (symbolic bounds)."""
    from colonverify.bounds.symbolic import linear_output_bounds

    folded = net.then(-hs.A, hs.b)
    _, lin = linear_output_bounds(folded, box.lo[None, :], box.hi[None, :], lower=False)
    return lin.upper[0]


def _directions(hs: HalfSpaces) -> list[FloatArray]:
    """Candidate unit shifts, single scores first (lowering one score keeps every other ranking)."""
    eye = np.eye(hs.A.shape[1])
    rows = [row / np.linalg.norm(row) for row in hs.A if np.linalg.norm(row) > 0]
    return [-e for e in eye] + list(eye) + rows


def plan_shift(net: Network, box: Box, hs: HalfSpaces, slack: float = 1.0) -> FloatArray | None:
    """The shift that takes every output of ``box`` out of ``hs`` (``None``: not needed, or impossible).

    Adding ``t * d`` raises row k's ``A_k y`` by ``t * (A_k d)``: past the slack's upper bound ``U_k`` over
    the box, row k is violated everywhere. Preferred: the directions that move the most rows, then single
    scores, then the smallest ``t``; ``slack`` is added to ``t`` to stay clear of rounding.
    """
    if hs.n_constraints == 0:
        return None  # the whole output space is unsafe: no shift can leave it
    upper = _slack_upper(net, box, hs)
    if np.any(upper < 0):
        return None  # some row is violated everywhere already: the polytope is unreachable
    best: tuple[tuple[int, int, float], FloatArray] | None = None
    for d in _directions(hs):
        g = hs.A @ d
        moved = g > 1e-12
        if not moved.any():
            continue
        t = float(np.min(upper[moved] / g[moved])) + slack
        key = (-int(moved.sum()), int(np.count_nonzero(d)), t)
        if best is None or key < best[0]:
            best = (key, t * d)
    return None if best is None else best[1]


def plan_patches(net: Network, props: list[Property], slack: float = 1.0) -> list[Patch]:
    """One patch per (region, reachable unsafe polytope) of ``props``: what ``apply_patches`` adds."""
    shifts = [(r.box, plan_shift(net, r.box, hs, slack)) for p in props for r in p.regions for hs in r.unsafe]
    return [Patch(box, shift) for box, shift in shifts if shift is not None]


def _at_least_two_hidden(net: Network) -> list[Affine]:
    """``net``'s layers with identity layers inserted (exact: ``relu(h) = h`` for ``h >= 0``) so that
    there are at least two hidden ReLU layers (the depth a patch's support needs)."""
    layers = list(net.layers)
    if len(layers) == 1:  # no ReLU: carry z = W x + b as (relu(z), relu(-z))
        only = layers[0]
        m = only.out_dim
        eye = np.eye(m)
        return [
            Affine(np.vstack([only.W, -only.W]), np.concatenate([only.b, -only.b])),
            Affine(np.eye(2 * m), np.zeros(2 * m)),
            Affine(np.hstack([eye, -eye]), np.zeros(m)),
        ]
    if len(layers) == 2:
        h = layers[0].out_dim
        layers.insert(1, Affine(np.eye(h), np.zeros(h)))
    return layers


def apply_patches(net: Network, patches: list[Patch], band: float = BAND) -> Network:
    """``net`` and ``patches`` as one Linear/ReLU network: the original scores plus each active shift."""
    if not patches:
        return net
    if band <= 0:
        raise ValueError(f"band must be positive, got {band}")
    layers = _at_least_two_hidden(net)
    n, P = net.input_dim, len(patches)
    eye = np.eye(n)
    # hidden layer 1: the policy's first layer, then 2n distance neurons per patch
    dist_W = np.vstack([np.vstack([-eye, eye]) for _ in patches])
    dist_b = np.concatenate([np.concatenate([pt.box.lo, -pt.box.hi]) for pt in patches])
    new = [Affine(np.vstack([layers[0].W, dist_W]), np.concatenate([layers[0].b, dist_b]))]
    # hidden layer 2: the policy's second layer, then one support neuron per patch
    h1 = layers[0].out_dim
    W = np.zeros((layers[1].out_dim + P, h1 + 2 * n * P))
    W[: layers[1].out_dim, :h1] = layers[1].W
    for j in range(P):
        W[layers[1].out_dim + j, h1 + 2 * n * j : h1 + 2 * n * (j + 1)] = -1.0 / band
    new.append(Affine(W, np.concatenate([layers[1].b, np.ones(P)])))
    # further hidden layers carry the supports (>= 0) through identities
    for layer in layers[2:-1]:
        W = np.zeros((layer.out_dim + P, layer.in_dim + P))
        W[: layer.out_dim, : layer.in_dim] = layer.W
        W[layer.out_dim :, layer.in_dim :] = np.eye(P)
        new.append(Affine(W, np.concatenate([layer.b, np.zeros(P)])))
    last = layers[-1]
    shifts = np.stack([pt.shift for pt in patches], axis=1)  # (m, P)
    new.append(Affine(np.hstack([last.W, shifts]), last.b))
    return Network(tuple(new))


def support(x: FloatArray, box: Box, band: float = BAND) -> FloatArray:
    """The support ``s(x)`` of a patch on ``box`` for rows of ``x`` (what the patched network computes)."""
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    d = np.maximum(box.lo - x, 0).sum(1) + np.maximum(x - box.hi, 0).sum(1)
    return np.maximum(1.0 - d / band, 0.0)


def patch_until_proved(
    net: Network,
    props: list[Property],
    initial: PolicyCertificate,
    write_check: Callable[[Network], PolicyCertificate],
    band: float = BAND,
    attempts: int = 3,
) -> tuple[Network, PolicyCertificate, int, int]:
    """Patch the properties ``initial`` does not prove until ``write_check(candidate)`` proves all, with a
    10x larger slack per failed attempt; the last candidate, its certificate, attempts used and patches."""
    failing = [p for p, c in zip(props, initial.entries) if c.status != "unsat"]
    slack, cert, candidate, n_patches = 1.0, initial, net, 0
    for attempt in range(1, attempts + 1):
        patches = plan_patches(net, failing, slack)
        candidate, n_patches = apply_patches(net, patches, band), len(patches)
        cert = write_check(candidate)
        if cert.certified:
            return candidate, cert, attempt, n_patches
        slack *= 10.0
    return candidate, cert, attempts, n_patches
