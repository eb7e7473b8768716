"""Reach on deeper policy-like nets (issue 28): random 16-64-64-64-5 ReLU policies against the four colon
properties, each instance verified with ``auto`` in this process; prints decided / holds / violated /
undecided and the time per instance.

Run: ``python benchmarks/policy_reach.py [--nets 8] [--timeout 60] [--sizes 16,64,64,64,5] [--json FILE]``.
The nets are He-initialised with fixed seeds (a stand-in for trained policies of that shape); every "holds"
is a checked proof and every "violated" a counterexample replayed on onnxruntime, so "wrong" cannot occur
without a bug the cross-checks would show.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from colonverify.loaders import load_model  # noqa: E402
from colonverify.loaders.onnx import save_onnx  # noqa: E402
from colonverify.network import Affine, Network  # noqa: E402
from colonverify.properties import load_properties  # noqa: E402
from colonverify.verify import VerifyOptions, verify  # noqa: E402


def random_net(sizes: list[int], seed: int) -> Network:
    """He-initialised ReLU net with small biases."""
    rng = np.random.default_rng(seed)
    return Network(
        tuple(
            Affine(rng.normal(0, np.sqrt(2.0 / n_in), (n_out, n_in)), rng.normal(0, 0.05, n_out))
            for n_in, n_out in zip(sizes[:-1], sizes[1:])
        )
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nets", type=int, default=8)
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--sizes", default="16,64,64,64,5")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    props = [p for _, p in load_properties(None, sizes[0])]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.nets):
            path = Path(tmp) / f"policy_{seed}.onnx"
            save_onnx(random_net(sizes, seed), path)
            model = load_model(path)
            for prop in props:
                t = time.perf_counter()
                v = verify(model, prop, VerifyOptions(timeout=args.timeout))
                rows.append({"seed": seed, "property": prop.name, "status": v.status.value,
                             "engine": v.method, "seconds": round(time.perf_counter() - t, 3)})  # fmt: skip
                r = rows[-1]
                print(f"net {seed} {prop.name:<10} {r['status']:<8} {r['engine']:<10} {r['seconds']:.2f} s")
    count = {s: sum(r["status"] == s for r in rows) for s in ("sat", "unsat")}
    decided = count["sat"] + count["unsat"]
    seconds = [r["seconds"] for r in rows]
    print(
        f"{args.sizes} x {len(props)} properties, {args.nets} nets, {args.timeout:g} s: "
        f"decided {decided}/{len(rows)} ({100 * decided / len(rows):.0f}%), holds {count['unsat']}, "
        f"violated {count['sat']}; median {statistics.median(seconds):.2f} s, total {sum(seconds):.0f} s"
    )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
