"""Model loaders: the only code that imports onnx / torch. Each converts a file into a ``Network``.

``load_model`` also keeps a handle on the original file's runtime (onnxruntime or torch) so that every
counterexample can be replayed on the model exactly as deployed.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from colonverify.errors import ModelLoadError
from colonverify.network import Network

MODEL_SUFFIXES = (".onnx", ".pt", ".pth")

Runtime = Callable[[np.ndarray], np.ndarray]


@dataclass(eq=False)
class LoadedModel:
    """A model file converted to a Network, plus a lazily built runtime of the original file."""

    path: Path
    network: Network
    _make_runtime: Callable[[], Runtime] = field(repr=False)
    _runtime: Runtime | None = field(default=None, repr=False)

    @property
    def runtime(self) -> Runtime:
        """``x (N, n_in) -> y (N, n_out)`` computed by onnxruntime / torch on the original file."""
        if self._runtime is None:
            self._runtime = self._make_runtime()
        return self._runtime

    def sha256(self) -> str:
        """Hash of the file's bytes."""
        return file_sha256(self.path)


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def load_model(path: str | Path) -> LoadedModel:
    """Load ``.onnx`` (onnxruntime replay) or ``.pt``/``.pth`` (torch replay) into a LoadedModel."""
    path = Path(path)
    if not path.exists():
        raise ModelLoadError(path, "no such model file")
    if not path.is_file():
        raise ModelLoadError(path, "not a file")
    suffix = path.suffix.lower()
    if suffix == ".onnx":
        from colonverify.loaders.onnx import onnx_runtime, read_onnx

        net, dims, dtype = read_onnx(path)
        return LoadedModel(path, net, lambda: onnx_runtime(path, dims, dtype))
    if suffix in (".pt", ".pth"):
        from colonverify.loaders.torch import read_torch, torch_runtime

        net, module = read_torch(path)
        return LoadedModel(path, net, lambda: torch_runtime(module))
    raise ModelLoadError(path, f"unknown model format {suffix!r} (expected {', '.join(MODEL_SUFFIXES)})")


def load_network(path: str | Path) -> Network:
    """Just the Network of a model file."""
    return load_model(path).network
