"""The deployed arithmetic's error bound, carried layer by layer through the interval Jacobian: still a bound
on what the float32 runtime does, and on deep nets far below the crude forward bound (issue 28)."""

from __future__ import annotations

import numpy as np
import pytest
from nets import SHARED, admitted_run, random_network

from colonverify.bounds import symbolic_bounds
from colonverify.loaders import load_model
from colonverify.loaders.onnx import save_onnx
from colonverify.proof import checker
from colonverify.properties import load_property
from colonverify.verify import Status, VerifyOptions, verify


def _layers(net):
    return [(a.W, a.b) for a in net.layers]


@pytest.mark.parametrize(
    "sizes, seed, width",
    [
        ([8, 32, 32, 32, 32, 4], 0, 0.5),
        ([16, 64, 64, 64, 64, 64, 5], 1, 1e-3),
        ([5, 50, 50, 50, 50, 5], 2, 0.05),
    ],
)
def test_the_carried_bound_covers_the_float32_runtime(tmp_path, sizes, seed, width):
    path = tmp_path / "m.onnx"
    rng = np.random.default_rng(seed)
    save_onnx(random_network(rng, sizes, scale=1.5), path)  # weights a little larger than He: errors grow
    model = load_model(path)
    net = model.network
    for _ in range(4):
        c = rng.uniform(-1, 1, sizes[0])
        lo, hi = c - width / 2, c + width / 2
        pre = list(symbolic_bounds(net, lo, hi).pre)
        e = model.rounding.output_error(net, lo, hi, pre)
        assert np.all(e <= model.rounding.output_error(net, lo, hi, pre, tight=False))
        x = np.vstack([rng.uniform(lo, hi, (2000, lo.size)), lo, hi])
        deviation = np.abs(model.runtime(x) - net.forward(x)).max(axis=0)
        assert np.all(deviation <= e)
        # the checker's own derivation of the same bound (its pre-activation bounds: plain intervals)
        relax = checker._hidden(_layers(net), lo[None], hi[None], False, None, None)
        _, total = checker._deployed(model.rounding, lo[None], hi[None], relax, _layers(net))
        assert np.all(deviation <= total[-1][0])


def test_on_a_deep_net_carrying_per_layer_beats_the_crude_bound_by_orders(tmp_path):
    path = tmp_path / "deep.onnx"
    save_onnx(random_network(np.random.default_rng(3), [64] + [128] * 6 + [10]), path)
    model = load_model(path)
    net = model.network
    c = np.random.default_rng(3).uniform(0, 1, 64)
    lo, hi = c - 5e-4, c + 5e-4
    pre = list(symbolic_bounds(net, lo, hi).pre)
    tight = model.rounding.output_error(net, lo, hi, pre).max()
    crude = model.rounding.output_error(net, lo, hi, pre, tight=False).max()
    assert tight < crude / 500  # 2000x here: 1.6e-3 against 3.3 (the interval Jacobian alone: 340x)


ACAS = SHARED / "acasxu"


@pytest.mark.slow
@pytest.mark.skipif(not ACAS.is_dir(), reason="shared benchmarks not available")
def test_acas_1_1_property_5_is_proved_in_the_deployed_arithmetic():
    """Best margin about -0.0013: with the error carried to the outputs only it timed out; VNN-COMP: unsat."""
    model = load_model(ACAS / "onnx" / "ACASXU_run2a_1_1_batch_2000.onnx")
    v = verify(model, load_property(ACAS / "vnnlib" / "prop_5.vnnlib"), VerifyOptions(timeout=60))
    assert v.status is Status.UNSAT and v.checked is not None and v.checked.accepted
    assert v.margin_upper + v.rounding_bound < 0


@pytest.mark.parametrize("sizes, seed", [([6, 24, 24, 24, 24, 3], 4), ([10, 40, 40, 40, 40, 40, 40, 4], 5)])
@pytest.mark.parametrize("width", [0.0, 1e-3, 0.2])
def test_the_bound_covers_an_adversarial_arithmetic_that_flips_phases(sizes, seed, width):
    """A loud rounding model (gamma 1e-3 per layer): errors large enough to flip many ReLUs, so both ways of
    carrying (the interval Jacobian and the cut at uncertain ReLUs) are exercised where they matter; the
    library's bound and the checker's own must cover every perturbed run."""
    from colonverify.rounding import LayerRounding, RoundingModel

    rng = np.random.default_rng(seed)
    net = random_network(rng, sizes, scale=1.2)
    g = 1e-3
    model = RoundingModel(
        "float32", 0.0, tuple(LayerRounding(np.abs(a.W), np.abs(a.b), g) for a in net.layers)
    )
    for _ in range(3):
        c = rng.uniform(-1, 1, sizes[0])
        lo, hi = c - width / 2, c + width / 2
        pre = list(symbolic_bounds(net, lo, hi).pre)
        e = model.output_error(net, lo, hi, pre)
        relax = checker._hidden(_layers(net), lo[None], hi[None], False, None, None)
        fresh, total = checker._deployed(model, lo[None], hi[None], relax, _layers(net))
        e_checker = np.minimum(total[-1][0], checker._output_error(_layers(net), fresh, total, relax)[0])
        x = rng.uniform(lo, hi, (400, lo.size))
        exact = net.forward(x)
        for toward_zero in (False, True):
            deviation = np.abs(admitted_run(net, x, g, rng, toward_zero) - exact).max(axis=0)
            assert np.all(deviation <= e)
            assert np.all(deviation <= e_checker)
