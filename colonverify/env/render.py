"""The endoscope camera: analytic ray-tube intersection and Lambertian shading, compiled with numba.

A ray starts in the tube piece holding the camera and walks piece to piece: in each piece it leaves either
through the cone wall (a hit, solved from one quadratic) or through a mitre plane into the neighbouring
piece (one division). Looking down the lumen a ray visits a handful of pieces, so a frame costs a few
thousand flops instead of the hundreds of sphere-tracing steps a distance-field renderer needs.

Shading: the light is at the camera, so a wall point at distance ``d`` whose normal makes angle ``theta``
with the ray back to the camera has brightness ``min(1, (exposure_mm / d)^2 cos(theta))`` (Lambertian,
inverse-square, exposure-normalised). A ray that meets no wall within ``CameraConfig.max_pieces`` is dark.
The 4x4 observation is the mean brightness of the rays in each cell, row-major from the top-left, with
"up" in the image being the camera's up vector.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from colonverify.env.config import CameraConfig
from colonverify.env.features import GRID_COLS, GRID_ROWS
from colonverify.env.geometry import Colon

FloatArray = npt.NDArray[np.float64]


@numba.njit(cache=True, fastmath=False)
def locate(x0, x1, x2, hint, V, Nm, U, L):  # noqa: ANN001, ANN201 - numba kernel
    """Piece holding point x near piece ``hint``: returns (piece, axial coordinate, rho, perp vector)."""
    M = L.shape[0]
    best = -1
    best_rho = 1e300
    best_a = 0.0
    p0 = p1 = p2 = 0.0
    for sweep in range(2):
        width = 4 if sweep == 0 else 40
        lo = max(0, hint - width)
        hi = min(M, hint + width + 1)
        for k in range(lo, hi):
            if k > 0:
                b = (x0 - V[k, 0]) * Nm[k, 0] + (x1 - V[k, 1]) * Nm[k, 1] + (x2 - V[k, 2]) * Nm[k, 2]
                if b < 0.0:
                    continue
            if k < M - 1:
                f = (
                    (x0 - V[k + 1, 0]) * Nm[k + 1, 0]
                    + (x1 - V[k + 1, 1]) * Nm[k + 1, 1]
                    + (x2 - V[k + 1, 2]) * Nm[k + 1, 2]
                )
                if f >= 0.0:
                    continue
            w0 = x0 - V[k, 0]
            w1 = x1 - V[k, 1]
            w2 = x2 - V[k, 2]
            a = w0 * U[k, 0] + w1 * U[k, 1] + w2 * U[k, 2]
            q0 = w0 - a * U[k, 0]
            q1 = w1 - a * U[k, 1]
            q2 = w2 - a * U[k, 2]
            rho = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2)
            if rho < best_rho:
                best, best_rho, best_a = k, rho, a
                p0, p1, p2 = q0, q1, q2
        if best >= 0:
            return best, best_a, best_rho, p0, p1, p2
    # Outside every slab nearby (only far outside the tube): fall back to the nearest piece axis point.
    k = min(max(hint, 0), M - 1)
    w0 = x0 - V[k, 0]
    w1 = x1 - V[k, 1]
    w2 = x2 - V[k, 2]
    a = w0 * U[k, 0] + w1 * U[k, 1] + w2 * U[k, 2]
    q0 = w0 - a * U[k, 0]
    q1 = w1 - a * U[k, 1]
    q2 = w2 - a * U[k, 2]
    return k, a, math.sqrt(q0 * q0 + q1 * q1 + q2 * q2), q0, q1, q2


@numba.njit(cache=True)
def radius_at(k, a, L, R):  # noqa: ANN001, ANN201 - numba kernel
    """Lumen radius in piece k at axial coordinate a (clamped to the piece)."""
    f = min(max(a / L[k], 0.0), 1.0)
    return R[k] + (R[k + 1] - R[k]) * f


@numba.njit(cache=True)
def trace(o0, o1, o2, d0, d1, d2, k, V, Nm, U, L, R, max_pieces):  # noqa: ANN001, ANN201 - numba kernel
    """First wall hit of the unit ray o + t d starting inside piece k: returns (hit, t, cos_incidence)."""
    M = L.shape[0]
    t = 0.0
    inf = 1e300
    for _ in range(max_pieces):
        u0, u1, u2 = U[k, 0], U[k, 1], U[k, 2]
        w0 = o0 - V[k, 0]
        w1 = o1 - V[k, 1]
        w2 = o2 - V[k, 2]
        a0 = w0 * u0 + w1 * u1 + w2 * u2
        ad = d0 * u0 + d1 * u1 + d2 * u2
        q0 = w0 - a0 * u0
        q1 = w1 - a0 * u1
        q2 = w2 - a0 * u2
        e0 = d0 - ad * u0
        e1 = d1 - ad * u1
        e2 = d2 - ad * u2
        g = (R[k + 1] - R[k]) / L[k]
        rr = R[k] + g * a0
        A = e0 * e0 + e1 * e1 + e2 * e2 - g * g * ad * ad
        B = q0 * e0 + q1 * e1 + q2 * e2 - g * ad * rr
        C = q0 * q0 + q1 * q1 + q2 * q2 - rr * rr
        t_wall = inf
        if (A * t + 2.0 * B) * t + C > 0.0:
            t_wall = t  # entered a narrower piece outside its wall: the small ledge between pieces
        elif abs(A) > 1e-12:
            disc = B * B - A * C
            if disc >= 0.0:
                sq = math.sqrt(disc)
                r1 = (-B - sq) / A
                r2 = (-B + sq) / A
                lo = min(r1, r2)
                hi = max(r1, r2)
                if lo > t:
                    t_wall = lo
                elif hi > t:
                    t_wall = hi
        elif abs(B) > 1e-12:
            r1 = -C / (2.0 * B)
            if r1 > t:
                t_wall = r1
        t_front = inf
        den = d0 * Nm[k + 1, 0] + d1 * Nm[k + 1, 1] + d2 * Nm[k + 1, 2]
        if den > 1e-12:
            num = (
                (V[k + 1, 0] - o0) * Nm[k + 1, 0]
                + (V[k + 1, 1] - o1) * Nm[k + 1, 1]
                + (V[k + 1, 2] - o2) * Nm[k + 1, 2]
            )
            t_front = max(num / den, t)
        t_back = inf
        den_b = d0 * Nm[k, 0] + d1 * Nm[k, 1] + d2 * Nm[k, 2]
        if den_b < -1e-12:
            num = (V[k, 0] - o0) * Nm[k, 0] + (V[k, 1] - o1) * Nm[k, 1] + (V[k, 2] - o2) * Nm[k, 2]
            t_back = max(num / den_b, t)
        if t_wall <= t_front and t_wall <= t_back:
            if t_wall >= inf:
                return False, 0.0, 0.0
            p0 = w0 + t_wall * d0
            p1 = w1 + t_wall * d1
            p2 = w2 + t_wall * d2
            a = p0 * u0 + p1 * u1 + p2 * u2
            ra = R[k] + g * a
            n0 = p0 - a * u0 - g * ra * u0
            n1 = p1 - a * u1 - g * ra * u1
            n2 = p2 - a * u2 - g * ra * u2
            nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            c = (d0 * n0 + d1 * n1 + d2 * n2) / nn if nn > 0.0 else 1.0
            return True, t_wall, max(c, 0.0)
        if t_front < t_back:
            t = t_front
            k += 1
            if k >= M:  # the far cap
                return True, t, max(d0 * Nm[M, 0] + d1 * Nm[M, 1] + d2 * Nm[M, 2], 0.0)
        else:
            t = t_back
            k -= 1
            if k < 0:  # the entry cap
                return True, t, max(-(d0 * Nm[0, 0] + d1 * Nm[0, 1] + d2 * Nm[0, 2]), 0.0)
    return False, 0.0, 0.0


@numba.njit(cache=True)
def shade_rays(
    pos, head, up, hint, cam_offset, ray_x, ray_y, exposure2, min_d, max_pieces, V, Nm, U, L, R, out
):  # noqa: ANN001, ANN201, E501
    """Brightness of each camera ray (ray_x, ray_y: image-plane coordinates at unit focal length) into out."""
    h0, h1, h2 = head[0], head[1], head[2]
    u0, u1, u2 = up[0], up[1], up[2]
    r0 = h1 * u2 - h2 * u1
    r1 = h2 * u0 - h0 * u2
    r2 = h0 * u1 - h1 * u0
    o0 = pos[0] + cam_offset * h0
    o1 = pos[1] + cam_offset * h1
    o2 = pos[2] + cam_offset * h2
    k = locate(o0, o1, o2, hint, V, Nm, U, L)[0]
    min_d2 = min_d * min_d
    for j in range(ray_x.shape[0]):
        d0 = h0 + ray_x[j] * r0 + ray_y[j] * u0
        d1 = h1 + ray_x[j] * r1 + ray_y[j] * u1
        d2 = h2 + ray_x[j] * r2 + ray_y[j] * u2
        inv = 1.0 / math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        hit, t, c = trace(o0, o1, o2, d0 * inv, d1 * inv, d2 * inv, k, V, Nm, U, L, R, max_pieces)
        if hit:
            out[j] = min(exposure2 * c / max(t * t, min_d2), 1.0)
        else:
            out[j] = 0.0


@numba.njit(cache=True)
def observe_batch(
    pos,
    head,
    up,
    hint,
    cam_offset,
    ray_x,
    ray_y,
    ray_cell,
    n_cells,
    exposure2,
    min_d,
    max_pieces,
    V,
    Nm,
    U,
    L,
    R,
    obs,
):  # noqa: ANN001, ANN201, E501
    """Grid observation obs (N, n_cells) float32 of N tips: mean ray brightness per cell."""
    n_rays = ray_x.shape[0]
    per_cell = n_rays // n_cells
    buf = np.empty(n_rays)
    for i in range(pos.shape[0]):
        shade_rays(
            pos[i],
            head[i],
            up[i],
            hint[i],
            cam_offset,
            ray_x,
            ray_y,
            exposure2,
            min_d,
            max_pieces,
            V,
            Nm,
            U,
            L,
            R,
            buf,
        )
        for c in range(n_cells):
            obs[i, c] = 0.0
        for j in range(n_rays):
            obs[i, ray_cell[j]] += buf[j]
        for c in range(n_cells):
            obs[i, c] = obs[i, c] / per_cell


def ray_grid(n: int, fov_deg: float) -> tuple[FloatArray, FloatArray]:
    """Image-plane coordinates (n*n,) of an n x n pinhole ray grid, row-major from the top-left pixel."""
    half = math.tan(math.radians(fov_deg) / 2.0)
    c = ((np.arange(n) + 0.5) / n * 2.0 - 1.0) * half
    x = np.tile(c, n)
    y = np.repeat(-c, n)
    return np.ascontiguousarray(x), np.ascontiguousarray(y)


class Camera:
    """The observation camera of one colon: precomputed ray grid and geometry arrays for the kernels."""

    def __init__(self, colon: Colon, config: CameraConfig | None = None) -> None:
        self.colon = colon
        self.config = config or CameraConfig()
        n = self.config.rays_per_cell * GRID_COLS
        self.ray_x, self.ray_y = ray_grid(n, self.config.fov_deg)
        rows = np.arange(n * n) // n // self.config.rays_per_cell
        cols = np.arange(n * n) % n // self.config.rays_per_cell
        self.ray_cell = np.ascontiguousarray(rows * GRID_COLS + cols, dtype=np.int64)
        self.n_cells = GRID_ROWS * GRID_COLS
        self.geometry = (colon.vertices, colon.normals, colon.directions, colon.lengths, colon.radii)

    def observe(
        self, pos: FloatArray, head: FloatArray, up: FloatArray, piece: npt.NDArray[np.int64]
    ) -> npt.NDArray[np.float32]:
        """Grid observations (N, 16) float32 of N tips.

        Args:
            pos: (N, 3) front-sphere centres in mm.
            head: (N, 3) unit headings.
            up: (N, 3) unit camera up vectors (orthogonal to ``head``).
            piece: (N,) tube pieces near the tips (search hints).
        """
        cfg = self.config
        obs = np.empty((pos.shape[0], self.n_cells), dtype=np.float32)
        observe_batch(
            pos,
            head,
            up,
            piece,
            cfg.offset_mm,
            self.ray_x,
            self.ray_y,
            self.ray_cell,
            self.n_cells,
            cfg.exposure_mm**2,
            cfg.min_distance_mm,
            cfg.max_pieces,
            *self.geometry,
            obs,
        )
        return obs

    def image(
        self, pos: FloatArray, head: FloatArray, up: FloatArray, piece: int, size: int | None = None
    ) -> FloatArray:
        """A (size, size) brightness image of one tip, for pictures (top row = camera up)."""
        cfg = self.config
        n = size or cfg.image_px
        rx, ry = ray_grid(n, cfg.fov_deg)
        out = np.empty(n * n)
        shade_rays(
            np.asarray(pos, float),
            np.asarray(head, float),
            np.asarray(up, float),
            int(piece),
            cfg.offset_mm,
            rx,
            ry,
            cfg.exposure_mm**2,
            cfg.min_distance_mm,
            cfg.max_pieces,
            *self.geometry,
            out,
        )
        return out.reshape(n, n)
