"""The three engines never disagree: split vs MILP (vs SMT on a subset) on random networks and boxes.

Near-boundary cases are built from the MILP's optimal margin ``m*``: shifting the polytope by
``m* + delta`` makes the true margin ``-delta``, so ``delta = +-1e-4`` has a known answer.
"""

from __future__ import annotations

import numpy as np
import pytest
from nets import picks_property, random_box, random_network
from suite import fast_and_slow

from colonverify.properties.property import HalfSpaces, Property, Region
from colonverify.verify import Status, VerifyOptions, verify
from colonverify.verify.common import Deadline
from colonverify.verify.milp import solve_polytope

ARCHS = [[2, 8, 8, 3], [3, 10, 10, 4], [4, 8, 8, 8, 3], [5, 12, 5], [16, 16, 16, 5]]
DECIDED = (Status.SAT, Status.UNSAT)


def _case(seed: int):
    rng = np.random.default_rng(1000 + seed)
    sizes = ARCHS[seed % len(ARCHS)]
    net = random_network(rng, sizes)
    box = random_box(rng, sizes[0], width=0.6 if sizes[0] > 8 else 1.0)
    if seed % 2 == 0:
        prop = picks_property(box, int(rng.integers(sizes[-1])), sizes[-1])
    else:  # random polytopes, sometimes a disjunction of two
        ks = rng.integers(1, 3, size=int(rng.integers(1, 3)))
        polys = tuple(HalfSpaces(rng.normal(size=(k, sizes[-1])), rng.normal(0, 0.5, k)) for k in ks.tolist())
        prop = Property("rand", (Region(box, polys),), sizes[-1])
    return net, prop


def _check_sat(net, prop, v):
    if v.status is Status.SAT:
        x = v.counterexample.x
        assert any(r.box.contains(x) for r in prop.regions)
        assert prop.margin(x, net.forward(x)) >= 0


@pytest.mark.parametrize("seed", fast_and_slow(range(60), fast=range(10)))
def test_split_agrees_with_milp_on_random_networks(seed):
    net, prop = _case(seed)
    milp = verify(net, prop, VerifyOptions(method="milp", timeout=30))
    split = verify(net, prop, VerifyOptions(method="split", timeout=30))
    assert milp.status in DECIDED
    assert split.status == milp.status, (milp, split)
    _check_sat(net, prop, split)
    # a real point's margin never exceeds another engine's proved bound
    assert milp.margin_lower <= split.margin_upper + 1e-9
    if milp.margin_upper is not None:
        assert split.margin_lower <= milp.margin_upper + 1e-6


@pytest.mark.parametrize("seed", fast_and_slow(range(0, 60, 4), fast={0, 8, 12, 20, 44}))
def test_split_agrees_with_smt(seed):
    net, prop = _case(seed)
    if net.input_dim > 8:
        pytest.skip("z3 is slow on 16-input nets")
    smt = verify(net, prop, VerifyOptions(method="smt", timeout=30))
    split = verify(net, prop, VerifyOptions(method="split", timeout=30))
    assert smt.status in DECIDED
    assert split.status == smt.status, (smt, split)


@pytest.mark.parametrize("seed", fast_and_slow(range(25), fast={3, 10}))
def test_split_agrees_with_milp_near_the_boundary(seed):
    """Optimal margin shifted to -1e-4 / +1e-4: UNSAT / SAT for both; within the tolerance: never UNSAT."""
    net, prop = _case(seed)
    region = prop.regions[0]
    hs = region.unsafe[0]
    state, _, m_star, dual, _ = solve_polytope(net, region.box, hs, Deadline(30))
    assert state == "optimal" and abs(dual - m_star) < 1e-6  # the optimum, not just a first violation
    tol = VerifyOptions().tolerance
    for delta, allowed in [
        (1e-4, {Status.UNSAT}),
        (-1e-4, {Status.SAT}),
        (tol / 2, {Status.UNKNOWN, Status.SAT, Status.TIMEOUT}),
    ]:
        moved = HalfSpaces(hs.A, hs.b - m_star - delta)
        shifted = Property("shifted", (Region(region.box, (moved,)),), prop.n_outputs)
        # within the tolerance no engine may answer UNSAT; waiting for a timeout there proves nothing more
        budget = 30 if Status.UNSAT in allowed or Status.SAT in allowed and len(allowed) == 1 else 5
        milp = verify(net, shifted, VerifyOptions(method="milp", timeout=budget))
        # pure input splitting cannot prove a 1e-4 margin in 16 dimensions in test time: auto's MILP does
        method = "split" if net.input_dim <= 8 else "auto"
        split = verify(net, shifted, VerifyOptions(method=method, timeout=budget, split_budget=1.0))
        assert split.status in allowed, (delta, split)
        assert milp.status in allowed, (delta, milp)
        _check_sat(net, shifted, split)


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(60, 200))
def test_split_agrees_with_milp_many_more(seed):
    test_split_agrees_with_milp_on_random_networks(seed)
