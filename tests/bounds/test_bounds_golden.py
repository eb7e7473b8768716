"""The bound code reproduces recorded bounds: random nets, every shipped policy, ACAS Xu (golden test).

``tests/data/bounds_golden.npz`` holds, per case, what ``linear_output_bounds`` (every field, hidden and
output bounds, for both intermediate methods and upper-only), ``symbolic_bounds``, ``interval_bounds``,
``optimised_upper`` and the split engine's ``influence`` returned when the file was written (before the
bound code was reshaped into per-layer rules and one backward substitution). A refactor of
``colonverify/bounds`` must reproduce them to 1e-12 of each array's scale. Regenerate (only for an
intended change of the bounds) with
``COLONVERIFY_REGEN_GOLDEN=1 python -m pytest tests/bounds/test_bounds_golden.py``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from nets import SHARED, random_network

from colonverify.bounds import interval_bounds, linear_output_bounds, symbolic_bounds
from colonverify.bounds.alpha import optimised_upper
from colonverify.network import Network
from colonverify.verify.split import influence

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "bounds_golden.npz"
POOL = Path(__file__).resolve().parents[2] / "models" / "pool"
ACAS = SHARED / "acasxu"
ACAS_NETS = ("1_1", "2_3", "5_9")
REL = 1e-12

SHAPES = (
    [4, 3], [2, 1, 1], [1, 4, 1], [3, 5, 2], [8, 20, 3], [4, 10, 10, 3], [6, 12, 12, 12, 4],
    [16, 64, 64, 5], [5, 30, 30, 30, 30, 5], [3, 7, 1, 6, 2],
)  # fmt: skip


def _boxes(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The box itself, ``n - 1`` random sub-boxes of it (some sides degenerate), and one point."""
    width = hi - lo
    a = lo + rng.random((n - 1, lo.size)) * width
    b = lo + rng.random((n - 1, lo.size)) * width
    s_lo, s_hi = np.minimum(a, b), np.maximum(a, b)
    flat = rng.random(s_lo.shape) < 0.15
    s_hi[flat] = s_lo[flat]
    point = lo + rng.random(lo.size) * width
    return np.vstack([lo, s_lo, point]), np.vstack([hi, s_hi, point])


def _groups_mask(rng: np.random.Generator, groups: list[tuple[int, ...]], n_box: int, m: int) -> np.ndarray:
    mask = np.zeros((n_box, m), dtype=bool)
    for r in range(n_box):
        mask[r, list(groups[r % len(groups)])] = True
    return mask


def _cases() -> Iterator[tuple[str, Network, np.ndarray, np.ndarray, np.ndarray]]:
    """(name, network, lo, hi, optimisation mask) for every case; the mask has one row per box."""
    rng = np.random.default_rng(2024)
    for s, sizes in enumerate(SHAPES):
        for seed in range(10):
            net = random_network(
                np.random.default_rng(100 * s + seed), sizes, scale=(0.5, 1.0, 2.0)[seed % 3]
            )
            n_box = 1 + seed % 6
            center = rng.uniform(-1, 1, (n_box, sizes[0]))
            half = rng.uniform(0, (0.01, 0.3, 2.0)[seed % 3], (n_box, sizes[0]))
            half[rng.random(half.shape) < 0.15] = 0.0
            mask = rng.random((n_box, sizes[-1])) < 0.7
            mask[np.arange(n_box), rng.integers(0, sizes[-1], n_box)] = True
            yield f"rand_{s}_{seed}", net, center - half, center + half, mask
    net = random_network(np.random.default_rng(9), [3, 6, 6, 2])  # more boxes than one internal block
    center = rng.uniform(-1, 1, (230, 3))
    half = rng.uniform(0, 0.5, (230, 3))
    yield "rand_chunked", net, center - half, center + half, np.ones((230, 2), dtype=bool)
    from colonverify.loaders.onnx import read_onnx
    from colonverify.properties import load_properties
    from colonverify.verify.split import _fold

    props = load_properties(None)
    for path in sorted(POOL.rglob("*.onnx")):
        net = read_onnx(path, path.read_bytes()).network
        for _, prop in props:
            for r, region in enumerate(prop.regions):
                folded, groups, _ = _fold(region, net)
                lo, hi = _boxes(rng, region.box.lo, region.box.hi, 3)
                mask = _groups_mask(rng, list(groups), lo.shape[0], folded.output_dim)
                yield f"pool_{path.parent.name}_{path.stem}_{prop.name}_{r}", folded, lo, hi, mask
    if not ACAS.is_dir():
        return
    from colonverify.properties.vnnlib import read_vnnlib

    for name in ACAS_NETS:
        path = ACAS / "onnx" / f"ACASXU_run2a_{name}_batch_2000.onnx"
        net = read_onnx(path, path.read_bytes()).network
        for p in (1, 2, 3, 4):
            prop = read_vnnlib(ACAS / "vnnlib" / f"prop_{p}.vnnlib")
            for r, region in enumerate(prop.regions):
                folded, groups, _ = _fold(region, net)
                lo, hi = _boxes(rng, region.box.lo, region.box.hi, 3)
                mask = _groups_mask(rng, list(groups), lo.shape[0], folded.output_dim)
                yield f"acas_{name}_prop{p}_{r}", folded, lo, hi, mask


LINEAR_FIELDS = ("lower", "upper", "lower_coef", "lower_const", "upper_coef", "upper_const")


def _record(net: Network, lo: np.ndarray, hi: np.ndarray, mask: np.ndarray) -> dict[str, np.ndarray]:
    """Everything the bound code returns on one case, by name.

    Hidden-layer bounds are kept whole for the default method and for one box alone; the other variants
    keep their output bounds (which every hidden bound feeds), so the file stays small.
    """
    out: dict[str, np.ndarray] = {}
    variants = [("back", {}), ("fwd", {"intermediate": "forward"}), ("upper", {"lower": False})]
    if len(net.layers) < 4:  # with fewer than three hidden layers no bound is refined backwards
        del variants[1]
    for variant, kwargs in variants:
        pre, lin = linear_output_bounds(net, lo, hi, **kwargs, trace=True)
        layers = range(len(pre.pre)) if variant == "back" else [len(pre.pre) - 1]
        for i in layers:
            out[f"{variant}/pre{i}_lo"], out[f"{variant}/pre{i}_hi"] = pre.pre[i]
        fields = LINEAR_FIELDS if variant != "upper" else ("lower", "upper")
        for field in fields:
            out[f"{variant}/{field}"] = getattr(lin, field)
        if variant != "upper":
            out[f"{variant}/influence"] = influence(pre, lin, lo, hi)
        if variant == "back":
            back = pre, lin
    for variant, sym in (
        ("sym", symbolic_bounds(net, lo, hi)),
        ("sym_one", symbolic_bounds(net, lo[-1], hi[-1])),
        ("ibp", interval_bounds(net, lo, hi)),
    ):
        layers = range(len(sym.pre)) if variant == "sym_one" else [len(sym.pre) - 1]
        for i in layers:
            out[f"{variant}/pre{i}_lo"], out[f"{variant}/pre{i}_hi"] = sym.pre[i]
    pre, lin = back
    start = np.where(mask, lin.upper, np.inf).argmin(axis=1)
    weights = np.zeros(mask.shape)
    weights[np.arange(mask.shape[0]), start] = 1.0
    rows = np.arange(lo.shape[0])
    out["alpha/20"] = optimised_upper(net, pre, lo, hi, rows, weights, mask, steps=20)
    out["alpha/0"] = optimised_upper(net, pre, lo, hi, rows, weights, mask, steps=0)
    # rows in another order, some twice: each row is bounded on its own box
    order = np.random.default_rng(lo.shape[0]).permutation(
        np.concatenate([rows, rows[: (rows.size + 1) // 2]])
    )
    out["alpha/rows"] = optimised_upper(net, pre, lo, hi, order, weights[order], mask[order], steps=7)
    return out


def _write() -> None:
    """All arrays as one float64 vector plus a JSON index (name, offset, shape): no per-array overhead."""
    index, parts, offset = [], [], 0
    for name, net, lo, hi, mask in _cases():
        for key, value in _record(net, lo, hi, mask).items():
            value = np.asarray(value, dtype=np.float64)
            index.append([f"{name}/{key}", offset, list(value.shape)])
            parts.append(value.ravel())
            offset += value.size
    GOLDEN.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(GOLDEN, values=np.concatenate(parts), index=np.array(json.dumps(index)))


def _load() -> dict[str, np.ndarray]:
    with np.load(GOLDEN) as f:
        values, index = f["values"], json.loads(str(f["index"]))
    return {name: values[o : o + int(np.prod(shape))].reshape(shape) for name, o, shape in index}


if os.environ.get("COLONVERIFY_REGEN_GOLDEN"):
    _write()


def _close(got: np.ndarray, ref: np.ndarray) -> bool:
    got, ref = np.asarray(got), np.asarray(ref)
    if got.shape != ref.shape or not np.array_equal(np.isnan(got), np.isnan(ref)):
        return False
    finite = np.isfinite(ref)
    if not np.array_equal(got[~finite & ~np.isnan(ref)], ref[~finite & ~np.isnan(ref)]):
        return False
    scale = np.max(np.abs(ref[finite]), initial=1.0)
    return bool(np.all(np.abs(got[finite] - ref[finite]) <= REL * scale))


def test_bounds_reproduce_the_recorded_ones():
    golden = _load()
    keys = set(golden)
    cases = list(_cases())
    assert len(cases) >= 200 or not ACAS.is_dir()
    bad, seen = [], set()
    for name, net, lo, hi, mask in cases:
        for key, value in _record(net, lo, hi, mask).items():
            full = f"{name}/{key}"
            seen.add(full)
            if full not in keys or not _close(value, golden[full]):
                bad.append(full)
    assert not bad, f"{len(bad)} arrays differ from the recorded bounds, e.g. {bad[:5]}"
    missing = {k for k in keys if not k.startswith("acas_") or ACAS.is_dir()} - seen
    assert not missing, f"recorded arrays no case produced: {sorted(missing)[:5]}"


@pytest.mark.parametrize("field", ["back/influence", "back/upper", "alpha/20"])
def test_golden_file_is_not_trivial(field):
    """The recorded arrays hold real, varied numbers (a file of zeros would pass any comparison)."""
    golden = _load()
    values = np.concatenate([v.ravel() for k, v in golden.items() if k.endswith(field)])
    assert values.size > 900 and np.isfinite(values).all() and np.unique(values).size > 0.5 * values.size
