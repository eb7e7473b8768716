"""``ColonNavVectorEnv``: N endoscope tips stepped together in one process (what training uses)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numba
import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from colonverify.env.colon import resolve_colon
from colonverify.env.config import EnvConfig
from colonverify.env.geometry import Colon
from colonverify.env.simulator import Simulator
from colonverify.observation import N_ACTIONS

BoolArray = npt.NDArray[np.bool_]
StepReturn = tuple[npt.NDArray[np.float32], npt.NDArray[np.float64], BoolArray, BoolArray, dict[str, Any]]
"""(obs, reward, terminated, truncated, info) of a batched step."""


class ColonNavVectorEnv(VectorEnv):
    """``num_envs`` independent ColonNav tips in one colon, stepped by one compiled kernel call.

    Each tip behaves exactly like ``ColonNavEnv``; all start states come from one generator seeded by
    ``seed`` (re-seeded by ``reset(seed=)``), so a seed and an action sequence fix the batch's rollout.
    ``obs`` is (N, C) float32 (C = ``config.grid`` squared cells), ``actions`` (N,) ints in 0..4, ``reward``
    (N,) float64, ``terminated`` / ``truncated`` (N,) bool.

    Auto-reset (``AutoresetMode.SAME_STEP``): a tip whose episode ends on this step is reset at once, so
    ``obs[i]`` is already the first observation of its next episode, while ``reward[i]``, the flags and
    every ``info`` array describe the step that ended the old one; that episode's last observation is
    ``info["final_obs"][i]`` (bootstrap from it on truncation).

    ``info`` arrays (N rows, the step just taken, before any reset): ``cost`` (1.0 on a wall-contact step),
    ``contact``, ``position`` (N, 3) mm, ``heading`` (N, 3), ``progress`` (0 at the start, 1 at the end),
    ``progress_mm``, ``distance_to_end_mm``, ``distance_travelled_mm`` (this episode), ``steps`` and
    ``contacts`` (int64, this episode); ``_final_obs`` (bool: the episode ended on this step) and, where it
    is set (0 elsewhere), ``final_obs``, ``episode_return``, ``episode_cost``, ``episode_length`` (int64),
    ``episode_success`` (bool) and ``episode_progress``.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int,
        colon: str | Colon = "colon3",
        seed: int | None = None,
        config: EnvConfig | None = None,
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self.num_envs = int(num_envs)
        self.config = config or EnvConfig()
        self.colon = resolve_colon(colon, self.config)
        self.sim = Simulator(self.colon, self.config, self.num_envs)
        self.single_observation_space = spaces.Box(0.0, 1.0, (self.config.n_cells,), dtype=np.float32)
        self.single_action_space = spaces.Discrete(N_ACTIONS)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._np_random = np.random.default_rng(seed)
        self._ready = False

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[npt.NDArray[np.float32], dict[str, Any]]:
        """Reset every tip; ``seed`` re-seeds the start-state generator."""
        if seed is not None:
            self._np_random = np.random.default_rng(seed)
        self._ready = True
        return reset_tips(self.sim, [self.np_random], self.num_envs)

    def step(self, actions: npt.ArrayLike) -> StepReturn:
        """Step every tip once (see the class docstring for the auto-reset and ``info`` contract)."""
        assert self._ready, "Call reset before using step method."
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,) or (
            actions.dtype.kind not in "iu" and np.any((actions < 0) | (actions >= N_ACTIONS))
        ):
            raise ValueError(f"actions must be ({self.num_envs},) integers in 0..{N_ACTIONS - 1}")
        return step_tips(self.sim, actions, [self.np_random], self.num_envs)


def reset_tips(
    sim: Simulator, rngs: Sequence[np.random.Generator], tips_per_rng: int
) -> tuple[npt.NDArray[np.float32], dict[str, Any]]:
    """Reset every tip of ``sim`` (tips ``k * tips_per_rng ..`` from ``rngs[k]``): the obs and info."""
    for k, rng in enumerate(rngs):
        sim.reset_tips(np.arange(k * tips_per_rng, (k + 1) * tips_per_rng), rng)
    info = sim.info()
    info["cost"] = np.zeros(sim.num_tips)
    info["contact"] = np.zeros(sim.num_tips, dtype=bool)
    return sim.observe(), info


def step_tips(
    sim: Simulator, actions: np.ndarray, rngs: Sequence[np.random.Generator], tips_per_rng: int
) -> StepReturn:
    """Step every tip of ``sim`` once with same-step auto-reset (the contract of ``ColonNavVectorEnv.step``):
    an ended tip of group k (tips ``k * tips_per_rng ..``) restarts from ``rngs[k]``, in tip order, so a
    group draws exactly what a ``ColonNavVectorEnv`` of its tips alone would (``PopulationVectorEnv``)."""
    r = sim.step(actions)  # integer actions outside 0..4 raise here, before anything moves
    info = sim.info()
    info.update(cost=r.cost, contact=r.contact)
    n = r.obs.shape[0]
    ended = {
        "_final_obs": np.empty(n, dtype=np.bool_),
        "episode_return": np.empty(n),
        "episode_cost": np.empty(n),
        "episode_length": np.empty(n, dtype=np.int64),
        "episode_success": np.empty(n, dtype=np.bool_),
        "episode_progress": np.empty(n),
        "final_obs": np.empty_like(r.obs),
    }
    totals = (sim.episode_return, sim.episode_cost, sim.steps, info["progress"])
    n_done = _episode_end(r.terminated, r.truncated, r.obs, totals, tuple(ended.values()))
    info.update(ended)
    obs = r.obs
    if n_done:
        idx = np.flatnonzero(ended["_final_obs"])
        group = idx // tips_per_rng
        for k in np.unique(group):  # each group's tips from its own generator, in tip order
            sim.reset_tips(idx[group == k], rngs[k])
        obs[idx] = sim.observe(idx)  # r.obs is this step's own array; final_obs holds copies
    return obs, r.reward, r.terminated, r.truncated, info


@numba.njit(cache=True)
def _episode_end(terminated, truncated, obs, totals, ended):  # noqa: ANN001, ANN201 - numba kernel
    """Fill ``ended`` (the ``_final_obs`` mask, the ended episodes' return, cost, length, success and
    progress from ``totals``, and ``final_obs``; 0 elsewhere) and return the number of ended episodes.

    One compiled call for what would be a dozen small numpy ones; the caller allocates the outputs.
    """
    episode_return, episode_cost, steps, progress = totals
    done, ret, cost, length, success, prog, final_obs = ended
    n_done = 0
    for i in range(obs.shape[0]):
        d = terminated[i] or truncated[i]
        done[i] = d
        n_done += d
        for c in range(obs.shape[1]):
            final_obs[i, c] = obs[i, c] if d else 0.0
        ret[i] = episode_return[i] if d else 0.0
        cost[i] = episode_cost[i] if d else 0.0
        length[i] = steps[i] if d else 0
        success[i] = d and terminated[i]
        prog[i] = progress[i] if d else 0.0
    return n_done
