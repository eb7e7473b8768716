"""Tip motion and wall contact, compiled with numba.

The tip is a rigid capsule: three collision spheres of the capsule radius on its axis (the front one,
whose centre is the tip position, the middle one and the rear one, 11 and 22 mm behind). Each step the
heading frame is rotated by the action, the capsule moves ``speed`` along the new heading, and any sphere
that would leave the lumen (``rho + radius > lumen radius``) or cross the entry cap is projected back
inside by translating the whole capsule. That projection is the wall sliding: the tissue yields, the tip
keeps the tangential part of its motion, and the step counts as one contact.

Actions rotate the (heading ``h``, up ``u``) frame about the camera's own axes, ``right = h x u``:
0 center: none; 1 up: about ``right`` towards ``u``; 2 down: away from ``u``; 3 right: about ``u``
towards ``right``; 4 left: away from ``right``. The frame turns about the front sphere's centre (the
camera end), so on a turn the rear of the capsule swings out by about 1.2 mm per step.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from colonverify.env.render import locate, radius_at

FloatArray = npt.NDArray[np.float64]


@numba.njit(cache=True)
def rotate_frames(head, up, actions, turn):  # noqa: ANN001, ANN201 - numba kernel
    """Rotate the N (heading, up) frames in place by one steering step each (see the module docstring)."""
    c = math.cos(turn)
    s = math.sin(turn)
    for i in range(head.shape[0]):
        a = actions[i]
        h0, h1, h2 = head[i, 0], head[i, 1], head[i, 2]
        u0, u1, u2 = up[i, 0], up[i, 1], up[i, 2]
        if a == 1 or a == 2:
            sg = s if a == 1 else -s
            n0, n1, n2 = c * h0 + sg * u0, c * h1 + sg * u1, c * h2 + sg * u2
            u0, u1, u2 = c * u0 - sg * h0, c * u1 - sg * h1, c * u2 - sg * h2
            h0, h1, h2 = n0, n1, n2
        elif a == 3 or a == 4:
            sg = s if a == 3 else -s
            r0 = h1 * u2 - h2 * u1
            r1 = h2 * u0 - h0 * u2
            r2 = h0 * u1 - h1 * u0
            h0, h1, h2 = c * h0 + sg * r0, c * h1 + sg * r1, c * h2 + sg * r2
        # Re-orthonormalise so rounding never accumulates.
        nh = math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
        h0, h1, h2 = h0 / nh, h1 / nh, h2 / nh
        dot = u0 * h0 + u1 * h1 + u2 * h2
        u0, u1, u2 = u0 - dot * h0, u1 - dot * h1, u2 - dot * h2
        nu = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        head[i, 0], head[i, 1], head[i, 2] = h0, h1, h2
        up[i, 0], up[i, 1], up[i, 2] = u0 / nu, u1 / nu, u2 / nu


@numba.njit(cache=True)
def confine(pos, head, piece, tip_radius, sphere_offsets, passes, V, Nm, U, L, R, S, contact, progress):  # noqa: ANN001, ANN201, E501
    """Project each capsule back inside the lumen; set contact (N,) bool, progress (N,) mm and piece (N,)."""
    M = L.shape[0]
    eps = 1e-6
    for i in range(pos.shape[0]):
        x0, x1, x2 = pos[i, 0], pos[i, 1], pos[i, 2]
        h0, h1, h2 = head[i, 0], head[i, 1], head[i, 2]
        hint = piece[i]
        touched = False
        for sweep in range(passes + 1):
            moved = False
            n_spheres = sphere_offsets.shape[0] if sweep < passes else 1  # last sweep: the front sphere only
            for j in range(n_spheres):
                off = sphere_offsets[j]
                c0, c1, c2 = x0 + off * h0, x1 + off * h1, x2 + off * h2
                k, a, rho, q0, q1, q2 = locate(c0, c1, c2, hint, V, Nm, U, L)
                limit = radius_at(k, a, L, R) - tip_radius
                if rho > limit and rho > 0.0:
                    f = (limit - eps - rho) / rho
                    x0 += f * q0
                    x1 += f * q1
                    x2 += f * q2
                    moved = True
                s = S[k] + a
                if s < tip_radius:  # entry cap
                    x0 += (tip_radius - s) * U[0, 0]
                    x1 += (tip_radius - s) * U[0, 1]
                    x2 += (tip_radius - s) * U[0, 2]
                    moved = True
                elif s > S[M] - tip_radius:  # far cap
                    back = s - (S[M] - tip_radius)
                    x0 -= back * U[M - 1, 0]
                    x1 -= back * U[M - 1, 1]
                    x2 -= back * U[M - 1, 2]
                    moved = True
            touched = touched or moved
            if not moved:
                break
        k, a, rho, q0, q1, q2 = locate(x0, x1, x2, hint, V, Nm, U, L)
        pos[i, 0], pos[i, 1], pos[i, 2] = x0, x1, x2
        piece[i] = k
        contact[i] = touched
        progress[i] = S[k] + min(max(a, 0.0), L[k])


def sphere_offsets(tip_radius: float, tip_length: float, n: int = 3) -> FloatArray:
    """Offsets (mm, along the heading) of the capsule's collision spheres from the front sphere's centre."""
    return np.linspace(0.0, -(tip_length - 2.0 * tip_radius), n)
