"""The LP-based engines' numerics: no matrix term is lost silently, and no lost term makes "infeasible".

HiGHS drops matrix coefficients ``|a| <= small_matrix_value`` (1e-9 by default) without a word. Two float32
16-32-2-5 policies that once fooled the MILP and the SMT engine (``theta_up``: "up" must never win):

- ``up_net``: "up" scores ``1e-10 g`` with ``g`` up to ``1e11`` (a weight HiGHS dropped: "infeasible",
  while the runtime picks "up" with a lead of 9.5);
- ``wide_net`` over ``X_0`` in ``[0, 1e10]``: a first-layer weight of ``1e-10`` on ``X_0`` (dropped: LP
  tightening made a live second-layer neuron look dead, and both engines answered "holds").
"""

from __future__ import annotations

import numpy as np
import pytest

from colonverify.network import Affine, Network
from colonverify.properties import load_property
from colonverify.properties.property import Box, Property, Region
from colonverify.verify import Status, VerifyOptions, verify
from colonverify.verify import encoding as encoding_module
from colonverify.verify.common import Deadline
from colonverify.verify.encoding import INF, KEEP, LinearModel, new_solver
from colonverify.verify.milp import solve_polytope, verify_milp
from colonverify.verify.smt import verify_smt
from colonverify.verify.tighten import tightened_bounds

THETA_UP = load_property("properties/theta_up.vnnlib")
UP = 1  # theta_up's forbidden action


def _f32(a: np.ndarray) -> np.ndarray:
    return np.asarray(a, dtype=np.float32).astype(np.float64)


def _policy(seed: int) -> tuple[np.ndarray, ...]:
    """16-32-2-5 weights whose neuron 0 of each hidden layer is set by the caller: the other first-layer
    neurons are stably active (bias 5), the second layer's neuron 1 stably dead, every score 0.5 but up's."""
    rng = np.random.default_rng(seed)
    W1, b1 = rng.normal(0, 0.1, (32, 16)), np.full(32, 5.0)
    W1[:, 0] = 0.0
    W1[0] = 0.0
    W2, b2 = np.zeros((2, 32)), np.zeros(2)
    W2[1, 1:], b2[1] = rng.normal(0, 0.1, 31), -100.0
    W3, b3 = np.zeros((5, 2)), np.full(5, 0.5)
    b3[UP] = 0.0
    return W1, b1, W2, b2, W3, b3


def _network(W1, b1, W2, b2, W3, b3) -> Network:
    return Network(tuple(Affine(_f32(W), _f32(b)) for W, b in ((W1, b1), (W2, b2), (W3, b3))))


def up_net() -> Network:
    """``g = relu(1e13 (X_0 - 0.99))`` (up to 1e11 on theta_up's box), passed on; up scores ``1e-10 g``."""
    W1, b1, W2, b2, W3, b3 = _policy(0)
    W1[0, 0], b1[0] = 1e13, -0.99e13
    W2[0, 0] = 1.0
    W3[UP, 0] = 1e-10
    return _network(W1, b1, W2, b2, W3, b3)


def wide_net() -> Network:
    """``relu(1e-10 X_0 - 0.5)`` (live for ``X_0 > 5e9``), times 20 minus 0.5, is up's score."""
    W1, b1, W2, b2, W3, b3 = _policy(1)
    W1[0, 0], b1[0] = 1e-10, -0.5
    W2[0, 0], b2[0] = 20.0, -0.5
    W3[UP, 0] = 1.0
    return _network(W1, b1, W2, b2, W3, b3)


def wide_property() -> Property:
    """theta_up with ``X_0`` in ``[0, 1e10]``."""
    region = THETA_UP.regions[0]
    lo, hi = region.box.lo.copy(), region.box.hi.copy()
    lo[0], hi[0] = 0.0, 1e10
    return Property("theta_up_wide", (Region(Box(lo, hi), region.unsafe),), THETA_UP.n_outputs)


CASES = {"up": (up_net, lambda: THETA_UP, 1.0), "wide": (wide_net, wide_property, 1e10)}


def _case(name: str) -> tuple[Network, Property, np.ndarray]:
    make_net, make_prop, x0 = CASES[name]
    net, prop = make_net(), make_prop()
    x = prop.regions[0].box.center.copy()
    x[0] = x0
    return net, prop, x


@pytest.mark.parametrize("name", CASES)
def test_the_float64_network_really_violates(name):
    net, prop, x = _case(name)
    y = net.forward(x)
    assert int(np.argmax(y)) == UP
    assert prop.margin(x, y) > 8.9  # up leads by 9.5 (up_net) and 9.0 (wide_net)


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("engine", [verify_milp, verify_smt], ids=["milp", "smt"])
def test_engine_never_answers_unsat(name, engine):
    net, prop, _ = _case(name)
    result = engine(net, prop, VerifyOptions(timeout=20), Deadline(20))
    assert result.status is not Status.UNSAT, result
    if result.status is Status.SAT:
        assert prop.margin(result.best_x, net.forward(result.best_x)) >= 0


@pytest.mark.parametrize("name", CASES)
def test_milp_bound_covers_the_violation(name):
    # no MIP start and no early stop: HiGHS's own dual bound must reach the margin the runtime shows
    net, prop, x = _case(name)
    region = prop.regions[0]
    state, _, primal, dual, _ = solve_polytope(net, region.box, region.unsafe[0], Deadline(20))
    margin = float(np.min(region.unsafe[0].slack(net.forward(x))))
    assert state == "optimal", state
    assert dual >= margin - 1e-6
    assert primal == pytest.approx(margin, abs=1e-5)


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("method", ["milp", "smt"])
def test_verify_is_never_unsat(name, method):
    net, prop, _ = _case(name)
    verdict = verify(net, prop, VerifyOptions(method=method, timeout=20))
    assert verdict.status is Status.SAT, verdict
    assert verdict.counterexample.margin >= 0


def test_tightening_keeps_the_live_neuron_live():
    net, prop, x = _case("wide")
    region = prop.regions[0]
    lb = tightened_bounds(net.then(-region.unsafe[0].A, region.unsafe[0].b), region.box, Deadline(20))
    z2 = net.layers[1].W @ np.maximum(net.layers[0].W @ x + net.layers[0].b, 0.0) + net.layers[1].b
    assert z2[0] > 9.4
    lo, hi = lb.pre[1]
    assert hi[0] == pytest.approx(z2[0], abs=1e-6)  # still live, and tight: the true maximum is at x
    assert lo[0] < 0


def test_tightened_bounds_hold_on_samples(rng):
    for name in CASES:
        net, prop, _ = _case(name)
        region = prop.regions[0]
        folded = net.then(-region.unsafe[0].A, region.unsafe[0].b)
        lb = tightened_bounds(folded, region.box, Deadline(20))
        X = rng.uniform(region.box.lo, region.box.hi, (2000, region.box.dim))
        X[:1000, 0] = region.box.hi[0]  # where the tiny weights matter
        h = X
        for layer, (lo, hi) in zip(folded.layers, lb.pre):
            z = h @ layer.W.T + layer.b
            assert np.all(z >= lo - 1e-9 * (1 + np.abs(lo))) and np.all(z <= hi + 1e-9 * (1 + np.abs(hi)))
            h = np.maximum(z, 0.0)


def test_compile_passes_no_term_highs_would_drop():
    net, prop, _ = _case("up")
    region = prop.regions[0]
    model = LinearModel()
    from colonverify.verify.encoding import encode_hidden

    folded = net.then(-region.unsafe[0].A, region.unsafe[0].b)
    lb = tightened_bounds(folded, region.box, Deadline(20))
    encode_hidden(model, folded.layers[:-1], region.box, lb, exact=True)
    compiled = model.compile({}, maximize=True)
    values = np.asarray(compiled.lp.a_matrix_.value_)
    assert np.all(np.abs(values) >= KEEP) and np.all(np.abs(values) <= 1.0)
    assert compiled.numerics == ""
    raw = np.abs(model.matrix()[2])
    assert raw.min() < 1e-9 or raw.max() > 1e12  # unscaled, HiGHS would have lost or refused some


def test_a_term_below_the_solver_is_relaxed_or_reported():
    # |1e-13 x| <= 1e-13 next to y in [0, 1]: dropped, and the row widened by what it can move
    model = LinearModel()
    x, y = model.add_col(0.0, 1.0), model.add_col(0.0, 1.0)
    model.add_row({x: 1e-13, y: 1.0}, 0.5, 0.5)
    compiled = model.compile({y: 1.0}, maximize=False)
    assert compiled.relaxed == 1 and compiled.numerics == ""
    assert list(compiled.lp.a_matrix_.index_) == [y]
    assert compiled.lp.row_lower_[0] <= 0.5 - 1e-13 and compiled.lp.row_upper_[0] >= 0.5 + 1e-13
    # an unbounded column's lost term can move its row without limit: the model is beyond the solver
    model = LinearModel()
    t, g = model.add_col(-INF, INF), model.add_col(0.0, 1e12)
    model.add_row({t: 1.0, g: -1.0}, -INF, 0.0)
    assert "beyond the solver" in model.compile({t: 1.0}, maximize=True).numerics


def test_an_ill_conditioned_milp_is_unknown_not_unsat(monkeypatch):
    # a safe net (up scores at most 0.1 < 0.5) with a term below KEEP: relaxed, still decided ...
    W1, b1, W2, b2, W3, b3 = _policy(2)
    W1[0, 0], W1[0, 1], b1[0] = 1.0, 1e-13, 0.0
    W2[0, 0] = 1.0
    W3[UP, 0] = 0.1
    net = _network(W1, b1, W2, b2, W3, b3)
    options = VerifyOptions(timeout=20)
    assert verify_milp(net, THETA_UP, options, Deadline(20)).status is Status.UNSAT
    # ... and once such a relaxation is more than the solver resolves, no "infeasible" stands
    monkeypatch.setattr(encoding_module, "RELAX_LIMIT", 0.0)
    result = verify_milp(net, THETA_UP, options, Deadline(20))
    assert result.status is Status.UNKNOWN
    assert "ill-conditioned" in result.reason


def test_lower_bound_holds_for_any_multipliers(rng):
    # min c.x over a random bounded LP: HiGHS's optimum, and the safe bound from any y never above it
    hp = encoding_module.highs()
    model = LinearModel()
    cols = [model.add_col(-rng.uniform(0, 3), rng.uniform(0, 3)) for _ in range(6)]
    for _ in range(5):
        model.add_row({c: float(rng.normal()) for c in cols}, -INF, float(rng.uniform(0, 1)))
    cost = rng.normal(size=6)
    compiled = model.compile(dict(enumerate(cost)), maximize=False)
    solver = new_solver(10)
    solver.passModel(compiled.lp)
    solver.run()
    assert solver.getModelStatus() == hp.HighsModelStatus.kOptimal
    optimum = float(solver.getInfo().objective_function_value) * compiled.obj_scale
    y = np.asarray(solver.getSolution().row_dual) * compiled.obj_scale / compiled.row_scale
    best = max(compiled.lower_bound(cost, y), compiled.lower_bound(cost, -y))
    assert best <= optimum + 1e-12
    assert best == pytest.approx(optimum, abs=1e-7)  # HiGHS's multipliers give the LP bound itself
    for _ in range(20):
        assert compiled.lower_bound(cost, rng.normal(size=5) * 3) <= optimum + 1e-12
