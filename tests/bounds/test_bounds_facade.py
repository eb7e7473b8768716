"""``compute_bounds``: every method is sound and no looser than interval, alpha no looser than CROWN."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from nets import network_and_boxes, random_network

from colonverify.bounds import BoundMethod, bounds, compute_bounds, symbolic_bounds
from colonverify.properties.property import Box

SLACK = 1e-9
ORDER = ["interval", "forward", "crown", "alpha"]


@settings(max_examples=40, deadline=None)
@given(network_and_boxes())
def test_methods_are_sound_and_nested(case):
    net, lo, hi, rng = case
    x = lo[:, None, :] + rng.random((lo.shape[0], 200, lo.shape[1])) * (hi - lo)[:, None, :]
    y = net.forward(x.reshape(-1, lo.shape[1])).reshape(lo.shape[0], 200, -1)
    found = {m: compute_bounds(net, lo, hi, m, alpha_steps=10).layers.output for m in ORDER}
    for y_lo, y_hi in found.values():
        assert np.all(y >= y_lo[:, None, :] - SLACK) and np.all(y <= y_hi[:, None, :] + SLACK)
    # tighter hidden bounds can flip CROWN's adaptive slopes, so forward and crown are not ordered
    for looser, tighter in (("interval", "forward"), ("interval", "crown"), ("crown", "alpha")):
        assert np.all(found[tighter][0] >= found[looser][0] - SLACK)
        assert np.all(found[tighter][1] <= found[looser][1] + SLACK)


def test_alpha_tightens_a_deep_net_and_interval_has_no_linear_bounds():
    rng = np.random.default_rng(3)
    net = random_network(rng, [5, 40, 40, 40, 2])
    lo, hi = -np.ones((3, 5)), np.ones((3, 5))
    crown = compute_bounds(net, lo, hi, "crown")
    alpha = compute_bounds(net, lo, hi, BoundMethod.ALPHA, alpha_steps=30)
    assert np.all(alpha.layers.output[1] < crown.layers.output[1] - 1e-3)
    assert np.all(alpha.layers.output[0] > crown.layers.output[0] + 1e-3)
    assert compute_bounds(net, lo, hi, "interval").linear is None


def test_one_box_shapes_and_no_old_method_names():
    rng = np.random.default_rng(5)
    net = random_network(rng, [4, 10, 10, 10, 3])
    box = Box(np.full(4, -0.3), np.full(4, 0.2))
    with pytest.raises(ValueError):
        BoundMethod("symbolic")  # the 0.1 name of crown: no aliases are kept
    one = bounds(net, box, "crown")
    ref = symbolic_bounds(net, box.lo, box.hi)
    for (a_lo, a_hi), (b_lo, b_hi) in zip(one.pre, ref.pre, strict=True):
        assert a_lo.shape == (a_lo.size,)
        np.testing.assert_array_equal(a_lo, b_lo)
        np.testing.assert_array_equal(a_hi, b_hi)
    with pytest.raises(ValueError):
        compute_bounds(net, box.lo, box.hi, "zonotope")
