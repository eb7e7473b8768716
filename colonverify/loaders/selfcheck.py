"""The differential self-check: the translated Network must compute what the file's runtime computes.

On every point, runtime and Network may differ by at most ``SLACK`` times the deployed arithmetic's
rounding bound (``colonverify.rounding``, the one the verdicts rely on) plus 1e-9 relative, or the model
is refused: the backstop for every translation mistake. ``check_on_property`` repeats it on a property's
own boxes, where the load-time points may never look. Points and cost: docs/formats.md.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from colonverify.errors import ModelLoadError

if TYPE_CHECKING:
    from colonverify.loaders.model import LoadedModel
    from colonverify.properties.property import Property

POINTS = 256
"""Inputs checked per model (cost: benchmarks/README.md)."""
BOX_POINTS = 96
"""Inputs checked per property, over all its regions (at least 4 per region, at most 64 regions)."""
SLACK = 2.0
"""Allowed multiple of the rounding bound."""


def probe_points(n_in: int, rng: np.random.Generator, extra: np.ndarray | None = None) -> np.ndarray:
    """The unit box, a ten times wider box, near zero, the unit corners and ``extra``, float32-rounded."""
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


def box_points(prop: Property, rng: np.random.Generator) -> np.ndarray:
    """Points of ``prop``'s region boxes: each centre, random corners and uniform points, float32-rounded."""
    regions = prop.regions[:64]
    per = max(4, BOX_POINTS // len(regions))
    parts = []
    for region in regions:
        lo, hi = region.box.lo, region.box.hi
        corners = np.where(rng.random((per // 2, lo.size)) < 0.5, lo, hi)
        parts += [region.box.center[None, :], corners, rng.uniform(lo, hi, (per - per // 2 - 1, lo.size))]
    return np.vstack(parts).astype(np.float32).astype(np.float64)


def check_on_property(model: LoadedModel, prop: Property, seed: int = 0) -> float:
    """``self_check`` on ``prop``'s own boxes only (ModelLoadError naming the property on a mismatch)."""
    try:
        return self_check(model, box_points(prop, np.random.default_rng(seed)), seed, standard=False)
    except ModelLoadError as exc:
        raise ModelLoadError(model.path, f"on the boxes of property {prop.name!r}: {exc.detail}") from None


def self_check(
    model: LoadedModel, extra: np.ndarray | None = None, seed: int = 0, standard: bool = True
) -> float:
    """Refuse (ModelLoadError) a model whose Network and runtime disagree; returns the worst ratio seen.

    The points are ``probe_points`` plus ``extra`` (only ``extra`` when not ``standard``).
    """
    net = model.network
    if standard or extra is None:
        X = probe_points(net.input_dim, np.random.default_rng(seed), extra)
    else:
        X = np.asarray(extra, dtype=np.float64).reshape(-1, net.input_dim)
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
    assert model.rounding is not None
    with np.errstate(all="ignore"):
        # points: the phases are known, carrying to the outputs alone is as tight and far cheaper
        bound = model.rounding.output_error(net, X, X, _pre_activations(model, X), per_layer=False)
        allowed = SLACK * bound + 1e-9 * (1.0 + np.abs(theirs))
        gap = np.abs(ours - theirs)
    # an infinite runtime output is the runtime's overflow only where the rounding model says it may overflow
    if np.any(finite & ~np.isfinite(theirs) & np.isfinite(bound)):
        raise ModelLoadError(model.path, "the runtime produces non-finite outputs on finite inputs")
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
