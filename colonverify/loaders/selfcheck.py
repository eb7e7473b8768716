"""The differential self-check at load: the translated Network must compute what the file computes.

Every loader's translation is checked against the file's own runtime (onnxruntime / torch) on a few
hundred inputs: uniform in the unit box (where the colon policies live), in a ten times wider box, near
zero and at the unit box's corners, plus any points the caller knows matter (a property's box corners).
A point passes when the runtime and the float64 Network differ by no more than twice the rounding bound
of the deployed arithmetic at that point (``colonverify.rounding``, the same bound the verdicts rely on)
plus 1e-9 relative. A larger gap is a translation bug, or arithmetic the rounding model does not cover;
either way no verdict about that file could be trusted, so the model is refused. This is the backstop
for every present and future translation mistake.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from colonverify.errors import ModelLoadError

if TYPE_CHECKING:
    from colonverify.loaders import LoadedModel

POINTS = 256
"""Inputs checked per model (about 10 ms on a 16-64-64-5 policy)."""
SLACK = 2.0
"""Allowed multiple of the rounding bound."""


def probe_points(n_in: int, rng: np.random.Generator, extra: np.ndarray | None = None) -> np.ndarray:
    """The inputs a model is checked on, rounded to float32 (what a float32 runtime receives)."""
    k = POINTS // 4
    parts = [
        rng.uniform(0.0, 1.0, (2 * k, n_in)),
        rng.uniform(-10.0, 10.0, (k // 2, n_in)),
        rng.normal(0.0, 1e-3, (k // 4, n_in)),
        (rng.uniform(size=(k // 4, n_in)) < 0.5).astype(np.float64),
    ]
    if extra is not None and len(extra):
        parts.append(np.asarray(extra, dtype=np.float64).reshape(-1, n_in))
    return np.vstack(parts).astype(np.float32).astype(np.float64)


def _pre_activations(model: LoadedModel, X: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    pre, h = [], X
    layers = model.network.layers
    for i, layer in enumerate(layers):
        z = h @ layer.W.T + layer.b
        pre.append((z, z))
        if i < len(layers) - 1:
            h = np.maximum(z, 0.0)
    return pre


def self_check(model: LoadedModel, extra: np.ndarray | None = None, seed: int = 0) -> float:
    """Refuse (ModelLoadError) a model whose Network and runtime disagree; returns the worst ratio seen."""
    net = model.network
    X = probe_points(net.input_dim, np.random.default_rng(seed), extra)
    with np.errstate(all="ignore"):
        ours = net.forward(X)
        theirs = np.asarray(model.runtime(X), dtype=np.float64)
    if theirs.shape != ours.shape:
        raise ModelLoadError(
            model.path,
            f"the runtime returns {theirs.shape[1:] if theirs.ndim > 1 else theirs.shape} outputs per input, "
            f"the translation {net.output_dim}: the file's computation is not what was translated",
        )
    finite = np.isfinite(ours)
    if not np.all(np.isfinite(theirs)[finite]):
        raise ModelLoadError(model.path, "the runtime produces non-finite outputs on finite inputs")
    assert model.rounding is not None
    with np.errstate(all="ignore"):
        bound = model.rounding.output_error(net, X, X, _pre_activations(model, X))
        allowed = SLACK * bound + 1e-9 * (1.0 + np.abs(theirs))
        gap = np.abs(ours - theirs)
    bad = finite & ~(gap <= allowed)
    if np.any(bad):
        i, j = np.argwhere(bad)[0]
        raise ModelLoadError(
            model.path,
            f"self-check failed: the translated network and the file's runtime differ by {gap[i, j]:.3g} on "
            f"output {j} (allowed {allowed[i, j]:.3g}); this model uses a construct that is not translated "
            "exactly, so it is refused",
        )
    with np.errstate(all="ignore"):
        ratio = np.where(finite, gap / np.maximum(allowed, 1e-300), 0.0)
    return float(ratio.max()) if ratio.size else 0.0
