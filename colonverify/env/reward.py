"""Reward and cost of one step, exactly as in Corsi, Marzari, Pore et al. (IROS 2023).

| situation                 | reward                                                  | cost         |
|---------------------------|---------------------------------------------------------|--------------|
| the tip reaches the end   | ``+goal_reward`` (10); the episode terminates           | 1 if touching |
| the step touches the wall | ``-contact_penalty`` (beta = 0.01)                      | 1            |
| otherwise                 | ``-distance_coef`` (eta = 0.001) x distance to end (m)  | 0            |

The distance is the centreline distance from the tip to the colon end, in metres.

Reaching the end takes precedence over a contact on the same step.
"""

from __future__ import annotations

import numba
import numpy as np
import numpy.typing as npt

from colonverify.env.config import RewardConfig


@numba.njit(cache=True, inline="always", error_model="numpy")
def step_reward(distance_to_end_mm, contact, reached, goal_reward, contact_penalty, distance_coef):  # noqa: ANN001, ANN201, E501
    """(reward, cost) of one step; the table above, compiled (the simulator's step kernel inlines it)."""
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
    distance_to_end_mm: npt.ArrayLike,
    contact: npt.ArrayLike,
    reached: npt.ArrayLike,
    config: RewardConfig,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Per-tip reward and cost (both (N,) float64) for one step.

    Args:
        distance_to_end_mm: (N,) centreline distance from the tip to the colon end after the step, in mm.
        contact: (N,) whether the step touched the wall.
        reached: (N,) whether the tip reached the end on this step.
        config: the reward constants.
    """
    distance = np.ascontiguousarray(distance_to_end_mm, dtype=np.float64).reshape(-1)
    contact = np.ascontiguousarray(contact, dtype=np.bool_).reshape(-1)
    reached = np.ascontiguousarray(reached, dtype=np.bool_).reshape(-1)
    reward, cost = np.empty(distance.shape[0]), np.empty(distance.shape[0])
    _reward_batch(
        distance,
        contact,
        reached,
        float(config.goal_reward),
        float(config.contact_penalty),
        float(config.distance_coef),
        reward,
        cost,
    )
    return reward, cost
