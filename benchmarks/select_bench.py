"""Time ``colonverify select`` on a synthetic pool: cold (empty store), warm (full store), local and Ray.

The pool is built from the shipped trained policies (``models/pool``): each copy gets Gaussian weight noise
(relative scale ``--noise``), so every file is distinct (no store or de-duplication hits) and the networks
stay close to trained 16-64-64-5 policies. Run::

    python benchmarks/select_bench.py --models 300 --workers 2 --timeout 30 [--ray] [--method auto]

Writes one CSV row per run to ``--out`` (default ``out/select_bench.csv``) and prints it.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def build_pool(folder: Path, n: int, noise: float, seed: int = 0) -> Path:
    """``n`` perturbed copies of the shipped pool's policies under ``folder/{ppo,lppo}``, with sidecars."""
    from colonverify.loaders import load_network
    from colonverify.loaders.onnx import save_onnx
    from colonverify.network import Affine, Network

    rng = np.random.default_rng(seed)
    sources = sorted((ROOT / "models" / "pool").rglob("*.onnx"))
    if not sources:
        sys.exit("no models under models/pool: train them first (examples/reproduce.sh)")
    for i in range(n):
        src = sources[i % len(sources)]
        net = load_network(src)
        layers = tuple(
            Affine(layer.W + noise * np.abs(layer.W).mean() * rng.standard_normal(layer.W.shape), layer.b)
            for layer in net.layers
        )
        side = json.loads(src.with_suffix(".json").read_text())
        out = folder / side["algo"]
        out.mkdir(parents=True, exist_ok=True)
        name = f"{src.stem}_v{i:04d}"
        save_onnx(Network(layers), out / f"{name}.onnx")
        keep = {
            k: side[k]
            for k in (
                "algo",
                "seed",
                "colon",
                "success_rate",
                "mean_contacts",
                "normalized_distance",
                "mean_path_ratio",
            )
            if k in side
        }
        (out / f"{name}.json").write_text(json.dumps({"name": name, **keep}))
    return folder


def run_select(pool: Path, store: Path, args: argparse.Namespace, executor: str) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "colonverify",
        "select",
        str(pool),
        "--json",
        "--store",
        str(store),
        "--workers",
        str(args.workers),
        "--timeout",
        str(args.timeout),
        "--method",
        args.method,
        "--executor",
        executor,
    ]
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode not in (0, 1):
        sys.exit(proc.stderr)
    doc = json.loads(proc.stdout)
    statuses = [r["status"] for m in doc["models"] for r in m["results"]]
    return {
        "executor": executor,
        "models": len(doc["models"]),
        "pairs": doc["run"]["pairs"],
        "verified": doc["run"]["verified"],
        "reused": doc["run"]["reused"],
        "wall_s": round(wall, 2),
        "sat": statuses.count("sat"),
        "unsat": statuses.count("unsat"),
        "undecided": len(statuses) - statuses.count("sat") - statuses.count("unsat"),
        "safe_models": sum(m["safe"] for m in doc["models"]),
    }


def main() -> None:
    """Build the pool, then time cold and warm runs for each executor."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", type=int, default=300)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--method", default="auto")
    ap.add_argument("--noise", type=float, default=0.05)
    ap.add_argument("--ray", action="store_true", help="also time --executor ray")
    ap.add_argument("--work", type=Path, default=ROOT / "out" / "select_bench")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "select_bench.csv")
    args = ap.parse_args()
    pool = args.work / f"pool{args.models}"
    if not pool.exists():
        build_pool(pool, args.models, args.noise)
    rows = []
    for executor in ("local", "ray") if args.ray else ("local",):
        store = args.work / f"store_{executor}_{args.models}.sqlite"
        for suffix in ("", "-wal", "-shm"):
            Path(f"{store}{suffix}").unlink(missing_ok=True)
        for phase in ("cold", "warm"):
            row = {
                "phase": phase,
                "method": args.method,
                "timeout": args.timeout,
                "workers": args.workers,
                **run_select(pool, store, args, executor),
            }
            print(row, flush=True)
            rows.append(row)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


if __name__ == "__main__":
    main()
