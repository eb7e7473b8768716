"""The Network's weights are the file's constant chain multiplied out in float64: that fold's own rounding
is part of the rounding bound (a float64 model's long chain of constants hid an error the runtime's
roundings alone did not cover, and a wrong "holds" with it)."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
from onnx import TensorProto, helper, numpy_helper, save

from colonverify.bounds import symbolic_bounds
from colonverify.loaders import load_model
from colonverify.proof import checker


def _adversarial_chain(k: int, x0: float, rng: np.random.Generator) -> list[float]:
    """Constants picked one by one so that the fold's rounding and the runtime's go opposite ways at x0."""
    p, r, chain = 1.0, x0, []
    for _ in range(k):
        cand = rng.uniform(0.7, 1.4, 300)
        fold = [
            float((Fraction(p * c) - Fraction(p) * Fraction(c)) / (Fraction(p) * Fraction(c))) for c in cand
        ]
        run = [
            float((Fraction(r * c) - Fraction(r) * Fraction(c)) / (Fraction(r) * Fraction(c))) for c in cand
        ]
        j = int(np.argmax(np.subtract(run, fold)))
        chain.append(float(cand[j]))
        p, r = p * cand[j], r * cand[j]
    return chain


def test_a_float64_constant_chain_s_fold_is_in_the_bound(tmp_path):
    x0 = 1.0 + 2.0**-20 + 2.0**-33
    chain = _adversarial_chain(60, x0, np.random.default_rng(1))
    nodes, inits, cur = [], [], "x"
    for i, c in enumerate(chain):
        inits.append(numpy_helper.from_array(np.array([[c]], dtype=np.float64), f"c{i}"))
        out = "y" if i == len(chain) - 1 else f"t{i}"
        nodes.append(helper.make_node("MatMul", [cur, f"c{i}"], [out]))
        cur = out
    graph = helper.make_graph(
        nodes, "chain", [helper.make_tensor_value_info("x", TensorProto.DOUBLE, [1, 1])],
        [helper.make_tensor_value_info("y", TensorProto.DOUBLE, [1, 1])], inits,
    )  # fmt: skip
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    save(model, str(tmp_path / "chain.onnx"))
    loaded = load_model(tmp_path / "chain.onnx")
    net, layer = loaded.network, loaded.network.layers[0]
    x = np.array([x0])
    deviation = abs(Fraction(float(loaded.runtime(x[None])[0, 0])) - (Fraction(layer.W[0, 0]) * Fraction(x0)))
    bound = loaded.rounding.output_error(net, x, x, list(symbolic_bounds(net, x, x).pre))[0]
    assert deviation > 0 and float(deviation) <= bound
    layers = [(a.W, a.b) for a in net.layers]
    _, total = checker._deployed(
        loaded.rounding, x[None], x[None], checker._hidden(layers, x[None], x[None]), layers
    )
    assert float(deviation) <= total[-1][0, 0]
