"""The batched simulation state: both Gymnasium adapters (``ColonNavEnv``, N = 1, and ``ColonNavVectorEnv``)
are thin layers over ``Simulator``, so the single and the batched environment cannot drift apart."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from colonverify.env.config import EnvConfig
from colonverify.env.dynamics import advance, confine, sphere_offsets
from colonverify.env.geometry import Colon
from colonverify.env.render import Camera
from colonverify.observation import N_ACTIONS

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]


@dataclass
class StepResult:
    """What one batched step produced; every array has N rows."""

    obs: npt.NDArray[np.float32]
    """(N, grid * grid) observations after the step (N, 16 at the default 4x4 grid)."""
    reward: FloatArray
    """(N,) rewards."""
    cost: FloatArray
    """(N,) costs (1 on a wall-contact step)."""
    terminated: BoolArray
    """(N,) the tip reached the colon end."""
    truncated: BoolArray
    """(N,) the step limit was hit (and the end was not reached)."""
    contact: BoolArray
    """(N,) the step touched the wall."""


class Simulator:
    """N endoscope tips in one colon; all lengths in mm."""

    def __init__(self, colon: Colon, config: EnvConfig, num_tips: int) -> None:
        self.colon = colon
        self.config = config
        self.num_tips = int(num_tips)
        self.camera = Camera(colon, config.camera, config.grid)
        tip = config.tip
        self._offsets = sphere_offsets(tip.radius_mm, tip.length_mm)
        self._geom = (*colon.tube, colon.arclength)
        n = self.num_tips
        self.pos = np.zeros((n, 3))
        self.head = np.zeros((n, 3))
        self.up = np.zeros((n, 3))
        self.piece = np.zeros(n, dtype=np.int64)
        self.progress_mm = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.contacts = np.zeros(n, dtype=np.int64)
        self.travelled_mm = np.zeros(n)
        self.episode_return = np.zeros(n)
        self.episode_cost = np.zeros(n)
        self.timing = {"dynamics_s": 0.0, "render_s": 0.0}
        """Wall-clock seconds spent in the two kernels (for benchmarks)."""
        if config.max_steps is not None:
            self.max_steps = int(config.max_steps)
        else:
            nominal = (colon.goal_s - tip.start_s_mm) / tip.speed_mm
            self.max_steps = int(math.ceil(config.time_limit_factor * nominal))

    def reset_tips(self, idx: npt.ArrayLike, rng: np.random.Generator) -> None:
        """Put the tips ``idx`` at a random start (see ``TipConfig``) and zero their episode counters.

        Draws five uniforms per tip, in ``idx`` order, from ``rng``.
        """
        idx = np.atleast_1d(np.asarray(idx, dtype=np.int64))
        if idx.size == 0:
            return
        tip = self.config.tip
        u = rng.random((idx.size, 5))
        s0 = np.full(idx.size, tip.start_s_mm)
        centre = self.colon.point_at(s0)
        t = self.colon.tangent_at(s0)
        e1 = np.cross(t, np.array([0.0, 0.0, 1.0]))
        bad = np.linalg.norm(e1, axis=1) < 1e-6
        e1[bad] = np.cross(t[bad], np.array([0.0, 1.0, 0.0]))
        e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
        e2 = np.cross(t, e1)
        r = tip.start_offset_mm * np.sqrt(u[:, 0])
        phi = 2 * np.pi * u[:, 1]
        pos = centre + r[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
        tilt = np.radians(tip.start_heading_jitter_deg) * u[:, 2]
        psi = 2 * np.pi * u[:, 3]
        side = np.cos(psi)[:, None] * e1 + np.sin(psi)[:, None] * e2
        head = np.cos(tilt)[:, None] * t + np.sin(tilt)[:, None] * side
        roll = np.radians(tip.start_roll_deg) * (2 * u[:, 4] - 1)
        up0 = e2 - np.sum(e2 * head, axis=1, keepdims=True) * head
        up0 /= np.linalg.norm(up0, axis=1, keepdims=True)
        right0 = np.cross(head, up0)
        up = np.cos(roll)[:, None] * up0 + np.sin(roll)[:, None] * right0
        piece = np.searchsorted(self.colon.arclength, s0, side="right") - 1
        contact = np.zeros(idx.size, dtype=np.bool_)
        progress = np.zeros(idx.size)
        passes = tip.collision_passes
        confine(pos, head, piece, tip.radius_mm, self._offsets, passes, self._geom, contact, progress)
        self.pos[idx], self.head[idx], self.up[idx], self.piece[idx] = pos, head, up, piece
        self.progress_mm[idx] = progress
        for counter in (self.steps, self.contacts, self.travelled_mm, self.episode_return, self.episode_cost):
            counter[idx] = 0

    def observe(self, idx: npt.ArrayLike | None = None) -> npt.NDArray[np.float32]:
        """(N, C) grid observations of the current state (C = grid * grid cells), or (len(idx), C) of the
        tips ``idx`` only."""
        t0 = time.perf_counter()
        if idx is None:
            obs = self.camera.observe(self.pos, self.head, self.up, self.piece)
        else:
            idx = np.asarray(idx, dtype=np.int64)
            obs = self.camera.observe(self.pos[idx], self.head[idx], self.up[idx], self.piece[idx])
        self.timing["render_s"] += time.perf_counter() - t0
        return obs

    def step(self, actions: npt.ArrayLike) -> StepResult:
        """Advance every tip by one step with ``actions`` (N,) in 0..4 (``dynamics.advance``, one compiled
        call) and render the new observations (``render.observe_batch``, a second).

        Raises:
            ValueError: an action is outside 0..4 (nothing has moved then).
        """
        t0 = time.perf_counter()
        tip, rw = self.config.tip, self.config.reward
        n = self.num_tips
        actions = np.ascontiguousarray(actions, dtype=np.int64).reshape(n)
        reward, cost = np.empty(n), np.empty(n)
        contact, reached, truncated = (np.empty(n, dtype=np.bool_) for _ in range(3))
        kinematics = (self.pos, self.head, self.up, self.piece, self.progress_mm)
        counters = (self.steps, self.contacts, self.travelled_mm, self.episode_return, self.episode_cost)
        motion = (tip.turn_rad, tip.speed_mm, tip.radius_mm, self._offsets, tip.collision_passes)
        book = (self.colon.goal_s, self.max_steps, rw.goal_reward, rw.contact_penalty, rw.distance_coef)
        out = (reward, cost, contact, reached, truncated)
        valid = advance(actions, kinematics + counters, motion, self._geom, book, out)
        if not valid:
            raise ValueError(f"actions must be ({n},) integers in 0..{N_ACTIONS - 1}")
        self.timing["dynamics_s"] += time.perf_counter() - t0
        obs = self.observe()
        return StepResult(obs, reward, cost, reached, truncated, contact)

    def info(self) -> dict[str, np.ndarray]:
        """Per-tip state for ``info``: arrays with N rows (see the environments' docstrings)."""
        n = self.num_tips
        progress, to_end = np.empty(n), np.empty(n)
        _progress(self.progress_mm, float(self.config.tip.start_s_mm), self.colon.goal_s, progress, to_end)
        return {
            "position": self.pos.copy(),
            "heading": self.head.copy(),
            "progress": progress,
            "progress_mm": self.progress_mm.copy(),
            "distance_to_end_mm": to_end,
            "distance_travelled_mm": self.travelled_mm.copy(),
            "steps": self.steps.copy(),
            "contacts": self.contacts.copy(),
        }


@numba.njit(cache=True, error_model="numpy")
def _progress(progress_mm, start_s, goal_s, progress, to_end):  # noqa: ANN001, ANN201 - numba kernel
    """Progress (0 at the start, 1 at the end) and the distance to the end (mm) into (N,) arrays.

    One compiled call instead of six numpy ones (``np.clip`` alone costs more than a tip's dynamics).
    """
    span = goal_s - start_s
    for i in range(progress_mm.shape[0]):
        progress[i] = min(max((progress_mm[i] - start_s) / span, 0.0), 1.0)
        to_end[i] = max(goal_s - progress_mm[i], 0.0)
