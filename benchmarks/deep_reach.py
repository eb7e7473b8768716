"""Reach on deep and wide networks (issue 28): which robustness instances plain CROWN proves at the root for
the exact network, and whether ``verify`` (method ``auto``, in the deployed float32 arithmetic, every holds
checked) proves them, and in how long; the rest decided or not within the timeout.

Run: ``python benchmarks/deep_reach.py [--depths 2,4,6] [--seeds 2] [--radii 0.002,0.005] [--timeout 60]
[--mnist-fc DIR] [--json FILE]``. Nets: He-initialised 784-256xL-10 with fixed seeds, local robustness at
fixed random centres (``rounding_bound.robustness``). With ``--mnist-fc`` (a folder with the VNN-COMP 2022
``mnist_fc`` ``onnx/`` and ``vnnlib/``, unzipped) also its instances at epsilon 0.03 (props 0-14).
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
sys.path.insert(0, str(ROOT / "benchmarks"))

from rounding_bound import random_net, robustness  # noqa: E402

from colonverify.bounds.symbolic import linear_output_bounds  # noqa: E402
from colonverify.loaders import load_model  # noqa: E402
from colonverify.loaders.onnx import save_onnx  # noqa: E402
from colonverify.properties import load_property  # noqa: E402
from colonverify.properties.property import Property  # noqa: E402
from colonverify.verify import VerifyOptions, verify  # noqa: E402


def crown_proves(net, prop: Property) -> bool:  # noqa: ANN001
    """Plain CROWN at the root box proves every polytope of every region, for the exact network."""
    for region in prop.regions:
        lo, hi = region.box.lo[None], region.box.hi[None]
        for hs in region.unsafe:
            lb, _ = linear_output_bounds(net.then(-hs.A, hs.b), lo, hi, lower=False)
            if not float(lb.output[1][0].min()) < 0:
                return False
    return True


def instances(tmp: Path, args: argparse.Namespace) -> list[tuple[str, Path, Property]]:
    out = []
    rng = np.random.default_rng(0)
    for depth in [int(d) for d in args.depths.split(",")]:
        for seed in range(args.seeds):
            path = tmp / f"he_{depth}_{seed}.onnx"
            save_onnx(random_net([784] + [256] * depth + [10], 100 * depth + seed), path)
            exact = load_model(path).network
            centre = rng.random(784)
            for radius in [float(r) for r in args.radii.split(",")]:
                out.append(
                    (f"784-256x{depth}-10 s{seed} r{radius:g}", path, robustness(exact, centre, radius))
                )
    if args.mnist_fc:
        for arch in ("256x2", "256x4", "256x6"):
            net = args.mnist_fc / "onnx" / f"mnist-net_{arch}.onnx"
            for k in range(15):
                prop = load_property(args.mnist_fc / "vnnlib" / f"prop_{k}_0.03.vnnlib")
                out.append((f"mnist_fc {arch} prop {k}", net, prop))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--depths", default="2,4,6")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--radii", default="0.002,0.005")
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--mnist-fc", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, path, prop in instances(Path(tmp), args):
            model = load_model(path)
            root = crown_proves(model.network, prop)
            t = time.perf_counter()
            v = verify(model, prop, VerifyOptions(timeout=args.timeout))
            rows.append({"instance": name, "crown_root": root, "status": v.status.value, "engine": v.method,
                         "seconds": round(time.perf_counter() - t, 2)})  # fmt: skip
            r = rows[-1]
            print(
                f"{name:<28} crown {'yes' if root else 'no ':<3} {r['status']:<8} {r['seconds']:>6.1f} s",
                flush=True,
            )
    easy = [r for r in rows if r["crown_root"]]
    proved = [r for r in easy if r["status"] == "unsat"]
    decided = [r for r in rows if r["status"] in ("sat", "unsat")]
    wrong = [r for r in easy if r["status"] == "sat"]  # CROWN proved the exact net: a SAT there needs float32
    times = [r["seconds"] for r in proved]
    median = statistics.median(times) if times else float("nan")
    largest = max(times, default=float("nan"))
    print(
        f"{len(rows)} instances, {args.timeout:g} s: CROWN proves {len(easy)} at the root,"
        f" {len(proved)} of them proved (median {median:.1f} s, largest {largest:.1f} s),"
        f" {len(wrong)} violated; decided {len(decided)}/{len(rows)}"
    )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
