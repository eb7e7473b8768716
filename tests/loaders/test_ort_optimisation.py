"""The deployed arithmetic is onnxruntime at its basic graph optimisation level: the extended level's
MatMulScaleFusion regroups scalar constants (one alpha = fl(s1 s2)) and can underflow where the graph as
written does not; a red-team model got a wrong "holds" while the replay ran at the extended level."""

from __future__ import annotations

import numpy as np
import onnxruntime as ort
from nets import onnx_chain

from colonverify.loaders import load_model
from colonverify.loaders.onnx import DEPLOYED_OPTIMISATION
from colonverify.properties.property import Box, HalfSpaces, Property, Region
from colonverify.verify import Status, verify

C0, C1 = 0.3125, 0.6875  # the tent's peak: only a ball of radius 2**-10 around it feeds the fused branch


def _fused_scale_model(path):
    s1, s2, w, big = 1.5 * 2.0**-75, 2.0**-74, 2.0**100, 2.0**69  # s1 * s2 is subnormal in float32
    f32 = lambda v: np.array(v, np.float32)  # noqa: E731
    inits = {
        "A": f32([[1, -1, 0, 0], [0, 0, 1, -1]]), "b": f32([-C0, C0, -C1, C1]),
        "V": -np.ones((4, 1), np.float32), "e": f32([2.0**-10]),
        "s1": f32(s1), "s2": f32(s2), "W": f32([[w]]), "big": f32(big),
        "K": f32(s1 * w * s2 * big), "F": f32([[100.0], [100.0]]),
    }  # fmt: skip
    steps = [("MatMul", "x A", "z1"), ("Add", "z1 b", "z1b"), ("Relu", "z1b", "h1"), ("MatMul", "h1 V", "z2"),
             ("Add", "z2 e", "z2b"), ("Relu", "z2b", "t"), ("Mul", "t s1", "a"), ("MatMul", "a W", "m"),
             ("Mul", "m s2", "c"), ("Relu", "c", "r"), ("Mul", "r big", "p"), ("Mul", "t K", "q"),
             ("Sub", "p q", "d"), ("MatMul", "x F", "fx"), ("Add", "fx d", "y")]  # fmt: skip
    return onnx_chain(path, [(op, ins.split(), out) for op, ins, out in steps], inits, n_in=2)


def test_the_replay_runs_the_graph_whose_rounding_is_bounded(tmp_path):
    path = _fused_scale_model(tmp_path / "fused.onnx")
    peak = np.array([[C0, C1]])
    extended = ort.SessionOptions()
    extended.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED
    fused = ort.InferenceSession(str(path), extended, providers=["CPUExecutionProvider"])
    assert fused.run(None, {"x": peak.astype(np.float32)})[0][0, 0] == 612.0  # the fusion's underflow
    model = load_model(path)
    assert DEPLOYED_OPTIMISATION == "ORT_ENABLE_BASIC"
    assert model.runtime(peak)[0, 0] == 100.0 == model.network.forward(peak[0])[0]
    box = Region(Box(np.zeros(2), np.ones(2)), (HalfSpaces(-np.ones((1, 1)), -np.full(1, 300.0)),))
    v = verify(model, Property("y_ge_300", (box,), 1))
    assert v.status is Status.UNSAT  # true of the arithmetic the verdict is about
