"""``ColonNavEnv``: the single-tip Gymnasium environment (registered as ``ColonNav-v0``)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt
from gymnasium import spaces

from colonverify.env.config import EnvConfig
from colonverify.env.geometry import Colon, make_colon
from colonverify.env.simulator import Simulator
from colonverify.observation import N_ACTIONS


def resolve_colon(colon: str | Colon, config: EnvConfig) -> Colon:
    """A Colon from a model name (``colon0``..``colon3``, ``random:SEED``) or an existing Colon."""
    return colon if isinstance(colon, Colon) else make_colon(colon, config.colon)


class ColonNavEnv(gym.Env):
    """Steer a capsule endoscope tip through a procedurally generated 3D colon without touching the wall.

    ## Description
    A rigid capsule (14 mm x 36 mm) moves forward at a constant 3 mm per step along its heading inside a
    tube of 20-30 mm radius with haustral folds and acute flexures (``colonverify.env.geometry``). Its
    camera and co-located light see the wall; bright means close. The policy steers the heading; a step
    that would push the capsule out of the lumen slides it along the wall instead and counts as a contact.
    The episode ends when the tip reaches the colon end (terminated) or after the step limit (truncated;
    about 3x the steps a perfect run needs). Paper: Corsi, Marzari, Pore et al., "Constrained reinforcement
    learning and formal verification for safe colonoscopy navigation", IROS 2023.

    ## Action Space
    ``Discrete(5)``; each steering action turns the heading by ``TipConfig.turn_rad`` (3 deg) about the
    camera's own axes.

    | action | name   | effect                                   |
    |--------|--------|------------------------------------------|
    | 0      | center | keep the heading                         |
    | 1      | up     | turn towards the image's top row         |
    | 2      | down   | turn towards the image's bottom row      |
    | 3      | right  | turn towards the image's right column    |
    | 4      | left   | turn towards the image's left column     |

    ## Observation Space
    ``Box(0, 1, (16,), float32)``: the camera image reduced to a 4x4 grid of mean brightness, row-major.
    With ``EnvConfig(grid=n)`` the grid is n x n and the box ``(n * n,)`` (``x0..x63`` at 8x8, the same
    field of view in cells of half the angle).

    | index    | cell                                  |
    |----------|---------------------------------------|
    | x0..x3   | top row, left to right                |
    | x4..x7   | second row                            |
    | x8..x11  | third row                             |
    | x12..x15 | bottom row, left to right             |

    Looking down a centred straight lumen every cell is below 0.35 (the centre about 0.02); facing the
    wall a few mm away every cell is above 0.8.

    ## Rewards
    | situation                 | reward                                            | ``info["cost"]`` |
    |---------------------------|---------------------------------------------------|------------------|
    | reaches the colon end     | +10 (terminates)                                  | 1 if touching, else 0 |
    | touches the wall          | -0.01                                             | 1                |
    | otherwise                 | -0.001 x centreline distance to the end in metres | 0                |

    ## Starting State
    The front of the capsule 40 mm into the colon, within 2 mm of the centreline, heading within 5 deg of
    the centreline tangent, camera roll uniform (all drawn from ``self.np_random``).

    ## Info
    ``cost`` (0/1), ``contact`` (bool), ``position`` (3,) mm, ``heading`` (3,), ``progress`` (centreline
    progress, 0 at the start and 1 at the end), ``progress_mm``, ``distance_to_end_mm``,
    ``distance_travelled_mm`` (path length this episode), ``steps``, ``contacts`` (this episode).

    ## Arguments
    ``ColonNavEnv(colon="colon3", config=EnvConfig(), render_mode=None | "rgb_array")``; e.g.
    ``config=EnvConfig(grid=8)`` for the 8x8 observation.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self, colon: str | Colon = "colon3", config: EnvConfig | None = None, render_mode: str | None = None
    ) -> None:
        self.config = config or EnvConfig()
        self.colon = resolve_colon(colon, self.config)
        self.sim = Simulator(self.colon, self.config, 1)
        self.observation_space = spaces.Box(0.0, 1.0, (self.config.n_cells,), dtype=np.float32)
        self.action_space = spaces.Discrete(N_ACTIONS)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self._ready = False

    def _info(self, contact: bool, cost: float) -> dict[str, Any]:
        info: dict[str, Any] = {k: v[0] for k, v in self.sim.info().items()}
        info.update(
            steps=int(info["steps"]), contacts=int(info["contacts"]), cost=float(cost), contact=bool(contact)
        )
        return info

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[npt.NDArray[np.float32], dict[str, Any]]:
        """Start a new episode (seeding ``self.np_random`` when ``seed`` is given)."""
        super().reset(seed=seed)
        self.sim.reset_tips([0], self.np_random)
        self._ready = True
        return self.sim.observe()[0], self._info(False, 0.0)

    def step(self, action: int) -> tuple[npt.NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        """Apply one action; returns ``(obs, reward, terminated, truncated, info)`` with ``info["cost"]``."""
        assert self._ready, "Call reset before using step method."
        if not self.action_space.contains(action):
            raise ValueError(f"action must be an integer in 0..{N_ACTIONS - 1}, got {action!r}")
        r = self.sim.step([int(action)])
        terminated, truncated = bool(r.terminated[0]), bool(r.truncated[0])
        if terminated or truncated:
            self._ready = False
        info = self._info(bool(r.contact[0]), float(r.cost[0]))
        return r.obs[0], float(r.reward[0]), terminated, truncated, info

    def render(self) -> npt.NDArray[np.uint8] | None:
        """The endoscope view as an (H, W, 3) uint8 image when ``render_mode == "rgb_array"``."""
        if self.render_mode != "rgb_array":
            return None
        img = self.sim.camera.image(self.sim.pos[0], self.sim.head[0], self.sim.up[0], int(self.sim.piece[0]))
        grey = (np.clip(img, 0.0, 1.0) * 255).astype(np.uint8)
        return np.repeat(grey[..., None], 3, axis=2)
