"""Population benchmark: per-policy wall time of K seeds trained as one population vs one policy by ``train``.

Run: ``python benchmarks/population_bench.py [--k 32] [--steps 16384] [--algo lppo] [--sweep 1,4,8,16,32]``
(``--device cuda`` for the learner on a GPU). One torch / BLAS thread, as the pool runs one learner per core.

Both learners get the same config (the defaults of ``TrainConfig``: 32 tips x 128 steps per rollout, 4 epochs
of 4 minibatches, 16-64-64-5 actor and 64-64 critics) and the same env-step budget per policy; the solo run
is member 0's seed, so the two runs compute the same policy (bit-identical on CPU). "per policy" is the
population's wall time / K; ``env`` the share of the wall time inside the simulator. The sweep is what
``colonverify.train.population.auto_population`` is tuned on.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import torch  # noqa: E402

from colonverify.train.config import TrainConfig  # noqa: E402


def solo(cfg: TrainConfig) -> dict[str, float]:
    """One policy by ``train``."""
    from colonverify.train.ppo import train

    t0 = time.perf_counter()
    res = train(cfg)
    wall = time.perf_counter() - t0
    return {"per_policy_s": wall, "env_share": res.env_time_s / res.wall_time_s, "agent": res.agent}


def population(cfg: TrainConfig, k: int, device: str) -> dict[str, float]:
    """K policies (seeds cfg.seed .. cfg.seed + K - 1) by ``train_population``."""
    from colonverify.train.population import train_population

    t0 = time.perf_counter()
    res = train_population([replace(cfg, seed=cfg.seed + i) for i in range(k)], device=device)
    wall = time.perf_counter() - t0
    return {
        "per_policy_s": wall / k,
        "env_share": res[0].env_time_s / res[0].wall_time_s,
        "agent": res[0].agent,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--k", type=int, default=32, help="population size of the head-to-head run")
    ap.add_argument("--steps", type=int, default=16384, help="env steps per policy")
    ap.add_argument("--algo", default="lppo", choices=("ppo", "lppo"))
    ap.add_argument("--colon", default="colon3")
    ap.add_argument("--sweep", default="1,4,8,16,32", help="population sizes of the sweep ('' to skip)")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = replace(TrainConfig(), algo=args.algo, colon=args.colon, total_timesteps=args.steps)
    print(f"{args.algo} on {args.colon}, {args.steps} env steps per policy, 1 torch thread, {args.device}")

    solo(replace(cfg, total_timesteps=256))  # warm-up: load the compiled simulator kernels
    # the machine may be shared: solo is timed before and after the population; the mean is the baseline
    s = solo(cfg)
    p = population(cfg, args.k, args.device)
    s2 = solo(cfg)
    base = (s["per_policy_s"] + s2["per_policy_s"]) / 2
    same = all(torch.equal(a, b) for a, b in zip(s["agent"].parameters(), p["agent"].parameters()))
    print(
        f"solo train():        {base:7.2f} s per policy (before {s['per_policy_s']:.2f}, "
        f"after {s2['per_policy_s']:.2f}; env {s['env_share']:.0%})"
    )
    print(
        f"population K={args.k:<3d}:   {p['per_policy_s']:7.2f} s per policy (env {p['env_share']:.0%})"
        f"  -> {base / p['per_policy_s']:.2f}x faster per policy; member 0 == solo: {same}"
    )
    if args.sweep:
        print("sweep (per-policy seconds, speed-up vs solo):")
        for k in (int(x) for x in args.sweep.split(",")):
            r = population(cfg, k, args.device)
            print(
                f"  K={k:<3d} {r['per_policy_s']:7.2f} s  {base / r['per_policy_s']:5.2f}x"
                f"  (env {r['env_share']:.0%})"
            )


if __name__ == "__main__":
    main()
