"""The wavefront renderer equals a ray-at-a-time walk with ``trace``, bit for bit, in every situation.

The golden rollouts (``test_simulator_golden.py``) cover what policies see; these poses also aim the
camera backwards, across the tube and at both caps, so rays leave the wavefront through the back plane
(finished alone by ``trace_from``), reach the entry and far caps, and run out of ``max_pieces``.
"""

from __future__ import annotations

import numpy as np
import pytest

from colonverify.env.config import CameraConfig
from colonverify.env.geometry import make_colon
from colonverify.env.render import Camera, locate, shade_batch, trace


def _ray_by_ray(camera, pos, head, up):
    """(n_rays,) brightness of one camera from one ``trace`` call per ray (the reference walk)."""
    cfg, colon = camera.config, camera.colon
    geom = (colon.vertices, colon.normals, colon.directions, colon.lengths, colon.radii)
    right = np.cross(head, up)
    o = pos + cfg.offset_mm * head
    k = locate(o[0], o[1], o[2], int(colon.locate(pos[None])[0][0]), *geom[:4])[0]
    out = np.empty(camera.ray_x.shape[0])
    for j, (x, y) in enumerate(zip(camera.ray_x, camera.ray_y)):
        d = head + x * right + y * up
        d = d * (1.0 / np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]))
        hit, t, c = trace(o[0], o[1], o[2], d[0], d[1], d[2], k, *geom, cfg.max_pieces)
        out[j] = min(cfg.exposure_mm**2 * c / max(t * t, cfg.min_distance_mm**2), 1.0) if hit else 0.0
    return out


def _poses(colon, rng, n, s_range):
    s = rng.uniform(*s_range, n)
    centre, tangent = colon.point_at(s), colon.tangent_at(s)
    radial = rng.normal(size=(n, 3))
    radial -= np.sum(radial * tangent, axis=1, keepdims=True) * tangent
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    pos = centre + radial * rng.uniform(0.0, 0.6, (n, 1)) * colon.radius_at(s)[:, None]
    head = rng.normal(size=(n, 3))  # any direction, backwards included
    head /= np.linalg.norm(head, axis=1, keepdims=True)
    up = np.cross(head, rng.normal(size=(n, 3)))
    up /= np.linalg.norm(up, axis=1, keepdims=True)
    return pos, head, up


@pytest.mark.parametrize(
    "name, s_range, max_pieces",
    [
        ("colon3", (30.0, 1100.0), 80),  # anywhere, any direction
        ("colon0", (10.0, 30.0), 80),  # at the entry cap
        ("colon0", (700.0, 890.0), 80),  # in the extension past the goal, near the far cap
        ("colon1", (30.0, 800.0), 3),  # rays that run out of pieces
    ],
)
def test_wavefront_equals_ray_by_ray(name, s_range, max_pieces):
    colon = make_colon(name)
    camera = Camera(colon, CameraConfig(max_pieces=max_pieces))
    pos, head, up = _poses(colon, np.random.default_rng(3), 40, s_range)
    piece = colon.locate(pos)[0]
    rays = np.empty((len(pos), camera.ray_x.shape[0]))
    cfg = camera.config
    shade_batch(
        pos,
        head,
        up,
        piece,
        cfg.offset_mm,
        camera.ray_x,
        camera.ray_y,
        cfg.exposure_mm**2,
        cfg.min_distance_mm,
        cfg.max_pieces,
        *camera.geometry,
        rays,
    )
    for i in range(len(pos)):
        expected = _ray_by_ray(camera, pos[i], head[i], up[i])
        np.testing.assert_array_equal(rays[i], expected, err_msg=f"pose {i}")
    assert (rays == 1.0).any() and ((rays > 0.0) & (rays < 1.0)).any()
    assert (rays == 0.0).any() == (max_pieces == 3)
