"""Every number of the colon navigation simulator, as frozen dataclasses with a docstring under each field.

Lengths are in millimetres, angles in degrees unless the name says ``_rad``, and one simulation step
is one second of endoscope motion (``TipConfig.dt_s``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class ColonConfig:
    """Shape of the procedurally generated colon tube (shared by the built-in and random colons)."""

    segment_mm: float = 5.0
    """Length of one straight piece of the tube (a haustral fold gets 10; shorter pieces cost render time)."""
    lead_in_mm: float = 60.0
    """Straight run at the entry (s = 0 is the closed entry cap) so that the capsule starts inside."""
    extension_mm: float = 150.0
    """Straight run past the goal, so the camera sees lumen (not a cap) when it approaches the end."""
    radius_mean_mm: float = 25.0
    """Mean lumen radius; with the two ripples below the radius stays within about 20.5-29.5 mm."""
    radius_slow_amp_mm: float = 2.5
    """Amplitude of the slow radius variation along the colon."""
    radius_slow_period_mm: float = 300.0
    """Period of the slow radius variation."""
    haustra_amp_mm: float = 2.0
    """Amplitude of the haustral ripple (folds narrow the lumen periodically)."""
    haustra_period_mm: float = 50.0
    """Spacing of the haustral folds (about 50 mm in human colons)."""
    acute_window_mm: float = 120.0
    """A bend is acute when the centreline turns by more than ``acute_angle_deg`` within this arc length."""
    acute_angle_deg: float = 90.0
    """Turning angle above which a bend counts as acute."""
    min_bend_radius_mm: float = 50.0
    """Smallest centreline radius of curvature used by the generators; it must exceed the largest lumen
    radius (about 30 mm) or the tube would fold over itself on the inside of a bend."""


@dataclass(frozen=True)
class TipConfig:
    """The capsule endoscope tip and its motion."""

    radius_mm: float = 7.0
    """Capsule radius (14 mm diameter, as the published capsule)."""
    length_mm: float = 36.0
    """Capsule length including both hemispherical ends (as the published capsule)."""
    dt_s: float = 1.0
    """Simulated seconds per step; with ``speed_mm`` this is the paper's 3 mm/s."""
    speed_mm: float = 3.0
    """Forward motion per step along the heading (3 mm/s x 1 s)."""
    turn_rad: float = math.radians(3.0)
    """Heading rotation per steering step, as the authors' Unity scene (a 57 mm turning radius; the paper's
    0.017 rad/s, a 176 mm radius, cannot follow any flexure of a 25 mm lumen)."""
    start_s_mm: float = 40.0
    """Centreline distance of the front sphere's centre at reset (the rear sphere is 18 mm from the cap)."""
    start_offset_mm: float = 2.0
    """Largest random radial offset of the start position (uniform in a disc)."""
    start_heading_jitter_deg: float = 5.0
    """Largest random tilt of the start heading away from the centreline tangent."""
    start_roll_deg: float = 180.0
    """Largest random roll of the camera about the heading at reset (180: any roll, so policies cannot rely
    on a fixed "up"; the colon has none either)."""
    collision_passes: int = 3
    """Projection passes over the capsule's three collision spheres per step."""


@dataclass(frozen=True)
class CameraConfig:
    """Pinhole camera with a co-located light at the front of the tip."""

    fov_deg: float = 90.0
    """Full field of view across the image (square image), as the authors' Unity camera."""
    rays_per_cell: int = 2
    """Rays per cell side: the ray grid is ``rays_per_cell x EnvConfig.grid`` rays a side (8x8 rays for the
    4x4 observation, 16x16 for 8x8), and each observation cell averages ``rays_per_cell^2`` of them."""
    offset_mm: float = 5.0
    """Camera position ahead of the front sphere's centre (2 mm behind the dome's surface)."""
    exposure_mm: float = 15.0
    """A wall at this distance, lit and seen head-on, has brightness 1 (``min(1, (exposure_mm / d)^2
    cos(theta))``)."""
    min_distance_mm: float = 0.5
    """Distances below this are clamped before shading (avoids dividing by zero at contact)."""
    max_pieces: int = 80
    """Most tube pieces a ray is traced through (400 mm); a ray that travels further is dark."""
    image_px: int = 96
    """Side of the high-resolution image drawn for pictures (not used by the observation)."""


@dataclass(frozen=True)
class RewardConfig:
    """Reward and cost, as in Corsi, Marzari, Pore et al. (IROS 2023)."""

    goal_reward: float = 10.0
    """Reward on the step the tip reaches the colon end (the episode then terminates)."""
    contact_penalty: float = 0.01
    """beta: reward -beta on a step that touches the wall."""
    distance_coef: float = 0.001
    """eta: reward -eta x (centreline distance to the end, in metres) on other steps (at most 0.0015, so a
    contact step is always worse than a free one)."""


@dataclass(frozen=True)
class EnvConfig:
    """Everything an environment needs besides the colon's name."""

    colon: ColonConfig = field(default_factory=ColonConfig)
    """Tube shape."""
    tip: TipConfig = field(default_factory=TipConfig)
    """Capsule and motion."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """Camera and light."""
    reward: RewardConfig = field(default_factory=RewardConfig)
    """Reward and cost constants."""
    time_limit_factor: float = 3.0
    """Episodes truncate after ``ceil(factor x (goal - start) / speed)`` steps (about 1150 on colon3)."""
    max_steps: int | None = None
    """Explicit step limit; overrides ``time_limit_factor`` when set."""
    grid: int = 4
    """Side of the observation grid of ``grid x grid`` mean-brightness cells (4: the paper's 16 inputs; any
    n >= 2, the same field of view in finer cells)."""

    def __post_init__(self) -> None:
        if isinstance(self.grid, bool) or not isinstance(self.grid, int) or self.grid < 2:
            raise ValueError(
                f"grid must be an integer >= 2 (the observation is grid x grid), got {self.grid!r}"
            )
        if self.camera.rays_per_cell < 1:
            raise ValueError(f"camera.rays_per_cell must be at least 1, got {self.camera.rays_per_cell}")

    @property
    def n_cells(self) -> int:
        """Observation length: ``grid * grid``."""
        return self.grid * self.grid
