"""How far the deployed model's floating-point arithmetic can stray from the exact ``Network``.

Engines decide the property on the exact (real-arithmetic) network; the file is run in float32 (or
float64) by onnxruntime / torch. A proof is only a proof of the deployed model if the margin it shows is
larger than the rounding error the runtime can make on the box. The loaders record, for every Network
layer, the *chain* of floating-point operations the runtime performs for it (before folding): a matrix
``abs_W >= |W|`` that is the product of the absolute values of the chain's matrices, ``abs_b`` the same
for the offsets, and ``gamma`` the sum of the chain's relative error factors (``gamma_k = k u / (1 - k u)``
for a k-term dot product, ``u`` for one addition, multiplication or cast; Higham, "Accuracy and Stability
of Numerical Algorithms", ch. 3). The standard forward error bound then gives, per layer,

    e_out <= abs_W e_in + gamma (abs_W m_in + abs_b)

where ``m_in`` bounds the magnitude of the layer's exact input on the box and ``e_in`` its error. The
bound holds for any summation order (BLAS blocking, FMA), so it covers whatever kernel the runtime picks.
A ReLU never increases an error, and a neuron proved inactive with room to spare (``hi + e <= 0``)
passes no error at all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from colonverify.network import FloatArray, Network

UNIT_ROUNDOFF = {"float32": 2.0**-24, "float64": 2.0**-53}
"""Unit roundoff ``u`` of the dtypes whose rounding is bounded (round to nearest)."""


def gamma(k: int, u: float) -> float:
    """``gamma_k = k u / (1 - k u)``: relative error bound of a k-term sum or dot product."""
    ku = k * u
    if ku >= 0.5:
        return float("inf")
    return ku / (1.0 - ku)


@dataclass(frozen=True, eq=False)
class LayerRounding:
    """The floating-point chain the runtime evaluates for one Network layer."""

    abs_W: FloatArray
    """(out, in), elementwise ``>= |W|``: product of the chain's absolute matrices."""
    abs_b: FloatArray
    """(out,): the chain's absolute offsets."""
    gamma: float
    """Sum of the chain's relative error factors."""


@dataclass(frozen=True, eq=False)
class RoundingModel:
    """The arithmetic a model file is deployed in, layer by layer (see the module docstring)."""

    dtype: str
    """Arithmetic of the runtime's input (``float32`` or ``float64``)."""
    input_u: float
    """Relative rounding of the input cast (the runtime receives ``x`` in ``dtype``)."""
    layers: tuple[LayerRounding, ...]

    @staticmethod
    def plain(net: Network, dtype: str = "float64") -> RoundingModel:
        """A runtime that evaluates ``net`` as written, layer by layer, in ``dtype``."""
        u = UNIT_ROUNDOFF[dtype]
        layers = tuple(
            LayerRounding(np.abs(layer.W), np.abs(layer.b), gamma(layer.in_dim + 1, u))
            for layer in net.layers
        )
        return RoundingModel(dtype, u if dtype != "float64" else 0.0, layers)

    def output_error(
        self, net: Network, lo: npt.ArrayLike, hi: npt.ArrayLike, pre: list[tuple[FloatArray, FloatArray]]
    ) -> FloatArray:
        """Per output, a bound on ``|runtime(x) - net(x)|`` for every ``x`` in ``[lo, hi]``.

        ``pre`` are sound pre-activation bounds of ``net`` on the box (``LayerBounds.pre``), used for the
        magnitudes of the exact hidden values and to find neurons whose error cannot pass the ReLU.
        ``lo``/``hi`` may be one box ``(n,)`` or a batch ``(B, n)`` (with batched ``pre``).
        """
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        m = np.maximum(np.abs(lo), np.abs(hi))
        e = self.input_u * m
        m = m + e
        for i, (rl, (_z_lo, z_hi)) in enumerate(zip(self.layers, pre)):
            with np.errstate(over="ignore", invalid="ignore"):
                e_z = e @ rl.abs_W.T + rl.gamma * (m @ rl.abs_W.T + rl.abs_b)
            e_z = np.where(np.isnan(e_z), np.inf, e_z)
            if i == len(self.layers) - 1:
                return e_z
            z_hi = np.asarray(z_hi, dtype=np.float64)
            dead = z_hi + e_z < 0  # runtime and exact value both clamp to 0
            e = np.where(dead, 0.0, e_z)
            m = np.maximum(z_hi, 0.0) + e  # magnitude of the runtime's value (second-order term included)
        raise AssertionError("unreachable: a Network has at least one layer")
