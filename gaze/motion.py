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


def weighted_goal(ray: Array, offset: Array, weight: Array, bias: Array, limits: Array) -> Array:
    """The joint's goal: its share `weight` of the averted aim, then its bias, within limits.

    The bias is applied after the task weight, so a joint's posture is offset by its full bias
    while the joints above it (and the eyes) still take up the aim.
    """
    return clamp(quat.mul(quat.power(quat.mul(ray, offset), weight), bias), limits)


def smoothing_step(keep: Array, dt: float) -> Array:
    """The fraction of the remaining way covered in one tick of `dt` seconds.

    SmartBody: s = 0.01 + 0.99 (1 - keep^(30 dt)); here exactly 1 - keep^(30 dt), so any
    frame rate decays at the same rate per second (the floor lives in the keep cap instead).
    """
    return 1.0 - np.power(keep, SMOOTH_RATE_REF * dt)


def pursue(
    goal: Array, m: Array, y: Array, speed: Array, keep: Array, dt: float
) -> tuple[Array, Array]:
    """One tick of motion: (new speed-limited state `m`, new smoothed output `y`).

    `m` turns toward `goal` at no more than `speed` (rad/s) along the shortest arc; `y`
    follows `m` as a decaying average. Both stages are frame-rate independent, and since `y`
    only ever covers a fraction of its distance to `m`, it never moves faster than `speed`.
    """
    dist = quat.angle_between(m, goal)
    step = speed * dt
    t = np.where(dist > step, step / np.maximum(dist, quat.EPS), 1.0)
    m = quat.slerp(m, goal, t)
    y = quat.slerp(y, m, smoothing_step(keep, dt))
    return m, y
