"""Median time per (model, property) query of the default engine on colon-policy-sized networks.

Run: ``python benchmarks/colon_queries.py [--models 300] [--workers 2] [--method auto] [--arch 16-64-64-5]``.
Models are random but policy-like: a 4x4 brightness grid in [0, 1] is passed through the ReLU layers
(16 hidden units carry the grid itself, ``relu(x) = x`` on [0, 1]) and each action score prefers
moving away from bright cells, plus random hidden features whose weight varies per model, so a pool
mixes safe and unsafe models as trained pools do. Each model is exported with ``save_onnx`` and loaded
back, so counterexamples are replayed in onnxruntime as in ``colonverify select``. Prints one JSON
object: per-architecture median / p90 / max ms per query, boxes and bound evaluations per query,
verdict counts, and the pool wall time with ``--workers`` processes.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: BLAS threads only add overhead

import argparse  # noqa: E402
import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from multiprocessing import get_context  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from colonverify.network import Affine, Network  # noqa: E402

# direction preference of each action (center, up, down, right, left) over the 4x4 grid
_ROWS = np.repeat(np.arange(4), 4)
_COLS = np.tile(np.arange(4), 4)
_AWAY = np.stack(
    [
        np.zeros(16),
        -(_ROWS == 0).astype(float),  # up: avoid a bright top row
        -(_ROWS == 3).astype(float),  # down
        -(_COLS == 3).astype(float),  # right
        -(_COLS == 0).astype(float),  # left
    ]
)


def policy_like(arch: list[int], seed: int) -> Network:
    """A random ``arch`` ReLU net (16 inputs, 5 outputs) that mostly steers away from light."""
    rng = np.random.default_rng(seed)
    noise = rng.uniform(0.5, 4.0)  # how much the random features can override the preference
    layers = []
    for n_in, n_out in zip(arch[:-2], arch[1:-1], strict=True):
        W = rng.normal(0.0, np.sqrt(2.0 / n_in), (n_out, n_in))
        b = rng.normal(0.0, 0.05, n_out)
        W[:16] = 0.0
        W[:16, :16] = np.eye(16)  # pass the grid through (it is non-negative)
        b[:16] = 0.0
        layers.append(Affine(W, b))
    n_last = arch[-2]
    W = np.zeros((5, n_last))
    W[:, :16] = 2.0 * _AWAY + 0.1 * rng.normal(size=(5, 16))
    W[:, 16:] = noise * rng.normal(0.0, np.sqrt(2.0 / n_last), (5, n_last - 16))
    b = np.array([0.3, 0.0, 0.0, 0.0, 0.0]) + 0.05 * rng.normal(size=5)
    layers.append(Affine(W, b))
    return Network(tuple(layers))


def _query(job: tuple[str, str, float]) -> dict:
    from colonverify.loaders import load_model
    from colonverify.spec import load_properties
    from colonverify.verify import VerifyOptions, verify

    path, method, timeout = job
    model = load_model(path)
    out = []
    for _, prop in load_properties(None):
        t0 = time.perf_counter()
        v = verify(model, prop, VerifyOptions(method=method, timeout=timeout))
        out.append(
            {"prop": prop.name, "status": v.status.value, "ms": 1e3 * (time.perf_counter() - t0),
             "boxes": v.stats.boxes, "bound_evals": v.stats.bound_evals, "engine": v.method}
        )  # fmt: skip
    return {"model": Path(path).name, "queries": out}


def run(arch: list[int], n_models: int, workers: int, method: str, timeout: float) -> dict:
    """Export ``n_models`` policies of ``arch``, verify each against the 4 colon properties, summarise."""
    from colonverify.loaders.onnx import save_onnx

    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for seed in range(n_models):
            p = Path(tmp) / f"policy_{seed:03d}.onnx"
            save_onnx(policy_like(arch, seed), p)
            paths.append(str(p))
        jobs = [(p, method, timeout) for p in paths]
        t0 = time.perf_counter()
        if workers > 1:
            with get_context("fork").Pool(workers) as pool:
                results = pool.map(_query, jobs, chunksize=4)
        else:
            results = [_query(j) for j in jobs]
        wall = time.perf_counter() - t0
    q = [r for res in results for r in res["queries"]]
    ms = np.array([r["ms"] for r in q])
    statuses: dict[str, int] = {}
    for r in q:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    safe_models = sum(all(r["status"] == "unsat" for r in res["queries"]) for res in results)
    return {
        "arch": "-".join(map(str, arch)),
        "models": n_models,
        "queries": len(q),
        "method": method,
        "median_ms": round(float(np.median(ms)), 2),
        "p90_ms": round(float(np.percentile(ms, 90)), 2),
        "max_ms": round(float(ms.max()), 2),
        "median_boxes": float(np.median([r["boxes"] for r in q])),
        "mean_boxes": round(float(np.mean([r["boxes"] for r in q])), 1),
        "median_bound_evals": float(np.median([r["bound_evals"] for r in q])),
        "statuses": statuses,
        "safe_models": safe_models,
        "pool_wall_s": round(wall, 2),
        "workers": workers,
    }


def main() -> None:
    """Command-line entry point."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=int, default=300)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--method", default="auto")
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--arch", action="append", help="e.g. 16-64-64-5 (repeatable)")
    args = ap.parse_args()
    archs = args.arch or ["16-64-64-5", "16-64-64-64-5"]
    for a in archs:
        arch = [int(v) for v in a.split("-")]
        print(json.dumps(run(arch, args.models, args.workers, args.method, args.timeout)))


if __name__ == "__main__":
    main()
