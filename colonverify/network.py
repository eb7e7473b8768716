"""The one network representation every engine consumes: a float64 ReLU multilayer perceptron.

``Network`` is a tuple of affine layers ``x -> W x + b`` with a ReLU after every layer except the last.
Loaders (``colonverify.loaders``) are the only code that turns framework models into it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def frozen_array(a: npt.ArrayLike) -> FloatArray:
    """A read-only float64 copy of ``a``."""
    arr = np.array(a, dtype=np.float64, copy=True)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class Affine:
    """One affine map ``y = W x + b``; ``W`` has shape (out, in), ``b`` shape (out,)."""

    W: FloatArray
    b: FloatArray

    def __post_init__(self) -> None:
        W = frozen_array(self.W)
        b = frozen_array(self.b)
        if W.ndim != 2 or b.shape != (W.shape[0],):
            raise ValueError(f"Affine needs W (out,in) and b (out,), got {W.shape} and {b.shape}")
        object.__setattr__(self, "W", W)
        object.__setattr__(self, "b", b)

    @property
    def in_dim(self) -> int:
        """Number of inputs."""
        return int(self.W.shape[1])

    @property
    def out_dim(self) -> int:
        """Number of outputs."""
        return int(self.W.shape[0])


@dataclass(frozen=True, eq=False)
class Network:
    """A ReLU MLP: ``layers[0]``, ReLU, ``layers[1]``, ReLU, ..., ``layers[-1]`` (no ReLU after the last)."""

    layers: tuple[Affine, ...]

    def __post_init__(self) -> None:
        layers = tuple(self.layers)
        if not layers:
            raise ValueError("a Network needs at least one affine layer")
        for prev, nxt in zip(layers, layers[1:]):
            if prev.out_dim != nxt.in_dim:
                raise ValueError(f"layer sizes do not chain: {prev.out_dim} -> {nxt.in_dim}")
        object.__setattr__(self, "layers", layers)

    @property
    def input_dim(self) -> int:
        """Number of network inputs."""
        return self.layers[0].in_dim

    @property
    def output_dim(self) -> int:
        """Number of network outputs."""
        return self.layers[-1].out_dim

    @property
    def hidden_sizes(self) -> tuple[int, ...]:
        """Widths of the ReLU layers."""
        return tuple(layer.out_dim for layer in self.layers[:-1])

    def forward(self, x: npt.ArrayLike) -> FloatArray:
        """Evaluate in float64; ``x`` is (in,) or a batch (N, in); the result has the matching shape."""
        h = np.asarray(x, dtype=np.float64)
        single = h.ndim == 1
        h = np.atleast_2d(h)
        for i, layer in enumerate(self.layers):
            h = h @ layer.W.T + layer.b
            if i < len(self.layers) - 1:
                h = np.maximum(h, 0.0)
        return h[0] if single else h

    def then(self, W: npt.ArrayLike, b: npt.ArrayLike | None = None) -> Network:
        """The network followed by the affine map ``z = W y + b``, folded into the last layer."""
        W = np.asarray(W, dtype=np.float64)
        b = np.zeros(W.shape[0]) if b is None else np.asarray(b, dtype=np.float64)
        last = self.layers[-1]
        folded = Affine(W @ last.W, W @ last.b + b)
        return Network(self.layers[:-1] + (folded,))

    def describe(self) -> str:
        """Architecture as ``16-64-64-5``."""
        return "-".join(str(d) for d in (self.input_dim, *self.hidden_sizes, self.output_dim))
