"""Export the deployed policy: actor ``nn.Sequential`` -> ``Network`` -> ONNX, plus the JSON sidecar.

The ONNX file holds exactly the deployed function's scores, the actor's logits (no softmax: it is monotone,
so the argmax, i.e. the chosen action, is the same and the verifier sees a plain ReLU MLP).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
from torch import nn

from colonverify.network import Affine, Network


def actor_to_network(actor: nn.Sequential) -> Network:
    """A ``Linear, ReLU, ..., Linear`` Sequential as a float64 Network (weights copied from float32).

    Raises:
        ValueError: the module is not an alternating Linear/ReLU stack ending in Linear.
    """
    mods = list(actor)
    linears = mods[0::2]
    relus = mods[1::2]
    if (
        not mods
        or not all(isinstance(m, nn.Linear) for m in linears)
        or not all(isinstance(m, nn.ReLU) for m in relus)
        or len(linears) != len(relus) + 1
    ):
        raise ValueError(f"the actor must alternate Linear and ReLU and end in Linear, got {actor}")
    layers = tuple(
        Affine(m.weight.detach().double().numpy(), m.bias.detach().double().numpy()) for m in linears
    )
    return Network(layers)


def network_to_actor(net: Network) -> nn.Sequential:
    """The inverse of ``actor_to_network``: a float32 ``Linear, ReLU, ..., Linear`` Sequential."""
    import torch

    mods: list[nn.Module] = []
    for i, layer in enumerate(net.layers):
        lin = nn.Linear(layer.in_dim, layer.out_dim)
        with torch.no_grad():
            lin.weight.copy_(torch.tensor(np.array(layer.W), dtype=torch.float32))
            lin.bias.copy_(torch.tensor(np.array(layer.b), dtype=torch.float32))
        mods.append(lin)
        if i < len(net.layers) - 1:
            mods.append(nn.ReLU())
    return nn.Sequential(*mods)


def export_onnx(actor: nn.Sequential, path: str | Path) -> Network:
    """Write the actor as ONNX at ``path`` (through ``path.tmp`` and a rename); return its Network."""
    from colonverify.loaders.onnx import save_onnx

    net = actor_to_network(actor)
    save_onnx(net, path)
    return net


def write_json_atomic(path: str | Path, doc: dict[str, Any]) -> None:
    """Write ``doc`` as JSON through ``path.tmp``, fsync'ed, then renamed (no half-written sidecar)."""
    from colonverify.atomic import write_atomic

    try:
        text = json.dumps(doc, indent=1, allow_nan=False) + "\n"
    except ValueError as exc:  # NaN/inf in a metric: refuse before writing anything
        raise ValueError(f"{path}: {exc}") from None
    write_atomic(path, text)


def package_version() -> str:
    """colonverify's installed version ("0.1.0" when it cannot be determined)."""
    try:
        from colonverify.version import __version__ as version

        if version:
            return str(version)
        from importlib.metadata import version as dist_version

        return dist_version("colonverify")
    except Exception:
        return "0.1.0"
