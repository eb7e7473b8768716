"""Where ``train --certify``'s time goes, per seed: training, the exact check, repair, patches, evaluation.

    OPENBLAS_NUM_THREADS=1 python benchmarks/certify_time_bench.py --seeds 0-1 --grid 8

Each seed is trained once (``ppo.train``, one thread, as one ``--workers`` process trains it); then, for
each ``--modes`` entry, a copy of the trained policy goes through ``train --certify``'s last step as the
pool runs it (``seeds.finish_member``: export, ``certify_exported``, 100-episode evaluation, sidecar).
``quick`` is the release (every property first gets ``certify.QUICK_CHECK_S``, the rest of the timeout
only when no property is violated); ``full`` is every property at the whole ``check_timeout`` (30 s), as
before issue 26. The certify step's own split (``certify_times_s``): ``exact check`` the first check of
the trained policy, ``repair`` the rounds' falsifier, bounds and gradient steps, ``repair checks`` the
rounds' exact checks, ``patch`` the patch fallback with its checks, and ``proof check`` the independent
proof checker's share of all those checks. ``rest`` is export, evaluation and sidecar. The last lines
extrapolate to 8 seeds on 2 workers (one seed per worker at a time: 8 / 2 x the mean seed).
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path

from colonverify.train import certify
from colonverify.train.config import CertifyConfig, TrainConfig
from colonverify.train.ppo import train
from colonverify.train.seeds import finish_member, parse_seeds

MODES = {"quick": certify.QUICK_CHECK_S, "full": None}
PHASES = ("exact_check", "repair", "repair_checks", "patch", "proof_check")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0-1")
    ap.add_argument("--grid", type=int, default=8, help="observation grid (8: 64 inputs, 4: 16)")
    ap.add_argument("--steps", type=int, default=500_000, help="env steps per policy")
    ap.add_argument("--modes", default="quick,full", help=f"comma list of {', '.join(MODES)}")
    ap.add_argument("--workers", type=int, default=2, help="for the extrapolation to 8 seeds")
    ap.add_argument("--out", type=Path, default=Path("out/certify_time_bench"))
    args = ap.parse_args(argv)
    modes = args.modes.split(",")
    rows: dict[str, list[dict]] = {m: [] for m in modes}
    for seed in parse_seeds(args.seeds):
        cfg = TrainConfig(total_timesteps=args.steps, grid=args.grid, certify=CertifyConfig(), seed=seed)
        t0 = time.perf_counter()
        result = train(cfg)
        train_s = time.perf_counter() - t0
        for mode in modes:
            certify.QUICK_CHECK_S = MODES[mode]  # read by certify_exported at each check
            out = args.out / f"grid{args.grid}" / mode
            out.mkdir(parents=True, exist_ok=True)
            t1 = time.perf_counter()
            doc = finish_member(copy.deepcopy(result), cfg, out)  # repair edits the actor: a copy each
            finish_s = time.perf_counter() - t1
            row = {
                "seed": seed,
                "train": train_s,
                **doc["certify_times_s"],
                "certify": doc["certify_time_s"],
                "rest": finish_s - doc["certify_time_s"],
                "total": train_s + finish_s,
                "rounds": doc["repair_rounds"],
                "patches": doc["patches"],
                "certified": doc["certified"],
            }
            rows[mode].append(row)
            print(f"seed {seed} {mode}: {_fmt(row)}", file=sys.stderr, flush=True)
    print(f"grid {args.grid}, {args.steps} env steps per policy, seconds per seed (one thread)\n")
    print("| seed | mode | train | exact check | repair | repair checks | patch | proof check | rest "
          "| total | rounds | patches | certified |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for mode in modes:
        for r in rows[mode]:
            cells = [f"{r[k]:.1f}" for k in ("train", *PHASES, "rest", "total")]
            tail = [str(r["rounds"]), str(r["patches"]), "yes" if r["certified"] else "no"]
            print(f"| {r['seed']} | {mode} | " + " | ".join(cells + tail) + " |")
    print()
    for mode in modes:
        mean = {k: statistics.mean(r[k] for r in rows[mode]) for k in ("train", "certify", "rest", "total")}
        eight = 8 / args.workers * mean["total"]
        print(
            f"{mode}: mean seed {mean['total']:.1f} s = train {mean['train']:.1f} + certify "
            f"{mean['certify']:.1f} + rest {mean['rest']:.1f}; 8 seeds on {args.workers} workers "
            f"~{eight:.0f} s ({eight / 60:.1f} min)"
        )
    return 0


def _fmt(row: dict) -> str:
    return "  ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items())


if __name__ == "__main__":
    raise SystemExit(main())
