"""A joint's motion toward its goal: task weight, bias, limits, speed, smoothing (paper 3.2.1-5).

Arrays are `(..., 4)` aligned local rotations; weights, speeds and smoothing `(...)`.
"""

from __future__ import annotations

import numpy as np

from gaze import quat
from gaze.limits import clamp
from gaze.quat import Array

# SmartBody's smoothing factors are defined per frame at this rate (SMOOTH_RATE_REF).
SMOOTH_RATE_REF = 30.0


def weighted_goal(
    ray: Array,
    offset: Array | None,
    weight: Array,
    bias: Array | None,
    limits: Array,
    bound: Array | None = None,
) -> Array:
    """The joint's goal: its share `weight` of the averted aim, then its bias, within limits.

    The bias is applied after the task weight, so a joint's posture is offset by its full bias
    while the joints above it (and the eyes) still take up the aim. None stands for no offset
    or no bias. The share is taken by approximate slerp from the identity.
    """
    if offset is None:
        q = ray  # a shortest arc: w >= 0 already
    else:
        q = quat.mul(ray, offset)
        q = np.where(q[..., 3:4] < 0.0, -q, q)
    q = quat.fast_power(q, weight)
    if bias is not None:
        q = quat.mul(q, bias)
    return clamp(q, limits, bound)


def smoothing_step(keep: Array, dt: float) -> Array:
    """The fraction of the remaining way covered in one tick of `dt` seconds.

    SmartBody: s = 0.01 + 0.99 (1 - keep^(30 dt)); here exactly 1 - keep^(30 dt), so any
    frame rate decays at the same rate per second (the floor lives in the keep cap instead).
    """
    return 1.0 - np.power(keep, SMOOTH_RATE_REF * dt)


def step_bound(speed: Array, dt: float) -> Array:
    """(cos, sin) `(..., 2)` of half the angle a joint may turn in one tick."""
    half = np.minimum(0.5 * speed * dt, 0.5 * np.pi)
    return np.stack((np.cos(half), np.sin(half)), axis=-1)


def _toward(a: Array, b: Array, d: Array, bound: Array) -> Array:
    """`a` turned toward `b` (sign-aligned, 4-D dot `d`) by exactly the bounded step."""
    p = b - d[..., None] * a
    p /= np.maximum(np.sqrt(quat.dot(p, p)), quat.EPS)[..., None]
    return bound[..., 0:1] * a + bound[..., 1:2] * p


def _limit_step(a: Array, b: Array, bound: Array) -> Array:
    """`b`, or the point at most one bounded step from `a` on the way to it."""
    d = quat.dot(a, b)
    b = np.where((d < 0.0)[..., None], -b, b)
    d = np.abs(d)
    over = np.flatnonzero((d < bound[..., 0]).ravel())
    if len(over) == 0:
        return b
    out = b.reshape(-1, 4).copy()
    out[over] = _toward(
        a.reshape(-1, 4)[over], out[over], d.ravel()[over], bound.reshape(-1, 2)[over]
    )
    return out.reshape(b.shape)


def pursue(
    goal: Array, m: Array, y: Array | None, bound: Array, s: Array | None
) -> tuple[Array, Array]:
    """One tick of motion: (new speed-limited state `m`, new smoothed output `y`).

    `m` turns toward `goal` by at most one step (`bound` from `step_bound`) along the
    shortest arc; `y` covers the fraction `s` (from `smoothing_step`) of its way to `m`. Both
    are frame-rate independent, and `y` never turns further than one step per tick either.
    With no smoothing (`y`, `s` None) the output is `m` itself.
    """
    m = _limit_step(m, goal, bound)
    if y is None or s is None:
        return m, m
    y_next = quat.fast_slerp(y, m, s)
    return m, _limit_step(y, y_next, bound)
