"""The endoscope camera: analytic ray-tube intersection and Lambertian shading, compiled with numba.

A ray walks piece to piece, leaving each through the cone wall (a hit: one quadratic) or a mitre plane.
The light is at the camera: a wall point at distance ``d`` seen at incidence ``theta`` has brightness
``min(1, (exposure_mm / d)^2 cos(theta))``; a ray that meets no wall within ``max_pieces`` is dark. The
n x n observation is the mean brightness per cell, row-major from the top-left, "up" the camera's up.
``shade_batch`` advances a frame's rays as a vectorised wavefront; ray by ray it evaluates the same
floating-point expressions as the one-ray walk ``trace`` (no fastmath), so observations are bit-identical
(``tests/env/test_render_wavefront.py``, ``tests/env/test_simulator_golden.py``). Per-ray helpers are
inlined: a call between compiled functions costs atomic reference counts per array argument.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from colonverify.env.config import CameraConfig
from colonverify.env.geometry import Colon
from colonverify.observation import GRID

FloatArray = npt.NDArray[np.float64]


@numba.njit(cache=True, inline="always", error_model="numpy")
def axis_offset(x0, x1, x2, k, V, U):  # noqa: ANN001, ANN201 - numba kernel
    """Point x against piece k's axis: (axial coordinate a, w = x - vertex k, q = w - a u)."""
    w0 = x0 - V[k, 0]
    w1 = x1 - V[k, 1]
    w2 = x2 - V[k, 2]
    a = w0 * U[k, 0] + w1 * U[k, 1] + w2 * U[k, 2]
    q0 = w0 - a * U[k, 0]
    q1 = w1 - a * U[k, 1]
    q2 = w2 - a * U[k, 2]
    return a, w0, w1, w2, q0, q1, q2


@numba.njit(cache=True, inline="always", error_model="numpy")
def locate(x0, x1, x2, hint, V, Nm, U, L):  # noqa: ANN001, ANN201 - numba kernel
    """Piece holding point x near piece ``hint``: returns (piece, axial coordinate, rho, perp vector)."""
    M = L.shape[0]
    best = -1
    best_rho = 1e300
    best_a = 0.0
    p0 = p1 = p2 = 0.0
    for sweep in range(2):  # spelled out, not axis_offset: inlined in this loop it slows confine down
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


@numba.njit(cache=True, inline="always", error_model="numpy")
def radius_at(k, a, L, R):  # noqa: ANN001, ANN201 - numba kernel
    """Lumen radius in piece k at axial coordinate a (clamped to the piece)."""
    f = min(max(a / L[k], 0.0), 1.0)
    return R[k] + (R[k + 1] - R[k]) * f


@numba.njit(cache=True, inline="always", error_model="numpy")
def trace_from(o0, o1, o2, d0, d1, d2, k, t, n_pieces, V, Nm, U, L, R, G):  # noqa: ANN001, ANN201 - kernel
    """Continue the unit ray o + t d from distance ``t`` in piece ``k`` for at most ``n_pieces`` pieces.

    Returns (hit, t, cos_incidence); ``G`` holds the pieces' radius slopes (``Colon.slopes``).
    """
    M = L.shape[0]
    inf = 1e300
    for _ in range(n_pieces):
        u0, u1, u2 = U[k, 0], U[k, 1], U[k, 2]
        a0, w0, w1, w2, q0, q1, q2 = axis_offset(o0, o1, o2, k, V, U)
        ad = d0 * u0 + d1 * u1 + d2 * u2
        e0 = d0 - ad * u0
        e1 = d1 - ad * u1
        e2 = d2 - ad * u2
        g = G[k]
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
        f0, f1, f2 = Nm[k + 1, 0], Nm[k + 1, 1], Nm[k + 1, 2]
        den = d0 * f0 + d1 * f1 + d2 * f2
        if den > 1e-12:
            num = (V[k + 1, 0] - o0) * f0 + (V[k + 1, 1] - o1) * f1 + (V[k + 1, 2] - o2) * f2
            t_front = max(num / den, t)
        t_back = inf
        den_b = d0 * Nm[k, 0] + d1 * Nm[k, 1] + d2 * Nm[k, 2]
        if den_b < -1e-12:
            num = (V[k, 0] - o0) * Nm[k, 0] + (V[k, 1] - o1) * Nm[k, 1] + (V[k, 2] - o2) * Nm[k, 2]
            t_back = max(num / den_b, t)
        if t_wall <= t_front and t_wall <= t_back:
            if t_wall >= inf:
                return False, 0.0, 0.0
            return True, t_wall, wall_cosine(w0, w1, w2, d0, d1, d2, t_wall, u0, u1, u2, R[k], g)
        if t_front < t_back:
            t = t_front
            k += 1
            if k >= M:  # the far cap
                return True, t, max(den, 0.0)
        else:
            t = t_back
            k -= 1
            if k < 0:  # the entry cap
                return True, t, max(-den_b, 0.0)
    return False, 0.0, 0.0


@numba.njit(cache=True, inline="always", error_model="numpy")
def wall_cosine(w0, w1, w2, d0, d1, d2, t, u0, u1, u2, r0, g):  # noqa: ANN001, ANN201 - numba kernel
    """cos(incidence) of a wall hit at o + t d in a piece (w = o - its first vertex, u axis, r0, g slope)."""
    p0 = w0 + t * d0
    p1 = w1 + t * d1
    p2 = w2 + t * d2
    a = p0 * u0 + p1 * u1 + p2 * u2
    ra = r0 + g * a
    n0 = p0 - a * u0 - g * ra * u0
    n1 = p1 - a * u1 - g * ra * u1
    n2 = p2 - a * u2 - g * ra * u2
    nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    c = (d0 * n0 + d1 * n1 + d2 * n2) / nn if nn > 0.0 else 1.0
    return max(c, 0.0)


@numba.njit(cache=True)
def trace(o0, o1, o2, d0, d1, d2, k, V, Nm, U, L, R, max_pieces):  # noqa: ANN001, ANN201 - numba kernel
    """First wall hit of the unit ray o + t d starting inside piece k: returns (hit, t, cos_incidence)."""
    G = (R[1:] - R[:-1]) / L
    return trace_from(o0, o1, o2, d0, d1, d2, k, 0.0, max_pieces, V, Nm, U, L, R, G)


@numba.njit(cache=True, inline="always", error_model="numpy")
def brightness(hit, t, c, exposure2, min_d2):  # noqa: ANN001, ANN201 - numba kernel
    """Shaded brightness of a ray that met the wall at distance t with cos(incidence) c (0 if no hit)."""
    if hit:
        return min(exposure2 * c / max(t * t, min_d2), 1.0)
    return 0.0


# Outcomes of one ray in one piece of the wavefront: on into the next piece, meets the wall, meets nothing
# within reach, or (through the back plane, or a degenerate quadratic) finished alone by ``trace_from``.
ON, WALL, DARK, ALONE = 0, 1, 2, 3


@numba.njit(cache=True, inline="always", error_model="numpy")
def wavefront_lane(d0, d1, d2, t, u0, u1, u2, q0, q1, q2, g, rr, C, f0, f1, f2, num_f, b0, b1, b2, num_b):  # noqa: ANN001, ANN201, E501
    """One ray's step through one piece: (outcome, distance), the expressions of ``trace_from``.

    The distance is where the ray hits the wall (``WALL``) or enters the next piece (``ON``), or for
    ``ALONE`` its ``t`` on entering this piece. Every branch is a select, so a loop over rays vectorises.
    """
    inf = 1e300
    ad = d0 * u0 + d1 * u1 + d2 * u2
    e0 = d0 - ad * u0
    e1 = d1 - ad * u1
    e2 = d2 - ad * u2
    A = e0 * e0 + e1 * e1 + e2 * e2 - g * g * ad * ad
    B = q0 * e0 + q1 * e1 + q2 * e2 - g * ad * rr
    disc = B * B - A * C
    sq = math.sqrt(disc if disc >= 0.0 else 0.0)
    root_a = (-B - sq) / A
    root_b = (-B + sq) / A
    lo = min(root_a, root_b)
    hi = max(root_a, root_b)
    t_wall = lo if lo > t else (hi if hi > t else inf)
    t_wall = t_wall if disc >= 0.0 else inf
    ledge = (A * t + 2.0 * B) * t + C > 0.0
    t_wall = t if ledge else t_wall
    den = d0 * f0 + d1 * f1 + d2 * f2
    t_front = max(num_f / den, t) if den > 1e-12 else inf
    den_b = d0 * b0 + d1 * b1 + d2 * b2
    t_back = max(num_b / den_b, t) if den_b < -1e-12 else inf
    wall = (t_wall <= t_front) & (t_wall <= t_back)
    outcome = (WALL if t_wall < inf else DARK) if wall else (ON if t_front < t_back else ALONE)
    outcome = outcome if (ledge | (abs(A) > 1e-12)) else ALONE  # |A| ~ 0: the linear case, left to trace_from
    reached = t_wall if wall else t_front
    return outcome, (t if outcome == ALONE else reached)  # ALONE restarts this piece from t


@numba.njit(cache=True, inline="always", error_model="numpy")
def camera_rays(i, pos, head, up, cam_offset, ray_x, ray_y, D0, D1, D2, T, ID):  # noqa: ANN001, ANN201, E501
    """Start tip i's rays (unit directions D0..D2, T = 0, ID the ray index); returns its camera position."""
    h0, h1, h2 = head[i, 0], head[i, 1], head[i, 2]
    v0, v1, v2 = up[i, 0], up[i, 1], up[i, 2]
    r0 = h1 * v2 - h2 * v1
    r1 = h2 * v0 - h0 * v2
    r2 = h0 * v1 - h1 * v0
    for j in range(ray_x.shape[0]):
        d0 = h0 + ray_x[j] * r0 + ray_y[j] * v0
        d1 = h1 + ray_x[j] * r1 + ray_y[j] * v1
        d2 = h2 + ray_x[j] * r2 + ray_y[j] * v2
        inv = 1.0 / math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        D0[j] = d0 * inv
        D1[j] = d1 * inv
        D2[j] = d2 * inv
        T[j] = 0.0
        ID[j] = j
    return pos[i, 0] + cam_offset * h0, pos[i, 1] + cam_offset * h1, pos[i, 2] + cam_offset * h2


@numba.njit(cache=True, error_model="numpy")
def shade_batch(
    pos, head, up, hint, cam_offset, ray_x, ray_y, exposure2, min_d, max_pieces, V, Nm, U, L, R, G, out
):  # noqa: ANN001, ANN201, E501
    """Brightness out (N, n_rays) of N tips' camera rays (ray_x, ray_y: image plane at unit focal length).

    Per tip the live rays (directions ``D0..D2``, distance ``T``, index ``ID``) advance as a wavefront,
    compacted after each pass; ``ST`` / ``TN`` receive each one's outcome and distance in the pass's piece
    (``wavefront_lane``). Rays that go ``ALONE`` are queued in ``E*`` and finished by ``trace_from``.
    """
    M = L.shape[0]
    n_rays = ray_x.shape[0]
    min_d2 = min_d * min_d
    rays = np.empty((9, n_rays))
    D0, D1, D2, T, TN = rays[0], rays[1], rays[2], rays[3], rays[4]
    E0, E1, E2, ET = rays[5], rays[6], rays[7], rays[8]
    slots = np.empty((5, n_rays), dtype=np.int64)
    ST, ID, EJ, EK, EN = slots[0], slots[1], slots[2], slots[3], slots[4]
    for i in range(pos.shape[0]):
        o0, o1, o2 = camera_rays(i, pos, head, up, cam_offset, ray_x, ray_y, D0, D1, D2, T, ID)
        k = locate(o0, o1, o2, hint[i], V, Nm, U, L)[0]
        n_live = n_rays
        n_alone = 0
        for step in range(max_pieces):
            if n_live == 0:
                break
            # What depends on the camera and the piece only, shared by every ray of the pass.
            u0, u1, u2 = U[k, 0], U[k, 1], U[k, 2]
            a0, w0, w1, w2, q0, q1, q2 = axis_offset(o0, o1, o2, k, V, U)
            g = G[k]
            rr = R[k] + g * a0
            C = q0 * q0 + q1 * q1 + q2 * q2 - rr * rr
            f0, f1, f2 = Nm[k + 1, 0], Nm[k + 1, 1], Nm[k + 1, 2]
            b0, b1, b2 = Nm[k, 0], Nm[k, 1], Nm[k, 2]
            num_f = (V[k + 1, 0] - o0) * f0 + (V[k + 1, 1] - o1) * f1 + (V[k + 1, 2] - o2) * f2
            num_b = (V[k, 0] - o0) * b0 + (V[k, 1] - o1) * b1 + (V[k, 2] - o2) * b2
            n_on = 0
            for m in range(n_live):  # vectorised (AVX2: 4 rays per instruction)
                ST[m], TN[m] = wavefront_lane(
                    D0[m], D1[m], D2[m], T[m], u0, u1, u2, q0, q1, q2, g, rr, C,
                    f0, f1, f2, num_f, b0, b1, b2, num_b,
                )  # fmt: skip
                n_on += ST[m] == ON
            far_cap = k + 1 >= M
            if n_on == n_live and not far_cap:  # every ray goes on (a third of the passes down a lumen)
                T, TN = TN, T
                k += 1
                continue
            n_keep = 0
            for m in range(n_live):
                st, j = ST[m], ID[m]
                d0, d1, d2 = D0[m], D1[m], D2[m]
                if st == WALL:
                    c = wall_cosine(w0, w1, w2, d0, d1, d2, TN[m], u0, u1, u2, R[k], g)
                    out[i, j] = brightness(True, TN[m], c, exposure2, min_d2)
                elif st == ON:
                    if far_cap:
                        c = max(d0 * f0 + d1 * f1 + d2 * f2, 0.0)
                        out[i, j] = brightness(True, TN[m], c, exposure2, min_d2)
                        st = WALL
                elif st == DARK:
                    out[i, j] = 0.0
                else:
                    EJ[n_alone], EK[n_alone], EN[n_alone] = j, k, max_pieces - step
                    E0[n_alone], E1[n_alone], E2[n_alone], ET[n_alone] = d0, d1, d2, TN[m]
                    n_alone += 1
                # Compaction without a branch: every ray is copied, only live ones advance the slot.
                ID[n_keep] = j
                D0[n_keep] = d0
                D1[n_keep] = d1
                D2[n_keep] = d2
                T[n_keep] = TN[m]
                n_keep += st == ON
            n_live = n_keep
            k += 1
        for m in range(n_live):  # still going after max_pieces pieces: dark
            out[i, ID[m]] = 0.0
        for m in range(n_alone):
            hit, th, c = trace_from(o0, o1, o2, E0[m], E1[m], E2[m], EK[m], ET[m], EN[m], V, Nm, U, L, R, G)
            out[i, EJ[m]] = brightness(hit, th, c, exposure2, min_d2)


@numba.njit(cache=True, error_model="numpy")
def observe_batch(
    pos,
    head,
    up,
    hint,
    ray_cell,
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
    G,
    obs,
):  # noqa: ANN001, ANN201, E501
    """Grid observation obs (N, n_cells) float32 of N tips: mean ray brightness per cell (ray_cell)."""
    n_rays = ray_x.shape[0]
    n_cells = obs.shape[1]
    per_cell = n_rays // n_cells
    buf = np.empty((pos.shape[0], n_rays))
    shade_batch(
        pos, head, up, hint, cam_offset, ray_x, ray_y, exposure2, min_d, max_pieces, V, Nm, U, L, R, G, buf
    )
    for i in range(pos.shape[0]):
        for c in range(n_cells):
            obs[i, c] = 0.0
        for j in range(n_rays):  # accumulated in float32, ray by ray, as the observation always was
            obs[i, ray_cell[j]] += buf[i, j]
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
    """The observation camera of one colon (``grid x grid`` cells): its ray grid and the kernels' arrays."""

    def __init__(self, colon: Colon, config: CameraConfig | None = None, grid: int = GRID) -> None:
        self.colon = colon
        self.config = config or CameraConfig()
        self.grid = int(grid)
        n = self.config.rays_per_cell * self.grid
        self.ray_x, self.ray_y = ray_grid(n, self.config.fov_deg)
        rows = np.arange(n * n) // n // self.config.rays_per_cell
        cols = np.arange(n * n) % n // self.config.rays_per_cell
        self.ray_cell = np.ascontiguousarray(rows * self.grid + cols, dtype=np.int64)
        self.geometry = (*colon.tube, colon.slopes)
        cfg = self.config
        self._shading = (cfg.exposure_mm**2, cfg.min_distance_mm, cfg.max_pieces, *self.geometry)
        """The kernels' arguments after the ray grid: exposure^2, min distance, max pieces, geometry."""

    def observe(
        self, pos: FloatArray, head: FloatArray, up: FloatArray, piece: npt.NDArray[np.int64]
    ) -> npt.NDArray[np.float32]:
        """Grid observations (N, grid * grid) float32 of N tips.

        Args:
            pos: (N, 3) front-sphere centres in mm.
            head: (N, 3) unit headings.
            up: (N, 3) unit camera up vectors (orthogonal to ``head``).
            piece: (N,) tube pieces near the tips (search hints).
        """
        obs = np.empty((pos.shape[0], self.grid * self.grid), dtype=np.float32)
        offset = self.config.offset_mm
        observe_batch(
            pos, head, up, piece, self.ray_cell, offset, self.ray_x, self.ray_y, *self._shading, obs
        )
        return obs

    def image(
        self, pos: FloatArray, head: FloatArray, up: FloatArray, piece: int, size: int | None = None
    ) -> FloatArray:
        """A (size, size) brightness image of one tip, for pictures (top row = camera up)."""
        n = size or self.config.image_px
        rx, ry = ray_grid(n, self.config.fov_deg)
        out = np.empty((1, n * n))
        p, h, u = (np.asarray(v, float)[None] for v in (pos, head, up))
        shade_batch(p, h, u, np.array([int(piece)]), self.config.offset_mm, rx, ry, *self._shading, out)
        return out.reshape(n, n)
