"""Reward and cost of one step, as in Corsi, Marzari, Pore et al. (IROS 2023); the table is in
``ColonNavEnv``'s docstring. Reaching the end takes precedence over a contact on the same step."""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

from colonverify.env.config import RewardConfig


@numba.njit(cache=True, inline="always", error_model="numpy")
def step_reward(distance_to_end_mm, contact, reached, goal_reward, contact_penalty, distance_coef):  # noqa: ANN001, ANN201, E501
    """(reward, cost) of one step (the simulator's step kernel inlines it); the distance term is in metres."""
    if reached:
        reward = goal_reward
    elif contact:
        reward = -contact_penalty
    else:
        reward = -distance_coef * (max(distance_to_end_mm, 0.0) / 1000.0)
    return reward, 1.0 if contact else 0.0


@numba.njit(cache=True, error_model="numpy")
def _reward_batch(distance, contact, reached, goal_reward, contact_penalty, distance_coef, reward, cost):  # noqa: ANN001, ANN201, E501
    for i in range(distance.shape[0]):
        reward[i], cost[i] = step_reward(
            distance[i], contact[i], reached[i], goal_reward, contact_penalty, distance_coef
        )


def reward_and_cost(
    distance_to_end_mm: npt.ArrayLike, contact: npt.ArrayLike, reached: npt.ArrayLike, config: RewardConfig
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Per-tip (N,) reward and cost of one step, from (N,) distances to the end after it (mm), contacts and
    arrivals."""
    distance = np.ascontiguousarray(distance_to_end_mm, dtype=np.float64).reshape(-1)
    contact = np.ascontiguousarray(contact, dtype=np.bool_).reshape(-1)
    reached = np.ascontiguousarray(reached, dtype=np.bool_).reshape(-1)
    reward, cost = np.empty(distance.shape[0]), np.empty(distance.shape[0])
    constants = (float(config.goal_reward), float(config.contact_penalty), float(config.distance_coef))
    _reward_batch(distance, contact, reached, *constants, reward, cost)
    return reward, cost
