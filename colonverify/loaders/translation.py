"""What a loader hands back: the Network, the deployed arithmetic and how the runtime is fed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from colonverify.network import Network
from colonverify.rounding import RoundingModel


@dataclass(frozen=True, eq=False)
class Translation:
    """A model file translated: the exact Network, its rounding model, the input's declared shape/dtype."""

    network: Network
    rounding: RoundingModel
    input_dims: list[int | None]
    input_dtype: np.dtype
