"""CROWN's refinement of unstable neurons gives the same bounds however its rows are blocked or laid out."""

from __future__ import annotations

import importlib

import numpy as np
import pytest
from nets import random_network

from colonverify.bounds import linear_output_bounds

symbolic = importlib.import_module("colonverify.bounds.symbolic")


def _boxes(rng: np.random.Generator, n_in: int, widths: list[float]) -> tuple[np.ndarray, np.ndarray]:
    c = rng.uniform(-1, 1, (len(widths), n_in))
    half = np.array(widths)[:, None] * rng.uniform(0.5, 1.0, (len(widths), n_in))
    return c - half, c + half


@pytest.mark.parametrize(
    "widths",
    [[0.5] * 12, [0.0, 0.001, 2.0, 0.0, 0.0, 0.0, 1.5]],
    ids=["padded-by-box", "one-row-each"],  # even unstable counts per box, and very uneven ones
)
def test_blocked_refinement_equals_one_block(monkeypatch, widths):
    rng = np.random.default_rng(5)
    net = random_network(rng, [6, 20, 20, 20, 20, 3])
    lo, hi = _boxes(rng, 6, widths)
    for name in ("REFINE_BLOCK", "REFINE_UNPADDED"):  # the cache-sized blocks as large as memory allows
        monkeypatch.setattr(symbolic, name, symbolic.REFINE_ELEMENTS)
    whole = linear_output_bounds(net, lo, hi)
    monkeypatch.setattr(symbolic, "REFINE_ELEMENTS", 64)  # a block of one box or a few rows
    blocked = linear_output_bounds(net, lo, hi)
    for name in ("lower", "upper", "lower_coef", "upper_coef", "lower_const", "upper_const"):
        np.testing.assert_allclose(getattr(blocked[1], name), getattr(whole[1], name), rtol=1e-12, atol=1e-12)
    for (a_lo, a_hi), (b_lo, b_hi) in zip(blocked[0].pre, whole[0].pre, strict=True):
        np.testing.assert_allclose(a_lo, b_lo, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(a_hi, b_hi, rtol=1e-12, atol=1e-12)
