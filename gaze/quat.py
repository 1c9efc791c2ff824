"""Quaternion math on float arrays whose last axis is [x, y, z, w]; every function broadcasts.

Conventions (docs/conventions.md): `mul(a, b)` applies `b` first, then `a`; Euler angles are
degrees, composed q = Ry(heading) * Rx(pitch) * Rz(roll); positive pitch looks down.
Arrays the functions create are in Fortran order (`empty`): any input layout works, the
engine's own arrays are kept in that order so every component is contiguous.
Inputs are computed in float64, except that the kernels of the engine's tick keep float32
arrays float32 (its working precision, docs/gaze.md), so that none silently doubles its memory
traffic; the constructors and conversions (`between`, `power`, `from_euler`, ...) are float64.
"""

from __future__ import annotations

import functools

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

# Below this norm a vector or quaternion part is treated as zero (no defined axis).
EPS = 1e-12

# Exact constants as 0-d float32 arrays, for the tick's hot calls: numpy takes an array
# operand faster than a Python float (about 0.3 us a call), and a float32 one keeps float32
# arithmetic float32 while float64 stays float64.
ZERO, HALF, ONE, TWO = (np.array(v, dtype=np.float32) for v in (0.0, 0.5, 1.0, 2.0))

# np.einsum's and np.count_nonzero's kernels without their Python layers (array-function
# dispatch, argument branches): the same results for less, about 2 us an einsum (40 % of a
# small dot product) and 0.3 us a count (70 %); a tick makes twenty and thirty (measured).
try:
    from numpy._core.multiarray import c_einsum as einsum
    from numpy._core.multiarray import count_nonzero
except ImportError:  # numpy moved them: the public functions, slower, the same results
    einsum, count_nonzero = np.einsum, np.count_nonzero


def some(mask: np.ndarray) -> bool:
    """Whether any element of the boolean array `mask` is set: `mask.any()` in a fifth of
    its time for the small arrays of a tick (count_nonzero has no reduction machinery)."""
    return bool(count_nonzero(mask))


def every(mask: np.ndarray) -> bool:
    """Whether every element of the boolean array `mask` is set (as `some`)."""
    return bool(count_nonzero(mask) == mask.size)


def _arr(x: ArrayLike) -> Array:
    if isinstance(x, np.ndarray) and x.dtype == np.float32:
        return x
    return np.asarray(x, dtype=np.float64)


def _dtype(*arrays: np.ndarray) -> np.dtype:
    """The common float type of `arrays` (each already through `_arr`)."""
    return np.result_type(*arrays)


def empty(shape: tuple[int, ...], k: int = 4, dtype: np.dtype | type = np.float64) -> Array:
    """An uninitialized `shape + (k,)` array in Fortran (batch-innermost) order.

    Each component `out[..., i]`, and each joint's slice of it, is then one contiguous block,
    so the component-wise formulas below run over contiguous memory (an interleaved
    x, y, z, w layout moves 4x the cache lines); numpy keeps that order through elementwise
    arithmetic.
    """
    return np.empty((*shape, k), order="F", dtype=dtype)


def component_major(a: ArrayLike, dtype: np.dtype | type = np.float64) -> Array:
    """A copy of `a` `(..., k)` as `dtype` in the storage order of `empty` (one pass)."""
    return np.array(a, dtype=dtype, order="F")


def row_major(a: Array, dtype: np.dtype | type = np.float64) -> Array:
    """A C-ordered copy `(..., k)` of `a` as `dtype`, made a component at a time: one call a
    component, where a whole-array cast into the other order runs one inner loop per row."""
    out = np.empty(a.shape, dtype)
    for c in range(a.shape[-1]):
        np.copyto(out[..., c], a[..., c])
    return out


def take(a: Array, idx: np.ndarray) -> Array:
    """`a[idx]` `(len(idx), ...)` gathered along the first axis into Fortran order (a plain
    `a[idx]` comes back in C order, interleaving the components again)."""
    return a.T[..., idx].T


def rows(a: Array, idx: np.ndarray) -> Array:
    """Rows `idx` of `a` `(..., k)`, flattened in Fortran order: `(len(idx), k)`, also in
    Fortran order (each component is gathered contiguously, not row by row across them)."""
    return a.reshape(-1, a.shape[-1], order="F").T[:, idx].T


def set_rows(a: Array, idx: np.ndarray, values: Array) -> Array:
    """`a` `(..., k)` with its Fortran-order rows `idx` set to `values` `(len(idx), k)`.

    Written in place when `a` has Fortran-mergeable strides (the engine's arrays); the
    result is returned either way.
    """
    flat = a.reshape(-1, a.shape[-1], order="F")
    flat.T[:, idx] = values.T
    return flat.reshape(a.shape, order="F")


def identity(shape: int | tuple[int, ...] = (), dtype: np.dtype | type = np.float64) -> Array:
    """Identity rotations of batch shape `shape`: `shape + (4,)`."""
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    q = empty(shape, dtype=dtype)
    q[...] = (0.0, 0.0, 0.0, 1.0)
    return q


def normalize(q: ArrayLike) -> Array:
    """Unit quaternions `(..., 4)`; a zero quaternion becomes the identity."""
    q = _arr(q)
    n = np.sqrt(dot(q, q))[..., None]
    out = q / np.maximum(n, EPS)
    zero = n[..., 0] <= EPS
    if some(zero):
        out[zero] = (0.0, 0.0, 0.0, 1.0)
    return out


# The Hamilton product as a matrix on b: component i of a * b is the sum over j of
# _H_SIGN[i, j] * a[_H_INDEX[i, j]] * b[j] (x = aw bx - az by + ay bz + ax bw, and so on).
_H_INDEX = np.array([[3, 2, 1, 0], [2, 3, 0, 1], [1, 0, 3, 2], [0, 1, 2, 3]])
_H_SIGN = np.array([[1, -1, 1, 1], [1, 1, -1, 1], [-1, 1, 1, 1], [-1, -1, -1, 1]], dtype=float)


def mul(a: ArrayLike, b: ArrayLike, out: Array | None = None) -> Array:
    """Hamilton product `a * b` `(..., 4)`: rotate by b, then by a.

    `out`, when given, receives the product (it must not overlap `a` or `b`) and is returned.
    Four numpy calls whatever the batch: a's signed matrix gathered, its products with b, one
    sum over j in order (writing out the 16 products costs 28 calls, and bought under 3 % of
    a tick at 1,000 or 10,000 characters).
    """
    a = _arr(a)
    b = _arr(b)
    if a.dtype != b.dtype:
        dtype = _dtype(a, b)
        a, b = a.astype(dtype), b.astype(dtype)
    shape = a.shape if a.shape == b.shape else np.broadcast_shapes(a.shape, b.shape)
    if out is None:
        out = empty(shape[:-1], dtype=a.dtype)
    elif out.dtype != a.dtype:  # a product in another precision would round differently
        raise ValueError(f"out must be {a.dtype} like the inputs, got {out.dtype}")
    terms = (a if a.shape == shape else np.broadcast_to(a, shape)).T[_H_INDEX]
    terms *= _h_sign(a.dtype, len(shape) - 1)
    terms *= (b if b.shape == shape else np.broadcast_to(b, shape)).T[None]
    np.add.reduce(terms, axis=1, out=out.T)
    return out


# Quaternions as complex pairs (the Cayley-Dickson construction): q = A + B j with
# A = w + x i, B = y + z i. Since j z = conj(z) j for complex z, the Hamilton product is
# (A1 + B1 j)(A2 + B2 j) = (A1 A2 - B1 conj(B2)) + (A1 B2 + B1 conj(A2)) j: four complex
# products and two sums, where the written-out real product is 29 calls. numpy's complex
# product rounds each element alike wherever it lies in an array (test_gaze_quat), as long
# as it is not written into one of its operands (then a lone element takes another loop).
# COMPLEX is the complex dtype of each real precision (also the clamp's and FK's).
COMPLEX = {np.dtype(np.float32): np.complex64, np.dtype(np.float64): np.complex128}


def to_pairs(q: Array, out: tuple[Array, Array] | None = None) -> tuple[Array, Array]:
    """The complex pairs (A, B) `(...)` of quaternions `q` `(..., 4)`, in Fortran order (or
    written into `out`, complex of q's precision)."""
    if out is None:
        a = np.empty(q.shape[:-1], COMPLEX[q.dtype], order="F")
        out = (a, np.empty_like(a))
    a, b = out
    a.real, a.imag = q[..., 3], q[..., 0]
    b.real, b.imag = q[..., 1], q[..., 2]
    return a, b


def mul_pairs(p: Array, q: Array, out: Array | None = None) -> Array:
    """`mul(p, q)` `(..., 4)` through complex pairs, rounded as forward kinematics rounds it
    (`skeleton.forward_kinematics`), in 20 calls instead of 29; into `out` when given."""
    a1, b1 = to_pairs(p)
    a2, b2 = to_pairs(q)
    return from_pairs(a1 * a2 - b1 * np.conj(b2), a1 * b2 + b1 * np.conj(a2), out)


def from_pairs(a: Array, b: Array, out: Array | None = None) -> Array:
    """Quaternions `(..., 4)` (into `out` when given) from their complex pairs `(...)`."""
    if out is None:
        out = empty(a.shape, dtype=a.real.dtype)
    out[..., 3], out[..., 0] = a.real, a.imag
    out[..., 1], out[..., 2] = b.real, b.imag
    return out


@functools.cache
def _h_sign(dtype: np.dtype, batch_dims: int) -> Array:
    """`_H_SIGN` as `dtype`, shaped to broadcast over `batch_dims` trailing batch axes."""
    return _H_SIGN.astype(dtype).reshape(4, 4, *(1,) * batch_dims)


def dot(a: ArrayLike, b: ArrayLike) -> Array:
    """4-D dot products `(...)` of quaternions `(..., 4)`, in one einsum call."""
    return einsum("...i,...i->...", _arr(a), _arr(b))


def conj(q: ArrayLike) -> Array:
    """Conjugates `(..., 4)`: the inverse of a unit quaternion."""
    q = _arr(q)
    return q * np.array([-1.0, -1.0, -1.0, 1.0], dtype=q.dtype)


def cross(a: ArrayLike, b: ArrayLike) -> Array:
    """Cross products `(..., 3)` (np.cross without its axis shuffling)."""
    a = _arr(a)
    b = _arr(b)
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    x = ay * bz - az * by
    out = empty(x.shape, 3, x.dtype)
    out[..., 0] = x
    out[..., 1] = az * bx - ax * bz
    out[..., 2] = ax * by - ay * bx
    return out


def rotate(q: ArrayLike, v: ArrayLike) -> Array:
    """Vectors `v` `(..., 3)` rotated by unit quaternions `q` `(..., 4)`."""
    return _rotate(q, v, inverse=False)


def rotate_inv(q: ArrayLike, v: ArrayLike) -> Array:
    """`rotate(conj(q), v)` `(..., 3)`: `v` into the frame `q` `(..., 4)` turns to, no conjugate."""
    return _rotate(q, v, inverse=True)


def _rotate(q: ArrayLike, v: ArrayLike, *, inverse: bool) -> Array:
    q = _arr(q)
    v = _arr(v)
    # t = 2 (u x v); v' = v + w t + u x t. The conjugate (-u, w) gives t' = -t and
    # v' = v - w t + u x t.
    shape = q.shape[:-1]
    if v.shape[:-1] != shape:  # (np.broadcast_shapes costs as much as a few array passes)
        shape = np.broadcast_shapes(shape, v.shape[:-1])
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    # Each component accumulated in place: big batches are memory-bound.
    tx = _cross_part(y, vz, z, vy)
    tx *= TWO
    ty = _cross_part(z, vx, x, vz)
    ty *= TWO
    tz = _cross_part(x, vy, y, vx)
    tz *= TWO
    out = empty(shape, 3, _dtype(q, v))
    for o, t, vc, cross_t in (
        (out[..., 0], tx, vx, (y, tz, z, ty)),
        (out[..., 1], ty, vy, (z, tx, x, tz)),
        (out[..., 2], tz, vz, (x, ty, y, tx)),
    ):
        np.multiply(w, t, out=o)
        if inverse:
            np.subtract(vc, o, out=o)
        else:
            o += vc
        o += _cross_part(*cross_t)
    return out


def _cross_part(a: Array, b: Array, c: Array, d: Array) -> Array:
    """a b - c d `(...)`, one component of a cross product."""
    out = a * b
    out -= c * d
    return out


def forward(q: ArrayLike) -> Array:
    """`rotate(q, (0, 0, 1))` `(..., 3)`: the third column of q's rotation matrix."""
    q = _arr(q)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = empty(x.shape, 3, q.dtype)
    out[..., 0] = 2.0 * (x * z + w * y)
    out[..., 1] = 2.0 * (y * z - w * x)
    out[..., 2] = 1.0 - 2.0 * (x * x + y * y)
    return out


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


def slerp_poly(t: ArrayLike) -> Array:
    """Coefficients `(..., 4)` of the corrected lerp parameter t'(d) = c0 + c1 d + c2 d^2 +
    c3 d^3 for slerp parameter `t` `(...)`, d the quaternions' dot product.

    The correction t' = t + t h (t - 1) (k_a h^2 + k_b), h = t - 0.5, with k_a, k_b the fit's
    polynomials in d (Zeux Kapoulkine, "Approximating slerp", 2015), expanded in d; for a `t`
    that holds over many ticks (a task weight, a smoothing step) it is computed once.
    """
    t = _arr(t)
    h = t - 0.5
    b = t * h * (t - 1.0)
    a = b * h * h
    out = empty(t.shape, dtype=t.dtype)
    out[..., 0] = t + a * 1.0904 + b * 0.848013
    out[..., 1] = a * -3.2452 + b * -1.06021
    out[..., 2] = a * 3.55645 + b * 0.215638
    out[..., 3] = a * -1.43519
    return out


def _poly_t(d: Array, c: Array) -> Array:
    """t'(d) `(...)` from `slerp_poly` coefficients `c` `(..., 4)`, by Horner's rule."""
    t = c[..., 3] * d
    t += c[..., 2]
    t *= d
    t += c[..., 1]
    t *= d
    t += c[..., 0]
    return t


def fast_slerp(a: Array, b: Array, t: Array) -> Array:
    """slerp(a, b, t) `(..., 4)` within about 1e-3 rad, without trigonometry.

    Normalized linear interpolation with its parameter corrected by a polynomial fit (Zeux
    Kapoulkine, "Approximating slerp", 2015); exact at t = 0, 1/2 and 1.
    """
    return fast_slerp_poly(a, b, slerp_poly(t))


def fast_slerp_poly(a: Array, b: Array, c: Array) -> Array:
    """`fast_slerp` `(..., 4)` with its parameter given as `slerp_poly` coefficients `c`."""
    d = dot(a, b)
    t = _poly_t(np.abs(d), c)
    # (1 - t) a + t b, b brought into a's hemisphere (t >= 0 takes d's sign); its norm is at
    # least 1/sqrt(2).
    out = b * np.copysign(t, d)[..., None]
    t -= ONE
    out -= a * t[..., None]
    out /= np.sqrt(dot(out, out))[..., None]
    return out


def fast_power(q: Array, t: Array) -> Array:
    """`fast_slerp(identity, q, t)` `(..., 4)` for `q` with w >= 0 (fewer operations)."""
    return fast_power_poly(q, slerp_poly(t))


def fast_power_poly(q: Array, c: Array) -> Array:
    """`fast_power` `(..., 4)` with its parameter given as `slerp_poly` coefficients `c`."""
    t = _poly_t(q[..., 3], c)
    out = q * t[..., None]
    out[..., 3] += ONE
    out[..., 3] -= t
    out /= np.sqrt(dot(out, out))[..., None]
    return out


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
    u = u / np.maximum(np.sqrt(u[..., 0] ** 2 + u[..., 1] ** 2 + u[..., 2] ** 2), EPS)[..., None]
    v = v / np.maximum(np.sqrt(v[..., 0] ** 2 + v[..., 1] ** 2 + v[..., 2] ** 2), EPS)[..., None]
    q = empty(np.broadcast_shapes(u.shape, v.shape)[:-1])
    q[..., :3] = cross(u, v)
    q[..., 3] = 1.0 + u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1] + u[..., 2] * v[..., 2]
    opposite = q[..., 3] < 1e-9
    if np.any(opposite):
        uo = np.broadcast_to(u, (*q.shape[:-1], 3))[opposite]
        perp = np.zeros_like(uo)
        perp[:, 1] = 1.0
        perp -= uo[:, 1:2] * uo
        n = np.sqrt(np.sum(perp * perp, axis=-1, keepdims=True))
        perp = np.where(n > 1e-6, perp / np.maximum(n, EPS), np.array([1.0, 0.0, 0.0]))
        q[opposite] = np.concatenate((perp, np.zeros((len(perp), 1))), axis=-1)
    return normalize(q)


def between_unit(ux: Array, uy: Array, uz: Array, vx: Array, vy: Array, vz: Array) -> Array:
    """`between` for unit vectors given by components `(...)`; returns `(..., 4)`.

    For unit u, v the unnormalized (u x v, 1 + u.v) has norm sqrt(2 (1 + u.v)) = |u + v|, so
    no general normalization is needed. 1 + u.v is taken as |u + v|^2 / 2, which keeps its
    relative precision as the directions become opposite (where 1 + u.v loses every digit,
    all of them in float32).
    """
    n2 = ux + vx
    n2 *= n2
    part = uy + vy
    part *= part
    n2 += part
    part = uz + vz
    part *= part
    n2 += part
    q = empty(np.shape(n2), dtype=n2.dtype)
    k = np.maximum(n2, EPS)
    np.sqrt(k, out=k)
    np.divide(ONE, k, out=k)
    for c, (a, b, e, f) in enumerate(((uy, vz, uz, vy), (uz, vx, ux, vz), (ux, vy, uy, vx))):
        part = q[..., c]
        np.multiply(a, b, out=part)
        part -= e * f
        part *= k
    w = q[..., 3]
    np.multiply(n2, k, out=w)
    w *= HALF
    opposite = n2 < 2e-9
    if some(opposite):
        u = np.stack((ux, uy, uz), axis=-1)
        v = np.stack((vx, vy, vz), axis=-1)
        q[opposite] = between(u[opposite], v[opposite])
    return q
