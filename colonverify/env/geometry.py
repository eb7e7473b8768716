"""Colon geometry: a tube of varying radius around a smooth 3D centreline, and the built-in colon models.

The centreline is a turtle path of straight runs and circular arcs, so the radius of curvature at each
flexure is a parameter (it must exceed the lumen radius, or the tube folds over itself). Piece ``k`` is a
truncated cone from vertex ``k`` to ``k + 1`` cut by mitre planes bisecting neighbouring pieces, so the
pieces tile the tube; the entry (s = 0) and the far end past the goal are closed caps. Built-in models
``colon0``..``colon3`` (0.75-1.18 m) have 0, 1, 2 and 4 acute bends (> 90 deg within 120 mm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from colonverify.env.config import ColonConfig
from colonverify.errors import UsageError
from colonverify.network import FloatArray, frozen_array

IntArray = npt.NDArray[np.int64]

BUILTIN_COLONS: tuple[str, ...] = ("colon0", "colon1", "colon2", "colon3")


def _bends(*bends: tuple[float, float, float, float]) -> list[tuple]:
    """A turtle program of ``(run_mm, angle_deg, radius_mm, roll_deg)`` bends, then a long straight run."""
    program: list[tuple] = []
    for run, angle, radius, roll in bends:
        program += [("line", run), ("arc", angle, radius, roll)]
    return program + [("line", 1000.0)]


# Turtle programs after the straight lead-in: ("line", length_mm) or ("arc", angle_deg, radius_mm, roll_deg).
# roll 0 bends towards +y, 90 towards +z, 180 towards -y (relative to the turtle's frame, which starts
# heading +x). The path is cut at the model's length.
_PROGRAMS: dict[str, tuple[float, list[tuple]]] = {
    "colon0": (750.0, _bends((80, 35, 150, 0), (120, 40, 150, 180), (100, 30, 180, 90), (80, 25, 200, 270))),
    "colon1": (900.0, _bends((100, 40, 120, 0), (130, 120, 55, 180), (140, 35, 150, 90))),
    "colon2": (
        1050.0,
        _bends((70, 110, 55, 0), (120, 130, 55, 180), (150, 45, 120, 90), (120, 40, 150, 270)),
    ),
    "colon3": (1180.0, _bends((50, 120, 52, 0), (80, 140, 52, 180), (110, 150, 55, 90), (150, 120, 55, 90))),
}
_BUILTIN_PHASES = {"colon0": (0.3, 0.0), "colon1": (1.4, 0.7), "colon2": (2.2, 1.9), "colon3": (4.0, 2.6)}


@dataclass(frozen=True, eq=False)
class Colon:
    """A colon model: ``M`` tube pieces between ``M + 1`` centreline vertices (lengths in mm)."""

    name: str
    """``colon0``..``colon3`` or ``random:SEED``."""
    vertices: FloatArray
    """(M+1, 3) centreline vertices; vertex ``k`` is at arc length ``arclength[k]``."""
    normals: FloatArray
    """(M+1, 3) unit mitre-plane normals at the vertices (pointing forward along the colon)."""
    radii: FloatArray
    """(M+1,) lumen radius at the vertices."""
    arclength: FloatArray
    """(M+1,) centreline distance of each vertex from the entry."""
    goal_s: float
    """Centreline distance of the colon end (the goal) from the entry; the tube continues past it by
    ``ColonConfig.extension_mm``."""
    lengths: FloatArray = field(init=False, repr=False)
    """(M,) piece lengths in mm (derived)."""
    directions: FloatArray = field(init=False, repr=False)
    """(M, 3) unit piece axis directions (derived)."""
    slopes: FloatArray = field(init=False, repr=False)
    """(M,) radius change per mm of axis in each piece, ``(radii[k+1] - radii[k]) / lengths[k]`` (derived)."""

    def __post_init__(self) -> None:
        for attr in ("vertices", "normals", "radii", "arclength"):
            object.__setattr__(self, attr, frozen_array(getattr(self, attr)))
        seg = np.diff(self.vertices, axis=0)
        lengths = np.linalg.norm(seg, axis=1)
        object.__setattr__(self, "lengths", frozen_array(lengths))
        object.__setattr__(self, "directions", frozen_array(seg / lengths[:, None]))
        object.__setattr__(self, "slopes", frozen_array((self.radii[1:] - self.radii[:-1]) / lengths))

    @property
    def n_pieces(self) -> int:
        return int(self.lengths.shape[0])

    @property
    def tube(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """(vertices, normals, directions, lengths, radii): the first arrays every compiled kernel takes."""
        return self.vertices, self.normals, self.directions, self.lengths, self.radii

    @property
    def length_mm(self) -> float:
        """Centreline length from the entry to the end, in mm."""
        return float(self.goal_s)

    def point_at(self, s: npt.ArrayLike) -> FloatArray:
        """Centreline points (..., 3) at arc lengths ``s`` (mm)."""
        s = np.asarray(s, dtype=np.float64)
        return np.stack([np.interp(s, self.arclength, self.vertices[:, i]) for i in range(3)], axis=-1)

    def tangent_at(self, s: npt.ArrayLike) -> FloatArray:
        """Unit centreline tangents (..., 3) at arc lengths ``s`` (mm)."""
        s = np.asarray(s, dtype=np.float64)
        t = np.stack([np.interp(s, self.arclength, self.normals[:, i]) for i in range(3)], axis=-1)
        return t / np.linalg.norm(t, axis=-1, keepdims=True)

    def radius_at(self, s: npt.ArrayLike) -> FloatArray:
        """Lumen radius (mm) at arc lengths ``s``."""
        return np.interp(np.asarray(s, dtype=np.float64), self.arclength, self.radii)

    def locate(self, points: npt.ArrayLike) -> tuple[IntArray, FloatArray, FloatArray, FloatArray]:
        """The tube piece holding each of the (K, 3) points in mm (a global search; the simulator's is local).

        Returns:
            ``(piece, s, rho, radius)``, each (K,): the piece index, the centreline distance of the point
            from the entry (its progress, mm), its distance from the piece axis (mm) and the lumen radius
            there (mm). A point is inside the lumen when ``rho < radius``.
        """
        x = np.atleast_2d(np.asarray(points, dtype=np.float64))
        V, N, U, L = self.vertices, self.normals, self.directions, self.lengths
        rel = x[:, None, :] - V[None, :-1, :]  # (K, M, 3)
        front = np.einsum("kmi,mi->km", x[:, None, :] - V[None, 1:, :], N[1:])
        back = np.einsum("kmi,mi->km", rel, N[:-1])
        a = np.einsum("kmi,mi->km", rel, U)
        rho = np.linalg.norm(rel - a[..., None] * U[None], axis=-1)
        score = np.where((back >= 0) & (front < 0), rho, np.inf)  # inside the piece's slab
        seg_dist = np.linalg.norm(rel - np.clip(a, 0.0, L[None])[..., None] * U[None], axis=-1)
        idx = np.arange(len(x))
        piece = np.argmin(score, axis=1)
        piece = np.where(np.isfinite(score[idx, piece]), piece, np.argmin(seg_dist, axis=1))
        a_k = np.clip(a[idx, piece], 0.0, L[piece])
        s = self.arclength[piece] + a_k
        radius = self.radii[piece] + (self.radii[piece + 1] - self.radii[piece]) * a_k / L[piece]
        return piece.astype(np.int64), s, rho[idx, piece], radius

    def distance_to_end(self, points: npt.ArrayLike) -> FloatArray:
        """Centreline distance (mm) from each point (K, 3) to the colon end (0 past the end)."""
        _, s, _, _ = self.locate(points)
        return np.maximum(self.goal_s - s, 0.0)

    def turning_angles(self, window_mm: float) -> tuple[FloatArray, FloatArray]:
        """``(s, angle)``, each (K,): vertex arc lengths up to the goal and the angle (deg) between the
        tangents ``window_mm / 2`` before and after each."""
        s = self.arclength[self.arclength <= self.goal_s]
        lo = np.clip(s - window_mm / 2, 0.0, self.goal_s)
        hi = np.clip(s + window_mm / 2, 0.0, self.goal_s)
        cos = np.sum(self.tangent_at(lo) * self.tangent_at(hi), axis=1)
        return s, np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))

    def acute_bends(self, config: ColonConfig | None = None) -> int:
        """Number of acute bends: maximal stretches where the centreline turns by more than
        ``acute_angle_deg`` within ``acute_window_mm``."""
        cfg = config or ColonConfig()
        _, angle = self.turning_angles(cfg.acute_window_mm)
        marked = (angle > cfg.acute_angle_deg).astype(np.int8)
        return int(np.sum(np.diff(np.concatenate([[0], marked])) == 1))


def _turtle(program: list[tuple], step_mm: float = 0.5) -> tuple[FloatArray, FloatArray]:
    """Dense points and unit tangents of a turtle path starting at the origin heading +x."""
    t, n1, n2 = np.eye(3)
    p = np.zeros(3)
    pts, tans = [p.copy()], [t.copy()]
    for op in program:
        if op[0] == "line":
            n = max(1, int(math.ceil(op[1] / step_mm)))
            u = np.linspace(0.0, op[1], n + 1)[1:]
            pts.extend(p + u[:, None] * t)
            tans.extend(np.repeat(t[None], n, axis=0))
            p = p + op[1] * t
        elif op[0] == "arc":
            theta, radius, roll = math.radians(op[1]), float(op[2]), math.radians(op[3])
            b = math.cos(roll) * n1 + math.sin(roll) * n2
            c = np.cross(t, b)
            n = max(1, int(math.ceil(theta * radius / step_mm)))
            ang = np.linspace(0.0, theta, n + 1)[1:]
            pts.extend(p + radius * (np.sin(ang)[:, None] * t + (1 - np.cos(ang))[:, None] * b))
            tans.extend(np.cos(ang)[:, None] * t + np.sin(ang)[:, None] * b)
            p = p + radius * (math.sin(theta) * t + (1 - math.cos(theta)) * b)
            t, b = math.cos(theta) * t + math.sin(theta) * b, -math.sin(theta) * t + math.cos(theta) * b
            n1, n2 = b, c
        else:  # pragma: no cover - programs are internal
            raise ValueError(f"unknown turtle op {op[0]!r}")
    return np.asarray(pts), np.asarray(tans)


def build_colon(
    name: str, program: list[tuple], length_mm: float, config: ColonConfig,
    phases: tuple[float, float] = (0.0, 0.0),
) -> Colon:  # fmt: skip
    """Build a colon from a turtle program (after the lead-in), cut at ``length_mm`` and extended past it.

    ``program`` holds ``("line", mm)`` and ``("arc", angle_deg, radius_mm, roll_deg)`` ops; ``phases`` (rad)
    shift the slow radius variation and the haustral ripple.
    """
    full = [("line", config.lead_in_mm), *program]
    pts, tans = _turtle(full)
    s_dense = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    if s_dense[-1] < length_mm:
        raise ValueError(f"program of {name} is {s_dense[-1]:.0f} mm, shorter than {length_mm:.0f} mm")
    total = length_mm + config.extension_mm
    n_pieces = int(math.ceil(total / config.segment_mm))
    s = np.linspace(0.0, n_pieces * config.segment_mm, n_pieces + 1)
    end_p = np.array([np.interp(length_mm, s_dense, pts[:, i]) for i in range(3)])
    end_t = np.array([np.interp(length_mm, s_dense, tans[:, i]) for i in range(3)])
    end_t /= np.linalg.norm(end_t)
    verts = np.empty((n_pieces + 1, 3))
    on_path = s <= length_mm
    for i in range(3):
        verts[on_path, i] = np.interp(s[on_path], s_dense, pts[:, i])
    verts[~on_path] = end_p + (s[~on_path] - length_mm)[:, None] * end_t
    seg = np.diff(verts, axis=0)
    u = seg / np.linalg.norm(seg, axis=1, keepdims=True)
    normals = np.empty_like(verts)
    normals[0], normals[-1] = u[0], u[-1]
    mid = u[:-1] + u[1:]
    normals[1:-1] = mid / np.linalg.norm(mid, axis=1, keepdims=True)
    arclength = np.concatenate([[0.0], np.cumsum(np.linalg.norm(seg, axis=1))])
    radii = (
        config.radius_mean_mm
        + config.radius_slow_amp_mm * np.sin(2 * np.pi * arclength / config.radius_slow_period_mm + phases[0])
        + config.haustra_amp_mm * np.cos(2 * np.pi * arclength / config.haustra_period_mm + phases[1])
    )
    goal_s = float(np.interp(length_mm, s, arclength))
    return Colon(name=name, vertices=verts, normals=normals, radii=radii, arclength=arclength, goal_s=goal_s)


def self_overlap(colon: Colon, margin_mm: float = 5.0) -> bool:
    """Whether two parts of the tube far apart along the centreline come closer than their radii."""
    V, r, s = colon.vertices, colon.radii, colon.arclength
    d = np.linalg.norm(V[:, None, :] - V[None, :, :], axis=-1)
    far = np.abs(s[:, None] - s[None, :]) > 150.0
    return bool(np.any(far & (d < r[:, None] + r[None, :] + margin_mm)))


def random_colon(seed: int, config: ColonConfig | None = None) -> Colon:
    """A new seeded colon: 0.7-1.3 m of straight runs, gentle bends and (about a third) acute bends."""
    cfg = config or ColonConfig()
    rng = np.random.default_rng(seed)
    colon = None
    for _ in range(200):
        length = float(rng.uniform(700.0, 1300.0))
        bends = []
        total = cfg.lead_in_mm
        while total < length:
            run = float(rng.uniform(40.0, 140.0))
            if rng.random() < 0.35:
                angle, radius = rng.uniform(100.0, 160.0), rng.uniform(cfg.min_bend_radius_mm, 65.0)
            else:
                angle, radius = rng.uniform(15.0, 70.0), rng.uniform(80.0, 200.0)
            bends.append((run, float(angle), float(radius), float(rng.uniform(0.0, 360.0))))
            total += run + math.radians(angle) * radius
        phases = (float(rng.uniform(0, 2 * np.pi)), float(rng.uniform(0, 2 * np.pi)))
        colon = build_colon(f"random:{seed}", _bends(*bends), length, cfg, phases)
        if not self_overlap(colon):
            return colon
    assert colon is not None
    return colon


def make_colon(name: str, config: ColonConfig | None = None) -> Colon:
    """The colon called ``name``: one of ``colon0``..``colon3`` or ``random:SEED``.

    Raises:
        UsageError: the name is neither a built-in model nor ``random:`` followed by an integer.
    """
    cfg = config or ColonConfig()
    if name in _PROGRAMS:
        length, program = _PROGRAMS[name]
        return build_colon(name, program, length, cfg, _BUILTIN_PHASES[name])
    if name.startswith("random:"):
        try:
            seed = int(name.split(":", 1)[1])
        except ValueError:
            seed = -1
        if seed >= 0:
            return random_colon(seed, cfg)
    raise UsageError(
        f"unknown colon {name!r}: use one of {', '.join(BUILTIN_COLONS)} "
        "or random:SEED (SEED a non-negative integer)"
    )
