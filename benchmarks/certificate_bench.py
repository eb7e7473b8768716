"""Checking against verifying: what the independent checker costs on real sets, and certificate sizes.

Every "holds" is re-checked inside ``verify`` by ``colonverify.proof``; this prints, per set, the decided
counts, how many holds carry an accepted certificate, the seconds spent searching (verify minus check)
and checking, their ratio, and the certificates' leaves and compressed sizes.

    python benchmarks/certificate_bench.py pool models/pool                      # the shipped pool
    python benchmarks/certificate_bench.py csv ../shared/benchmarks/acasxu/expected.csv --timeout 116
    python benchmarks/certificate_bench.py csv ../shared/benchmarks/acasxu/expected.csv --every 2 --out a.csv

One process, one instance at a time (one BLAS thread), so the seconds are comparable.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import csv  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from colonverify.loaders import load_model  # noqa: E402
from colonverify.properties import load_property  # noqa: E402
from colonverify.verify import VerifyOptions, verify  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def pool_instances(folder: Path) -> list[tuple[Path, Path, str | None]]:
    """Every model below ``folder`` against the four shipped properties of its input size (16: 4x4 grid,
    64: ``properties/grid8/``), no expected answer."""
    out = []
    for m in sorted(folder.rglob("*.onnx")):
        grid = "grid8/" if load_model(m).network.input_dim == 64 else ""
        out += [(m, p, None) for p in sorted((ROOT / "properties").glob(f"{grid}theta_*.vnnlib"))]
    return out


def csv_instances(path: Path) -> list[tuple[Path, Path, str | None]]:
    """Rows of a VNN-COMP style ``expected.csv`` (``onnx``, ``vnnlib``, ``expected``)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return [(path.parent / r["onnx"], path.parent / r["vnnlib"], r.get("expected")) for r in rows]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("kind", choices=["pool", "csv"])
    ap.add_argument("source", type=Path)
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--every", type=int, default=1, help="only every k-th instance")
    ap.add_argument("--offset", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="per-instance CSV")
    args = ap.parse_args(argv)
    items = pool_instances(args.source) if args.kind == "pool" else csv_instances(args.source)
    items = items[args.offset :: args.every]
    rows = []
    for onnx, vnnlib, expected in items:
        model, prop = load_model(onnx), load_property(vnnlib)
        t = time.perf_counter()
        v = verify(model, prop, VerifyOptions(timeout=args.timeout))
        total = time.perf_counter() - t
        check_s = v.checked.seconds if v.checked is not None else 0.0
        size = len(v.certificate.to_bytes()) if v.certificate is not None and v.status.holds else 0
        rows.append({
            "model": onnx.name, "property": vnnlib.name, "expected": expected or "", "status": v.status.value,
            "accepted": bool(v.checked and v.checked.accepted), "total_s": round(total, 4),
            "check_s": round(check_s, 4), "leaves": v.checked.leaves if v.checked else 0, "bytes": size,
            "reason": v.reason[:160],
        })  # fmt: skip
        r = rows[-1]
        print(f"{onnx.name:40s} {vnnlib.name:20s} {r['status']:8s} {total:7.2f}s check {check_s:6.3f}s "
              f"leaves {r['leaves']:7d} {size / 1024:8.1f} KiB {r['reason'][:60]}", flush=True)  # fmt: skip
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        with open(args.out, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    holds = [r for r in rows if r["status"] == "unsat"]
    wrong = [
        r for r in rows
        if r["expected"] in ("sat", "unsat")
        and r["status"] in ("sat", "unsat")
        and r["status"] != r["expected"]
    ]  # fmt: skip
    decided = sum(r["status"] in ("sat", "unsat") for r in rows)
    check = sum(r["check_s"] for r in rows)
    search = sum(r["total_s"] for r in rows) - check
    certified = all(r["accepted"] for r in holds)
    print(f"\n{len(rows)} instances: {decided} decided ({len(holds)} holds), {len(wrong)} wrong")
    print(f"every holds has an accepted certificate: {certified}")
    print(f"search {search:.2f} s, checking {check:.2f} s: checking = {check / max(search, 1e-9):.1%} of it")
    if holds:
        sizes = [r["bytes"] / 1024 for r in holds]
        leaves = [r["leaves"] for r in holds]
        print(f"certificates: leaves median {statistics.median(leaves):.0f}, max {max(leaves)}")
        med, top, every = statistics.median(sizes), max(sizes), sum(sizes)
        print(f"sizes: median {med:.1f} KiB, max {top:.1f} KiB, all {every:.0f} KiB")
    rejected = [r for r in rows if r["reason"].startswith("not proved")]
    for r in rejected:
        print(f"not proved: {r['model']} {r['property']}: {r['reason']}")
    return 0 if not wrong else 1


if __name__ == "__main__":
    raise SystemExit(main())
