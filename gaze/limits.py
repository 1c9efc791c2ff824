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
# In float32, the engine's precision, ellipses up to ROUND_RATIO:1 (the default limits are at
# most 2.5:1) need fewer: from the start below, ROUND_STEPS leave the point as near the
# converged one as NEWTON_STEPS did from the older start (measured: p99 under 1e-6 rad, float32
# rounding near the axes; test_gaze_solver); flatter ones get all NEWTON_STEPS.
ROUND_STEPS = 4
ROUND_RATIO = 2.5


def swing_twist(q: Array) -> tuple[Array, Array, Array]:
    """Swing vector parts (sx, sy) and twist angle (radians, each `(...)`) of `q` `(..., 4)`."""
    q = np.where(q[..., 3:4] < 0.0, -q, q)
    sx, sy, tz, tw = _split(q[..., 0], q[..., 1], q[..., 2], q[..., 3])
    return sx, sy, 2.0 * np.arctan2(tz, tw)


def _split(x: Array, y: Array, z: Array, w: Array) -> tuple[Array, Array, Array, Array]:
    """The swing vector (sx, sy) and the unit twist (tz, tw) of rotations (x, y, z, w), w >= 0.

    With s = |(x, y)| and n = |(z, w)| the twist is (z, w) / n, the identity where n vanishes
    (a half turn of pure swing); the swing's axis is (x, y) turned back out of the twist,
    (x tw - y tz, x tz + y tw), of length s, and the swing vector scales it to the swing
    angle 2 atan2(s, n).
    """
    s = np.sqrt(x * x + y * y)
    n = np.sqrt(z * z + w * w)
    has_twist = n > _EPS
    inv_n = quat.ONE / np.maximum(n, _EPS)
    tz = np.where(has_twist, z * inv_n, quat.ZERO)
    tw = np.where(has_twist, w * inv_n, quat.ONE)
    scale = np.where(s > _EPS, quat.TWO * np.arctan2(s, n) / np.maximum(s, _EPS), quat.TWO)
    return (x * tw - y * tz) * scale, (x * tz + y * tw) * scale, tz, tw


def closest_on_ellipse(x: Array, y: Array, a: Array, b: Array) -> tuple[Array, Array]:
    """The point of the ellipse (x/a)^2 + (y/b)^2 = 1 nearest (x, y), for points outside it.

    Solves for the Lagrange parameter t of p = (a^2 x/(t+a^2), b^2 y/(t+b^2)) by Newton's
    method from a lower bound of the root, where the decreasing convex constraint function
    makes the iterates rise monotonically onto the root (NEWTON_STEPS of them; ROUND_STEPS for
    float32 on ellipses up to ROUND_RATIO:1); on flatter ellipses, where they may stop short
    of it, the point is then brought onto the ellipse along its short axis. Every row's steps
    depend on its own ellipse alone, so no row's result depends on the others.
    The two coordinates go stacked `(2, ...)` through one call each; the few rows a clamp
    checks make this loop a matter of calls, and operands that are arrays (no Python floats,
    no writing in place) make each call cheapest.
    """
    x, y, a, b = (np.asarray(v) for v in (x, y, a, b))
    if not x.shape == y.shape == a.shape == b.shape:
        x, y, a, b = np.broadcast_arrays(x, y, a, b)
    ab = np.maximum(np.array((a, b)), _MIN_AXIS)  # (np.stack costs four times as much)
    xy = np.array((x, y))
    ab2 = ab * ab
    axby = ab * np.abs(xy)
    # Two lower bounds of the root: either term of f + 1 alone is 1 at t = a|x| - a^2; and
    # while t <= a d - a^2 and t <= b d - b^2 (d = |(x, y)|) the terms are at least x^2/d^2
    # and y^2/d^2, which sum to 1. The second is the closer off the axes.
    alone = axby - ab2
    square = xy * xy
    shares = ab * np.sqrt(square[0] + square[1]) - ab2
    t = np.maximum(np.maximum(alone[0], alone[1]), np.minimum(shares[0], shares[1]))
    t = np.maximum(t, quat.ZERO)
    flat = (np.maximum(ab[0], ab[1]) > _ROUND_RATIO * np.minimum(ab[0], ab[1])).nonzero()[0]
    if xy.dtype == np.float32:
        t = _newton(t, ab2, axby, ROUND_STEPS)
        if len(flat):
            t[flat] = _newton(t[flat], ab2[:, flat], axby[:, flat], NEWTON_STEPS - ROUND_STEPS)
    else:
        t = _newton(t, ab2, axby, NEWTON_STEPS)
    p = ab2 * xy / (t + ab2)
    if len(flat):
        p[:, flat] = _onto_short_axis(p[:, flat], ab[:, flat])
    return p[0], p[1]


def _onto_short_axis(p: Array, ab: Array) -> Array:
    """Points `p` `(2, n)` just outside their ellipses `ab` `(2, n)` moved onto them along
    the short axis.

    On ellipses flatter than about 10:1 the steps stop short of the root, leaving p just
    outside (by up to about 1e-3 rad). From below, |px| <= a and |py| <= b, so its coordinate
    along the short axis can be clipped onto the ellipse: the limit then holds exactly, with p
    as near the nearest point as before (measured). On rounder ellipses the steps reach the
    root, p is on the ellipse to rounding, and the clip moves it by rounding at most.
    """
    other = p[::-1] / ab[::-1]
    room = ab * np.sqrt(np.maximum(quat.ONE - other * other, quat.ZERO))
    short_x = ab[0] <= ab[1]
    return np.where(np.array((short_x, ~short_x)), np.minimum(np.maximum(p, -room), room), p)


def _newton(t: Array, ab2: Array, axby: Array, steps: int) -> Array:
    """`steps` Newton steps `(n,)` on f(t) = u^2 + v^2 - 1 from `t`, with `ab2` = (a^2, b^2)
    and `axby` = (a|x|, b|y|) stacked `(2, n)`."""
    for _ in range(steps):
        # With p = 1 / (t + a^2), q = 1 / (t + b^2): u = a|x| p, v = b|y| q,
        # f = u^2 + v^2 - 1, f' = -2 (u^2 p + v^2 q).
        pq = np.reciprocal(t + ab2)
        uv = axby * pq
        uv = uv * uv
        f = uv[0] + uv[1] - quat.ONE
        slope = uv * pq
        # -f' is 0 only at the centre (inside, so never taken): the floor keeps it finite.
        slope = np.maximum(slope[0] + slope[1], _EPS)
        t = t + quat.HALF * f / slope
    return t


# More constants as 0-d float32 arrays, as quat.ZERO ... quat.TWO (cheaper operands).
_FOUR = np.array(4.0, dtype=np.float32)
_EPS = np.array(EPS, dtype=np.float32)
_MIN_AXIS = np.array(MIN_AXIS, dtype=np.float32)
_ROUND_RATIO = np.array(ROUND_RATIO, dtype=np.float32)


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
    The scaled swing axis (u, v) = n (ax, ay) avoids dividing by n, and vanishes with n for a
    half turn of pure swing (z = w = 0): the comparison is strict so that one is never cleared.
    The twist test is exact.
    """
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    n2 = z * z + w * w
    u = x * w - y * z
    v = x * z + y * w
    # The smaller pitch limit on both sides: still conservative, and no np.where.
    a = np.maximum(np.minimum(limits[..., PITCH_DOWN], limits[..., PITCH_UP]), _MIN_AXIS)
    b = np.maximum(limits[..., HEADING], _MIN_AXIS)
    su, sv = u / a, v / b
    swing_in = _FOUR * (su * su + sv * sv) < n2 * n2
    sin_r = bound[..., 0]
    return swing_in & (z * z <= sin_r * sin_r * n2)


def _clamp_rows(q: Array, limits: Array, bound: Array) -> Array:
    """`clamp` of rows `q` `(n, 4)` with w >= 0, `limits` `(n, 4)`, `bound` `(n, 2)`.

    The rotation is split into swing and twist (`_split`), each is held to its limit, and the
    rotation is rebuilt as q = (k (sx tw + sy tz), k (sy tw - sx tz), c tz, c tw), with phi
    the swing angle |(sx, sy)|, c = cos(phi / 2) and k = sin(phi / 2) / phi (the swing turned
    back into the twist, after it).
    """
    x, y, z, w = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    sx, sy, tz, tw = _split(x, y, z, w)
    # With tw >= 0 the twist's half angle grows with |tz|: compare sines, no angles needed.
    bound = bound.astype(q.dtype, copy=False)
    sin_r = bound[:, 0]
    twist_over = np.abs(tz) > sin_r
    tz = np.where(twist_over, np.copysign(sin_r, tz), tz)  # the nearer bound
    tw = np.where(twist_over, bound[:, 1], tw)
    a = np.maximum(np.where(sx > quat.ZERO, limits[:, PITCH_DOWN], limits[:, PITCH_UP]), _MIN_AXIS)
    b = np.maximum(limits[:, HEADING], _MIN_AXIS)
    u, v = sx / a, sy / b
    swing_over = u * u + v * v > quat.ONE
    cx, cy = closest_on_ellipse(sx, sy, a, b)
    sx = np.where(swing_over, cx, sx)
    sy = np.where(swing_over, cy, sy)
    phi = np.sqrt(sx * sx + sy * sy)
    half = quat.HALF * phi
    # sin(phi / 2) / phi, which tends to 1/2; below EPS the swing's part is under EPS / 2
    # either way, so the floor needs no branch.
    k = np.sin(half) / np.maximum(phi, _EPS)
    c = np.cos(half)
    out = quat.empty((len(q),), dtype=q.dtype)
    out[:, 0] = k * (sx * tw + sy * tz)
    out[:, 1] = k * (sy * tw - sx * tz)
    out[:, 2] = c * tz
    out[:, 3] = c * tw
    # Rows within both limits come back as they came, not rebuilt (no rounding drift).
    np.copyto(out, q, where=~(swing_over | twist_over)[:, None])
    return out


def clamp(q: Array, limits: Array, bound: Array | None = None) -> Array:
    """Rotations `(..., 4)` held inside `limits` `(..., 4)` = (pitch_up, pitch_down, heading,
    roll) in radians: the swing moved to the nearest point of its ellipse, the twist clipped.

    `bound` is `twist_bound(limits[..., ROLL])`, when the caller has it already. Rotations
    come back with w >= 0, in a new array; only those a cheap test cannot clear go through
    the exact swing-twist split, and only those that break a limit are rebuilt.
    """
    q = np.asarray(q)
    if q.dtype not in (np.float32, np.float64):
        q = q.astype(np.float64)
    if bound is None:
        bound = twist_bound(limits[..., ROLL])
    q = q * np.copysign(quat.ONE, q[..., 3:4])  # w >= 0, and this call's own array
    check = (~_surely_inside(q, limits, bound)).ravel(order="F").nonzero()[0]
    if len(check) == 0:
        return q
    if limits.shape != q.shape:  # (np.broadcast_to costs as much as a dozen array passes)
        limits = np.broadcast_to(limits, q.shape)
    if bound.shape[:-1] != q.shape[:-1]:
        bound = np.broadcast_to(bound, (*q.shape[:-1], 2))
    rows = _clamp_rows(*(quat.rows(a, check) for a in (q, limits, bound)))
    return quat.set_rows(q, check, rows)
