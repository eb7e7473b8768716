"""The ``sim render`` picture as figure objects (issue 26): the legend hides no part of the drawn path, and
every frame, a saturated (all-white) one included, has a visible border."""

from __future__ import annotations

import numpy as np
import pytest
from matplotlib.colors import to_rgba

from colonverify.env.geometry import make_colon
from colonverify.env.plot import EpisodeRecord, draw_run


@pytest.fixture(scope="module")
def record() -> EpisodeRecord:
    """An episode along the centreline of colon3 (``sim render``'s default colon, where the old in-axes
    legend covered the path) to its end; the last frame is saturated (all white)."""
    colon = make_colon("colon3")
    s = np.linspace(0.0, colon.goal_s, 150)
    positions = colon.point_at(s)
    steps = len(positions) - 1
    contact = np.zeros(steps + 1, dtype=bool)
    contact[::7] = True
    hit = np.zeros(steps + 1, dtype=bool)
    hit[5::11] = True
    dark, white = np.full((48, 48), 0.2), np.ones((48, 48))
    return EpisodeRecord(
        colon=colon,
        positions=positions,
        contact=contact,
        success=True,
        steps=steps,
        contacts=int(contact.sum()),
        path_ratio=1.0,
        normalized_distance=1.0,
        frames=[
            (0, dark, np.full((4, 4), 0.2)),
            (steps // 2, dark, np.full((4, 4), 0.5)),
            (steps, white, np.ones((4, 4))),
        ],
        theta_hit=hit,
        theta_violation=np.zeros(steps + 1, dtype=bool),
        actions=np.zeros(steps, dtype=np.int64),
    )


def _legends(fig):
    return list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]


def test_the_legend_hides_no_part_of_the_path(record) -> None:
    import matplotlib.pyplot as plt

    fig = draw_run(record, "test")
    try:
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        legends = _legends(fig)
        assert legends, "the picture has a legend"
        views = [ax for ax in fig.axes if ax.get_title() in ("top view", "side view")]
        assert len(views) == 2
        for ax, plane in zip(views, ((0, 1), (0, 2)), strict=True):
            path = ax.transData.transform(record.positions[:, plane])
            end = path[-1]
            goal = ax.transData.transform(record.colon.point_at(record.colon.goal_s)[list(plane)][None])[0]
            for legend in legends:
                box = legend.get_window_extent(renderer)
                assert not box.contains(*end) and not box.contains(*goal), "the legend covers the path's end"
                inside = [box.contains(x, y) for x, y in path]
                assert not any(inside), f"the legend covers {sum(inside)} points of the {ax.get_title()} path"
    finally:
        plt.close(fig)


def test_every_frame_has_a_visible_border_a_white_one_too(record) -> None:
    import matplotlib.pyplot as plt

    fig = draw_run(record, "test")
    try:
        frames = [ax for ax in fig.axes if ax.get_images()]
        assert len(frames) == 2 * len(record.frames)  # the endoscope images and their observation grids
        assert any(np.all(ax.get_images()[0].get_array() == 1.0) for ax in frames)  # a saturated one
        for ax in frames:
            assert ax.axison, f"{ax.get_title()}: axis off draws no border"
            for side, spine in ax.spines.items():
                r, g, b, a = to_rgba(spine.get_edgecolor())
                assert spine.get_visible() and spine.get_linewidth() > 0, (ax.get_title(), side)
                assert a > 0 and 0.299 * r + 0.587 * g + 0.114 * b < 0.5, (ax.get_title(), side)  # dark
    finally:
        plt.close(fig)
