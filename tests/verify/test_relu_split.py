"""ReLU-splitting branch and bound: its bounds are sound under split constraints, and it agrees with MILP."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from nets import picks_property, random_box, random_network
from suite import fast_and_slow
from typer.testing import CliRunner

from colonverify.bounds.backward import Domains, backward, optimise, tighten_intermediate
from colonverify.bounds.layer_bounds import LayerBounds
from colonverify.bounds.symbolic import linear_output_bounds
from colonverify.cli import app
from colonverify.network import Network
from colonverify.properties.property import HalfSpaces, Property, Region
from colonverify.verify import Status, VerifyOptions, verify
from colonverify.verify.common import Deadline
from colonverify.verify.milp import solve_polytope

ROOT = Path(__file__).resolve().parents[2]


def _domain(net: Network, lo: np.ndarray, hi: np.ndarray, rng: np.random.Generator, n_splits: int):
    """Root CROWN bounds of ``net`` with ``n_splits`` random unstable neurons fixed to a random phase."""
    lb, _ = linear_output_bounds(net, lo[None], hi[None])
    pre = [(z_lo[0].copy(), z_hi[0].copy()) for z_lo, z_hi in lb.hidden]
    sign = [np.zeros(len(z_lo), dtype=np.int8) for z_lo, _ in pre]
    unstable = [
        (k, j) for k, (z_lo, z_hi) in enumerate(pre) for j in range(len(z_lo)) if z_lo[j] < 0 < z_hi[j]
    ]
    for i in rng.permutation(len(unstable))[:n_splits]:
        k, j = unstable[i]
        side = 1 if rng.random() < 0.5 else -1
        sign[k][j] = side
        if side > 0:
            pre[k][0][j] = 0.0
        else:
            pre[k][1][j] = 0.0
    m = net.output_dim
    dom = Domains(
        [z_lo[None] for z_lo, _ in pre], [z_hi[None] for _, z_hi in pre], [s[None] for s in sign],
        [rng.uniform(0, 1, (1, len(z_lo))) for z_lo, _ in pre],
        [np.where(s[None] != 0, rng.exponential(1.0, (1, len(s))), 0.0) for s in sign],
        rng.normal(0, 1, (1, m)),
    )  # fmt: skip
    return dom, lb.output[1][0]


def _feasible_samples(net: Network, dom: Domains, lo, hi, rng, n: int = 20000):
    """Inputs of the box that satisfy every split constraint, with their outputs and pre-activations."""
    x = rng.uniform(lo, hi, (n, len(lo)))
    h, ok, zs = x, np.ones(n, dtype=bool), []
    for k, layer in enumerate(net.layers[:-1]):
        z = h @ layer.W.T + layer.b
        zs.append(z)
        ok &= np.all(dom.sign[k][0] * z >= 0, axis=1)
        h = np.maximum(z, 0.0)
    y = h @ net.layers[-1].W.T + net.layers[-1].b
    return x[ok], y[ok], [z[ok] for z in zs]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), n_splits=st.integers(0, 4))
def test_beta_bounds_are_sound_under_split_constraints(seed, n_splits):
    """Any alpha in [0, 1], beta >= 0 and lambda give an upper bound of lambda . y over the domain:
    above every sampled domain point, and above the exact MILP optimum over the same fixed phases."""
    rng = np.random.default_rng(seed)
    sizes = [3, 7, 6, 3] if seed % 2 else [2, 8, 4]
    net = random_network(rng, sizes)
    box = random_box(rng, sizes[0], width=1.2)
    dom, out_hi = _domain(net, box.lo, box.hi, rng, n_splits)
    res = backward(net, dom, box.lo[None], box.hi[None])
    lam = np.exp(dom.theta - dom.theta.max())
    lam = (lam / lam.sum())[0]
    x, y, _ = _feasible_samples(net, dom, box.lo, box.hi, rng)
    if len(x):
        assert np.max(y @ lam) <= res.bound[0] + 1e-9
    # exact: max_x min_k y_k over the domain <= lambda . y's bound (min <= any convex combination)
    hs = HalfSpaces(-np.eye(sizes[-1]), np.zeros(sizes[-1]))  # slacks s_k = y_k
    bounds = LayerBounds((*((dom.lo[k][0], dom.hi[k][0]) for k in range(len(dom.lo))), (out_hi * 0, out_hi)))
    state, _, primal, _, _ = solve_polytope(net, box, hs, Deadline(20), lb=bounds)
    if state == "optimal":
        assert primal <= res.bound[0] + 1e-7
    # optimising never loosens it, and stays sound
    best, _, _ = optimise(net, dom, box.lo[None], box.hi[None], steps=10)
    assert best[0] <= res.bound[0] + 1e-12
    lam = np.exp(dom.theta - dom.theta.max())
    lam = (lam / lam.sum())[0]
    if len(x):
        assert np.max(y @ lam) <= best[0] + 1e-9


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), n_splits=st.integers(0, 3))
def test_tightened_hidden_bounds_contain_every_domain_point(seed, n_splits):
    rng = np.random.default_rng(seed)
    net = random_network(rng, [3, 8, 8, 6, 2])
    box = random_box(rng, 3, width=1.5)
    dom, _ = _domain(net, box.lo, box.hi, rng, n_splits)
    before = [(lo.copy(), hi.copy()) for lo, hi in zip(dom.lo, dom.hi)]
    tighten_intermediate(net, dom, box.lo[None], box.hi[None], steps=10)
    _, _, zs = _feasible_samples(net, dom, box.lo, box.hi, rng)
    for k, z in enumerate(zs):
        assert np.all(dom.hi[k][0] <= before[k][1][0]) and np.all(dom.lo[k][0] >= before[k][0][0])
        if len(z):
            assert np.all(z >= dom.lo[k][0] - 1e-9) and np.all(z <= dom.hi[k][0] + 1e-9)


def _case(seed: int) -> tuple[Network, Property]:
    rng = np.random.default_rng(seed)
    sizes = [[4, 16, 16, 4], [6, 24, 12, 5], [3, 10, 10, 10, 3], [8, 20, 3]][seed % 4]
    net = random_network(rng, sizes)
    box = random_box(rng, sizes[0], width=1.0)
    if seed % 2:
        return net, picks_property(box, int(rng.integers(sizes[-1])), sizes[-1])
    polys = tuple(HalfSpaces(rng.normal(size=(2, sizes[-1])), rng.normal(0, 0.5, 2)) for _ in range(2))
    return net, Property("rand", (Region(box, polys),), sizes[-1])


@pytest.mark.parametrize("seed", fast_and_slow(range(30), fast={1, 3, 5, 20}))
def test_relu_split_agrees_with_milp_on_random_networks(seed):
    net, prop = _case(seed)
    exact = verify(net, prop, VerifyOptions(method="milp", timeout=30, exact_margin=True))
    mine = verify(net, prop, VerifyOptions(method="relu-split", timeout=30))
    assert exact.status in (Status.SAT, Status.UNSAT)
    assert mine.status == exact.status, (exact, mine)
    if mine.status is Status.SAT:
        assert prop.margin(mine.counterexample.x, net.forward(mine.counterexample.x)) >= 0
    else:  # the proved bound brackets the optimum
        assert exact.margin <= mine.margin_upper + 1e-7 and mine.margin_upper < 0


@pytest.mark.parametrize("seed", fast_and_slow(range(8), fast={5}))
def test_near_zero_margins_never_give_a_wrong_unsat(seed):
    net, prop = _case(seed)
    region = prop.regions[0]
    one = Property("p", (Region(region.box, region.unsafe[:1]),), prop.n_outputs)
    m_star = verify(net, one, VerifyOptions(method="milp", exact_margin=True)).margin
    hs = region.unsafe[0]
    tol = VerifyOptions().tolerance
    for delta, allowed in [
        (1e-3, {Status.UNSAT}),
        (-1e-3, {Status.SAT}),
        (tol / 2, {Status.UNKNOWN, Status.SAT, Status.TIMEOUT}),
        (0.0, {Status.UNKNOWN, Status.SAT, Status.TIMEOUT}),
        (-1e-5, {Status.SAT, Status.UNKNOWN, Status.TIMEOUT}),
    ]:
        shifted = Property(
            "s", (Region(region.box, (HalfSpaces(hs.A, hs.b - m_star - delta),)),), prop.n_outputs
        )
        v = verify(net, shifted, VerifyOptions(method="relu-split", timeout=20))
        assert v.status in allowed, (delta, v)


@pytest.mark.parametrize("branching", fast_and_slow(["fsb", "babsr"], fast=()))
def test_both_branching_rules_decide_a_query_that_needs_splits(branching):
    from colonverify.verify.relu_split import ReluSplitConfig, verify_relu_split

    net, prop = _case(2)
    exact = verify(net, prop, VerifyOptions(method="milp", exact_margin=True))
    result = verify_relu_split(net, prop, VerifyOptions(), Deadline(30), ReluSplitConfig(branching=branching))
    assert result.status is exact.status


def test_check_relu_split_gives_the_shipped_verdicts():
    """Through the CLI, on shipped policies: the same verdicts as models/expected.csv (exact MILP)."""
    expected = {}
    with open(ROOT / "models" / "expected.csv") as f:
        for row in csv.DictReader(f):
            expected[(row["model"], row["property"])] = row
    model = "models/pool/lppo/lppo_colon3_s000.onnx"
    res = CliRunner().invoke(app, ["check", str(ROOT / model), "--method", "relu-split", "--json"])
    assert res.exit_code in (0, 1), res.output
    doc = json.loads(res.stdout)
    for r in doc["results"]:
        key = next(k for k in expected if k[0].endswith(Path(model).name) and k[1] == r["property"])
        want = expected[key]
        assert r["status"] == (want.get("status") or want.get("expected")), (r, want)


def test_every_disjunct_is_attacked_before_any_is_searched():
    """A violated polytope must not wait behind another one's search: the cheap attack runs on every
    (region, polytope) pair first. A 64-256-256-5 robustness query whose first disjuncts are hard: ReLU
    splitting used to spend its whole budget on them (timeout at 10 s); now no domain is bounded."""
    from colonverify.network import Affine
    from colonverify.properties.property import Box
    from colonverify.verify.relu_split import verify_relu_split

    rng = np.random.default_rng(7)
    sizes = [64, 256, 256, 5]
    layers = tuple(
        Affine(rng.standard_normal((o, i)) * 1.4 / np.sqrt(i), rng.standard_normal(o) * 0.14)
        for i, o in zip(sizes[:-1], sizes[1:], strict=True)
    )
    net = Network(layers)
    x0 = np.random.default_rng(1).uniform(0.2, 0.8, 64)
    c = int(np.argmax(net.forward(x0)))
    polys = []
    for j in range(5):
        if j != c:  # y_j >= y_c
            A = np.zeros((1, 5))
            A[0, c], A[0, j] = 1.0, -1.0
            polys.append(HalfSpaces(A, np.zeros(1)))
    prop = Property("robust", (Region(Box(x0 - 0.1, x0 + 0.1), tuple(polys)),), 5)
    result = verify_relu_split(net, prop, VerifyOptions(timeout=10), Deadline(10))
    assert result.status is Status.SAT
    assert result.stats.boxes == 0
    assert prop.margin(result.best_x, net.forward(result.best_x)) >= 0


def _linear_policy(gap: float) -> Network:
    """16-5, no hidden ReLU: up scores 0, center ``X_4 - 0.3 + gap``, down ``0.3 - X_4 + gap``, the rest -10.

    Up wins over both only at ``X_4 = 0.3`` and only if ``gap <= 0``: a tie at ``gap = 0`` (margin exactly
    0), safe by ``gap`` above it. No single output constraint decides it: each slack alone reaches 0.3.
    """
    from colonverify.network import Affine

    W, b = np.zeros((5, 16)), np.array([gap - 0.3, 0.0, 0.3 + gap, -10.0, -10.0])
    W[0, 4], W[2, 4] = 1.0, -1.0
    return Network((Affine(W, b),))


@pytest.mark.parametrize("method", ["relu-split", "auto"])
def test_a_network_without_hidden_relu_is_decided(method, tmp_path):
    """Before: ``TypeError: 'int' object is not subscriptable`` (CLI exit 4) once the root bound did not
    decide: the unstable-ReLU count of a network with no hidden layer was a plain 0."""
    from colonverify.loaders.onnx import save_onnx
    from colonverify.properties import load_property

    theta_up = load_property(ROOT / "properties" / "theta_up.vnnlib")
    tie = verify(_linear_policy(0.0), theta_up, VerifyOptions(method=method, timeout=20))
    assert tie.status is Status.SAT and tie.counterexample.margin == 0.0, tie
    safe = verify(_linear_policy(1e-3), theta_up, VerifyOptions(method=method, timeout=20))
    assert safe.status is Status.UNSAT, safe
    assert -1e-3 - 1e-9 <= safe.margin_upper < 0  # a proved bound on the largest margin, -1e-3
    model = tmp_path / "linear.onnx"
    save_onnx(_linear_policy(0.0), model)
    args = ["check", str(model), "-p", str(ROOT / "properties" / "theta_up.vnnlib"), "--method", method]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 1, res.output  # violated, not a crash (4)
