"""Model loaders: the only code that imports onnx / torch. Each converts a file into a ``Network``.

A file is read once: the hash, the translated Network and the runtime that replays counterexamples all
come from the same bytes. Every translation must pass the self-check (``loaders.selfcheck``) or is refused.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

from colonverify.errors import ModelLoadError
from colonverify.loaders.model import LoadedModel
from colonverify.network import Network

MODEL_SUFFIXES = (".onnx", ".pt", ".pth", ".zip")
MODEL_FORMATS = {".onnx": "onnx", ".pt": "torchscript", ".pth": "torchscript", ".zip": "sb3"}
"""How ``load_model`` reads a file of each suffix: the same bytes under another suffix are another model."""


def model_format(path: str | Path) -> str:
    """The format ``load_model`` reads ``path`` in (by its suffix; ``"unknown"`` for any other)."""
    return MODEL_FORMATS.get(Path(path).suffix.lower(), "unknown")


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_model_bytes(path: str | Path) -> bytes:
    """The bytes of a model file, with the loaders' errors for a missing or unreadable one."""
    path = Path(path)
    if not path.exists():
        raise ModelLoadError(path, "no such model file")
    if not path.is_file():
        raise ModelLoadError(path, "not a file")
    try:
        return path.read_bytes()
    except OSError as exc:
        raise ModelLoadError(path, f"cannot read the file ({exc.strerror or exc})") from None


def load_model(path: str | Path, data: bytes | None = None, self_check: bool = True) -> LoadedModel:
    """Load ``.onnx`` (onnxruntime replay), ``.pt``/``.pth`` or an SB3 ``.zip`` (torch replay).

    ``data`` are the file's bytes when the caller already read them (``path`` then only names the file
    and its format). ``self_check`` runs the differential check of the translation against the runtime.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MODEL_SUFFIXES:
        if data is None:
            read_model_bytes(path)  # a missing file is reported as missing, whatever its name
        raise ModelLoadError(path, f"unknown model format {suffix!r} (expected {', '.join(MODEL_SUFFIXES)})")
    if data is None:
        data = read_model_bytes(path)
    if suffix == ".onnx":
        from colonverify.loaders.onnx import onnx_runtime, read_onnx

        translated = read_onnx(path, data)
        runtime = functools.partial(onnx_runtime, path, data, translated.input_dims, translated.input_dtype)
    elif suffix == ".zip":
        from colonverify.loaders.sb3 import read_sb3, sb3_runtime

        translated, layers = read_sb3(path, data)
        runtime = functools.partial(sb3_runtime, layers)
    else:
        from colonverify.loaders.torch import read_torch, torch_runtime

        translated, module = read_torch(path, data)
        runtime = functools.partial(torch_runtime, path, module)
    empty = [i for i, layer in enumerate(translated.network.layers) if 0 in layer.W.shape]
    if empty:  # nothing to verify, and no bound is defined through a layer of no neurons
        raise ModelLoadError(path, f"layer {empty[0]} of the network has no inputs or no outputs")
    digest = hashlib.sha256(data).hexdigest()
    model = LoadedModel(path, translated.network, runtime, rounding=translated.rounding, digest=digest)
    if self_check:
        from colonverify.loaders.selfcheck import self_check as run_self_check

        run_self_check(model)
    return model


def load_network(path: str | Path) -> Network:
    """Just the Network of a model file."""
    return load_model(path).network
