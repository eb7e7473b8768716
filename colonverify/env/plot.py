"""Pictures of one episode: the colon, the tip's trajectory and contacts, and a few endoscope frames."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from colonverify.env.baselines import Policy
from colonverify.env.config import EnvConfig
from colonverify.env.geometry import Colon

FloatArray = npt.NDArray[np.float64]


@dataclass
class EpisodeRecord:
    """One recorded episode (lengths in mm)."""

    colon: Colon
    """The colon it ran in."""
    positions: FloatArray
    """(T+1, 3) tip positions, the start included."""
    contact: npt.NDArray[np.bool_]
    """(T+1,) whether the step that led to each position touched the wall."""
    success: bool
    """Whether the tip reached the end."""
    steps: int
    """Episode length T."""
    contacts: int
    """Contact steps."""
    path_ratio: float
    """Path length travelled / centreline length."""
    progress: float
    """Final centreline progress (0 start, 1 end)."""
    frames: list[tuple[int, FloatArray, FloatArray]] = field(default_factory=list)
    """``(step, image (H, W), grid (4, 4))`` endoscope frames at evenly spaced steps."""
    theta_hit: npt.NDArray[np.bool_] | None = None
    """(T+1,) whether the observation the step was decided on lay in some property's precondition."""
    theta_violation: npt.NDArray[np.bool_] | None = None
    """(T+1,) whether that step took a forbidden action (``RuntimeMonitor``'s rule)."""


def record_episode(
    policy: Policy,
    colon: Colon,
    seed: int = 0,
    n_frames: int = 4,
    config: EnvConfig | None = None,
    properties: list | None = None,
) -> EpisodeRecord:
    """Run one episode of ``policy`` and keep the trajectory plus ``n_frames`` high-resolution frames.

    With ``properties``, also which steps were decided in a precondition and which violated it.
    """
    from colonverify.env.baselines import RuntimeMonitor
    from colonverify.env.colon import ColonNavEnv

    monitor = RuntimeMonitor(properties) if properties else None
    hits, violations = [False], [False]
    env = ColonNavEnv(colon, config=config)
    obs, info = env.reset(seed=seed)
    sim = env.sim
    states = [(sim.pos[0].copy(), sim.head[0].copy(), sim.up[0].copy(), int(sim.piece[0]), obs.copy())]
    contact = [False]
    while True:
        action = int(np.asarray(policy(obs[None]))[0])
        if monitor is not None:
            before_h, before_v = sum(monitor.hits.values()), sum(monitor.violations.values())
            monitor.observe(obs[None], np.array([action]), policy)
            hits.append(sum(monitor.hits.values()) > before_h)
            violations.append(sum(monitor.violations.values()) > before_v)
        obs, _, terminated, truncated, info = env.step(action)
        states.append(
            (sim.pos[0].copy(), sim.head[0].copy(), sim.up[0].copy(), int(sim.piece[0]), obs.copy())
        )
        contact.append(info["contact"])
        if terminated or truncated:
            break
    picks = np.unique(np.linspace(0, len(states) - 1, n_frames).round().astype(int))
    frames = []
    for k in picks:
        pos, head, up, piece, grid = states[k]
        frames.append((int(k), sim.camera.image(pos, head, up, piece), grid.reshape(4, 4).astype(float)))
    return EpisodeRecord(
        colon=env.colon,
        positions=np.array([s[0] for s in states]),
        contact=np.array(contact),
        success=bool(terminated),
        steps=int(info["steps"]),
        contacts=int(info["contacts"]),
        path_ratio=float(info["distance_travelled_mm"]) / env.colon.length_mm,
        progress=float(info["progress"]),
        frames=frames,
        theta_hit=np.array(hits) if monitor is not None else None,
        theta_violation=np.array(violations) if monitor is not None else None,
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


def plot_run(record: EpisodeRecord, out: str | Path, title: str = "") -> Path:
    """Write a PNG: top and side views of the colon with the trajectory and contacts, and the frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = len(record.frames)
    fig = plt.figure(figsize=(4.2 * 2 + 2.4 * n, 8.5))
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
        if record.theta_hit is not None:  # steps decided inside a property's precondition, and violations
            # the flag of step t belongs to the position it started from: positions[t - 1]
            inside = np.flatnonzero(record.theta_hit[1:])
            bad = np.flatnonzero(record.theta_violation[1:])
            ax.scatter(p[inside, 0], p[inside, 1], s=14, facecolors="none", edgecolors="tab:orange",
                       zorder=3, label=f"in a precondition ({inside.size})")  # fmt: skip
            ax.scatter(p[bad, 0], p[bad, 1], s=60, marker="x", color="black", zorder=5,
                       label=f"forbidden action taken ({bad.size})")  # fmt: skip
        ax.scatter(
            [goal[axes[0]]], [goal[axes[1]]], marker="*", s=140, color="tab:green", zorder=4, label="end"
        )
        for k, _, _ in record.frames:
            ax.annotate(str(k), p[k], fontsize=7, color="tab:purple")
        ax.set_aspect("equal")
        ax.set_xlabel(label[0])
        ax.set_ylabel(label[1])
        ax.set_title("top view" if row == 0 else "side view", fontsize=9)
        if row == 0:
            ax.legend(fontsize=7, loc="best")
    for j, (k, image, cells) in enumerate(record.frames):
        ax = fig.add_subplot(grid[0, 2 + j])
        ax.imshow(image, cmap="gray", vmin=0.0, vmax=1.0)
        ax.set_title(f"step {k}", fontsize=9)
        ax.axis("off")
        ax = fig.add_subplot(grid[1, 2 + j])
        ax.imshow(cells, cmap="gray", vmin=0.0, vmax=1.0)
        for (r, cidx), v in np.ndenumerate(cells):
            ax.text(cidx, r, f"{v:.2f}", ha="center", va="center", fontsize=7, color="tab:orange")
        ax.set_title("4x4 observation", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    status = "reached the end" if record.success else "did not reach the end"
    fig.suptitle(
        f"{title}: {status}, {record.steps} steps, {record.contacts} contacts, "
        f"distance travelled / centreline length {record.path_ratio:.2f}",
        fontsize=11,
    )
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
