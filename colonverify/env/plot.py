"""Pictures of one episode: the colon, the tip's trajectory and contacts, and a few endoscope frames."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from colonverify.env.baselines import Policy, RuntimeMonitor, env_config_for
from colonverify.env.colon import ColonNavEnv
from colonverify.env.config import EnvConfig
from colonverify.env.geometry import Colon
from colonverify.figures import ACTION_ARROWS, LABEL_BOX, OUTLINE_COLOUR, text_colour_on
from colonverify.network import FloatArray
from colonverify.observation import ACTION_NAMES


@dataclass
class EpisodeRecord:
    """One recorded episode (lengths in mm)."""

    colon: Colon
    positions: FloatArray
    """(T+1, 3) tip positions, the start included."""
    contact: npt.NDArray[np.bool_]
    """(T+1,) whether the step that led to each position touched the wall."""
    success: bool
    """Whether the tip reached the end (``terminated``)."""
    steps: int
    """Episode length T."""
    contacts: int
    path_ratio: float
    """The path ratio: path length travelled / centreline length."""
    normalized_distance: float
    """The normalised distance: the fraction of the centreline covered (0 start, 1 end)."""
    frames: list[tuple[int, FloatArray, FloatArray]] = field(default_factory=list)
    """``(step, image (H, W), grid (n, n))`` endoscope frames at evenly spaced steps (n: the grid side)."""
    theta_hit: npt.NDArray[np.bool_] | None = None
    """(T+1,) whether the observation the step was decided on lay in some property's precondition."""
    theta_violation: npt.NDArray[np.bool_] | None = None
    """(T+1,) whether that step took a forbidden action (``RuntimeMonitor``'s rule)."""
    actions: npt.NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """(T,) the action the policy chose at each step (``actions[k]`` was taken from position ``k``)."""


def record_episode(
    policy: Policy, colon: Colon, seed: int = 0, n_frames: int = 4, config: EnvConfig | None = None,
    properties: list | None = None,
) -> EpisodeRecord:  # fmt: skip
    """Run one episode of ``policy`` and keep the trajectory plus ``n_frames`` high-resolution frames.

    With ``properties``, also which steps were decided in a precondition and which violated it.
    """
    monitor = RuntimeMonitor(properties) if properties else None
    hits, violations = [False], [False]
    env = ColonNavEnv(colon, config=env_config_for(policy, config))
    obs, info = env.reset(seed=seed)
    sim = env.sim

    def state(obs: npt.NDArray[np.float32]) -> tuple[FloatArray, FloatArray, FloatArray, int, np.ndarray]:
        return sim.pos[0].copy(), sim.head[0].copy(), sim.up[0].copy(), int(sim.piece[0]), obs.copy()

    states = [state(obs)]
    contact = [False]
    actions = []
    while True:
        action = int(np.asarray(policy(obs[None]))[0])
        actions.append(action)
        if monitor is not None:
            before_h, before_v = sum(monitor.hits.values()), sum(monitor.violations.values())
            monitor.observe(obs[None], np.array([action]), policy)
            hits.append(sum(monitor.hits.values()) > before_h)
            violations.append(sum(monitor.violations.values()) > before_v)
        obs, _, terminated, truncated, info = env.step(action)
        states.append(state(obs))
        contact.append(info["contact"])
        if terminated or truncated:
            break
    picks = np.unique(np.linspace(0, len(states) - 1, n_frames).round().astype(int))
    frames = []
    for k in picks:
        pos, head, up, piece, grid = states[k]
        image = sim.camera.image(pos, head, up, piece)
        frames.append((int(k), image, grid.reshape(env.config.grid, -1).astype(float)))
    return EpisodeRecord(
        colon=env.colon,
        positions=np.array([s[0] for s in states]),
        contact=np.array(contact),
        success=bool(terminated),
        steps=int(info["steps"]),
        contacts=int(info["contacts"]),
        path_ratio=float(info["distance_travelled_mm"]) / env.colon.length_mm,
        normalized_distance=float(info["progress"]),
        frames=frames,
        theta_hit=np.array(hits) if monitor is not None else None,
        theta_violation=np.array(violations) if monitor is not None else None,
        actions=np.array(actions, dtype=np.int64),
    )


def _tube_outline(colon: Colon, axes: tuple[int, int]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Centreline and the two tube walls projected on the plane of ``axes`` (in-plane normal offset)."""
    s = np.linspace(0.0, colon.arclength[-1], 600)
    c = colon.point_at(s)[:, axes]
    t = colon.tangent_at(s)[:, axes]
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-9)
    n = np.stack([-t[:, 1], t[:, 0]], axis=1)
    r = colon.radius_at(s)[:, None]
    return c, c + r * n, c - r * n


def frame_action(record: EpisodeRecord, step: int) -> str:
    """The name of the action chosen at ``step`` (``up``, ...), or ``end`` for the episode's last position."""
    if step >= len(record.actions):
        return "end"
    return ACTION_NAMES[int(record.actions[step])]


def _draw_action(ax: Any, action: str, shape: tuple[int, ...], label: bool = True) -> None:
    """An arrow from the image centre in the action's direction (a ring for ``center``) and, with
    ``label``, its name in a dark box: white on black with a white-edged arrow reads on any frame."""
    import matplotlib.patheffects as pe

    h, w = shape[0], shape[1]
    cx, cy = (w - 1) / 2, (h - 1) / 2
    stroke = [pe.withStroke(linewidth=5, foreground="white")]
    if action in ACTION_ARROWS:
        dx, dy = ACTION_ARROWS[action]
        tip = (cx + 0.32 * w * dx, cy + 0.32 * h * dy)
        arrow = {"arrowstyle": "-|>", "color": OUTLINE_COLOUR, "lw": 3, "path_effects": stroke}
        ax.annotate("", xy=tip, xytext=(cx, cy), arrowprops=arrow)
    elif action == "center":
        ax.scatter([cx], [cy], s=160, facecolors="none", edgecolors=OUTLINE_COLOUR, linewidths=3,
                   path_effects=stroke)  # fmt: skip
    if label:
        text = "episode ended" if action == "end" else f"action: {action}"
        ax.text(0.03, 0.04, text, transform=ax.transAxes, fontsize=8, color="white", bbox=LABEL_BOX)


def _frame_border(ax: Any) -> None:
    """No ticks, and a thin dark border (not ``axis("off")``, which drops it): a saturated (white) frame
    still stands out from the page."""
    ax.set(xticks=[], yticks=[])
    for spine in ax.spines.values():
        spine.set(visible=True, edgecolor="#333333", linewidth=0.8)


def plot_run(record: EpisodeRecord, out: str | Path, title: str = "") -> Path:
    """Write a PNG: top and side views of the colon with the trajectory and contacts, and the frames, each
    with the action chosen there (an arrow and its name). See ``draw_run``."""
    import matplotlib.pyplot as plt

    fig = draw_run(record, title)
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def draw_run(record: EpisodeRecord, title: str = "") -> Any:
    """The figure of ``plot_run`` (the caller closes it). The legend sits under the axes, outside them, so
    it never hides a part of the path; every frame has a thin border (``_frame_border``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patheffects as pe
    import matplotlib.pyplot as plt

    light_outline = [pe.withStroke(linewidth=2.5, foreground="white")]
    n = len(record.frames)
    fig = plt.figure(figsize=(4.2 * 2 + 2.4 * n, 9.0), layout="constrained")
    grid = fig.add_gridspec(2, 2 + n, width_ratios=[1.75, 1.75] + [1.0] * n)
    colon = record.colon
    goal = colon.point_at(colon.goal_s)
    for row, (axes, label) in enumerate((((0, 1), ("x (mm)", "y (mm)")), ((0, 2), ("x (mm)", "z (mm)")))):
        ax = fig.add_subplot(grid[row, 0:2])
        c, w1, w2 = _tube_outline(colon, axes)
        ax.plot(c[:, 0], c[:, 1], "k--", lw=0.8, label="centreline")
        ax.plot(w1[:, 0], w1[:, 1], color="tab:gray", lw=1.0, label="tube wall")
        ax.plot(w2[:, 0], w2[:, 1], color="tab:gray", lw=1.0)
        p = record.positions[:, axes]
        ax.plot(p[:, 0], p[:, 1], color="tab:blue", lw=1.4, label="tip trajectory")
        hit = record.contact
        ax.scatter(
            p[hit, 0], p[hit, 1], s=10, color="tab:red", zorder=3, label=f"contacts ({record.contacts})"
        )
        if record.theta_hit is not None and record.theta_violation is not None:  # preconditions, violations
            # the flag of step t belongs to the position it started from: positions[t - 1]
            inside = np.flatnonzero(record.theta_hit[1:])
            bad = np.flatnonzero(record.theta_violation[1:])
            ax.scatter(p[inside, 0], p[inside, 1], s=16, facecolors="none", edgecolors="tab:purple",
                       linewidths=1.2, zorder=3, label=f"in a precondition ({inside.size})")  # fmt: skip
            ax.scatter(p[bad, 0], p[bad, 1], s=60, marker="x", color="black", zorder=5,
                       label=f"forbidden action taken ({bad.size})")  # fmt: skip
        ax.scatter(
            [goal[axes[0]]], [goal[axes[1]]], marker="*", s=140, color="tab:green", zorder=4, label="end"
        )
        for k, _, _ in record.frames:  # which frame was taken where: dark text with a light outline
            ax.annotate(str(k), p[k], fontsize=8, color="black", path_effects=light_outline)
        ax.set(aspect="equal", xlabel=label[0], ylabel=label[1])
        ax.set_title("top view" if row == 0 else "side view", fontsize=9)
        if row == 0:
            handles, labels = ax.get_legend_handles_labels()
    for j, (k, image, cells) in enumerate(record.frames):
        ax = fig.add_subplot(grid[0, 2 + j])
        ax.imshow(image, cmap="gray", vmin=0.0, vmax=1.0)
        action = frame_action(record, k)
        _draw_action(ax, action, image.shape)
        ax.set_title(f"step {k}", fontsize=9)
        _frame_border(ax)
        ax = fig.add_subplot(grid[1, 2 + j])
        ax.imshow(cells, cmap="gray", vmin=0.0, vmax=1.0)
        size = 8 if cells.shape[0] <= 4 else 4.5  # 64 numbers of an 8x8 grid need the smaller type
        for (r, cidx), v in np.ndenumerate(cells):
            colour = text_colour_on("gray", v)
            ax.text(cidx, r, f"{v:.2f}", ha="center", va="center", fontsize=size, color=colour)
        _draw_action(ax, action, cells.shape, label=False)
        ax.set_title(f"{cells.shape[0]}x{cells.shape[1]} observation", fontsize=9)
        _frame_border(ax)
    status = "reached the end" if record.success else "did not reach the end"
    fig.suptitle(
        f"{title}: {status}, {record.steps} steps, {record.contacts} contacts, "
        f"normalised distance {record.normalized_distance:.2f}, path ratio {record.path_ratio:.2f}",
        fontsize=11,
    )
    fig.legend(handles, labels, loc="outside lower center", ncols=min(4, max(1, len(labels))), fontsize=8)
    return fig
