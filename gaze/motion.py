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
    *,
    weight_poly: Array | None = None,
    whole: bool | None = None,
) -> Array:
    """The joint's goal: its share `weight` of the averted aim, then its bias, within limits.

    The bias is applied after the task weight, so a joint's posture is offset by its full bias
    while the joints above it (and the eyes) still take up the aim. None stands for no offset
    or no bias. The share is taken by approximate slerp from the identity; a joint of weight 1
    (the eyes, the priority joint) takes the aim itself, exactly. `weight_poly`, when given, is
    `quat.slerp_poly(weight)` computed ahead, and `whole` (`whole_weights(weight)`) True when
    every weight is 1, False when none is, None when some are or it is not known (the weights
    change only with the parameters).
    """
    if offset is None:
        q = ray  # a shortest arc: w >= 0 already
    else:
        q = quat.mul(ray, offset)
        q = q * np.copysign(1.0, q[..., 3:4])
    full = None
    if whole is None:  # not given, or some weights are 1: which ones
        full = weight >= quat.ONE
        whole = quat.every(full)
    if not whole:
        part = quat.fast_power_poly(
            q, quat.slerp_poly(weight) if weight_poly is None else weight_poly
        )
        if full is not None:  # rows of weight 1 as in a batch of them alone
            np.copyto(part, q, where=full[..., None])
        q = part
    if bias is not None:
        q = quat.mul(q, bias)
    return clamp(q, limits, bound)


def whole_weights(weight: Array) -> bool | None:
    """`weighted_goal`'s `whole` for task weights `weight` `(...)`: True when every one is 1,
    False when none is, None when some are."""
    full = quat.count_nonzero(weight >= quat.ONE)
    return True if full == np.size(weight) else False if full == 0 else None


def smoothing_step(keep: Array, dt: float) -> Array:
    """The fraction of the remaining way covered in one tick of `dt` seconds.

    SmartBody: s = 0.01 + 0.99 (1 - keep^(30 dt)); here exactly 1 - keep^(30 dt), so any
    frame rate decays at the same rate per second (the floor lives in the keep cap instead).
    """
    return 1.0 - np.power(keep, SMOOTH_RATE_REF * dt)


def step_bound(speed: Array, dt: float) -> Array:
    """(cos, sin, 1 - cos) `(..., 3)` of half the angle a joint may turn in one tick.

    The versine is kept separately, from 2 sin^2(h / 2): in float32 `1 - cos` of a small
    step would be mostly rounding.
    """
    half = np.minimum(0.5 * speed * dt, 0.5 * np.pi)
    quarter = np.sin(0.5 * half)
    return np.stack((np.cos(half), np.sin(half), 2.0 * quarter * quarter), axis=-1)


def _limit_step(a: Array, b: Array, bound: Array) -> Array:
    """`b`, or the point exactly one bounded step from `a` on the way to it (`(..., 4)`).

    Branch-free over the whole batch (no gathers), so a crowd that all starts a shift at once
    costs the same as one at rest: beyond the step the result is c a + s p with p the unit
    part of b orthogonal to a, |b - (a.b) a| = sqrt(1 - (a.b)^2); within it, 0 a + 1 b = b.
    The gap e = 1 - |a.b| is taken from the chord, e = |b - a|^2 / 2 (b in a's hemisphere),
    which keeps its precision for the small steps of slow joints; 1 - (a.b)^2 = e (2 - e).
    """
    b = b * np.copysign(quat.ONE, quat.dot(a, b))[..., None]  # into a's hemisphere
    chord = b - a
    e = quat.dot(chord, chord)
    e *= quat.HALF
    cos_h, sin_h, vers_h = bound[..., 0], bound[..., 1], bound[..., 2]
    over = e > vers_h
    s2 = quat.TWO - e
    s2 *= e
    np.maximum(s2, quat.EPS, out=s2)
    k_b = sin_h / np.sqrt(s2)
    d = quat.ONE - e
    d *= k_b
    k_a = cos_h - d
    k_a *= over
    k_b -= quat.ONE
    k_b *= over
    k_b += quat.ONE
    out = k_b[..., None] * b
    out += k_a[..., None] * a
    return out


def pursue(
    goal: Array,
    m: Array,
    y: Array | None,
    bound: Array,
    s: Array | None,
    *,
    s_poly: Array | None = None,
) -> tuple[Array, Array]:
    """One tick of motion: (new speed-limited state `m`, new smoothed output `y`).

    `m` turns toward `goal` by at most one step (`bound` from `step_bound`) along the
    shortest arc; `y` covers the fraction `s` (from `smoothing_step`) of its way to `m`. Both
    are frame-rate independent, and `y` never turns further than one step per tick either.
    With no smoothing (`y`, `s` None) the output is `m` itself. `s_poly`, when given, is
    `quat.slerp_poly(s)` computed ahead (`s` changes only with the tick length).
    """
    m = _limit_step(m, goal, bound)
    if y is None or s is None:
        return m, m
    y_next = quat.fast_slerp_poly(y, m, quat.slerp_poly(s) if s_poly is None else s_poly)
    y_next = _limit_step(y, y_next, bound)
    # A joint without smoothing (s = 1) outputs m itself, bit for bit as in a batch with no
    # smoothing at all: a joint's motion must not depend on the others in its batch.
    whole = s >= quat.ONE
    if quat.some(whole):
        np.copyto(y_next, m, where=whole[..., None])
    return m, y_next
