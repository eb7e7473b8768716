"""Tip motion and wall contact: contacts are counted and the capsule never leaves the lumen."""

from __future__ import annotations

import math

import numpy as np
import pytest

from colonverify.env.config import EnvConfig
from colonverify.env.dynamics import rotate_frames
from colonverify.env.simulator import Simulator
from colonverify.env.vector import ColonNavVectorEnv


def _place(sim, pos, head, up):
    sim.pos[0], sim.head[0], sim.up[0] = pos, head, up
    sim.piece[0] = sim.colon.locate(np.asarray(pos, float)[None])[0][0]


@pytest.mark.parametrize(
    "action, expected", [(0, [1, 0, 0]), (1, [0, 0, 1]), (2, [0, 0, -1]), (3, [0, -1, 0]), (4, [0, 1, 0])]
)
def test_actions_turn_about_the_camera_axes(action, expected):
    head = np.array([[1.0, 0.0, 0.0]])
    up = np.array([[0.0, 0.0, 1.0]])
    turn = math.radians(3.0)
    rotate_frames(head, up, np.array([action]), turn)
    moved = head[0] - np.array([1.0, 0.0, 0.0])
    if action == 0:
        np.testing.assert_allclose(head[0], expected)
    else:
        assert np.dot(moved, expected) == pytest.approx(math.sin(turn), rel=1e-3)
        assert math.degrees(math.acos(head[0, 0])) == pytest.approx(3.0)
    np.testing.assert_allclose(
        [np.linalg.norm(head), np.linalg.norm(up), head[0] @ up[0]], [1, 1, 0], atol=1e-12
    )


def test_free_motion_is_speed_along_heading_without_contact(straight_tube):
    sim = Simulator(straight_tube, EnvConfig(), 1)
    _place(sim, [100, 0, 0], [1, 0, 0], [0, 0, 1])
    r = sim.step([0])
    np.testing.assert_allclose(sim.pos[0], [103, 0, 0])
    assert not r.contact[0] and r.cost[0] == 0.0
    assert sim.progress_mm[0] == pytest.approx(103.0)


def test_heading_into_the_wall_slides_and_counts_contact(straight_tube):
    cfg = EnvConfig()
    sim = Simulator(straight_tube, cfg, 1)
    limit = 25.0 - cfg.tip.radius_mm
    head = np.array([math.cos(0.5), 0.0, math.sin(0.5)])  # 29 degrees into the upper wall
    _place(sim, [100, 0, limit - 1.0], head, [-math.sin(0.5), 0.0, math.cos(0.5)])
    contacts = 0
    for _ in range(20):
        x_before = sim.pos[0, 0]
        r = sim.step([0])
        contacts += int(r.contact[0])
        assert r.cost[0] == float(r.contact[0])
        rho = math.hypot(sim.pos[0, 1], sim.pos[0, 2])
        assert rho <= limit + 1e-6  # the front sphere stays inside
        assert sim.pos[0, 0] > x_before  # slides forward along the wall
    assert contacts >= 19 and sim.contacts[0] == contacts


def test_entry_cap_stops_a_reversed_tip(straight_tube):
    sim = Simulator(straight_tube, EnvConfig(), 1)
    _place(sim, [9, 0, 0], [-1, 0, 0], [0, 0, 1])  # front sphere 2 mm from the cap
    r = sim.step([0])
    assert r.contact[0]
    assert sim.pos[0, 0] >= EnvConfig().tip.radius_mm - 1e-9


def test_random_rollouts_stay_inside_and_count_contacts():
    env = ColonNavVectorEnv(16, colon="colon3", seed=3)
    env.reset()
    rng = np.random.default_rng(0)
    tip = env.config.tip
    total = 0
    for _ in range(250):
        _, _, _, _, info = env.step(rng.integers(0, 5, 16))
        total += int(info["contact"].sum())
        np.testing.assert_array_equal(info["cost"], info["contact"].astype(float))
        pos, head = info["position"], info["heading"]
        for off in (0.0, -11.0, -22.0):
            _, _, rho, radius = env.colon.locate(pos + off * head)
            slack = 1e-6 if off == 0.0 else 0.5  # the rear spheres may yield a little when jammed
            assert np.all(rho + tip.radius_mm <= radius + slack)
    assert total > 100  # random steering hits the wall often
