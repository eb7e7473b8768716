"""What the loaders produce: a file's ``Translation`` and the ``LoadedModel`` the engines and replays read."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from colonverify.errors import UnsupportedLayerError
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


ROWS_CHECKED = 2
"""The batch a model with a symbolic batch is translated for a second time (``rows_mixed``)."""


def refuse_mixed_rows(path: str | Path, wide: Network, input_shape: tuple[int, ...], batch_axis: int) -> None:
    """UnsupportedLayerError (naming ``path``) if ``rows_mixed``: the loaders' one refusal of such a model."""
    if rows_mixed(wide, input_shape, batch_axis):
        raise UnsupportedLayerError(
            path,
            "in a batch, one input's outputs depend on another input (indexing, gathering, reshaping or "
            "transposing across the batch): the verdict is about one input, so such a model is refused",
        )


def rows_mixed(wide: Network, input_shape: tuple[int, ...], batch_axis: int) -> bool:
    """Whether the translation ``wide`` of a batch of ``ROWS_CHECKED`` inputs (``input_shape``, the batch on
    ``batch_axis``; outputs ``(ROWS_CHECKED, m)`` flattened) lets one row's outputs depend on another row's
    inputs. The verdict is about one input; a model that gathers, reshapes or transposes across the batch
    would compute another function of a row inside a batch, which the one-input translation cannot see."""
    rows_in = np.indices(input_shape)[batch_axis].reshape(-1)
    if rows_in.size != wide.input_dim or wide.output_dim % ROWS_CHECKED:
        return True
    reach = np.eye(ROWS_CHECKED, dtype=np.int64)[rows_in]  # (inputs, rows): which rows each value reads
    for layer in wide.layers:
        reach = (((layer.W != 0).astype(np.int64) @ reach) > 0).astype(np.int64)
    rows_out = np.repeat(np.arange(ROWS_CHECKED), wide.output_dim // ROWS_CHECKED)
    other = np.ones_like(reach, dtype=bool)
    other[np.arange(rows_out.size), rows_out] = False
    return bool(np.any(reach.astype(bool) & other))
