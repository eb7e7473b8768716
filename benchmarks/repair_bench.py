"""``colonverify repair`` on a pool: fraction verified, action agreement, success change, time per policy.

    python benchmarks/repair_bench.py models/pool/lppo models/pool/ppo --out out/repair --jobs 2

Each policy is repaired by the real command (one process per policy, ``--jobs`` at a time); the table is
read back from the ``OUT.json`` sidecars. Issue 12's targets: >= 90% verified, agreement >= 98% on 10k
visited states, success within 2 points, median < 60 s.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("pools", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, default=Path("out/repair"))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--method", default="patch", choices=["patch", "finetune"])
    args = ap.parse_args(argv)
    models = sorted(m for pool in args.pools for m in pool.glob("*.onnx"))

    def repair(model: Path) -> dict:
        out = args.out / model.parent.name / model.name
        cmd = [sys.executable, "-m", "colonverify", "repair", str(model), "-o", str(out), "--json"]
        cmd += ["--episodes", str(args.episodes), "--strategy", args.method]
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if proc.returncode not in (0, 1):
            return {"model": str(model), "error": proc.stderr.strip().splitlines()[-1:]}
        return json.loads(proc.stdout)

    with ThreadPoolExecutor(args.jobs) as ex:
        docs = list(ex.map(repair, models))
    ok = [d for d in docs if "error" not in d]
    print(
        "| model | verified | method | rounds | hidden | agreement | success before -> after "
        "| contacts before -> after | s |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for d in docs:
        if "error" in d:
            print(f"| {d['model']} | error: {d['error']} |")
            continue
        b, a = d["before"], d["after"]
        print(
            f"| {Path(d['model']).name} | {d['verified']} | {d['method']} | {d['rounds']} "
            f"| {'-'.join(map(str, d['hidden']))} | {d['agreement']:.3f} "
            f"| {b['success_rate']:.2f} -> {a['success_rate']:.2f} "
            f"| {b['mean_contacts']:.0f} -> {a['mean_contacts']:.0f} | {d['time_s']:.0f} |"
        )
    if ok:
        verified = sum(d["verified"] for d in ok)
        agree = statistics.median(d["agreement"] for d in ok)
        change = statistics.mean(d["after"]["success_rate"] - d["before"]["success_rate"] for d in ok)
        secs = statistics.median(d["time_s"] for d in ok)
        print(
            f"\nverified {verified}/{len(docs)}, median agreement {agree:.3f}, mean success change "
            f"{100 * change:+.1f} points, median {secs:.0f} s per policy"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
