"""How tight is the proved bound on the deployed float32 arithmetic's error? (issue 28, part 1)

Per network family, per (network, property region): the bound on how far the deployed arithmetic can move
the margin (``verify.common.margin_rounding``: what a "holds" must beat, for the whole region box) against
the largest margin deviation observed between the file run by its own runtime (onnxruntime, float32) and the
exact network (float64), at uniformly sampled inputs and at inputs optimised towards a violation (projected
gradient ascent on the margin). Printed: the median and largest ratio bound / observed per family, and how
both grow with depth.

Run: ``python benchmarks/rounding_bound.py [--samples 2048] [--json FILE]`` (about two minutes here).
Families: ACAS Xu (../shared/benchmarks, when present: 5 nets x properties 1-4), the shipped policies
(models/pool*/ with the colon properties), random policy-like 16-64-64-64-5 nets and MNIST-sized
784-256xL-10 nets (L = 2, 4, 6; local robustness boxes of radius 0.02), fixed seeds.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from colonverify.loaders import load_model  # noqa: E402
from colonverify.loaders.onnx import save_onnx  # noqa: E402
from colonverify.network import Affine, Network  # noqa: E402
from colonverify.properties import load_properties, load_property  # noqa: E402
from colonverify.properties.property import Box, HalfSpaces, Property, Region  # noqa: E402
from colonverify.verify.common import margin_rounding  # noqa: E402

ACAS = ROOT.parent / "shared" / "benchmarks" / "acasxu"


def random_net(sizes: list[int], seed: int) -> Network:
    """He-initialised ReLU net with small biases (a stand-in for a trained net of that shape)."""
    rng = np.random.default_rng(seed)
    layers = [
        Affine(rng.normal(0, np.sqrt(2.0 / n_in), (n_out, n_in)), rng.normal(0, 0.05, n_out))
        for n_in, n_out in zip(sizes[:-1], sizes[1:])
    ]
    return Network(tuple(layers))


def robustness(net: Network, center: np.ndarray, radius: float) -> Property:
    """Local robustness at ``center``: some other class scores at least the predicted one's."""
    label = int(np.argmax(net.forward(center)))
    box = Box(np.clip(center - radius, 0, 1), np.clip(center + radius, 0, 1))
    polys = []
    for j in range(net.output_dim):
        if j != label:
            A = np.zeros((1, net.output_dim))
            A[0, label], A[0, j] = 1.0, -1.0  # y_label - y_j <= 0
            polys.append(HalfSpaces(A, np.zeros(1)))
    return Property(f"robust_{label}", (Region(box, tuple(polys)),), net.output_dim)


def margin_deviation(prop: Region, y32: np.ndarray, y64: np.ndarray) -> np.ndarray:
    """Per input, the largest change of a polytope row's slack between the two arithmetics."""
    diff = y32 - y64
    rows = np.vstack([hs.A for hs in prop.unsafe if hs.n_constraints])
    return np.max(np.abs(diff @ rows.T), axis=1)


def optimised_points(net: Network, region: Region, starts: np.ndarray, steps: int = 30) -> np.ndarray:
    """Projected sign-gradient ascent of the margin (min over a polytope's rows, max over polytopes)."""
    lo, hi = region.box.lo, region.box.hi
    x = starts.copy()
    step = (hi - lo) / 20
    for _ in range(steps):
        grads = np.zeros_like(x)
        for i, xi in enumerate(x):
            acts, masks = xi, []
            for layer in net.layers[:-1]:
                z = layer.W @ acts + layer.b
                masks.append(z > 0)
                acts = np.maximum(z, 0)
            y = net.layers[-1].W @ acts + net.layers[-1].b
            best, g_out = -np.inf, None
            for hs in region.unsafe:
                if not hs.n_constraints:
                    continue
                s = hs.b - hs.A @ y
                k = int(np.argmin(s))
                if s[k] > best:
                    best, g_out = s[k], -hs.A[k]
            g = g_out @ net.layers[-1].W
            for layer, mask in zip(reversed(net.layers[:-1]), reversed(masks)):
                g = (g * mask) @ layer.W
            grads[i] = g
        x = np.clip(x + step * np.sign(grads), lo, hi)
    return x


def measure(model_path: Path, prop: Property, samples: int, rng: np.random.Generator) -> list[dict]:
    """One row per region: the proved bound and the observed deviations."""
    model = load_model(model_path)
    net = model.network
    assert model.rounding is not None
    proved = margin_rounding(net, prop, model.rounding)
    rows = []
    for r_i, region in enumerate(prop.regions):
        one = Property(prop.name, (region,), prop.n_outputs)
        proved_r = margin_rounding(net, one, model.rounding) if len(prop.regions) > 1 else proved
        lo, hi = region.box.lo, region.box.hi
        X = lo + (hi - lo) * rng.random((samples, lo.size))
        y64 = net.forward(X)
        sampled = margin_deviation(region, model.runtime(X), y64)
        top = X[np.argsort(-_margins(region, y64))[:16]]
        Xo = optimised_points(net, region, top)
        optimised = margin_deviation(region, model.runtime(Xo), net.forward(Xo))
        observed = float(max(sampled.max(), optimised.max()))
        leaf_proved, leaf_observed = _leaf(model, net, region, prop, Xo[:4], samples // 4, rng)
        point_proved, point_observed = _point(model, net, region, prop, Xo[:4])
        rows.append(
            {
                "model": model_path.name,
                "property": prop.name,
                "region": r_i,
                "depth": len(net.layers) - 1,
                "proved": proved_r,
                "observed_sampled": float(sampled.max()),
                "observed_optimised": float(optimised.max()),
                "ratio": proved_r / observed if observed > 0 else float("inf"),
                "leaf_proved": leaf_proved,
                "leaf_observed": leaf_observed,
                "leaf_ratio": leaf_proved / leaf_observed if leaf_observed > 0 else float("inf"),
                "point_proved": point_proved,
                "point_observed": point_observed,
                "point_ratio": point_proved / point_observed if point_observed > 0 else float("inf"),
            }
        )
    return rows


LEAF_WIDTH = 1 / 64
"""A leaf box's width relative to its region box: the size at which a split search decides boxes."""


def _leaf(model, net, region, prop, centers, samples, rng) -> tuple[float, float]:  # noqa: ANN001
    """The largest proved bound and observed deviation over small boxes around ``centers``."""
    proved, observed = 0.0, 0.0
    half = (region.box.hi - region.box.lo) * LEAF_WIDTH / 2
    for c in centers:
        lo = np.maximum(c - half, region.box.lo)
        hi = np.minimum(c + half, region.box.hi)
        leaf = Region(Box(lo, hi), region.unsafe)
        proved = max(
            proved, margin_rounding(net, Property(prop.name, (leaf,), prop.n_outputs), model.rounding)
        )
        X = lo + (hi - lo) * rng.random((samples, lo.size))
        observed = max(observed, float(margin_deviation(leaf, model.runtime(X), net.forward(X)).max()))
    return proved, observed


def _point(model, net, region, prop, points) -> tuple[float, float]:  # noqa: ANN001
    """The largest proved bound and observed deviation at single inputs: no box left, so what remains of the
    ratio is the order-free worst case of the rounding analysis itself (``n u |W| |x|`` per layer)."""
    proved, observed = 0.0, 0.0
    for x in points:
        one = Property(prop.name, (Region(Box(x, x), region.unsafe),), prop.n_outputs)
        proved = max(proved, margin_rounding(net, one, model.rounding))
        seen = margin_deviation(region, model.runtime(x[None]), net.forward(x[None]))
        observed = max(observed, float(seen[0]))
    return proved, observed


def _margins(region: Region, y: np.ndarray) -> np.ndarray:
    best = np.full(len(y), -np.inf)
    for hs in region.unsafe:
        if hs.n_constraints:
            best = np.maximum(best, np.min(hs.slack(y), axis=1))
    return best


def families(tmp: Path) -> dict[str, list[tuple[Path, Property]]]:
    """The instances, per family name."""
    out: dict[str, list[tuple[Path, Property]]] = {}
    if ACAS.is_dir():
        props = [load_property(ACAS / "vnnlib" / f"prop_{k}.vnnlib") for k in (1, 2, 3, 4)]
        nets = [
            ACAS / "onnx" / f"ACASXU_run2a_{a}_batch_2000.onnx" for a in ("1_1", "2_3", "3_5", "4_7", "5_9")
        ]
        out["acasxu 5-50x6-5"] = [(n, p) for n in nets for p in props]
    shipped = sorted((ROOT / "models").glob("pool/*/*_s000.onnx"))
    out["shipped policies"] = [(m, p) for m in shipped for _, p in load_properties(None, 16)]
    policy = []
    for seed in range(4):
        path = tmp / f"policy_{seed}.onnx"
        save_onnx(random_net([16, 64, 64, 64, 5], seed), path)
        policy += [(path, p) for _, p in load_properties(None, 16)]
    out["random 16-64-64-64-5"] = policy
    rng = np.random.default_rng(0)
    for depth in (2, 4, 6):
        fam = []
        for seed in range(3):
            net = random_net([784] + [256] * depth + [10], 100 * depth + seed)
            path = tmp / f"mnist_{depth}_{seed}.onnx"
            save_onnx(net, path)
            exact = load_model(path).network
            fam.append((path, robustness(exact, rng.random(784), 0.02)))
        out[f"mnist 784-256x{depth}-10"] = fam
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2048)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    report: dict[str, list[dict]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, instances in families(Path(tmp)).items():
            rows = []
            for path, prop in instances:
                rows += measure(path, prop, args.samples, rng)
            report[name] = rows
    print("bound on the margin's rounding / largest observed float32 deviation, per family")
    print(f"{'':<22} {'':>3} {'box':>7} {'leaf boxes (1/64 wide)':^23} {'point':>7}")
    print(f"{'family':<22} {'n':>3} {'ratio':>7} {'proved':>7} {'observed':>7} {'ratio':>7} {'ratio':>7}")
    for name, rows in report.items():
        ratios = {
            key: max((r[f"{key}ratio"] for r in rows if np.isfinite(r[f"{key}ratio"])), default=float("nan"))
            for key in ("", "leaf_", "point_")
        }  # observed 0: no ratio
        proved = statistics.median(r["leaf_proved"] for r in rows)
        seen = max(r["leaf_observed"] for r in rows)
        box, leaf, point = ratios[""], ratios["leaf_"], ratios["point_"]
        print(f"{name:<22} {len(rows):>3} {box:>7.2g} {proved:>7.2g} {seen:>7.2g} {leaf:>7.2g} {point:>7.2g}")
    print("proved: median over instances; observed: largest; ratio: largest over the instances where the")
    print("runtime deviated at all (float32 sometimes reproduces float64 exactly); point: single inputs,")
    print("no box left: the order-free worst case of the analysis itself")
    if args.json:
        args.json.write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
