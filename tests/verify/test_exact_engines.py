"""The exact engines (MILP, SMT) agree with each other, with dense sampling and with known answers."""

from __future__ import annotations

import numpy as np
import pytest
from nets import SHARED, picks_property, random_box, random_network
from suite import fast_and_slow

from colonverify.errors import ModelLoadError
from colonverify.loaders import LoadedModel, load_model
from colonverify.properties import load_property
from colonverify.properties.property import HalfSpaces, Property, Region
from colonverify.verify import Status, VerifyOptions, verify

ARCHS = [[2, 8, 8, 3], [3, 8, 6, 4], [4, 6, 6, 6, 2], [2, 12, 3], [5, 10, 5]]


def _sampled_margins(net, prop: Property, n: int, rng) -> np.ndarray:
    out = []
    for region in prop.regions:
        x = rng.uniform(region.box.lo, region.box.hi, (n, region.box.dim))
        y = net.forward(x)
        for hs in region.unsafe:
            out.append(np.min(hs.slack(y), axis=1))
    return np.concatenate(out)


def _random_case(seed: int):
    rng = np.random.default_rng(seed)
    sizes = ARCHS[seed % len(ARCHS)]
    net = random_network(rng, sizes)
    box = random_box(rng, sizes[0], width=1.0)
    if seed % 3 == 0 and sizes[-1] > 1:
        prop = picks_property(box, int(rng.integers(sizes[-1])), sizes[-1])
    else:  # random polytopes, sometimes a disjunction of two
        ks = rng.integers(1, 3, size=int(rng.integers(1, 3)))
        polys = tuple(
            HalfSpaces(rng.normal(size=(int(k), sizes[-1])), rng.normal(0, 0.5, int(k))) for k in ks
        )
        prop = Property("rand", (Region(box, polys),), sizes[-1])
    return net, prop, rng


@pytest.mark.parametrize("seed", fast_and_slow(range(50), fast={0, 1, 3, 4}))
def test_milp_and_smt_agree_on_random_networks(seed):
    net, prop, rng = _random_case(seed)
    milp = verify(net, prop, VerifyOptions(method="milp", timeout=30, exact_margin=True))
    smt = verify(net, prop, VerifyOptions(method="smt", timeout=30))
    assert milp.status in (Status.SAT, Status.UNSAT)
    assert smt.status == milp.status, (milp, smt)
    sampled = _sampled_margins(net, prop, 2000, rng)
    if np.max(sampled) >= 0:
        assert milp.status is Status.SAT
    if milp.status is Status.UNSAT:
        assert np.max(sampled) < 0
    # the MILP margin is the optimum: no sample beats it
    assert np.max(sampled) <= milp.margin + 1e-6
    for v in (milp, smt):
        if v.status is Status.SAT:
            cex = v.counterexample
            assert prop.regions[0].box.contains(cex.x)
            assert prop.margin(cex.x, net.forward(cex.x)) >= 0


NEAR_ZERO_CASES = [("milp", seed) for seed in range(12)] + [("smt", seed) for seed in (0, 1, 3, 4, 8)]


@pytest.mark.parametrize(
    "method, seed",
    fast_and_slow(NEAR_ZERO_CASES, fast={("milp", 0), ("smt", 3)}),
)
def test_near_zero_margins_never_give_a_wrong_unsat(method, seed):
    net, prop, _ = _random_case(seed)
    region = prop.regions[0]
    one = Property("p", (Region(region.box, region.unsafe[:1]),), prop.n_outputs)
    best = verify(net, one, VerifyOptions(method="milp", exact_margin=True))
    m_star = best.margin
    hs = region.unsafe[0]
    tol = VerifyOptions().tolerance
    for delta, allowed in [
        (1e-3, {Status.UNSAT}),  # true margin -1e-3: safe
        (-1e-3, {Status.SAT}),  # true margin +1e-3: violated
        (tol / 2, {Status.UNKNOWN, Status.SAT, Status.TIMEOUT}),  # within tolerance of zero: never UNSAT
        (0.0, {Status.UNKNOWN, Status.SAT, Status.TIMEOUT}),
        (-1e-5, {Status.SAT, Status.UNKNOWN, Status.TIMEOUT}),
    ]:
        shifted = HalfSpaces(hs.A, hs.b - m_star - delta)
        p = Property("shifted", (Region(region.box, (shifted,)),), prop.n_outputs)
        v = verify(net, p, VerifyOptions(method=method, timeout=20))
        assert v.status in allowed, (delta, v)
        if v.status is Status.SAT:
            assert p.margin(v.counterexample.x, net.forward(v.counterexample.x)) >= 0


@pytest.mark.parametrize("seed", fast_and_slow(range(10), fast=range(4)))
def test_decision_mode_margins_are_certified(seed):
    net, prop, rng = _random_case(seed)
    exact = verify(net, prop, VerifyOptions(method="milp", exact_margin=True))
    fast = verify(net, prop, VerifyOptions(method="milp"))
    assert fast.status == exact.status
    if fast.status is Status.SAT:
        assert 0 <= fast.margin <= exact.margin + 1e-7  # a witness: violated by at least this
    else:
        assert exact.margin <= fast.margin + 1e-7 and fast.margin < 0  # a bound: safe by at least this


@pytest.mark.skipif(not (SHARED / "test").is_dir(), reason="shared benchmarks not available")
@pytest.mark.parametrize("name", ["test_nano", "test_tiny", "test_small"])
@pytest.mark.parametrize("method", ["milp", "smt"])
def test_vnncomp_toy_instances_hold(name, method):
    model = load_model(SHARED / "test" / f"{name}.onnx")
    prop = load_property(SHARED / "test" / f"{name}.vnnlib")
    assert verify(model, prop, VerifyOptions(method=method, timeout=30)).status is Status.UNSAT


def test_sat_counterexample_is_replayed_on_onnxruntime(tmp_path, rng):
    from colonverify.loaders.onnx import save_onnx

    net = random_network(rng, [3, 8, 4])
    path = tmp_path / "n.onnx"
    save_onnx(net, path)
    model = load_model(path)
    box = random_box(rng, 3, width=2.0)
    for action in range(4):
        v = verify(model, picks_property(box, action, 4), VerifyOptions(method="milp"))
        if v.status is Status.SAT:
            y_rt = model.runtime(v.counterexample.x[None])[0]
            np.testing.assert_allclose(v.counterexample.y, y_rt)  # the reported output is onnxruntime's
            assert np.argmax(y_rt) == action or y_rt[action] >= np.max(y_rt)
            return
    pytest.fail("expected at least one reachable action")


def test_failed_replay_is_unknown_never_sat(rng):
    net = random_network(rng, [2, 6, 3])
    box = random_box(rng, 2, width=2.0)
    # y_0 <= f(center)_0 + 10 holds on the Network near the centre, but this "runtime" answers 1e6
    prop = Property("p", (Region(box, (HalfSpaces([[1.0, 0, 0]], [net.forward(box.center)[0] + 10]),)),), 3)
    liar = LoadedModel(path=None, network=net, _make_runtime=lambda: lambda x: np.full((len(x), 3), 1e6))
    with pytest.raises(ModelLoadError, match="self-check failed"):  # the property-box check sees it first
        verify(liar, prop, VerifyOptions(method="milp"))

    def replay_liar(x: np.ndarray) -> np.ndarray:  # honest on the check's batches, lies on single points
        return net.forward(x) if len(x) > 1 else np.full((len(x), 3), 1e6)

    sly = LoadedModel(path=None, network=net, _make_runtime=lambda: replay_liar)
    v = verify(sly, prop, VerifyOptions(method="milp"))
    assert v.status is Status.UNKNOWN and "unconfirmed" in v.reason


@pytest.mark.skipif(not (SHARED / "acasxu").is_dir(), reason="shared benchmarks not available")
@pytest.mark.parametrize("method", fast_and_slow(["milp", "smt"], fast={"milp"}))
def test_timeout_is_reported_as_timeout(method):
    model = load_model(SHARED / "acasxu" / "onnx" / "ACASXU_run2a_1_1_batch_2000.onnx")
    prop = load_property(SHARED / "acasxu" / "vnnlib" / "prop_2.vnnlib")
    v = verify(model, prop, VerifyOptions(method=method, timeout=0.25))
    assert v.status is Status.TIMEOUT and v.time_s < 10
