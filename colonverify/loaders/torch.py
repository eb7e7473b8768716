"""PyTorch model files -> Network.

Accepted: TorchScript files (``torch.jit.save``), whole pickled ``nn.Sequential``/``nn.Module`` whose
children are Linear / ReLU / Flatten / Identity / Dropout (nested Sequentials are flattened), and a
``state_dict`` of such a Sequential (Linear layers in key order, a ReLU between consecutive ones).
Pickled modules are loaded with ``weights_only=False``: only open model files you trust.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from colonverify.errors import ModelLoadError, UnsupportedLayerError
from colonverify.loaders.translation import Translation
from colonverify.network import Affine, Network
from colonverify.rounding import RoundingModel

_PASSTHROUGH = {"Flatten", "Identity", "Dropout"}


def _torch() -> Any:
    import torch

    return torch


def _flatten_modules(path: Path, module: Any) -> list[Any]:
    """Leaf modules in execution order; only Sequential containers are trusted for order."""
    kind = getattr(module, "original_name", None) or type(module).__name__
    children = list(module.children())
    if kind == "Sequential":
        out: list[Any] = []
        for child in children:
            out.extend(_flatten_modules(path, child))
        return out
    if not children:
        return [module]
    if len(children) == 1:
        # a wrapper module (e.g. an actor holding one Sequential): trust it only if forward is that child
        return _flatten_modules(path, children[0])
    raise UnsupportedLayerError(
        path,
        f"module {kind} has {len(children)} children and is not an nn.Sequential; the layer order "
        "cannot be known. Save an nn.Sequential of Linear/ReLU layers, or export to ONNX",
    )


def _modules_to_network(path: Path, modules: list[Any]) -> Network:
    layers: list[Affine] = []
    pending: Affine | None = None
    unsupported = []
    for m in modules:
        kind = getattr(m, "original_name", None) or type(m).__name__
        if kind == "Linear":
            W = m.weight.detach().cpu().double().numpy()
            b = m.bias.detach().cpu().double().numpy() if m.bias is not None else np.zeros(W.shape[0])
            if pending is None:
                pending = Affine(W, b)
            else:  # two Linear layers without ReLU between them fold into one
                pending = Affine(W @ pending.W, W @ pending.b + b)
        elif kind == "ReLU":
            if pending is None:
                unsupported.append("ReLU not preceded by a Linear layer")
            else:
                layers.append(pending)
                pending = None
        elif kind in _PASSTHROUGH:
            continue
        else:
            unsupported.append(kind)
    if unsupported:
        raise UnsupportedLayerError(
            path,
            f"unsupported layers: {', '.join(unsupported)}; "
            "supported: Linear, ReLU, Flatten, Identity, Dropout",
        )
    if pending is None:
        raise ModelLoadError(path, "the model must end with a Linear layer (no trailing ReLU)")
    layers.append(pending)
    try:
        return Network(tuple(layers))
    except ValueError as exc:
        raise ModelLoadError(path, str(exc)) from None


def _state_dict_to_sequential(path: Path, sd: dict[str, Any]) -> Any:
    torch = _torch()
    groups: dict[str, dict[str, Any]] = {}
    for key, value in sd.items():
        if not hasattr(value, "shape"):
            raise ModelLoadError(path, f"state_dict entry {key!r} is not a tensor")
        prefix, _, leaf = key.rpartition(".")
        groups.setdefault(prefix, {})[leaf] = value
    linears = []
    for prefix, params in groups.items():
        if set(params) - {"weight", "bias"} or params.get("weight") is None or params["weight"].ndim != 2:
            raise UnsupportedLayerError(
                path, f"state_dict group {prefix!r} ({', '.join(sorted(params))}) is not a Linear layer"
            )
        linears.append((prefix, params))

    def order(item: tuple[str, dict]) -> tuple:
        return tuple(int(p) if p.isdigit() else p for p in item[0].split("."))

    linears.sort(key=order)
    mods: list[Any] = []
    for i, (_prefix, params) in enumerate(linears):
        W = params["weight"]
        lin = torch.nn.Linear(W.shape[1], W.shape[0], bias="bias" in params)
        with torch.no_grad():
            lin.weight.copy_(W)
            if "bias" in params:
                lin.bias.copy_(params["bias"])
        mods.append(lin)
        if i < len(linears) - 1:
            mods.append(torch.nn.ReLU())
    return torch.nn.Sequential(*mods)


def read_torch(path: str | Path, data: bytes | None = None) -> tuple[Translation, Any]:
    """Convert a .pt/.pth file into a Network; also returns the torch module used for replay."""
    torch = _torch()
    path = Path(path)
    if data is None:
        data = path.read_bytes()
    module: Any
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch.jit is deprecated but TorchScript files are still common
            module = torch.jit.load(io.BytesIO(data), map_location="cpu")
    except Exception:
        try:
            obj = torch.load(io.BytesIO(data), map_location="cpu", weights_only=False)
        except Exception as exc:
            raise ModelLoadError(path, f"not a readable PyTorch file ({exc.__class__.__name__})") from None
        if isinstance(obj, torch.nn.Module):
            module = obj
        elif isinstance(obj, dict) and obj and all(isinstance(k, str) for k in obj):
            sd = obj.get("state_dict", obj) if isinstance(obj.get("state_dict"), dict) else obj
            module = _state_dict_to_sequential(path, sd)
        else:
            raise ModelLoadError(
                path, f"contains a {type(obj).__name__}, expected an nn.Module or a state_dict"
            ) from None
    module.eval()
    net = _modules_to_network(path, _flatten_modules(path, module))
    return Translation(
        net, RoundingModel.plain(net, "float32"), [None, net.input_dim], np.dtype(np.float32)
    ), module


def torch_runtime(path: Path, module: Any):
    """A function ``x (N, n_in) float64 -> y (N, n_out) float64`` running the torch module."""
    torch = _torch()
    try:
        dtype = next(module.parameters()).dtype
    except StopIteration:
        dtype = torch.float32

    def run(x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        with torch.no_grad():
            y = module(torch.as_tensor(x, dtype=dtype))
        return y.detach().cpu().double().numpy().reshape(len(x), -1)

    return run
