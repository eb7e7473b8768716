"""What the loaders produce: a file's ``Translation`` and the ``LoadedModel`` the engines and replays read."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from colonverify.network import Network
from colonverify.rounding import RoundingModel

Runtime = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True, eq=False)
class Translation:
    """A model file translated: the exact Network, its rounding model, the input's declared shape/dtype."""

    network: Network
    rounding: RoundingModel
    input_dims: list[int | None]
    input_dtype: np.dtype


@dataclass(eq=False)
class LoadedModel:
    """A model file converted to a Network, the arithmetic it is deployed in, and its runtime."""

    path: Path
    network: Network
    _make_runtime: Callable[[], Runtime] = field(repr=False)
    rounding: RoundingModel | None = None
    """The deployed arithmetic (``colonverify.rounding``); ``None`` means plain float64 layer by layer."""
    digest: str = ""
    """SHA-256 of the bytes the Network and the runtime were built from."""
    _runtime: Runtime | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.rounding is None:
            self.rounding = RoundingModel.plain(self.network, "float64")

    @property
    def runtime(self) -> Runtime:
        """``x (N, n_in) -> y (N, n_out)`` computed by onnxruntime / torch on the original bytes."""
        if self._runtime is None:
            self._runtime = self._make_runtime()
        return self._runtime

    def sha256(self) -> str:
        """Hash of the bytes that were verified (read once at load; never re-read from disk)."""
        return self.digest


def first_line(exc: BaseException, default: str = "") -> str:
    """The first line of ``exc``'s message, at most 200 characters (``default`` when it has none)."""
    return (str(exc).strip().splitlines() or [default])[0][:200]
