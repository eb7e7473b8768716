"""Optimised output bounds are sound for the slack combination they claim, and never looser than CROWN."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from nets import network_and_boxes, random_network

from colonverify.bounds import linear_output_bounds
from colonverify.bounds.alpha import Slopes, optimise_rows, optimised_upper
from colonverify.verify.split import influence

SLACK = 1e-9


def _samples(rng, lo, hi, n=400):
    x = lo[:, None, :] + rng.random((lo.shape[0], n, lo.shape[1])) * (hi - lo)[:, None, :]
    corners = np.where(rng.random((lo.shape[0], 30, lo.shape[1])) < 0.5, lo[:, None, :], hi[:, None, :])
    return np.concatenate([x, corners], axis=1)


@settings(max_examples=60, deadline=None)
@given(network_and_boxes(), st.integers(0, 40))
def test_optimised_bound_covers_the_smallest_masked_output(case, steps):
    """``min_k y_k <= lambda . y <= U`` for the bound's (unreturned) ``lambda``: it covers ``min_k y_k``."""
    net, lo, hi, rng = case
    pre, lin = linear_output_bounds(net, lo, hi)
    B, m = lin.upper.shape
    mask = rng.random((B, m)) < 0.7
    mask[np.arange(B), rng.integers(0, m, B)] = True
    start = np.where(mask, lin.upper, np.inf).argmin(axis=1)
    weights = np.zeros((B, m))
    weights[np.arange(B), start] = 1.0
    tight = optimised_upper(net, pre, lo, hi, np.arange(B), weights, mask, steps=steps)
    y = net.forward(_samples(rng, lo, hi).reshape(-1, lo.shape[1])).reshape(B, -1, m)
    smallest = np.where(mask[:, None, :], y, np.inf).min(axis=2).max(axis=1)
    assert np.all(smallest <= tight + SLACK)
    # the first iterate is CROWN with the starting weights, so the result is never looser
    crown = optimised_upper(net, pre, lo, hi, np.arange(B), weights, mask, steps=0)
    assert np.all(tight <= crown + SLACK)


@settings(max_examples=40, deadline=None)
@given(network_and_boxes(), st.integers(0, 8))
def test_a_warm_start_from_any_slopes_and_weights_is_sound(case, steps):
    """A child box starting from its parent's slopes (here: arbitrary ones in [0, 1], arbitrary weights)
    still gets an upper bound of ``min_k y_k`` over its masked outputs; the slopes it returns stay in [0, 1]
    and restart the optimiser where it stopped (its first iterate is no worse than that result)."""
    net, lo, hi, rng = case
    pre, lin = linear_output_bounds(net, lo, hi)
    B, m = lin.upper.shape
    mask = rng.random((B, m)) < 0.7
    mask[np.arange(B), rng.integers(0, m, B)] = True
    weights = np.where(mask, 1.0, 0.0) / mask.sum(axis=1, keepdims=True)
    hidden = [z_lo.shape[1] for z_lo, _ in pre.pre[:-1]]
    start = Slopes([rng.random((B, n)).astype(np.float32) for n in hidden], rng.normal(size=(B, m)))
    tight, slopes = optimise_rows(net, pre, lo, hi, np.arange(B), weights, mask, steps, start=start)
    y = net.forward(_samples(rng, lo, hi).reshape(-1, lo.shape[1])).reshape(B, -1, m)
    smallest = np.where(mask[:, None, :], y, np.inf).min(axis=2).max(axis=1)
    assert np.all(smallest <= tight + SLACK)
    assert all(np.all((a >= 0) & (a <= 1)) for a in slopes.alpha)
    again, _ = optimise_rows(net, pre, lo, hi, np.arange(B), weights, mask, 0, start=slopes)
    assert np.all(again <= tight + SLACK)


@settings(max_examples=30, deadline=None)
@given(network_and_boxes())
def test_single_output_bound_is_sound_and_never_looser(case):
    net, lo, hi, rng = case
    pre, lin = linear_output_bounds(net, lo, hi)
    B, m = lin.upper.shape
    for k in range(m):
        weights = np.zeros((B, m))
        weights[:, k] = 1.0
        tight = optimised_upper(net, pre, lo, hi, np.arange(B), weights, weights > 0, steps=30)
        y = net.forward(_samples(rng, lo, hi).reshape(-1, lo.shape[1])).reshape(B, -1, m)
        assert np.all(y[:, :, k].max(axis=1) <= tight + SLACK)
        crown = optimised_upper(net, pre, lo, hi, np.arange(B), weights, weights > 0, steps=0)
        assert np.all(tight <= crown + SLACK)


def test_optimisation_tightens_a_loose_bound():
    rng = np.random.default_rng(3)
    net = random_network(rng, [5, 40, 40, 40, 1])
    lo, hi = -np.ones((4, 5)), np.ones((4, 5))
    pre, lin = linear_output_bounds(net, lo, hi)
    tight = optimised_upper(net, pre, lo, hi, np.arange(4), np.ones((4, 1)), np.ones((4, 1), bool), steps=30)
    assert np.all(tight < lin.upper[:, 0] - 1e-3)


@settings(max_examples=30, deadline=None)
@given(network_and_boxes())
def test_influence_is_non_negative_and_zero_on_degenerate_inputs(case):
    net, lo, hi, rng = case
    hi = hi.copy()
    flat = rng.random(lo.shape) < 0.3
    hi[flat] = lo[flat]
    pre, lin = linear_output_bounds(net, lo, hi, trace=True)
    score = influence(pre, lin, lo, hi)
    assert score.shape == lin.upper_coef.shape
    assert np.all(score >= 0)
    assert np.all(score[np.broadcast_to(flat[:, None, :], score.shape)] == 0)
    some = np.flatnonzero(rng.random(lo.shape[0]) < 0.5)
    # a heuristic, computed for a subset of the boxes: the same up to the rounding of a smaller product
    np.testing.assert_allclose(influence(pre, lin, lo, hi, boxes=some), score[some], rtol=1e-12, atol=1e-15)
