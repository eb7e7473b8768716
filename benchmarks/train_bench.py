"""Training benchmark: env steps and wall time to 90% greedy success on colon3, one policy on one core,
side by side with Stable-Baselines3 PPO on the same batched simulator with matched hyperparameters.

Run: ``python benchmarks/train_bench.py [--seeds 0,1,2] [--steps 500000] [--algos ppo,lppo] [--no-sb3]``
(``pip install stable-baselines3 "torch==2.13.0"`` for the SB3 column; it is skipped when not installed).

Both learners get the same ``ColonNavVectorEnv`` (32 tips, same-step auto-reset; SB3 through a thin
``VecEnv`` adapter that hands it ``terminal_observation`` / ``TimeLimit.truncated`` as it expects), the
same network (16-64-64-5 ReLU actor, separate 64-64 critic), rollout (32 x 128), 4 epochs of 4 minibatches,
lr 1e-3 annealed, gamma 0.99, GAE 0.95, clip 0.2, entropy 0.01, value coef 0.5, grad-norm 0.5, one torch
thread. Every ``--eval-every`` updates the greedy policy runs 32 episodes (time excluded); "to 90%" is the
first such evaluation at >= 90%. The final success is over 100 greedy episodes (the sidecar's protocol).
Pool timing: ``colonverify train --seeds 0-31`` wall time, measured by the caller (see the README).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace
from typing import Any

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from colonverify.env.baselines import evaluate_policy  # noqa: E402
from colonverify.train.config import TrainConfig  # noqa: E402

COLON = "colon3"
EVAL_SEED = 1_000_000


def ours(algo: str, seed: int, steps: int, eval_every: int) -> dict[str, Any]:
    """Train with colonverify's PPO / L-PPO; report steps / seconds to 90% and the final success."""
    import torch

    from colonverify.train.ppo import train

    cfg = replace(
        TrainConfig(),
        algo=algo,
        colon=COLON,
        seed=seed,
        total_timesteps=steps,
        eval_every=eval_every,
        eval_every_episodes=32,
    )
    res = train(cfg)
    c = res.curve
    hit = next((i for i, s in enumerate(c["eval_success"]) if s is not None and s >= 0.9), None)

    def policy(obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return res.agent.greedy(torch.from_numpy(np.asarray(obs, dtype=np.float32))).numpy()

    final = evaluate_policy(policy, COLON, episodes=100, seed=EVAL_SEED)
    return {
        "learner": f"colonverify-{algo}",
        "seed": seed,
        "env_steps": res.env_steps,
        "wall_s": res.wall_time_s,
        "env_share": res.env_time_s / res.wall_time_s,
        "steps_per_s": res.env_steps / res.wall_time_s,
        "steps_to_90": None if hit is None else c["env_steps"][hit],
        "wall_to_90_s": None if hit is None else c["wall_s"][hit],
        "final_success": final["success_rate"],
        "final_contacts": final["mean_contacts"],
    }


def sb3(seed: int, steps: int, eval_every: int) -> dict[str, Any] | None:
    """The same run with Stable-Baselines3 PPO (None when SB3 is not installed)."""
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        return None
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecEnv

    from colonverify.env.vector import ColonNavVectorEnv

    torch.set_num_threads(1)
    p = TrainConfig().ppo

    class Adapter(VecEnv):
        """ColonNavVectorEnv behind SB3's VecEnv API (obs-only reset, list of info dicts)."""

        def __init__(self, venv: ColonNavVectorEnv) -> None:
            self.venv = venv
            self.env_s = 0.0
            super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

        def reset(self) -> np.ndarray:
            return self.venv.reset(seed=seed)[0]

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = actions

        def step_wait(self) -> Any:
            t0 = time.perf_counter()
            obs, rew, term, trunc, info = self.venv.step(self._actions)
            self.env_s += time.perf_counter() - t0
            done = term | trunc
            infos = [{} for _ in range(self.num_envs)]
            for i in np.flatnonzero(done):
                infos[i] = {
                    "terminal_observation": info["final_obs"][i],
                    "TimeLimit.truncated": bool(trunc[i] and not term[i]),
                    "episode": {
                        "r": float(info["episode_return"][i]),
                        "l": int(info["episode_length"][i]),
                        "t": 0.0,
                    },
                }
            return obs, rew.astype(np.float32), done, infos

        def close(self) -> None:
            pass

        def get_attr(self, attr_name: str, indices: Any = None) -> list:
            return [None] * self.num_envs

        def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
            pass

        def env_method(self, *args: Any, **kwargs: Any) -> list:
            return [None] * self.num_envs

        def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list:
            return [False] * self.num_envs

    env = Adapter(ColonNavVectorEnv(p.num_envs, colon=COLON, seed=seed))

    class Probe(BaseCallback):
        def __init__(self) -> None:
            super().__init__()
            self.rollouts = 0
            self.eval_s = 0.0
            self.hit: tuple[int, float] | None = None
            self.t0 = time.perf_counter()

        def _on_step(self) -> bool:
            return True

        def _on_rollout_start(self) -> None:  # after the previous update
            if self.rollouts and self.rollouts % eval_every == 0 and self.hit is None:
                t = time.perf_counter()
                train_s = t - self.t0 - self.eval_s
                succ = evaluate_policy(
                    lambda o: self.model.predict(o, deterministic=True)[0], COLON, episodes=32, seed=EVAL_SEED
                )["success_rate"]
                self.eval_s += time.perf_counter() - t
                if succ >= 0.9:
                    self.hit = (self.num_timesteps, train_s)
            self.rollouts += 1

    def schedule(frac: float) -> float:
        return p.learning_rate * frac

    model = PPO(
        "MlpPolicy",
        env,
        learning_rate=schedule,
        n_steps=p.num_steps,
        batch_size=p.num_envs * p.num_steps // p.num_minibatches,
        n_epochs=p.update_epochs,
        gamma=p.gamma,
        gae_lambda=p.gae_lambda,
        clip_range=p.clip_coef,
        ent_coef=p.ent_coef,
        vf_coef=p.vf_coef,
        max_grad_norm=p.max_grad_norm,
        seed=seed,
        device="cpu",
        verbose=0,
        policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation_fn": torch.nn.ReLU},
    )
    probe = Probe()
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, callback=probe)
    wall = time.perf_counter() - t0 - probe.eval_s
    final = evaluate_policy(
        lambda o: model.predict(o, deterministic=True)[0], COLON, episodes=100, seed=EVAL_SEED
    )
    return {
        "learner": "sb3-ppo",
        "seed": seed,
        "env_steps": int(model.num_timesteps),
        "wall_s": wall,
        "env_share": env.env_s / wall,
        "steps_per_s": model.num_timesteps / wall,
        "steps_to_90": None if probe.hit is None else probe.hit[0],
        "wall_to_90_s": None if probe.hit is None else probe.hit[1],
        "final_success": final["success_rate"],
        "final_contacts": final["mean_contacts"],
    }


def main() -> None:
    """Print one JSON line per run, then a side-by-side table."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--steps", type=int, default=TrainConfig().total_timesteps)
    parser.add_argument("--algos", default="ppo,lppo")
    parser.add_argument("--eval-every", type=int, default=4)
    parser.add_argument("--no-sb3", action="store_true")
    args = parser.parse_args()
    rows = []
    for seed in [int(s) for s in args.seeds.split(",")]:
        for algo in args.algos.split(","):
            rows.append(ours(algo, seed, args.steps, args.eval_every))
            print(json.dumps(rows[-1]), flush=True)
        if not args.no_sb3:
            row = sb3(seed, args.steps, args.eval_every)
            if row is None:
                print('{"learner": "sb3-ppo", "skipped": "stable-baselines3 is not installed"}', flush=True)
            else:
                rows.append(row)
                print(json.dumps(row), flush=True)
    cols = (
        "learner",
        "seed",
        "env_steps",
        "wall_s",
        "env_share",
        "steps_per_s",
        "steps_to_90",
        "wall_to_90_s",
        "final_success",
        "final_contacts",
    )
    print(" | ".join(cols))
    for r in rows:
        print(
            " | ".join(
                "-" if r[c] is None else f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols
            )
        )


if __name__ == "__main__":
    main()
