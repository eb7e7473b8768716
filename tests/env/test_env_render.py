"""Camera calibration claims, the analytic ray-tube intersection, and the picture of a rendered episode."""

from __future__ import annotations

import math

import numpy as np
import pytest

from colonverify.env.config import CameraConfig, TipConfig
from colonverify.env.geometry import make_colon
from colonverify.env.render import Camera, trace
from colonverify.observation import column_cells, row_cells

TUBE_RADIUS = 25.0  # the straight_tube fixture (conftest.py)
CENTRE = [5, 6, 9, 10]
CORNERS = [0, 3, 12, 15]


def _view(camera, pos, head, up):
    pos, head, up = (np.asarray(v, dtype=float)[None] for v in (pos, head, up))
    piece = camera.colon.locate(pos)[0]
    return camera.observe(pos, head, up, piece)[0]


def test_trace_matches_cylinder_distance(straight_tube):
    """A ray from the axis at angle alpha meets the wall at R / sin(alpha), where cos(theta) = sin(alpha)."""
    V, Nm, U, L, R = (
        straight_tube.vertices,
        straight_tube.normals,
        straight_tube.directions,
        straight_tube.lengths,
        straight_tube.radii,
    )
    for alpha in (0.3, 0.7, 1.2, math.pi / 2):
        d = np.array([math.cos(alpha), 0.0, math.sin(alpha)])
        hit, t, c = trace(100.0, 0.0, 0.0, d[0], d[1], d[2], 20, V, Nm, U, L, R, 200)
        assert hit
        assert t == pytest.approx(TUBE_RADIUS / math.sin(alpha), rel=1e-9)
        assert c == pytest.approx(math.sin(alpha), rel=1e-9)


def test_trace_along_the_axis_reaches_the_far_cap(straight_tube):
    colon = straight_tube
    hit, t, c = trace(
        100.0,
        0.0,
        0.0,
        1.0,
        0.0,
        0.0,
        20,
        colon.vertices,
        colon.normals,
        colon.directions,
        colon.lengths,
        colon.radii,
        400,
    )
    assert hit and t == pytest.approx(colon.arclength[-1] - 100.0) and c == pytest.approx(1.0)
    hit, *_ = trace(
        100.0,
        0.0,
        0.0,
        1.0,
        0.0,
        0.0,
        20,
        colon.vertices,
        colon.normals,
        colon.directions,
        colon.lengths,
        colon.radii,
        10,
    )
    assert not hit  # beyond max_pieces: dark


@pytest.mark.parametrize("name", ["colon0", "colon3"])
def test_straight_lumen_is_dark_in_the_centre_and_dim_around(name):
    colon = make_colon(name)
    camera = Camera(colon)
    s = 30.0  # the straight lead-in
    obs = _view(camera, colon.point_at(s), colon.tangent_at(s), [0, 0, 1])
    assert np.all(obs < 0.6)
    assert np.all(obs[CENTRE] < 0.1)
    assert obs[CENTRE].max() < obs[CORNERS].min()


def test_in_a_narrow_straight_lumen_every_cell_stays_below_06(straight_tube):
    from colonverify.env.config import ColonConfig
    from colonverify.env.geometry import build_colon

    narrow = build_colon(
        "narrow",
        [("line", 1000.0)],
        600.0,
        ColonConfig(radius_slow_amp_mm=0.0, haustra_amp_mm=0.0, radius_mean_mm=20.0),
    )
    obs = _view(Camera(narrow), [100, 0, 0], [1, 0, 0], [0, 0, 1])
    assert np.all(obs < 0.6)


@pytest.mark.parametrize("gap_mm", [1.0, 3.0, 5.0])
def test_facing_the_wall_a_few_mm_away_every_cell_is_bright(straight_tube, gap_mm):
    tip = TipConfig()
    # Heading straight at the wall (+z); gap between the capsule's dome and the wall.
    z = TUBE_RADIUS - tip.radius_mm - gap_mm
    obs = _view(Camera(straight_tube), [100, 0, z], [0, 0, 1], [1, 0, 0])
    assert np.all(obs > 0.8), obs.reshape(4, 4)


def test_wall_close_above_lights_the_top_row(straight_tube):
    """Up in the image is the camera's up: a tip near the upper wall sees a bright top row."""
    camera = Camera(straight_tube)
    for up, near in (([0, 0, 1], "top"), ([0, 0, -1], "bottom")):
        obs = _view(camera, [100, 0, 16.0], [1, 0, 0], up)
        top, bottom = obs[row_cells(0)].mean(), obs[row_cells(3)].mean()
        assert (top > bottom) == (near == "top")
    # right = heading x up: with heading +x and up +z the right-hand side is -y.
    obs = _view(camera, [100, -16.0, 0], [1, 0, 0], [0, 0, 1])
    assert obs[column_cells(3)].mean() > obs[column_cells(0)].mean()


def test_high_resolution_image_matches_grid_brightness(straight_tube):
    camera = Camera(straight_tube, CameraConfig())
    img = camera.image([100, 0, 0], [1, 0, 0], [0, 0, 1], 20, size=64)
    assert img.shape == (64, 64)
    assert img[32, 32] < img[0, 0]  # centre darker than the corner
    assert 0.0 <= img.min() and img.max() <= 1.0


# ---------------------------------------------------------------- the rendered episode picture (sim render)


def test_sim_render_draws_a_png_with_the_action_of_every_frame(tmp_path):
    from pictures import assert_png
    from typer.testing import CliRunner

    from colonverify.cli import app

    out = tmp_path / "run.png"
    args = ["sim", "render", "lumen", "--colon", "colon0", "-o", str(out), "--frames", "3"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    width, height = assert_png(out)
    assert width > height  # trajectory views and frames side by side


def test_each_frame_knows_the_action_chosen_there():
    from colonverify.env.baselines import lumen_following
    from colonverify.env.plot import frame_action, record_episode
    from colonverify.observation import ACTION_NAMES

    record = record_episode(lumen_following, make_colon("colon0"), n_frames=3)
    assert len(record.actions) == record.steps
    steps = [k for k, _, _ in record.frames]
    expected = [ACTION_NAMES[record.actions[k]] for k in steps[:-1]]
    assert [frame_action(record, k) for k in steps[:-1]] == expected
    assert frame_action(record, steps[-1]) == "end"  # the last position decides nothing
