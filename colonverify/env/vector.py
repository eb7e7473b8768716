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


class ColonNavVectorEnv(VectorEnv):
    """``num_envs`` independent ColonNav tips in one colon, stepped by one compiled kernel call.

    Each tip behaves exactly like ``ColonNavEnv`` (same dynamics, camera, reward and step limit); all
    start states are drawn from one generator seeded by ``seed``, so a seed and an action sequence fix the
    whole batch's rollout.

    API:
        ``reset(seed=None) -> (obs, info)``: resets every tip; ``obs`` is (N, C) float32, C the
        ``config.grid`` squared cells (16 at the default 4x4). ``seed``
        re-seeds the generator (otherwise the constructor's ``seed`` is used on the first reset and the
        generator continues afterwards).

        ``step(actions) -> (obs, reward, terminated, truncated, info)`` with ``actions`` (N,) ints in 0..4;
        ``reward`` (N,) float64, ``terminated`` / ``truncated`` (N,) bool.

    Auto-reset (same step, ``metadata["autoreset_mode"] == AutoresetMode.SAME_STEP``): a tip whose episode
    ends on this step (terminated or truncated) is reset at once, in place. For such a tip ``obs[i]`` is
    already the FIRST observation of its next episode, while ``reward[i]``, ``terminated[i]``,
    ``truncated[i]`` and every per-step ``info`` array describe the step that ended the old one. The last
    observation of the old episode is ``info["final_obs"][i]`` (bootstrap from it on truncation).

    ``info`` keys, all arrays with N rows, describing the step just taken (before any reset):
        ``cost`` (N,) float64: 1.0 on a wall-contact step, else 0.0.
        ``contact`` (N,) bool: the step touched the wall.
        ``position`` (N, 3) mm, ``heading`` (N, 3): the tip after the step.
        ``progress`` (N,): centreline progress, 0 at the start position and 1 at the colon end.
        ``progress_mm``, ``distance_to_end_mm``, ``distance_travelled_mm`` (N,): centreline distance from
        the entry, to the end, and path length travelled this episode, in mm.
        ``steps``, ``contacts`` (N,) int64: steps and contact steps so far in this episode.
        ``_final_obs`` (N,) bool: the episode of tip i ended on this step (terminated or truncated).
        ``final_obs`` (N, C) float32: the old episode's last observation where ``_final_obs``, else 0.
        ``episode_return``, ``episode_cost`` (N,) float64, ``episode_length`` (N,) int64,
        ``episode_success`` (N,) bool, ``episode_progress`` (N,): the ended episode's totals where
        ``_final_obs``, else 0.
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
        self._seed = seed
        self._np_random = np.random.default_rng(seed)
        self._ready = False

    @property
    def max_steps(self) -> int:
        """Step limit of an episode (truncation)."""
        return self.sim.max_steps

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[npt.NDArray[np.float32], dict[str, Any]]:
        """Reset every tip; ``seed`` re-seeds the start-state generator."""
        if seed is not None:
            self._np_random = np.random.default_rng(seed)
        self._ready = True
        return reset_tips(self.sim, [self._np_random], self.num_envs)

    def step(
        self, actions: npt.ArrayLike
    ) -> tuple[
        npt.NDArray[np.float32], npt.NDArray[np.float64], npt.NDArray[np.bool_], npt.NDArray[np.bool_], dict
    ]:
        """Step every tip once (see the class docstring for the auto-reset and ``info`` contract)."""
        assert self._ready, "Call reset before using step method."
        actions = np.asarray(actions)
        if actions.shape != (self.num_envs,) or (
            actions.dtype.kind not in "iu" and np.any((actions < 0) | (actions >= N_ACTIONS))
        ):
            raise ValueError(f"actions must be ({self.num_envs},) integers in 0..{N_ACTIONS - 1}")
        return step_tips(self.sim, actions, [self._np_random], self.num_envs)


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
) -> tuple[
    npt.NDArray[np.float32], npt.NDArray[np.float64], npt.NDArray[np.bool_], npt.NDArray[np.bool_], dict
]:
    """Step every tip of ``sim`` once with same-step auto-reset (the contract of ``ColonNavVectorEnv.step``):
    an ended tip of group k (tips ``k * tips_per_rng ..``) restarts from ``rngs[k]``, in tip order, so a
    group draws exactly what a ``ColonNavVectorEnv`` of its tips alone would (``PopulationVectorEnv``)."""
    r = sim.step(actions)  # integer actions outside 0..4 raise here, before anything moves
    info = sim.info()
    info["cost"] = r.cost
    info["contact"] = r.contact
    n = r.obs.shape[0]
    done, success = np.empty(n, dtype=np.bool_), np.empty(n, dtype=np.bool_)
    final_obs = np.empty_like(r.obs)
    ret, cost, progress = np.empty(n), np.empty(n), np.empty(n)
    length = np.empty(n, dtype=np.int64)
    n_done = _episode_end(
        r.terminated,
        r.truncated,
        r.obs,
        sim.episode_return,
        sim.episode_cost,
        sim.steps,
        info["progress"],
        done,
        final_obs,
        ret,
        cost,
        length,
        success,
        progress,
    )
    info["_final_obs"] = done
    info["episode_return"] = ret
    info["episode_cost"] = cost
    info["episode_length"] = length
    info["episode_success"] = success
    info["episode_progress"] = progress
    obs = r.obs
    if n_done:
        idx = np.flatnonzero(done)
        if len(rngs) == 1:
            sim.reset_tips(idx, rngs[0])
        else:
            group = idx // tips_per_rng
            for k in np.unique(group):  # each group's tips from its own generator, in tip order
                sim.reset_tips(idx[group == k], rngs[k])
        obs[idx] = sim.observe(idx)  # r.obs is this step's own array; final_obs holds copies
    info["final_obs"] = final_obs
    return obs, r.reward, r.terminated, r.truncated, info


@numba.njit(cache=True)
def _episode_end(
    terminated,
    truncated,
    obs,
    episode_return,
    episode_cost,
    steps,
    progress,
    done,
    final_obs,
    ret,
    cost,
    length,
    success,
    prog,
):  # noqa: ANN001, ANN201 - numba kernel
    """Fill the step's ``_final_obs`` mask, ``final_obs`` and ended episodes' totals (0 elsewhere).

    Returns the number of ended episodes. One compiled call for what would be a dozen small numpy ones;
    the outputs are allocated by the caller (returning arrays from a compiled function costs more).
    """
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
