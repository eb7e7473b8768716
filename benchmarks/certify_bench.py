"""train --certify vs plain L-PPO (and PPO), side by side in one run: safe fraction, success, contacts, time.

Trains the same seeds with each setting (same budget, same worker count), then for every policy: the
exact verdict of the four colon properties (``verify(method="auto")`` on the exported ONNX, replayed on
onnxruntime), greedy success and contacts on colon0..colon3, and the training wall time from the sidecar.
Prints one table and the ratios certify / plain L-PPO that issue 12 targets (safe >= 90%, success >= 95%,
contacts <= 1.1x, time <= 1.5x).

    python benchmarks/certify_bench.py --seeds 0-3 --workers 2 --episodes 20 --out out/certify_bench
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

from colonverify.env.baselines import NetworkPolicy, evaluate_policy
from colonverify.loaders import load_model
from colonverify.properties import load_properties
from colonverify.train.certify import CertifyConfig
from colonverify.train.config import TrainConfig
from colonverify.train.seeds import parse_seeds, run_pool
from colonverify.verify import VerifyOptions, verify

COLONS = ("colon0", "colon1", "colon2", "colon3")
SETTINGS = {
    "ppo": {"algo": "ppo"},
    "lppo": {"algo": "lppo"},
    "lppo+certify": {"algo": "lppo", "certify": CertifyConfig()},
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-3")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--episodes", type=int, default=20, help="greedy episodes per colon")
    ap.add_argument("--steps", type=int, default=500_000, help="env steps per policy")
    ap.add_argument("--settings", default="lppo,lppo+certify", help=f"comma list of {', '.join(SETTINGS)}")
    ap.add_argument("--out", type=Path, default=Path("out/certify_bench"))
    args = ap.parse_args(argv)
    seeds = parse_seeds(args.seeds)
    props = [p for _, p in load_properties(None)]
    rows: dict[str, list[dict]] = {}
    for name in args.settings.split(","):
        base = replace(TrainConfig(total_timesteps=args.steps), **SETTINGS[name])
        out = args.out / name.replace("+", "_")
        t0 = time.perf_counter()
        outcomes = run_pool(base, seeds, out, workers=args.workers, show_progress=False, population=1)
        wall = time.perf_counter() - t0
        rows[name] = []
        for seed in seeds:
            o = outcomes[seed]
            model = load_model(out / f"{o.name}.onnx")
            safe = all(
                verify(model, p, VerifyOptions(method="auto", timeout=60)).status.value == "unsat"
                for p in props
            )
            policy = NetworkPolicy(model.network)
            evs = [evaluate_policy(policy, c, episodes=args.episodes, seed=1_000_000) for c in COLONS]
            rows[name].append(
                {
                    "safe": safe,
                    "success": statistics.mean(e["success_rate"] for e in evs),
                    "success_colon3": evs[-1]["success_rate"],
                    "contacts_colon3": evs[-1]["mean_contacts"],
                    "train_s": (o.sidecar or {}).get("wall_time_s", float("nan")),
                }
            )
        print(f"{name}: {len(seeds)} policies trained in {wall:.0f} s of wall time", file=sys.stderr)
    header = "| setting | policies | completely safe | success colon0..3 | success colon3 | contacts colon3 |"
    print(header + " train s/policy |")
    print("|---|---|---|---|---|---|---|")
    mean, median = statistics.mean, statistics.median
    for name, rs in rows.items():
        safe = f"{sum(r['safe'] for r in rs)}/{len(rs)}"
        succ = f"{mean(r['success'] for r in rs):.3f} | {mean(r['success_colon3'] for r in rs):.3f}"
        rest = f"{mean(r['contacts_colon3'] for r in rs):.1f} | {median(r['train_s'] for r in rs):.1f}"
        print(f"| {name} | {len(rs)} | {safe} | {succ} | {rest} |")
    if "lppo" in rows and "lppo+certify" in rows:
        a, b = rows["lppo+certify"], rows["lppo"]
        c_ratio = mean(r["contacts_colon3"] for r in a) / max(1e-9, mean(r["contacts_colon3"] for r in b))
        t_ratio = median(r["train_s"] for r in a) / max(1e-9, median(r["train_s"] for r in b))
        print(f"\ncertify / plain L-PPO: contacts x{c_ratio:.2f} (target <= 1.1), ", end="")
        print(f"train time x{t_ratio:.2f} (target <= 1.5)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
