"""Falsification of the split engine on thin violating wedges (several slacks must be >= 0 at once)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from nets import picks_property, random_box, random_network

from colonverify.loaders import load_model, load_network
from colonverify.network import Affine, Network
from colonverify.properties import load_properties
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


def test_piece_ascent_climbs_to_the_exact_optimum_of_a_linear_piece():
    """On the identity net every input of [0, 1]^2 lies on one linear piece, so one LP reaches the wedge's
    best point (the largest smallest slack), from anywhere in the box."""
    from colonverify.verify.attack import margins, piece_ascent
    from colonverify.verify.split import _fold

    region = _wedge().regions[0]
    folded, groups, _ = _fold(region, _identity_net(2))
    starts = np.array([[0.1, 0.9], [0.5, 0.5], [0.0, 0.0]])
    before, _ = margins(folded, groups, starts)
    X, m = piece_ascent(folded, groups, starts, region.box.lo, region.box.hi, rounds=3, seconds=10)
    assert np.all(before < 0) and np.all(m >= 0)
    # the optimum of min(x0 - 2 x1, 2 x1 - x0 + 0.1, x0 - 0.9) over the box is 0.05 (x0 = 1, x1 = 0.475)
    np.testing.assert_allclose(m, 0.05, atol=1e-7)
    again, _ = margins(folded, groups, X)
    np.testing.assert_allclose(again, m)
    assert np.all((X >= 0) & (X <= 1))


def test_piece_ascent_on_a_network_without_hidden_layers():
    """An affine network is one piece (no ReLU phases to encode): the LP alone reaches the optimum."""
    from colonverify.verify.attack import piece_ascent
    from colonverify.verify.split import _fold

    region = _wedge().regions[0]
    folded, groups, _ = _fold(region, Network((Affine(np.eye(2), np.zeros(2)),)))
    X, m = piece_ascent(folded, groups, np.array([[0.1, 0.9]]), region.box.lo, region.box.hi, 3, 10)
    np.testing.assert_allclose(m, 0.05, atol=1e-7)


def test_piece_ascent_never_passes_the_exact_maximum_and_never_falls(rng):
    """On random networks (many pieces) the climb only moves up, stays in the box, and cannot beat the
    MILP's optimum of the margin."""
    from colonverify.verify.attack import margins, piece_ascent
    from colonverify.verify.common import Deadline as Budget
    from colonverify.verify.milp import solve_polytope
    from colonverify.verify.split import _fold

    for trial in range(6):
        net = random_network(rng, [4, 10, 10, 3])
        prop = picks_property(random_box(rng, 4), int(rng.integers(3)), 3)
        region = prop.regions[0]
        folded, groups, polys = _fold(region, net)
        starts = rng.uniform(region.box.lo, region.box.hi, (3, 4))
        before, _ = margins(folded, groups, starts)
        X, m = piece_ascent(folded, groups, starts, region.box.lo, region.box.hi, rounds=6, seconds=10)
        assert np.all(m >= before - 1e-12), trial
        assert np.all((X >= region.box.lo) & (X <= region.box.hi)), trial
        state, _, _, dual, _ = solve_polytope(net, region.box, polys[0], Budget(30))
        assert state == "optimal"
        assert np.all(m <= dual + 1e-6), trial


SLIVER = Path(__file__).parents[1] / "data" / "sliver_sat_16-64-64-5.onnx"
"""A perturbed copy of a shipped policy (``benchmarks/select_bench.py``'s pool, copy 113) that violates
``theta_down`` only in a sliver near a corner of the box (largest margin about 0.008)."""


def test_piece_ascent_reaches_a_sliver_that_gradient_steps_stall_short_of():
    from colonverify.verify.attack import margins, pgd, piece_ascent
    from colonverify.verify.split import _fold

    net = load_network(SLIVER)
    region = dict((p.name, p) for _, p in load_properties(None))["theta_down"].regions[0]
    folded, groups, _ = _fold(region, net)
    lo, hi = region.box.lo, region.box.hi
    rng = np.random.default_rng(0)
    X = rng.uniform(lo, hi, (2048, lo.size))
    m, _ = margins(folded, groups, X)
    top = X[np.argsort(-m)[:64]]
    L, H = np.broadcast_to(lo, top.shape), np.broadcast_to(hi, top.shape)
    Xp, mp = pgd(folded, groups, top, L, H, 100)
    assert mp.max() < 0  # sign-gradient ascent stalls below the sliver
    _, mc = piece_ascent(folded, groups, Xp[np.argsort(-mp)[:4]], lo, hi, rounds=8, seconds=30)
    assert mc.max() >= 0


def test_the_search_climbs_pieces_once_it_has_bounded_enough_boxes():
    """The sliver's query is found after about ``piece_ascent_after`` boxes (input splitting alone needed
    over 10000), and the counterexample replays on the file in onnxruntime."""
    model = load_model(SLIVER)
    prop = dict((p.name, p) for _, p in load_properties(None))["theta_down"]
    verdict = verify(model, prop, VerifyOptions(method="split", timeout=60))
    assert verdict.status is Status.SAT and verdict.counterexample is not None
    assert verdict.stats.boxes < 2 * SplitConfig().piece_ascent_after
