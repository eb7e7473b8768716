"""Tip motion and wall contact, compiled with numba.

The tip is a rigid capsule: three collision spheres on its axis (the front one's centre is the tip
position, the others 11 and 22 mm behind). Each step the (heading ``h``, up ``u``) frame turns by the
action about the camera's own axes (``right = h x u``; 0 center, 1 up: towards ``u``, 2 down, 3 right:
towards ``right``, 4 left) around the front sphere, the capsule moves ``speed`` along the new heading, and
any sphere that would leave the lumen or cross a cap is projected back by translating the whole capsule:
the tip slides along the wall, and the step counts as one contact.

Per-tip helpers take scalars and are inlined: a call between compiled functions costs atomic reference
counts per array argument, so those calls happen once per batch.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

from colonverify.env.render import locate, radius_at
from colonverify.env.reward import step_reward

FloatArray = npt.NDArray[np.float64]


@numba.njit(cache=True, inline="always", error_model="numpy")
def rotate_frame(h0, h1, h2, u0, u1, u2, a, c, s):  # noqa: ANN001, ANN201 - numba kernel
    """One (heading, up) frame turned by action ``a`` (c, s: cosine, sine of the turn), re-orthonormalised."""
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
    return h0, h1, h2, u0 / nu, u1 / nu, u2 / nu


@numba.njit(cache=True, error_model="numpy")
def rotate_frames(head, up, actions, turn):  # noqa: ANN001, ANN201 - numba kernel
    """Rotate the N (heading, up) frames in place by one steering step each (see the module docstring)."""
    c = math.cos(turn)
    s = math.sin(turn)
    for i in range(head.shape[0]):
        h0, h1, h2, u0, u1, u2 = rotate_frame(
            head[i, 0], head[i, 1], head[i, 2], up[i, 0], up[i, 1], up[i, 2], actions[i], c, s
        )
        head[i, 0], head[i, 1], head[i, 2] = h0, h1, h2
        up[i, 0], up[i, 1], up[i, 2] = u0, u1, u2


@numba.njit(cache=True, error_model="numpy")
def confine(pos, head, piece, tip_radius, sphere_offsets, passes, geometry, contact, progress):  # noqa: ANN001, ANN201, E501
    """Project each capsule back inside the lumen; set contact (N,) bool, progress (N,) mm and piece (N,).

    ``geometry`` is ``(*Colon.tube, arclength)``.
    """
    V, Nm, U, L, R, S = geometry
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


@numba.njit(cache=True, error_model="numpy")
def advance(actions, state, motion, geometry, book, out):  # noqa: ANN001, ANN201 - numba kernel
    """One step of N tips: steer, move ``speed`` along the heading, confine, and book the step.

    Updates ``state`` = (pos, head, up, piece, progress, steps, contacts, travelled, episode_return,
    episode_cost) in place and writes ``out`` = (reward, cost, contact, reached the end, truncated by the
    step limit with the end not reached), each (N,); ``motion`` = (turn, speed, radius, sphere offsets,
    passes), ``book`` = (goal_s, max_steps, goal_reward, contact_penalty, distance_coef) for
    ``reward.step_reward``. Returns False, and changes nothing, when an action is outside 0..4. Each tip's
    row depends only on that tip's state and action.
    """
    pos, head, up, piece, progress, steps, contacts, travelled, episode_return, episode_cost = state
    turn, speed, tip_radius, sphere_offsets, passes = motion
    goal_s, max_steps, goal_reward, contact_penalty, distance_coef = book
    reward, cost, contact, reached, truncated = out
    for i in range(actions.shape[0]):
        if actions[i] < 0 or actions[i] > 4:
            return False  # nothing changed
    before = pos.copy()
    rotate_frames(head, up, actions, turn)
    for i in range(pos.shape[0]):
        pos[i, 0] += speed * head[i, 0]
        pos[i, 1] += speed * head[i, 1]
        pos[i, 2] += speed * head[i, 2]
    confine(pos, head, piece, tip_radius, sphere_offsets, passes, geometry, contact, progress)
    for i in range(pos.shape[0]):
        m0, m1, m2 = pos[i, 0] - before[i, 0], pos[i, 1] - before[i, 1], pos[i, 2] - before[i, 2]
        travelled[i] += math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        steps[i] += 1
        touched = contact[i]
        contacts[i] += touched
        prog = progress[i]
        end = prog >= goal_s
        r, cst = step_reward(goal_s - prog, touched, end, goal_reward, contact_penalty, distance_coef)
        reward[i] = r
        cost[i] = cst
        reached[i] = end
        truncated[i] = (steps[i] >= max_steps) and not end
        episode_return[i] += r
        episode_cost[i] += cst
    return True


def sphere_offsets(tip_radius: float, tip_length: float, n: int = 3) -> FloatArray:
    """Offsets (mm, along the heading) of the capsule's collision spheres from the front sphere's centre."""
    return np.linspace(0.0, -(tip_length - 2.0 * tip_radius), n)
