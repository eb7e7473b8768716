"""Recorder of the simulator's golden rollouts (tests/data/sim_golden.npz), shared with its test.

Run ``python tests/env/golden_sim.py`` to regenerate the file, and only when the simulator is MEANT to
compute something else (say why in the commit). The file was recorded from the simulator before the
speed work of issue 13 (commit b2c71cd), so the test proves that the faster kernels compute the same
rollouts.

Each colon gets ``TIPS`` tips of a ``ColonNavVectorEnv`` (auto-reset on), stepped as ``RUNS`` says.
Half the tips follow the lumen (10% random actions) so they travel deep into the colon, where rays cross
many tube pieces; the other half steer at random with persistence, so they slide along the wall. The
actions are recorded and replayed by the test, so a tiny change of an observation cannot change the
trajectory through the policy. colon1 and colon2 use a short step limit to exercise truncation and the
auto-reset (start-state draws of ``reset_tips``); colon0 runs long enough for tips to reach the end.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from colonverify.env.baselines import lumen_following
from colonverify.env.config import EnvConfig
from colonverify.env.geometry import make_colon
from colonverify.env.vector import ColonNavVectorEnv

GOLDEN = Path(__file__).resolve().parents[1] / "data" / "sim_golden.npz"
TIPS = 32
RUNS: dict[str, tuple[int | None, int]] = {
    "colon0": (None, 300),
    "colon1": (90, 150),
    "colon2": (60, 150),
    "colon3": (None, 250),
}
"""Colon -> (explicit step limit or None for the default one, steps recorded)."""
POSITION_EVERY = 5
"""The tips' state is stored every this many steps (float64; the file should stay small)."""
STEP_FIELDS = ("reward", "terminated", "truncated", "cost", "contact", "final_obs", "_final_obs")
STEP_FIELDS += ("episode_return", "episode_cost", "episode_length", "episode_success", "episode_progress")
"""Recorded at every step (the episode totals are zero except where an episode ended)."""
STATE_FIELDS = ("position", "heading", "progress", "progress_mm", "distance_to_end_mm")
STATE_FIELDS += ("distance_travelled_mm", "steps", "contacts")
"""``info`` state recorded every ``POSITION_EVERY`` steps."""
FIELDS = ("obs", *STEP_FIELDS, *STATE_FIELDS)


def rollout(name: str, actions: np.ndarray | None = None, seed: int = 0) -> dict[str, np.ndarray]:
    """Run one colon's golden rollout; records fresh actions when ``actions`` is None, else replays them."""
    max_steps, steps = RUNS[name]
    env = ColonNavVectorEnv(TIPS, colon=make_colon(name), seed=seed, config=EnvConfig(max_steps=max_steps))
    obs, _ = env.reset()
    rng = np.random.default_rng(1000 + seed)
    record = actions is None
    acts = np.empty((steps, TIPS), dtype=np.int8) if record else actions
    held = rng.integers(0, 5, TIPS)
    out: dict[str, list] = {k: [] for k in FIELDS}
    out["obs"].append(obs)
    for t in range(steps):
        if record:
            a = lumen_following(obs)
            explore = rng.random(TIPS) < 0.1
            a = np.where(explore, rng.integers(0, 5, TIPS), a)
            switch = rng.random(TIPS) < 0.2
            held = np.where(switch, rng.integers(0, 5, TIPS), held)
            a[TIPS // 2 :] = held[TIPS // 2 :]
            acts[t] = a
        obs, reward, terminated, truncated, info = env.step(acts[t].astype(np.int64))
        info.update(reward=reward, terminated=terminated, truncated=truncated)
        out["obs"].append(obs)
        for k in STEP_FIELDS:
            out[k].append(info[k])
        if t % POSITION_EVERY == 0:
            for k in STATE_FIELDS:
                out[k].append(info[k])
    result = {k: np.stack(v) for k, v in out.items()}
    result["actions"] = acts
    return result


def record(path: Path = GOLDEN) -> None:
    """Record every colon's rollout into ``path``."""
    arrays: dict[str, np.ndarray] = {}
    for name in RUNS:
        for k, v in rollout(name).items():
            arrays[f"{name}/{k}"] = v
    np.savez_compressed(path, **arrays)


if __name__ == "__main__":
    record()
    print(f"wrote {GOLDEN} ({GOLDEN.stat().st_size / 1e6:.2f} MB)")
