"""A root proved in the deployed arithmetic itself (issue 28): where the whole box's rounding bound blocks the
exact network's CROWN proof, ReLU splitting re-makes the lines on bounds widened by each layer's error and
enters each layer's own rounding through the bound's coefficients. Checked here against an adversarial
arithmetic that the rounding model admits, and by the independent checker."""

from __future__ import annotations

import numpy as np
import pytest
from nets import admitted_run, random_network

from colonverify.bounds.backward import Domains, optimise
from colonverify.bounds.deployed import deployed_bound
from colonverify.bounds.symbolic import linear_output_bounds
from colonverify.network import Affine, Network
from colonverify.proof import check, make_certificate
from colonverify.properties.property import Box, HalfSpaces, Property, Region
from colonverify.rounding import LayerRounding, RoundingModel
from colonverify.verify import Status
from colonverify.verify.common import Deadline, VerifyOptions, margin_rounding
from colonverify.verify.relu_split import verify_relu_split

GAMMA, INPUT_U = 3e-4, 1e-4
"""A loud arithmetic: errors large enough that the whole box's rounding bound blocks CROWN's proof."""


def _loud(net: Network) -> RoundingModel:
    return RoundingModel(
        "float32", INPUT_U, tuple(LayerRounding(np.abs(a.W), np.abs(a.b), GAMMA) for a in net.layers)
    )


def _perturbed(net: Network, x: np.ndarray, rng: np.random.Generator, toward_zero: bool) -> np.ndarray:
    """A run the loud model admits (``nets.admitted_run``)."""
    return admitted_run(net, x, GAMMA, rng, toward_zero, INPUT_U)


def _robustness(net: Network, rng: np.random.Generator, width: float) -> Property:
    c = rng.uniform(0, 1, net.input_dim)
    label = int(np.argmax(net.forward(c)))
    polys = []
    for j in range(net.output_dim):
        if j != label:
            A = np.zeros((1, net.output_dim))
            A[0, label], A[0, j] = 1.0, -1.0  # unsafe: y_label <= y_j
            polys.append(HalfSpaces(A, np.zeros(1)))
    return Property("robust", (Region(Box(c - width / 2, c + width / 2), tuple(polys)),), net.output_dim)


@pytest.mark.parametrize("seed", [48, 109, 264])
def test_relu_split_proves_in_the_deployed_arithmetic_where_the_box_bound_blocks(seed):
    rng = np.random.default_rng(seed)
    net = random_network(rng, [6, 32, 32, 32, 32, 3])
    prop = _robustness(net, rng, 0.3)
    model = _loud(net)
    region = prop.regions[0]
    box = region.box
    crown = max(
        float(linear_output_bounds(net.then(-h.A, h.b), box.lo[None], box.hi[None])[0].output[1][0].min())
        for h in region.unsafe
    )
    assert crown < 0 < crown + margin_rounding(net, prop, model)  # the whole box's bound blocks the proof

    result = verify_relu_split(net, prop, VerifyOptions(timeout=20), Deadline(20), rounding=model)
    assert result.status is Status.UNSAT and result.proof is not None
    assert result.rounding is not None and result.margin_upper + result.rounding < 0
    cert = make_certificate(net, model, prop, result.proof, "relu-split")
    report = check(net, model, prop, cert)
    assert report.accepted, report.reason
    # and no run of the admitted arithmetic violates the property (it must not: it was proved)
    x = np.vstack([rng.uniform(box.lo, box.hi, (3000, box.lo.size)), box.lo, box.hi])
    for toward_zero in (False, True):
        y = _perturbed(net, x, rng, toward_zero)
        for hs in region.unsafe:
            assert np.all(np.min(hs.slack(y), axis=1) < 0)


def _steered(net: Network, x: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """The admitted run that pushes ``direction . y`` up most to first order: each error takes the sign of
    that objective's derivative in its pre-activation (exact where no ReLU changes phase)."""
    hs, zs, h = [], [], x + 0.0
    for i, layer in enumerate(net.layers):  # the exact run's phases
        hs.append(h)
        z = h @ layer.W.T + layer.b
        zs.append(z)
        h = z if i == len(net.layers) - 1 else np.maximum(z, 0.0)
    grads = [np.broadcast_to(direction, zs[-1].shape)]
    for k in range(len(net.layers) - 1, 0, -1):  # derivative in layer k-1's pre-activation
        grads.insert(0, (grads[0] @ net.layers[k].W) * (zs[k - 1] > 0))
    g_x = grads[0] @ net.layers[0].W
    h = x + np.sign(g_x) * INPUT_U * np.abs(x)
    for i, layer in enumerate(net.layers):
        room = GAMMA * (np.abs(h) @ np.abs(layer.W).T + np.abs(layer.b))
        z = h @ layer.W.T + layer.b + np.sign(grads[i]) * room
        h = z if i == len(net.layers) - 1 else np.maximum(z, 0.0)
    return h


@pytest.mark.parametrize("seed, width", [(s, w) for s in range(4) for w in (0.4, 1e-3)])
def test_the_deployed_bound_covers_every_admitted_run(seed, width):
    """``deployed_bound`` on a box's root domain (bounds widened by the carried errors) is above
    ``lambda . s'`` of every perturbed run, for the optimised and the initial slopes; on a small box (every
    phase fixed, the bound nearly exact) also of the run steered against it."""
    rng = np.random.default_rng(100 + seed)
    net = random_network(rng, [5, 24, 24, 24, 4], scale=1.2)
    A = rng.normal(size=(2, 4))
    b = rng.normal(size=2)
    folded = net.then(-A, b)
    c = rng.uniform(-1, 1, 5)
    lo, hi = c - width / 2, c + width / 2
    lb, _ = linear_output_bounds(folded, lo[None], hi[None])
    model = _loud(net)
    pre = [(z_lo[0], z_hi[0]) for z_lo, z_hi in lb.hidden]
    out = (np.full(4, -np.inf), np.full(4, np.inf))
    fresh, totals = model.layer_errors(net, lo, hi, [*pre, out])
    dom = Domains(
        [z_lo[None] - e for (z_lo, _), e in zip(pre, totals)],  # errors: (1, n) per layer
        [z_hi[None] + e for (_, z_hi), e in zip(pre, totals)],
        [np.zeros((1, z.size), dtype=np.int8) for z, _ in pre],
        [np.where(h >= -l, 1.0, 0.0)[None] for l, h in pre],
        [np.zeros((1, z.size)) for z, _ in pre],
        np.zeros((1, 2)),
    )
    before = float(deployed_bound(folded, dom, lo[None], hi[None], fresh, totals[:-1], -A)[0])
    optimise(folded, dom, lo[None], hi[None], steps=30)
    after = float(deployed_bound(folded, dom, lo[None], hi[None], fresh, totals[:-1], -A)[0])
    lam = np.exp(dom.theta[0] - dom.theta[0].max())
    lam /= lam.sum()
    x = np.vstack([rng.uniform(lo, hi, (4000, 5)), lo, hi])
    runs = [_perturbed(net, x, rng, False), _perturbed(net, x, rng, True), _steered(net, x, -(lam @ A))]
    for y in runs:
        assert float(((b - y @ A.T) @ lam).max()) <= after
    exact = float(((b - net.forward(x) @ A.T) @ lam).max())
    steered = float(((b - runs[2] @ A.T) @ lam).max())
    if width < 0.01:  # the steered run moves the objective by most of what the bound allows for rounding
        assert steered - exact > 0.5 * (after - exact)
    uniform = np.full(2, 0.5)  # the initial slopes' bound, with softmax(0) = uniform weights
    s = b - _perturbed(net, x, rng, False) @ A.T
    assert float((s @ uniform).max()) <= before


@pytest.mark.parametrize("seed", range(4))
def test_the_deployed_bound_of_a_split_domain_covers_its_admitted_runs(seed):
    """A domain fixing the exact network's phase of one neuron (with a multiplier on it): the bound holds
    for every admitted run of the inputs whose exact value has that phase, though the runtime's may not."""
    rng = np.random.default_rng(200 + seed)
    net = random_network(rng, [5, 24, 24, 24, 4], scale=1.2)
    A, b = rng.normal(size=(2, 4)), rng.normal(size=2)
    folded = net.then(-A, b)
    c = rng.uniform(-1, 1, 5)
    lo, hi = c - 0.2, c + 0.2
    lb, _ = linear_output_bounds(folded, lo[None], hi[None])
    model = _loud(net)
    pre = [(z_lo[0].copy(), z_hi[0].copy()) for z_lo, z_hi in lb.hidden]
    out = (np.full(4, -np.inf), np.full(4, np.inf))
    fresh, totals = model.layer_errors(net, lo, hi, [*pre, out])
    k = 1
    x_all = rng.uniform(lo, hi, (6000, 5))
    z_k = np.maximum(x_all @ net.layers[0].W.T + net.layers[0].b, 0.0) @ net.layers[1].W.T + net.layers[1].b
    both_sides = (z_k.max(axis=0) > 0) & (z_k.min(axis=0) < 0)  # a neuron both phases are sampled on
    j = int(np.flatnonzero(both_sides)[0])
    for side in (1, -1):
        sign = [np.zeros((1, z.size), dtype=np.int8) for z, _ in pre]
        sign[k][0, j] = side
        z_lo = [z.copy() for z, _ in pre]
        z_hi = [z.copy() for _, z in pre]
        if side > 0:
            z_lo[k][j] = 0.0
        else:
            z_hi[k][j] = 0.0
        dom = Domains(
            [zl[None] - e for zl, e in zip(z_lo, totals)],
            [zh[None] + e for zh, e in zip(z_hi, totals)],
            sign,
            [np.where(h >= -l, 1.0, 0.0)[None] for l, h in pre],
            [np.full((1, z.size), 2.0) for z, _ in pre],  # a large multiplier: the phase term must be paid
            np.zeros((1, 2)),
        )
        bound = float(deployed_bound(folded, dom, lo[None], hi[None], fresh, totals[:-1], -A)[0])
        x = x_all[side * z_k[:, j] >= 0]  # the exact phase of the domain
        for y in (_perturbed(net, x, rng, False), _perturbed(net, x, rng, True)):
            assert float(((b - y @ A.T) @ np.full(2, 0.5)).max()) <= bound


@pytest.mark.parametrize("seed", range(3))
def test_a_property_only_the_admitted_arithmetic_violates_gets_no_holds(seed):
    """The exact network keeps ``y0 - y1`` below a threshold on a small box, but a run the loud arithmetic
    admits (steered against the property) crosses it: the exact network's proof must be rejected for the
    deployed model, and ReLU splitting in the deployed arithmetic must not claim it."""
    rng = np.random.default_rng(300 + seed)
    net = random_network(rng, [5, 24, 24, 24, 3])
    c = rng.uniform(0, 1, 5)
    lo, hi = c - 5e-4, c + 5e-4
    x = np.vstack([rng.uniform(lo, hi, (4000, 5)), lo, hi])
    direction = np.array([1.0, -1.0, 0.0])
    exact = float((net.forward(x) @ direction).max())
    steered = float((_steered(net, x, direction) @ direction).max())
    assert steered > exact + 1e-4  # the loud arithmetic moves it measurably
    threshold = exact + 0.3 * (steered - exact)
    # unsafe: y0 - y1 >= threshold, i.e. -y0 + y1 <= -threshold
    unsafe = HalfSpaces(-direction[None], np.array([-threshold]))
    prop = Property("above", (Region(Box(lo, hi), (unsafe,)),), 3)
    model = _loud(net)
    proved = verify_relu_split(net, prop, VerifyOptions(timeout=20), Deadline(20))  # the exact network
    assert proved.status is Status.UNSAT and proved.proof is not None
    cert = make_certificate(net, model, prop, proved.proof, "relu-split")
    assert not check(net, model, prop, cert).accepted
    deployed = verify_relu_split(net, prop, VerifyOptions(timeout=20), Deadline(20), rounding=model)
    assert deployed.status is not Status.UNSAT


@pytest.mark.parametrize("seed", range(3))
def test_the_runtime_hidden_bounds_hold_for_runs_steered_at_them(seed):
    """The runtime's hidden bounds, the engine's (``runtime_bounds``) and the checker's own
    (``_runtime_hidden``), on a small box: every admitted run steered to push one neuron up or down stays
    within them (and is close to them: the steering nearly attains the bound there)."""
    from colonverify.bounds.deployed import runtime_bounds
    from colonverify.proof import checker

    rng = np.random.default_rng(400 + seed)
    net = random_network(rng, [5, 24, 24, 24, 3])
    c = rng.uniform(0, 1, 5)
    lo, hi = c - 5e-4, c + 5e-4
    # every neuron of layers 1 and 2 at zero at the centre: unstable once widened, so refined
    layers = list(net.layers)
    for k in (1, 2):
        z = Network(tuple(layers[: k + 1])).forward(c)
        layers[k] = Affine(layers[k].W, layers[k].b - z)
    net = Network(tuple(layers))
    model = _loud(net)
    lb, _ = linear_output_bounds(net, lo[None], hi[None])
    fresh, totals = model.layer_errors(net, lo, hi, list(lb.pre))
    engine = runtime_bounds(net, lo[None], hi[None], list(lb.hidden), fresh, totals[:-1])
    layers = [(a.W, a.b) for a in net.layers]
    own = checker._runtime_hidden(layers, model, lo[None], hi[None], None)
    assert own is not None
    x = np.vstack([rng.uniform(lo, hi, (300, 5)), lo, hi])
    for k in (1, 2):
        trunc = Network(net.layers[: k + 1])
        for j in range(net.layers[k].out_dim):
            for side in (1.0, -1.0):
                unit = np.zeros(net.layers[k].out_dim)
                unit[j] = side
                z = _steered(trunc, x, unit)[:, j]
                for z_lo, z_hi in (engine[k], own[k]):
                    assert np.all(z <= z_hi[0, j]) and np.all(z >= z_lo[0, j])
