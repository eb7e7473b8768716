"""Throughput of the colon simulator: batched env (64 tips) vs a plain single-env loop, and where time goes.

Run: ``python benchmarks/sim_bench.py [--envs 64] [--steps 2000] [--colon colon3]``. The first call of each
numba kernel compiles (or loads the on-disk cache) and is excluded from the timings.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from colonverify.env.bench import bench_single, bench_vector
from colonverify.env.config import EnvConfig
from colonverify.env.geometry import make_colon
from colonverify.env.simulator import Simulator


def kernel_breakdown(colon_name: str, num_envs: int, steps: int) -> dict[str, float]:
    """Microseconds per tip-step of the render kernel alone and of the dynamics kernels alone."""
    sim = Simulator(make_colon(colon_name), EnvConfig(), num_envs)
    rng = np.random.default_rng(0)
    sim.reset_tips(np.arange(num_envs), rng)
    sim.step(rng.integers(0, 5, num_envs))
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.camera.observe(sim.pos, sim.head, sim.up, sim.piece)
    render = (time.perf_counter() - t0) / (steps * num_envs)
    sim.timing = {"dynamics_s": 0.0, "render_s": 0.0}
    for a in rng.integers(0, 5, (steps, num_envs)):
        sim.step(a)
    return {
        "render_us_per_tip_step": render * 1e6,
        "step_us_per_tip_step": sim.timing["dynamics_s"] / (steps * num_envs) * 1e6,
    }


def main() -> None:
    """Print the figures as a table and as one JSON line."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--envs", type=int, default=64)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--colon", default="colon3")
    args = parser.parse_args()
    colon = make_colon(args.colon)
    vec = bench_vector(colon, num_envs=args.envs, steps=args.steps)
    lumen = bench_vector(colon, num_envs=args.envs, steps=args.steps, policy="lumen")
    single = bench_single(colon, steps=args.steps)
    parts = kernel_breakdown(args.colon, args.envs, max(100, args.steps // 4))
    print(f"colon {args.colon}: {colon.n_pieces} tube pieces, 8x8 rays per frame")
    print(
        f"batched ({args.envs} tips): {vec['steps_per_s']:>10,.0f} steps/s  "
        f"(render {vec['render_share']:.0%}, dynamics+reward {vec['dynamics_share']:.0%}, "
        f"python/auto-reset {vec['other_share']:.0%})"
    )
    print(
        f"batched, lumen-following ({args.envs} tips): {lumen['steps_per_s']:>10,.0f} steps/s  "
        f"(render {lumen['render_share']:.0%}, policy+python {lumen['other_share']:.0%})"
    )
    print(f"single env loop:   {single['steps_per_s']:>10,.0f} steps/s")
    print(
        f"render kernel alone: {parts['render_us_per_tip_step']:.2f} us per tip-step; "
        f"step (dynamics + reward bookkeeping): {parts['step_us_per_tip_step']:.2f} us per tip-step"
    )
    print(json.dumps({"batched": vec, "batched_lumen": lumen, "single": single, "kernels": parts}))


if __name__ == "__main__":
    main()
