"""Throughput measurement of the simulator (used by ``colonverify sim bench`` and benchmarks/sim_bench.py)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from colonverify.env.baselines import lumen_following
from colonverify.env.colon import ColonNavEnv
from colonverify.env.config import EnvConfig
from colonverify.env.geometry import Colon
from colonverify.env.vector import ColonNavVectorEnv


def bench_vector(
    colon: Colon,
    num_envs: int = 64,
    steps: int = 2000,
    seed: int = 0,
    config: EnvConfig | None = None,
    policy: str = "random",
) -> dict[str, Any]:
    """Time ``steps`` batched steps of ``num_envs`` tips (after a compile warm-up).

    ``policy`` is ``"random"`` (precomputed actions; tips often face a near wall: short rays) or ``"lumen"``
    (lumen-following, timed too; rays cross the most pieces: the slower, more training-like figure).

    Returns:
        ``steps_per_s`` (tip steps per second, observation rendering and auto-resets included),
        ``seconds``, ``envs``, ``steps``, and the shares of time in the render and dynamics kernels.
    """
    env = ColonNavVectorEnv(num_envs, colon=colon, seed=seed, config=config)
    rng = np.random.default_rng(seed)
    env.reset()
    obs, *_ = env.step(rng.integers(0, 5, num_envs))  # compile / load the cached kernels outside the timing
    actions = rng.integers(0, 5, (steps, num_envs))
    env.sim.timing = {"dynamics_s": 0.0, "render_s": 0.0}
    t0 = time.perf_counter()
    if policy == "lumen":
        for _ in range(steps):
            obs, *_ = env.step(lumen_following(obs))
    else:
        for a in actions:
            env.step(a)
    seconds = time.perf_counter() - t0
    timing = env.sim.timing
    return {
        "steps_per_s": num_envs * steps / seconds,
        "seconds": seconds,
        "envs": num_envs,
        "steps": steps,
        "policy": policy,
        "render_share": timing["render_s"] / seconds,
        "dynamics_share": timing["dynamics_s"] / seconds,
        "other_share": max(0.0, 1.0 - (timing["render_s"] + timing["dynamics_s"]) / seconds),
    }


def bench_single(
    colon: Colon, steps: int = 2000, seed: int = 0, config: EnvConfig | None = None
) -> dict[str, Any]:
    """Time a plain ``ColonNavEnv`` loop (one tip, Python per step) under random actions."""
    env = ColonNavEnv(colon, config=config)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    actions = rng.integers(0, 5, steps)
    t0 = time.perf_counter()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(int(a))
        if terminated or truncated:
            env.reset()
    seconds = time.perf_counter() - t0
    return {"steps_per_s": steps / seconds, "seconds": seconds, "steps": steps}
