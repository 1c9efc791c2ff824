"""Joint limits (paper 3.2.3): an elliptical clamp on swing plus a clamp on twist.

A local rotation is split into a swing, whose axis lies in the joint's XY plane, and a twist
about its forward axis +Z. The swing vector (angle times axis) has an X part (pitch, positive
looks down) and a Y part (heading); it may range inside an ellipse whose pitch semi-axis is the
pitch-down limit when pitching down and the pitch-up limit when pitching up.
"""

from __future__ import annotations

import numpy as np

from gaze import quat
from gaze.quat import EPS, Array

# Columns of a limits array (..., 4), radians, magnitudes.
PITCH_UP, PITCH_DOWN, HEADING, ROLL = range(4)

# Smallest semi-axis: a zero limit still has a defined nearest point on its (flat) ellipse.
MIN_AXIS = 1e-6

NEWTON_STEPS = 6


def swing_twist(q: Array) -> tuple[Array, Array, Array]:
    """Swing vector parts (sx, sy) and twist angle (radians, each `(...)`) of `q` `(..., 4)`."""
    q = np.where(q[..., 3:4] < 0.0, -q, q)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    n = np.sqrt(z * z + w * w)
    has_twist = n > EPS
    tz = np.where(has_twist, z / np.maximum(n, EPS), 0.0)
    tw = np.where(has_twist, w / np.maximum(n, EPS), 1.0)
    ax = x * tw - y * tz
    ay = x * tz + y * tw
    s = np.sqrt(ax * ax + ay * ay)
    phi = 2.0 * np.arctan2(s, n)
    scale = np.where(s > EPS, phi / np.maximum(s, EPS), 2.0)
    return ax * scale, ay * scale, 2.0 * np.arctan2(tz, tw)


def closest_on_ellipse(x: Array, y: Array, a: Array, b: Array) -> tuple[Array, Array]:
    """The point of the ellipse (x/a)^2 + (y/b)^2 = 1 nearest (x, y), for points outside it.

    Solves for the Lagrange parameter t of p = (a^2 x/(t+a^2), b^2 y/(t+b^2)) by Newton's
    method from a lower bound of the root, where the decreasing convex constraint function
    makes the iterates rise monotonically onto the root; on flat ellipses, where they do not
    reach it in NEWTON_STEPS, the point is then brought onto the ellipse along its short axis.
    """
    a = np.maximum(a, MIN_AXIS)
    b = np.maximum(b, MIN_AXIS)
    ax_, by_ = a * np.abs(x), b * np.abs(y)
    a2, b2 = a * a, b * b
    t = np.maximum(np.maximum(ax_ - a2, by_ - b2), 0.0)
    for _ in range(NEWTON_STEPS):
        # With p = 1 / (t + a^2), q = 1 / (t + b^2): u = a|x| p, v = b|y| q,
        # f = u^2 + v^2 - 1, f' = -2 (u^2 p + v^2 q); each temporary reused in place.
        p = t + a2
        np.divide(1.0, p, out=p)
        q = t + b2
        np.divide(1.0, q, out=q)
        uu = ax_ * p
        uu *= uu
        vv = by_ * q
        vv *= vv
        f = uu + vv
        f -= 1.0
        uu *= p
        vv *= q
        uu += vv
        uu *= 2.0  # -f'
        # -f' is 0 only at the centre (inside, so never taken): the floor keeps it finite.
        np.maximum(uu, EPS, out=uu)
        f /= uu
        t += f
    px, py = a2 * x / (t + a2), b2 * y / (t + b2)
    # On ellipses flatter than about 10:1 the steps stop short of the root, leaving p just
    # outside (by up to about 1e-3 rad). From below, |px| <= a and |py| <= b, so its
    # coordinate along the short axis can be clipped onto the ellipse: the limit then holds
    # exactly, with p as near the nearest point as before (measured). Within the steps' reach
    # p is on the ellipse already and the clip changes nothing but rounding.
    room_x = a * np.sqrt(np.maximum(1.0 - (py / b) ** 2, 0.0))
    room_y = b * np.sqrt(np.maximum(1.0 - (px / a) ** 2, 0.0))
    short_x = a <= b
    px = np.where(short_x, np.clip(px, -room_x, room_x), px)
    py = np.where(short_x, py, np.clip(py, -room_y, room_y))
    return px, py


def twist_bound(roll: Array) -> Array:
    """(sin, cos) `(..., 2)` of half the roll limit: the twist clamp's boundary quaternion."""
    # A twist is at most half a turn, so a larger limit is none; capping it there also keeps
    # the half angle within [0, pi/2], where its sine (the clamp compares sines) still grows.
    half = 0.5 * np.minimum(roll, np.pi)
    return np.stack((np.sin(half), np.cos(half)), axis=-1)


def _surely_inside(q: Array, limits: Array, bound: Array) -> Array:
    """True `(...)` where `q` `(..., 4)` (w >= 0) is certainly within its limits; no trigonometry.

    The swing's half angle h has tan h = s / n >= h (s, n the norms of the swing and twist
    parts), so its angle is at most 2 s / n; within the ellipse at that angle means within it.
    The scaled swing axis (u, v) = n (ax, ay) avoids dividing by n. The twist test is exact.
    """
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    n2 = z * z + w * w
    u = x * w - y * z
    v = x * z + y * w
    # The smaller pitch limit on both sides: still conservative, and no np.where.
    a = np.maximum(np.minimum(limits[..., PITCH_DOWN], limits[..., PITCH_UP]), MIN_AXIS)
    b = np.maximum(limits[..., HEADING], MIN_AXIS)
    su, sv = u / a, v / b
    swing_in = 4.0 * (su * su + sv * sv) <= n2 * n2
    sin_r = bound[..., 0]
    return swing_in & (z * z <= sin_r * sin_r * n2)


def _clamp_rows(q: Array, limits: Array, bound: Array) -> Array:
    """`clamp` of rows `q` `(n, 4)` with w >= 0, `limits` `(n, 4)`, `bound` `(n, 2)`."""
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    n = np.sqrt(z * z + w * w)
    inv = np.maximum(n, EPS)
    np.divide(1.0, inv, out=inv)
    tz, tw = z * inv, w * inv
    flat = n <= EPS  # a half turn of pure swing: no twist axis, the identity twist
    if flat.any():
        tz[flat], tw[flat] = 0.0, 1.0
    # With tw >= 0 the twist's half angle grows with |tz|: compare sines, no angles needed.
    sin_r, cos_r = bound[:, 0], bound[:, 1]
    twist_over = np.abs(tz) > sin_r
    ax = x * tw - y * tz
    ay = x * tz + y * tw
    s = np.sqrt(ax * ax + ay * ay)
    scale = np.where(s > EPS, 2.0 * np.arctan2(s, n) / np.maximum(s, EPS), 2.0)
    sx, sy = ax * scale, ay * scale
    a = np.maximum(np.where(sx > 0.0, limits[:, PITCH_DOWN], limits[:, PITCH_UP]), MIN_AXIS)
    b = np.maximum(limits[:, HEADING], MIN_AXIS)
    swing_over = (sx / a) ** 2 + (sy / b) ** 2 > 1.0
    cx, cy = closest_on_ellipse(sx, sy, a, b)
    sx, sy = np.where(swing_over, cx, sx), np.where(swing_over, cy, sy)
    tz = np.where(twist_over, np.copysign(sin_r, tz), tz)
    tw = np.where(twist_over, cos_r, tw)
    phi = np.sqrt(sx * sx + sy * sy)
    k = np.where(phi > EPS, np.sin(0.5 * phi) / np.maximum(phi, EPS), 0.5)
    sa, sb, sc = sx * k, sy * k, np.cos(0.5 * phi)
    out = np.stack((sa * tw + sb * tz, sb * tw - sa * tz, sc * tz, sc * tw), axis=-1)
    inside = ~(swing_over | twist_over)
    return np.where(inside[:, None], q, out)


def clamp(q: Array, limits: Array, bound: Array | None = None) -> Array:
    """Rotations `(..., 4)` held inside `limits` `(..., 4)` = (pitch_up, pitch_down, heading,
    roll) in radians: the swing moved to the nearest point of its ellipse, the twist clipped.

    `bound` is `twist_bound(limits[..., ROLL])`, when the caller has it already. Rotations
    come back with w >= 0; only those a cheap test cannot clear go through the exact
    swing-twist split, and only those that break a limit are rebuilt.
    """
    if bound is None:
        bound = twist_bound(limits[..., ROLL])
    q = q * np.copysign(1.0, q[..., 3:4])
    check = np.flatnonzero(~_surely_inside(q, limits, bound).ravel(order="F"))
    if len(check) == 0:
        return q
    # q is this call's own array: the checked rows go back into it.
    if limits.shape != q.shape:  # (np.broadcast_to costs as much as a dozen array passes)
        limits = np.broadcast_to(limits, q.shape)
    if bound.shape[:-1] != q.shape[:-1]:
        bound = np.broadcast_to(bound, (*q.shape[:-1], 2))
    rows = _clamp_rows(quat.rows(q, check), quat.rows(limits, check), quat.rows(bound, check))
    return quat.set_rows(q, check, rows)
