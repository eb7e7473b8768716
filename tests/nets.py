"""Test helpers: random ReLU networks, properties over them, and ONNX/torch model files."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from hypothesis import strategies as st

from colonverify.network import Affine, Network
from colonverify.properties.actions import picks_action
from colonverify.properties.property import Box, Property, Region

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "benchmarks"


def random_network(rng: np.random.Generator, sizes: list[int], scale: float = 1.0) -> Network:
    """A ReLU MLP with He-scaled Gaussian weights and small biases."""
    layers = []
    for n_in, n_out in zip(sizes, sizes[1:]):
        W = rng.normal(0.0, scale * np.sqrt(2.0 / n_in), (n_out, n_in))
        b = rng.normal(0.0, 0.1, n_out)
        layers.append(Affine(W, b))
    return Network(tuple(layers))


@st.composite
def network_and_boxes(draw):
    """A random small ReLU net, a batch of boxes (some sides degenerate) and an rng to sample them with."""
    seed = draw(st.integers(0, 2**31 - 1))
    depth = draw(st.integers(1, 4))
    hidden = [draw(st.integers(1, 12)) for _ in range(depth)]
    sizes = [draw(st.integers(1, 6)), *hidden, draw(st.integers(1, 4))]
    rng = np.random.default_rng(seed)
    net = random_network(rng, sizes, scale=draw(st.sampled_from([0.5, 1.0, 2.0])))
    n_boxes = draw(st.integers(1, 5))
    center = rng.uniform(-1, 1, (n_boxes, sizes[0]))
    half = rng.uniform(0, draw(st.sampled_from([0.01, 0.3, 2.0])), (n_boxes, sizes[0]))
    half[rng.random(half.shape) < 0.15] = 0.0  # some degenerate inputs
    return net, center - half, center + half, rng


def random_box(rng: np.random.Generator, dim: int, width: float = 0.5) -> Box:
    """A random box inside [-1, 1]^dim with sides up to ``width``."""
    center = rng.uniform(-1, 1, dim)
    half = rng.uniform(0.05, width, dim) / 2
    return Box(center - half, center + half)


def picks_property(box: Box, action: int, n_outputs: int, name: str = "p") -> Property:
    """The property "the argmax is never ``action``" over ``box``."""
    return Property(name, (Region(box, (picks_action(action, n_outputs),)),), n_outputs)


def export_torch_onnx(module, path: Path, n_in: int, dynamic: bool = True) -> Path:
    """Export a torch module with the (legacy) TorchScript ONNX exporter."""
    import torch

    kwargs = {"input_names": ["x"], "output_names": ["y"]}
    if dynamic:
        kwargs["dynamic_axes"] = {"x": {0: "N"}, "y": {0: "N"}}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(module, torch.zeros(1, n_in), str(path), dynamo=False, **kwargs)
    return path


def torch_mlp(sizes: list[int], seed: int = 0):
    """A torch nn.Sequential of Linear/ReLU with seeded weights."""
    import torch

    torch.manual_seed(seed)
    mods = []
    for i, (a, b) in enumerate(zip(sizes, sizes[1:])):
        mods.append(torch.nn.Linear(a, b))
        if i < len(sizes) - 2:
            mods.append(torch.nn.ReLU())
    return torch.nn.Sequential(*mods).eval()


def onnx_chain(path: Path, nodes: list, inits: dict[str, np.ndarray], n_in: int, in_type: int = 1) -> Path:
    """A one-output ONNX graph ``x (1, n_in) -> ... -> y (1, 1)`` from ``(op, inputs, output)`` triples."""
    from onnx import TensorProto, helper, numpy_helper, save

    graph = helper.make_graph(
        [helper.make_node(op, ins, [out], **({"to": TensorProto.FLOAT} if op == "Cast" else {}))
         for op, ins, out in nodes],
        "g",
        [helper.make_tensor_value_info("x", in_type, [1, n_in])],
        [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 1])],
        [numpy_helper.from_array(v, k) for k, v in inits.items()],
    )  # fmt: skip
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    save(model, str(path))
    return path


def admitted_run(
    net: Network, x: np.ndarray, gamma: float, rng: np.random.Generator, toward_zero: bool,
    input_u: float = 0.0,
) -> np.ndarray:  # fmt: skip
    """``net`` run in an adversarial arithmetic a rounding model with these ``gamma`` (per layer) and
    ``input_u`` admits: the input and each layer's pre-activation moved by up to their allowed error,
    ``input_u |x|`` and ``gamma (|W| |h| + |b|)`` (random signs, or towards zero to flip ReLU phases)."""
    h = x + rng.choice([-1.0, 1.0], size=x.shape) * input_u * np.abs(x)
    for i, layer in enumerate(net.layers):
        z = h @ layer.W.T + layer.b
        room = gamma * (np.abs(h) @ np.abs(layer.W).T + np.abs(layer.b))
        sign = -np.sign(z) if toward_zero else rng.choice([-1.0, 1.0], size=z.shape)
        z = z + sign * room * rng.uniform(0.5, 1.0, size=z.shape)
        h = z if i == len(net.layers) - 1 else np.maximum(z, 0.0)
    return h
