"""Falsification of the split engine on thin violating wedges (several slacks must be >= 0 at once)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from nets import picks_property, random_box, random_network

from colonverify.network import Affine, Network
from colonverify.properties.property import Box, HalfSpaces, Property, Region
from colonverify.verify import Status, VerifyOptions, verify
from colonverify.verify.common import Deadline
from colonverify.verify.split import SplitConfig, verify_split


def _identity_net(n: int) -> Network:
    W = np.vstack([np.eye(n), -np.eye(n)])
    return Network((Affine(W, np.zeros(2 * n)), Affine(np.hstack([np.eye(n), -np.eye(n)]), np.zeros(n))))


def _wedge() -> Property:
    # unsafe iff x0 - 2 x1 >= 0, 2 x1 - x0 >= -0.1 and x0 >= 0.9: a sliver along x1 = x0 / 2 that
    # neither the centre nor the vertex of the binding slack's upper line reaches
    A = np.array([[-1.0, 2.0], [1.0, -2.0], [-1.0, 0.0]])
    b = np.array([0.0, 0.1, -0.9])
    return Property("wedge", (Region(Box(np.zeros(2), np.ones(2)), (HalfSpaces(A, b),)),), 2)


def _run(config: SplitConfig):
    return verify_split(_identity_net(2), _wedge(), VerifyOptions(timeout=20), Deadline(20), config)


def test_linear_ascent_finds_a_thin_wedge_at_the_root():
    plain = SplitConfig(root_samples=0, pgd_points=0)
    found = _run(plain)
    assert found.status is Status.SAT
    # found while bounding the root box, from its four candidates (centre, vertex, ascent on the upper
    # and on the lower lines), then
    # pushed deeper by the candidate's own gradient steps: no root attack, no split
    assert found.stats.boxes == 1 and found.stats.nodes == 0
    assert found.stats.extra["attack_points"] == 4 + plain.pgd_steps
    x = found.best_x
    assert x is not None and np.all(x >= 0) and np.all(x <= 1)
    assert x[0] - 2 * x[1] >= 0 and 2 * x[1] - x[0] >= -0.1 and x[0] >= 0.9
    without = _run(SplitConfig(root_samples=0, pgd_points=0, linear_ascent_steps=0))
    assert without.status is Status.SAT
    assert without.stats.extra["attack_points"] > 2 + plain.pgd_steps  # needed the root attack


def test_linear_ascent_does_not_change_verdicts():
    rng = np.random.default_rng(7)
    statuses = set()
    for trial in range(16):
        net = random_network(rng, [4, 12, 12, 3])
        prop = picks_property(random_box(rng, 4), int(rng.integers(3)), 3)
        on = verify(net, prop, VerifyOptions(method="split", timeout=20))
        off = verify_split(
            net, prop, VerifyOptions(timeout=20), Deadline(20), SplitConfig(linear_ascent_steps=0)
        )
        assert on.status is off.status, trial
        statuses.add(on.status)
    assert {Status.SAT, Status.UNSAT} <= statuses


@settings(max_examples=60, deadline=None)
@given(
    sizes=st.lists(st.integers(1, 4), min_size=1, max_size=4),
    seed=st.integers(0, 2**16),
)
def test_the_margin_reduction_is_max_over_polytopes_of_min_over_slacks(sizes, seed):
    """``attack._reduce`` (one padded gather for every polytope) against the definition, ties included:
    the first minimising slack of the first maximising polytope."""
    from colonverify.verify.attack import _reduce

    rng = np.random.default_rng(seed)
    K = sum(sizes)
    perm = rng.permutation(K)  # polytopes' columns need not be contiguous or sorted
    groups, start = [], 0
    for n in sizes:
        groups.append(tuple(int(c) for c in perm[start : start + n]))
        start += n
    S = rng.integers(-2, 3, (30, K)).astype(float)  # small integers: many ties
    margin, cols = _reduce(S, tuple(groups))
    for i in range(S.shape[0]):
        per = [min(S[i, list(g)]) for g in groups]
        best = int(np.argmax(per))
        g = groups[best]
        assert margin[i] == max(per)
        assert cols[i] == g[int(np.argmin(S[i, list(g)]))]
