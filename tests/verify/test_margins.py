"""Certified margins and the deployed arithmetic: what every Verdict's numbers promise.

``margin_lower`` is a real input's margin on the deployed model, ``margin_upper`` a proved bound on the
exact network's, ``rounding_bound`` how far float32/float64 can move the margin; UNSAT needs
``margin_upper < -(tolerance + rounding_bound)``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from nets import onnx_chain, picks_property, random_box, random_network
from suite import fast_and_slow
from typer.testing import CliRunner

from colonverify.bounds import symbolic_bounds
from colonverify.cli import app
from colonverify.engines import ENGINES
from colonverify.loaders import load_model
from colonverify.loaders.onnx import save_onnx
from colonverify.network import Affine, Network
from colonverify.properties import load_property
from colonverify.properties.property import Box, HalfSpaces, Property, Region
from colonverify.verify import Status, VerifyOptions, verify
from colonverify.verify.common import margin_rounding

ROOT = Path(__file__).resolve().parents[2]


def _case(seed: int):
    rng = np.random.default_rng(500 + seed)
    sizes = [[2, 8, 8, 3], [3, 10, 4], [4, 8, 8, 3]][seed % 3]
    net = random_network(rng, sizes)
    box = random_box(rng, sizes[0], width=1.0)
    if seed % 2:
        polys = (HalfSpaces(rng.normal(size=(2, sizes[-1])), rng.normal(0, 0.5, 2)),)
        return net, Property("rand", (Region(box, polys),), sizes[-1])
    return net, picks_property(box, int(rng.integers(sizes[-1])), sizes[-1])


@pytest.mark.parametrize("seed", fast_and_slow(range(12), fast=range(3)))
def test_every_engines_margins_bracket_the_exact_optimum(seed):
    net, prop = _case(seed)
    exact = verify(net, prop, VerifyOptions(method="milp", exact_margin=True))
    opt_lo, opt_hi = exact.margin_lower, exact.margin_upper
    assert opt_lo is not None and opt_hi is not None and opt_lo <= opt_hi + 1e-9
    for method in ENGINES:
        v = verify(net, prop, VerifyOptions(method=method, timeout=30))
        if method != "smt":  # z3 has a point only when it found one; the others always have one
            assert v.margin_lower is not None and v.margin_upper is not None, method
        if v.margin_lower is not None:
            assert v.margin_lower <= opt_hi + 1e-6, (method, v)  # a real point never beats the optimum
        if v.margin_upper is not None:
            assert opt_lo <= v.margin_upper + 1e-9, (method, v)  # a proved bound is never below it
        if v.status is Status.UNSAT:
            # (z3 proves the strict bound: no point reaches -(tolerance + rounding))
            assert v.margin == v.margin_upper <= -(VerifyOptions().tolerance + v.rounding_bound)
        if v.status is Status.SAT:
            assert v.margin == v.margin_lower >= 0


@pytest.mark.slow
def test_split_unsat_margin_is_the_proved_bound_not_a_sample():
    proved = 0
    for seed in range(12):
        net, prop = _case(seed)
        exact = verify(net, prop, VerifyOptions(method="milp", exact_margin=True))
        if exact.status is not Status.UNSAT:
            continue
        v = verify(net, prop, VerifyOptions(method="split"))
        assert v.status is Status.UNSAT
        # the old margin was a sampled point's, below the optimum: not a proof of anything
        assert exact.margin_lower - 1e-9 <= v.margin == v.margin_upper
        assert v.margin_lower <= exact.margin_upper + 1e-9
        proved += 1
    assert proved >= 3


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _one_input_vnnlib(lo: float, hi: float, n_out: int, unsafe: str) -> str:
    decl = "".join(f"(declare-const Y_{j} Real)\n" for j in range(n_out))
    return (
        f"(declare-const X_0 Real)\n{decl}(assert (>= X_0 {lo!r}))\n(assert (<= X_0 {hi!r}))\n"
        f"(assert {unsafe})\n"
    )


def test_a_margin_inside_the_float32_rounding_is_unknown_not_unsat(tmp_path):
    """y0 = x on [0, 64 - 2^-18]: the exact margin against y0 >= 64 is -3.8e-6, below the tolerance
    1e-6 but within what float32 rounding of values near 64 may reach (~1e-5)."""
    hi = float(np.nextafter(np.float32(64.0), np.float32(0.0)))
    net = Network((Affine(np.array([[1.0], [0.0]]), np.zeros(2)),))
    model = tmp_path / "m.onnx"
    save_onnx(net, model)
    prop = _write(tmp_path / "p.vnnlib", _one_input_vnnlib(0.0, hi, 2, "(>= Y_0 64.0)"))
    result = CliRunner().invoke(app, ["check", str(model), "-p", str(prop), "--method", "milp", "--json"])
    assert result.exit_code == 3, result.output
    (r,) = json.loads(result.output)["results"]
    assert r["status"] == "unknown"
    assert r["margin_upper"] == pytest.approx(hi - 64.0, abs=1e-9) and r["margin_upper"] < -1e-6
    assert r["rounding_bound"] > 64.0 - hi
    assert "float32 rounding" in r["reason"]
    # the same network evaluated in float64 (a bare Network) is proved
    assert verify(net, load_property(prop), VerifyOptions(method="milp")).status is Status.UNSAT


def test_a_violation_only_the_float32_runtime_makes_is_sat_with_its_counterexample(tmp_path):
    """h = relu(x + 2^24), y0 = h - 2^24: exactly x (at most 1.5), but float32 rounds x + 2^24 to
    2^24 + 2 for x in [1.01, 1.5], so the deployed model outputs 2 and violates y0 >= 1.9."""
    big = 2.0**24
    net = Network(
        (Affine(np.array([[1.0]]), np.array([big])), Affine(np.array([[1.0], [0.0]]), np.array([-big, 0.0])))
    )
    model = tmp_path / "m.onnx"
    save_onnx(net, model)
    prop = load_property(_write(tmp_path / "p.vnnlib", _one_input_vnnlib(1.01, 1.5, 2, "(>= Y_0 1.9)")))
    loaded = load_model(model)
    for method in ENGINES:
        v = verify(loaded, prop, VerifyOptions(method=method, timeout=20))
        assert v.status is Status.SAT, (method, v)
        cex = v.counterexample
        assert prop.margin(cex.x, net.forward(cex.x)) < 0  # the exact network is safe there
        np.testing.assert_array_equal(cex.y, loaded.runtime(cex.x[None])[0])
        assert cex.y[0] == 2.0 and v.margin_lower == pytest.approx(0.1)


def test_json_never_holds_infinity_or_nan():
    net = random_network(np.random.default_rng(0), [2, 4, 2])
    box = Box(np.zeros(2), np.ones(2))
    everything = Property("all", (Region(box, (HalfSpaces(np.zeros((0, 2)), np.zeros(0)),)),), 2)
    v = verify(net, everything, VerifyOptions(method="split"))
    assert v.status is Status.SAT and v.margin == np.inf
    huge = Network((Affine(np.array([[1e308, 1e308]]), np.array([1e20])),))  # the bound overflows
    far = Property("far", (Region(box, (HalfSpaces([[1.0]], [-1e301]),)),), 1)
    w = verify(huge, far, VerifyOptions(method="milp"))
    assert w.rounding_bound == np.inf and w.status is not Status.UNSAT
    for verdict in (v, w):
        doc = json.dumps(verdict.to_json(), allow_nan=False)  # raises on inf / nan
        assert "Infinity" not in doc and "NaN" not in doc
    assert v.to_json()["margin"] is None and w.to_json()["rounding_bound"] is None


def test_a_huge_bias_cannot_fake_a_proof():
    """y = x + 1e20 - 1e20 computed in float64 loses x entirely; the engines' own rounding counts."""
    net = Network((Affine(np.array([[1.0]]), np.array([1e20])), Affine(np.array([[1.0]]), np.array([-1e20]))))
    prop = Property("p", (Region(Box([0.0], [1.0]), (HalfSpaces([[-1.0]], [-0.5]),)),), 1)  # y >= 0.5
    for method in ENGINES:
        v = verify(net, prop, VerifyOptions(method=method, timeout=10))
        assert v.status is not Status.UNSAT and v.rounding_bound > 1e3, method


POOL = sorted((ROOT / "models" / "pool").glob("*/*.onnx"))
PROPS = sorted((ROOT / "properties").glob("*.vnnlib"))


@pytest.mark.skipif(not POOL or not PROPS, reason="shipped policies not available")
@pytest.mark.parametrize("path", POOL[:: max(1, len(POOL) // 6)], ids=lambda p: p.stem)
def test_rounding_bound_covers_the_float32_runtime_on_shipped_policies(path):
    model = load_model(path)
    net, rng = model.network, np.random.default_rng(0)
    for prop_path in PROPS:
        prop = load_property(prop_path)
        bound = margin_rounding(net, prop, model.rounding)
        assert 0 <= bound < 1e-2
        for region in prop.regions:
            lo, hi = region.box.lo, region.box.hi
            e = model.rounding.output_error(net, lo, hi, list(symbolic_bounds(net, lo, hi).pre))
            x = rng.uniform(lo, hi, (512, lo.size)).astype(np.float32).astype(np.float64)
            y_rt, y = model.runtime(x), net.forward(x)
            assert np.all(np.abs(y_rt - y) <= e)
            gap = [abs(prop.margin(xi, a) - prop.margin(xi, b)) for xi, a, b in zip(x[:64], y_rt, y)]
            assert max(gap) <= bound


def test_underflow_amplified_by_a_power_of_two_is_in_the_rounding_bound(tmp_path):
    """y = (h * 2^-140) * 2^100 * 2^40 - h is 0 exactly, but h * 2^-140 is subnormal in float32 and loses
    up to 2^-149 absolutely, which the exact scales bring back as up to 2^-9: no proof that y < 4e-4."""
    h = np.array([[1.0]], dtype=np.float32)
    model = onnx_chain(
        tmp_path / "m.onnx",
        [("MatMul", ["x", "w"], "z"), ("Relu", ["z"], "h"), ("Mul", ["h", "tiny"], "a"),
         ("Mul", ["a", "big"], "b"), ("Mul", ["b", "big2"], "c"), ("Sub", ["c", "h"], "y")],
        {"w": h, "tiny": np.array([2.0**-140], np.float32), "big": np.array([2.0**100], np.float32),
         "big2": np.array([2.0**40], np.float32)}, 1,
    )  # fmt: skip
    loaded = load_model(model)
    x = np.linspace(0.25, 0.75, 4001)[:, None].astype(np.float32).astype(np.float64)
    worst = float(np.max(np.abs(loaded.runtime(x)[:, 0])))
    assert worst > 4e-4  # the runtime really is this far from the exact 0
    prop = load_property(_write(tmp_path / "p.vnnlib", _one_input_vnnlib(0.25, 0.75, 1, "(>= Y_0 0.0004)")))
    assert margin_rounding(loaded.network, prop, loaded.rounding) >= worst
    for method in ENGINES:
        v = verify(loaded, prop, VerifyOptions(method=method, timeout=2))
        assert v.status is not Status.UNSAT, method


def test_float32_overflow_has_no_rounding_bound(tmp_path):
    """(relu(x - 3.5e8) * 1e30) * 1e-30 - x: about -x exactly, but the runtime overflows to inf
    beyond x = 3.5e8 + 3.4e8; the product's magnitude is checked per box, the input cast's too."""
    model = onnx_chain(
        tmp_path / "m.onnx",
        [("Sub", ["x", "c"], "z"), ("Relu", ["z"], "h"), ("Mul", ["h", "big"], "a"),
         ("Mul", ["a", "small"], "b"), ("Sub", ["b", "x"], "y")],
        {"c": np.array([3.5e8], np.float32), "big": np.array([1e30], np.float32),
         "small": np.array([1e-30], np.float32)}, 1,
    )  # fmt: skip
    loaded = load_model(model)
    assert np.isinf(loaded.runtime(np.array([[1e9]]))[0, 0])
    prop = load_property(_write(tmp_path / "p.vnnlib", _one_input_vnnlib(0.0, 1e9, 1, "(>= Y_0 100000.0)")))
    assert margin_rounding(loaded.network, prop, loaded.rounding) == np.inf
    for method in ENGINES:
        assert verify(loaded, prop, VerifyOptions(method=method, timeout=0.25)).status is not Status.UNSAT
    # far from the overflow the same model is proved, its rounding bound finite and small
    near = load_property(_write(tmp_path / "q.vnnlib", _one_input_vnnlib(0.0, 1.0, 1, "(>= Y_0 1.0)")))
    assert margin_rounding(loaded.network, near, loaded.rounding) < 1e-3
    assert verify(loaded, near, VerifyOptions(method="split")).status is Status.UNSAT


def test_a_float64_to_float32_cast_that_overflows_has_no_rounding_bound(tmp_path):
    """y = float32(x * 1e30) * 1e-30 is x exactly, but the cast overflows to inf beyond x = 3.4e8."""
    from onnx import TensorProto

    model = onnx_chain(
        tmp_path / "m.onnx", [("Mul", ["x", "big"], "a"), ("Cast", ["a"], "b"), ("Mul", ["b", "small"], "y")],
        {"big": np.array([1e30], np.float64), "small": np.array([1e-30], np.float32)}, 1,
        in_type=TensorProto.DOUBLE,
    )  # fmt: skip
    loaded = load_model(model)
    assert np.isinf(loaded.runtime(np.array([[1e9]]))[0, 0])
    prop = load_property(_write(tmp_path / "p.vnnlib", _one_input_vnnlib(0.0, 1e9, 1, "(>= Y_0 2e9)")))
    assert margin_rounding(loaded.network, prop, loaded.rounding) == np.inf
    assert verify(loaded, prop, VerifyOptions(method="split")).status is not Status.UNSAT


def test_a_translation_wrong_only_inside_the_property_box_is_refused_there(tmp_path):
    """The load-time self-check probes [0, 1]^n, [-10, 10]^n and corners; a runtime that departs from the
    translation only for x0 < -20 passes it, and a property over x0 in [-21, -20.5] would verify the
    wrong function. ``verify`` repeats the check on the property's own boxes first."""
    from colonverify.errors import ModelLoadError
    from colonverify.loaders import LoadedModel

    net = random_network(np.random.default_rng(3), [2, 8, 2])

    def runtime(x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(x)
        return net.forward(x) + 5.0 * np.maximum(-20.0 - x[:, :1], 0.0)

    model = LoadedModel(tmp_path / "m.onnx", net, lambda: runtime)
    far = Property("far", (Region(Box([-21.0, 0.0], [-20.5, 1.0]), (HalfSpaces([[1.0, -1.0]], [0.0]),)),), 2)
    with pytest.raises(ModelLoadError, match="on the boxes of property 'far': self-check failed"):
        verify(model, far, VerifyOptions(method="split"))
    near = Property("near", (Region(Box([0.0, 0.0], [1.0, 1.0]), (HalfSpaces([[1.0, -1.0]], [0.0]),)),), 2)
    assert verify(model, near, VerifyOptions(method="split")).status in (Status.SAT, Status.UNSAT)
