"""Export the deployed policy: actor ``nn.Sequential`` -> ``Network`` -> ONNX.

The ONNX file holds the actor's logits: no softmax (monotone: the same argmax), a plain ReLU MLP.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from colonverify.network import Affine, Network


def actor_to_network(actor: nn.Sequential) -> Network:
    """A ``Linear, ReLU, ..., Linear`` Sequential as a float64 Network (weights copied from float32);
    ValueError for any other module."""
    mods = list(actor)
    linears = [m for m in mods[0::2] if isinstance(m, nn.Linear)]
    relus = [m for m in mods[1::2] if isinstance(m, nn.ReLU)]
    if len(linears) + len(relus) != len(mods) or len(linears) != len(relus) + 1:
        raise ValueError(f"the actor must alternate Linear and ReLU and end in Linear, got {actor}")
    return Network(
        tuple(Affine(m.weight.detach().double().numpy(), m.bias.detach().double().numpy()) for m in linears)
    )


def network_to_actor(net: Network) -> nn.Sequential:
    """The inverse of ``actor_to_network``: a float32 ``Linear, ReLU, ..., Linear`` Sequential."""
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
