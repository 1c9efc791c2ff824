"""Quaternion math on float64 arrays whose last axis is [x, y, z, w]; every function broadcasts.

Conventions (docs/conventions.md): `mul(a, b)` applies `b` first, then `a`; Euler angles are
degrees, composed q = Ry(heading) * Rx(pitch) * Rz(roll); positive pitch looks down.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

# Below this norm a vector or quaternion part is treated as zero (no defined axis).
EPS = 1e-12


def _arr(x: ArrayLike) -> Array:
    return np.asarray(x, dtype=np.float64)


def identity(shape: int | tuple[int, ...] = ()) -> Array:
    """Identity rotations of batch shape `shape`: `shape + (4,)`."""
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    q = np.zeros((*shape, 4))
    q[..., 3] = 1.0
    return q


def normalize(q: ArrayLike) -> Array:
    """Unit quaternions `(..., 4)`; a zero quaternion becomes the identity."""
    q = _arr(q)
    n = np.sqrt(np.sum(q * q, axis=-1, keepdims=True))
    out = q / np.maximum(n, EPS)
    return np.where(n > EPS, out, identity(q.shape[:-1]))


def mul(a: ArrayLike, b: ArrayLike) -> Array:
    """Hamilton product `a * b` `(..., 4)`: rotate by b, then by a."""
    a = _arr(a)
    b = _arr(b)
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return np.stack(
        (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ),
        axis=-1,
    )


def conj(q: ArrayLike) -> Array:
    """Conjugates `(..., 4)`: the inverse of a unit quaternion."""
    q = _arr(q)
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def inv(q: ArrayLike) -> Array:
    """Inverses `(..., 4)` (conjugate over squared norm)."""
    q = _arr(q)
    return conj(q) / np.maximum(np.sum(q * q, axis=-1, keepdims=True), EPS)


def cross(a: ArrayLike, b: ArrayLike) -> Array:
    """Cross products `(..., 3)` (np.cross without its axis shuffling)."""
    a = _arr(a)
    b = _arr(b)
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx), axis=-1)


def rotate(q: ArrayLike, v: ArrayLike) -> Array:
    """Vectors `v` `(..., 3)` rotated by unit quaternions `q` `(..., 4)`."""
    q = _arr(q)
    v = _arr(v)
    u = q[..., :3]
    t = 2.0 * cross(u, v)
    return v + q[..., 3:4] * t + cross(u, t)


def from_axis_angle(axis: ArrayLike, angle_rad: ArrayLike) -> Array:
    """Rotations of `angle_rad` `(...)` about `axis` `(..., 3)`; a zero axis gives the identity."""
    axis = _arr(axis)
    angle_rad = _arr(angle_rad)
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    unit = np.where(n > EPS, axis / np.maximum(n, EPS), 0.0)
    half = 0.5 * angle_rad[..., None]
    q = np.concatenate((unit * np.sin(half), np.cos(half)), axis=-1)
    return np.where(n > EPS, q, identity(q.shape[:-1]))


def _axis_quat(axis: int, angle_rad: Array) -> Array:
    q = np.zeros((*angle_rad.shape, 4))
    q[..., axis] = np.sin(0.5 * angle_rad)
    q[..., 3] = np.cos(0.5 * angle_rad)
    return q


def from_euler(pitch_deg: ArrayLike, heading_deg: ArrayLike, roll_deg: ArrayLike) -> Array:
    """q = Ry(heading) * Rx(pitch) * Rz(roll) `(..., 4)` from degrees (SmartBody gwiz order)."""
    p, h, r = np.broadcast_arrays(
        np.radians(_arr(pitch_deg)), np.radians(_arr(heading_deg)), np.radians(_arr(roll_deg))
    )
    return mul(_axis_quat(1, h), mul(_axis_quat(0, p), _axis_quat(2, r)))


def to_euler(q: ArrayLike) -> tuple[Array, Array, Array]:
    """(pitch, heading, roll) in degrees, each `(...)`, such that from_euler gives back `q`."""
    q = normalize(q)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    # Rotation-matrix entries of R = Ry Rx Rz: m12 = -sin(p), m02/m22 give h, m10/m11 give r.
    m12 = 2.0 * (y * z - w * x)
    m02 = 2.0 * (x * z + w * y)
    m22 = 1.0 - 2.0 * (x * x + y * y)
    m10 = 2.0 * (x * y + w * z)
    m11 = 1.0 - 2.0 * (x * x + z * z)
    pitch = np.arcsin(np.clip(-m12, -1.0, 1.0))
    heading = np.arctan2(m02, m22)
    roll = np.arctan2(m10, m11)
    # At pitch +-90 heading and roll share one axis: put it all in heading.
    gimbal = np.abs(m12) > 1.0 - 1e-12
    m00 = 1.0 - 2.0 * (y * y + z * z)
    m20 = 2.0 * (x * z - w * y)
    heading = np.where(gimbal, np.arctan2(-m20, m00), heading)
    roll = np.where(gimbal, 0.0, roll)
    return np.degrees(pitch), np.degrees(heading), np.degrees(roll)


def angle(q: ArrayLike) -> Array:
    """Rotation angles in radians `(...)`, in [0, pi] (shortest arc)."""
    q = _arr(q)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., :3], axis=-1), np.abs(q[..., 3]))


def angle_between(a: ArrayLike, b: ArrayLike) -> Array:
    """Angles in radians `(...)` of the shortest rotation taking `a` to `b`."""
    return angle(mul(conj(a), b))


def slerp(a: ArrayLike, b: ArrayLike, t: ArrayLike) -> Array:
    """Spherical interpolation `(..., 4)` from `a` (t=0) to `b` (t=1) along the shortest arc."""
    a = _arr(a)
    b = _arr(b)
    t = _arr(t)[..., None]
    d = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(d < 0.0, -b, b)
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    sin_t = np.sin(theta)
    near = sin_t < 1e-6
    safe = np.where(near, 1.0, sin_t)
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(near, t, np.sin(t * theta) / safe)
    return normalize(wa * a + wb * b)


def power(q: ArrayLike, t: ArrayLike) -> Array:
    """`q` scaled to `t` times its angle `(..., 4)`: slerp(identity, q, t) (SmartBody's `q * s`)."""
    q = _arr(q)
    t = _arr(t)
    q = np.where(q[..., 3:4] < 0.0, -q, q)
    s = np.linalg.norm(q[..., :3], axis=-1, keepdims=True)
    half = np.arctan2(s, q[..., 3:4]) * t[..., None]
    axis = q[..., :3] / np.maximum(s, EPS)
    out = np.concatenate((axis * np.sin(half), np.cos(half)), axis=-1)
    return np.where(s > EPS, out, identity(out.shape[:-1]))


def between(u: ArrayLike, v: ArrayLike) -> Array:
    """The shortest rotation `(..., 4)` taking direction `u` to `v` (both `(..., 3)`).

    Opposite directions have no unique shortest arc: they turn about the axis of +Y made
    perpendicular to `u` (a turn about the vertical, as a body would), or +X if `u` is vertical.
    """
    u = _arr(u)
    v = _arr(v)
    u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), EPS)
    v = v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), EPS)
    w = 1.0 + np.sum(u * v, axis=-1, keepdims=True)
    xyz = cross(u, v)
    up = np.array([0.0, 1.0, 0.0])
    perp = up - np.sum(u * up, axis=-1, keepdims=True) * u
    perp_n = np.linalg.norm(perp, axis=-1, keepdims=True)
    perp = np.where(perp_n > 1e-6, perp / np.maximum(perp_n, EPS), np.array([1.0, 0.0, 0.0]))
    opposite = w < 1e-9
    q = np.concatenate((np.where(opposite, perp, xyz), np.where(opposite, 0.0, w)), axis=-1)
    return normalize(q)
