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

import numpy as np
import numpy.typing as npt

from colonverify.env.config import RewardConfig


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
    d_m = np.maximum(np.asarray(distance_to_end_mm, dtype=np.float64), 0.0) / 1000.0
    contact = np.asarray(contact, dtype=bool)
    reached = np.asarray(reached, dtype=bool)
    reward = np.where(contact, -config.contact_penalty, -config.distance_coef * d_m)
    reward = np.where(reached, config.goal_reward, reward)
    return reward, contact.astype(np.float64)
