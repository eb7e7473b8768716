"""Baseline policies and the evaluation helper shared by the CLI, training and selection.

A policy is any callable ``obs (N, C) float32 -> actions (N,) int`` (C = 16 cells at the default 4x4 grid,
64 at 8x8); a ``NetworkPolicy``'s input size fixes the grid it is evaluated on (``env_config_for``).
"""

from __future__ import annotations

import difflib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from colonverify.env.config import EnvConfig
from colonverify.env.geometry import Colon
from colonverify.env.vector import ColonNavVectorEnv
from colonverify.errors import ModelLoadError
from colonverify.loaders import load_model
from colonverify.network import Network
from colonverify.observation import GRID, N_ACTIONS, grid_side

Policy = Callable[[npt.NDArray[np.float32]], npt.NDArray[np.int64]]


def lumen_following(
    obs: npt.NDArray[np.float32], sharpness: float = 0.05, dead_zone: float = 0.25
) -> npt.NDArray[np.int64]:
    """Steer towards the darkest part of the image (the far lumen): the classical lumen-following rule.

    The darkest point is a soft argmin (the centroid of the cells weighted by ``exp(-(x - min x) /
    sharpness)``): a hard argmin would leave a dead zone of a whole cell, in which the tip drifts into the
    wall of a gentle bend. Within ``dead_zone`` cells of the centre (cells of the 4x4 grid, scaled by n / 4
    on an n x n one) the action is center, else a turn along the axis with the larger offset.
    """
    obs = np.atleast_2d(np.asarray(obs, dtype=np.float64))
    n = grid_side(obs.shape[1])
    if n is None:
        raise ValueError(f"lumen_following needs n x n grid observations, got {obs.shape[1]} cells")
    cells = np.arange(n * n)
    w = np.exp(-(obs - obs.min(axis=1, keepdims=True)) / sharpness)
    w /= w.sum(axis=1, keepdims=True)
    dy = w @ (cells // n - (n - 1) / 2.0)  # < 0: above the centre
    dx = w @ (cells % n - (n - 1) / 2.0)  # > 0: right of the centre
    vertical = np.abs(dy) > np.abs(dx)
    actions = np.where(vertical, np.where(dy < 0, 1, 2), np.where(dx > 0, 3, 4))
    centre = np.maximum(np.abs(dx), np.abs(dy)) < dead_zone * (n / GRID)
    return np.where(centre, 0, actions).astype(np.int64)


class RandomPolicy:
    """Uniformly random actions from its own seeded generator."""

    def __init__(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def __call__(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.int64]:
        return np.asarray(self.rng.integers(0, N_ACTIONS, size=np.atleast_2d(obs).shape[0]), dtype=np.int64)


class NetworkPolicy:
    """Greedy policy of a network: the action with the largest of the five outputs; its input size is the
    observation grid it reads (16 inputs a 4x4 grid, 64 an 8x8)."""

    def __init__(self, network: Network) -> None:
        grid = grid_side(network.input_dim)
        if grid is None or network.output_dim != N_ACTIONS:
            raise ValueError(
                f"a policy network must be 16 -> {N_ACTIONS} (the 4x4 observation) or n*n -> {N_ACTIONS} for "
                f"an n x n grid (64 -> {N_ACTIONS}: 8x8), got {network.describe()}"
            )
        self.network = network
        self.grid = grid
        """Side of the observation grid the network reads."""

    def __call__(self, obs: npt.NDArray[np.float32]) -> npt.NDArray[np.int64]:
        return np.argmax(self.network.forward(np.atleast_2d(obs)), axis=1).astype(np.int64)


BUILTIN_POLICIES = ("lumen", "random")
"""The policies named instead of a model file: lumen-following and uniformly random."""


def make_policy(spec: str, seed: int | None = None) -> Policy:
    """``"lumen"``, ``"random"`` or a model file (``.onnx``/``.pt``) -> a policy.

    Raises:
        ModelLoadError: the model file cannot be loaded or is not an n*n -> 5 network (a name that is
            no file but close to a built-in policy's, ``lumnen``, is answered with that name).
    """
    if spec == "lumen":
        return lumen_following
    if spec == "random":
        return RandomPolicy(seed)
    if not Path(spec).exists():
        close = difflib.get_close_matches(spec.lower(), BUILTIN_POLICIES, n=1, cutoff=0.6)
        if close:
            raise ModelLoadError(spec, f"no such model file; did you mean {close[0]!r}?")
    model = load_model(Path(spec))
    try:
        return NetworkPolicy(model.network)
    except ValueError as exc:
        raise ModelLoadError(spec, str(exc)) from None


def env_config_for(policy: Policy, config: EnvConfig | None = None) -> EnvConfig:
    """The environment a policy runs in: ``config`` (default ``EnvConfig()``), on the grid a network
    policy's input size implies; ValueError if ``config.grid`` differs from it."""
    grid = getattr(policy, "grid", None)
    if config is None:
        return EnvConfig() if grid is None else EnvConfig(grid=grid)
    if grid is not None and grid != config.grid:
        raise ValueError(
            f"the policy reads a {grid}x{grid} observation ({grid * grid} inputs), "
            f"but the environment's grid is {config.grid}x{config.grid}"
        )
    return config


def visited_observations(
    policy: Policy, colon: str | Colon = "colon3", steps: int = 10_000, seed: int = 0, num_envs: int = 32
) -> npt.NDArray[np.float32]:
    """About ``steps`` observations the policy meets when it drives (for distillation and agreement)."""
    env = ColonNavVectorEnv(num_envs, colon=colon, seed=seed, config=env_config_for(policy))
    obs, _ = env.reset(seed=seed)
    seen = []
    for _ in range(max(1, steps // num_envs)):
        seen.append(obs.copy())
        obs, *_ = env.step(np.asarray(policy(obs), dtype=np.int64))
    return np.concatenate(seen)[:steps]


_SUMMARY = {
    "success_rate": "episode_success",
    "mean_steps": "episode_length",
    "mean_contacts": "contacts",
    "normalized_distance": "episode_progress",
    "mean_path_ratio": "path_ratio",
    "mean_return": "episode_return",
    "mean_cost": "episode_cost",
}
"""``evaluate_policy``'s means, each of the ``info`` array read where an episode ends."""


def evaluate_policy(
    policy: Policy, colon: str | Colon = "colon3", episodes: int = 10, seed: int = 0,
    config: EnvConfig | None = None, max_batch: int = 256, on_episode: Callable[[int], None] | None = None,
    properties: list[Any] | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Run ``episodes`` episodes (all tips in parallel, up to ``max_batch`` at a time) and summarise them.

    Every tip runs exactly one episode, so short (successful) episodes are not over-counted. A network
    policy runs on the grid its input size implies (``env_config_for``).

    Returns:
        ``colon`` (its name), ``episodes``, ``success_rate``, ``mean_steps``, ``mean_contacts`` (contact steps
        per episode), ``normalized_distance`` (mean fraction of the centreline covered), ``mean_path_ratio``
        (path length / centreline length), ``mean_return``, ``mean_cost``; with ``properties``, ``runtime``:
        ``RuntimeMonitor.summary()`` (a policy proved safe has no ``theta_violations``).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    monitor = RuntimeMonitor(properties) if properties else None
    n = min(episodes, max_batch)
    env = ColonNavVectorEnv(n, colon=colon, seed=seed, config=env_config_for(policy, config))
    results: dict[str, list[float]] = {name: [] for name in _SUMMARY}
    for start in range(0, episodes, n):
        obs, _ = env.reset()
        active = np.arange(n) < episodes - start  # the last batch may not fill the env
        while active.any():
            actions = np.asarray(policy(obs), dtype=np.int64)
            if monitor is not None:
                monitor.observe(obs[active], actions[active], policy)
            obs, _, _, _, info = env.step(actions)
            info["path_ratio"] = info["distance_travelled_mm"] / env.colon.length_mm
            ended = active & info["_final_obs"]
            for i in np.flatnonzero(ended):
                for name, key in _SUMMARY.items():
                    results[name].append(float(info[key][i]))
                if on_episode is not None:
                    on_episode(1)
            active &= ~ended
    return {
        "colon": env.colon.name,
        "episodes": episodes,
        **{name: float(np.mean(values)) for name, values in results.items()},
        **({"runtime": monitor.summary()} if monitor is not None else {}),
    }


class RuntimeMonitor:
    """Counts, along real trajectories, the steps inside each property's precondition and its violations.

    A step violates when the observation lies in a region box and the policy's output lies in one of the
    region's unsafe polytopes (``Property.margin >= 0``). The output is the network's scores when the
    policy has a network (``NetworkPolicy``), else a one-hot of the action taken, so that "picks action a"
    means exactly "took action a" for scripted baselines too.
    """

    def __init__(self, properties: list[Any]) -> None:
        self.properties = list(properties)
        self.hits = {p.name: 0 for p in self.properties}
        self.violations = {p.name: 0 for p in self.properties}

    def observe(self, obs: np.ndarray, actions: np.ndarray, policy: Policy) -> None:
        """Account one batch of steps (observations and the actions taken)."""
        obs = np.asarray(obs, dtype=np.float64)
        if isinstance(policy, NetworkPolicy):
            scores = policy.network.forward(obs)
        else:
            scores = np.eye(N_ACTIONS)[actions]
        for p in self.properties:
            hit, bad = np.zeros((2, len(obs)), dtype=bool)
            for region in p.regions:
                inside = np.all((obs >= region.box.lo) & (obs <= region.box.hi), axis=1)
                hit |= inside
                for hs in region.unsafe:
                    unsafe = np.all(scores @ hs.A.T <= hs.b, axis=1) if hs.n_constraints else True
                    bad |= inside & unsafe
            self.hits[p.name] += int(hit.sum())
            self.violations[p.name] += int(bad.sum())

    def summary(self) -> dict[str, dict[str, int]]:
        """``{property: {"theta_hits": n, "theta_violations": k}}``."""
        return {n: {"theta_hits": self.hits[n], "theta_violations": self.violations[n]} for n in self.hits}
