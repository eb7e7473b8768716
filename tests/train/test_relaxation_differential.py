"""Certified training's torch relaxation pinned to the verifier's numpy rule (``colonverify/bounds``).

``train/certify.py`` bounds the property margin in torch (IBP, CROWN-IBP) so that the bound can be
differentiated; the verifier bounds it in numpy (``bounds/interval.py``, ``bounds/relu.py``,
``bounds/backward.py``). The two must be the same relaxation: the same lines for every neuron (ties and
exactly-zero bounds included), the same IBP bounds and the same CROWN bound given the same intermediate
bounds, on random small networks and boxes (float64 on both sides).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from colonverify.bounds.backward import Domains, backward
from colonverify.bounds.interval import interval_bounds
from colonverify.bounds.relu import relu_relaxation
from colonverify.train.certify import _ibp_hidden, _ibp_slack_upper, crown_slack_upper, relu_lines
from colonverify.train.onnx_export import actor_to_network

# (lo, hi) of every case the rule distinguishes: stable either side, exactly-zero bounds, the CROWN tie
# hi == -lo, unstable leaning either way, and a degenerate point at 0
SPECIAL = [
    (0.0, 1.0),  # lo == 0: active
    (-1.0, 0.0),  # hi == 0: inactive
    (0.0, 0.0),  # both zero: active (lo >= 0 is checked first)
    (-2.0, 2.0),  # tie hi == -lo: lower slope 1
    (-0.5, 0.5),
    (-3.0, 1.0),  # hi < -lo: lower slope 0
    (-1.0, 3.0),  # hi > -lo: lower slope 1
    (0.5, 2.0),
    (-2.0, -0.5),
    (1e-300, 1.0),
    (-1.0, 1e-300),
]


def test_relu_lines_equal_the_numpy_rule_exactly():
    rng = np.random.default_rng(0)
    lo = np.concatenate([np.array([lo for lo, _ in SPECIAL]), rng.normal(size=200)])
    hi = np.concatenate([np.array([hi for _, hi in SPECIAL]), lo[len(SPECIAL) :] + rng.exponential(size=200)])
    hi[len(SPECIAL) :: 7] = -lo[len(SPECIAL) :: 7]  # more ties (some stable: lo > 0 > hi is impossible here)
    keep = hi >= lo
    lo, hi = lo[keep], hi[keep]
    ref = relu_relaxation(lo, hi)
    up, bias, low = (t.numpy() for t in relu_lines(torch.from_numpy(lo), torch.from_numpy(hi)))
    np.testing.assert_array_equal(up, ref.up_slope)
    np.testing.assert_array_equal(bias + 0.0, ref.up_bias + 0.0)  # (-0.0 == 0.0 either way)
    np.testing.assert_array_equal(low, ref.low_slope)
    # the tie rule, spelled out
    tie = relu_lines(torch.tensor([-2.0], dtype=torch.float64), torch.tensor([2.0], dtype=torch.float64))
    assert tie[2].item() == 1.0 == relu_relaxation(np.array([-2.0]), np.array([2.0])).low_slope[0]


def test_relu_lines_are_differentiable_without_nans():
    lo = torch.tensor([0.0, -1.0, 0.0, -2.0, 1.0], requires_grad=True)
    hi = torch.tensor([1.0, 0.0, 0.0, 2.0, 1.0], requires_grad=True)
    up, bias, low = relu_lines(lo, hi)
    (up.sum() + bias.sum() + low.sum()).backward()
    assert torch.isfinite(lo.grad).all() and torch.isfinite(hi.grad).all()


def _net(sizes: tuple[int, ...], seed: int, zero_bias: bool = False) -> nn.Sequential:
    torch.manual_seed(seed)
    mods: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        mods.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            mods.append(nn.ReLU())
    net = nn.Sequential(*mods).double()
    if zero_bias:  # a box centred at 0 then gives every first-layer neuron the tie lo == -hi
        with torch.no_grad():
            for m in net:
                if isinstance(m, nn.Linear):
                    m.bias.zero_()
    return net


def _boxes(n: int, d: int, seed: int, centred: bool) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    if centred:
        r = rng.uniform(0.1, 1.0, (n, d))
        return -r, r
    lo = rng.uniform(-1.0, 1.0, (n, d))
    return lo, lo + rng.uniform(0.0, 0.5, (n, d))


CASES = [((4, 6, 5, 3), 0, False, False), ((5, 8, 3), 1, False, False), ((3, 4, 4, 4, 2), 2, True, True)]


@pytest.mark.parametrize(("sizes", "seed", "zero_bias", "centred"), CASES)
def test_ibp_equals_numpy_interval_bounds(sizes, seed, zero_bias, centred):
    actor = _net(sizes, seed, zero_bias)
    net = actor_to_network(actor)
    lo, hi = _boxes(6, sizes[0], seed, centred)
    _, c, r, bounds = _ibp_hidden(actor.double(), torch.from_numpy(lo), torch.from_numpy(hi))
    ref = interval_bounds(net, lo, hi)
    for (tl, th), (nl, nh) in zip(bounds, ref.hidden, strict=True):
        np.testing.assert_allclose(tl.detach().numpy(), nl, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(th.detach().numpy(), nh, rtol=1e-12, atol=1e-12)
    # the slack bound with the polytope folded into the last layer, as Network.then folds it
    A = np.random.default_rng(seed).normal(size=(2, sizes[-1]))
    b = np.random.default_rng(seed + 1).normal(size=2)
    got = _ibp_slack_upper(
        [m for m in actor if isinstance(m, nn.Linear)][-1], c, r, torch.from_numpy(A), torch.from_numpy(b)
    )
    want = interval_bounds(net.then(-A, b), lo, hi).output[1]
    np.testing.assert_allclose(got.detach().numpy(), want, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize(("sizes", "seed", "zero_bias", "centred"), CASES)
def test_crown_equals_numpy_backward_bound(sizes, seed, zero_bias, centred):
    """Given the same (IBP) intermediate bounds, torch's CROWN slack bound == ``bounds.backward`` with
    CROWN's adaptive slopes and ``lambda`` one slack row at a time."""
    actor = _net(sizes, seed, zero_bias)
    net = actor_to_network(actor)
    lo, hi = _boxes(5, sizes[0], seed, centred)
    tlo, thi = torch.from_numpy(lo), torch.from_numpy(hi)
    linears, _, _, bounds = _ibp_hidden(actor, tlo, thi)
    rng = np.random.default_rng(seed + 2)
    A, b = rng.normal(size=(3, sizes[-1])), rng.normal(size=3)
    with torch.no_grad():
        ub, _ = crown_slack_upper(
            linears, bounds, (tlo + thi) / 2, (thi - tlo) / 2, torch.from_numpy(A), torch.from_numpy(b)
        )
    folded = net.then(-A, b)
    m = A.shape[0]
    ties = 0
    for i in range(lo.shape[0]):
        layer_lo = [np.repeat(bl[i : i + 1].detach().numpy(), m, axis=0) for bl, _ in bounds]
        layer_hi = [np.repeat(bh[i : i + 1].detach().numpy(), m, axis=0) for _, bh in bounds]
        ties += sum(int(np.sum((l_ < 0) & (h_ == -l_))) for l_, h_ in zip(layer_lo, layer_hi))
        dom = Domains(
            layer_lo,
            layer_hi,
            [np.zeros_like(x) for x in layer_lo],
            [relu_relaxation(l_, h_).low_slope for l_, h_ in zip(layer_lo, layer_hi)],  # CROWN's adaptive
            [np.zeros_like(x) for x in layer_lo],
            np.zeros((m, m)),
            lam=np.eye(m),
        )
        want = backward(folded, dom, lo[i], hi[i]).bound
        np.testing.assert_allclose(ub[i].numpy(), want, rtol=1e-9, atol=1e-9)
    if zero_bias and centred:
        assert ties > 0  # the tie rule was exercised
