"""Quaternion math against scipy's Rotation as the oracle."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from gaze import quat

unit = arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(lambda q: np.linalg.norm(q) > 0.1)
vec = arrays(np.float64, 3, elements=st.floats(-10, 10))


def _same_rotation(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> bool:
    return abs(abs(float(np.dot(a, b))) - 1.0) < tol


@settings(max_examples=60, deadline=None)
@given(unit, unit)
def test_mul_matches_scipy(a: np.ndarray, b: np.ndarray) -> None:
    a, b = quat.normalize(a), quat.normalize(b)
    expected = (Rotation.from_quat(a) * Rotation.from_quat(b)).as_quat()
    assert _same_rotation(quat.mul(a, b), expected)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_mul_of_a_crowd_is_bit_equal_to_each_quaternion_alone(dtype: type) -> None:
    # A character's result must not depend on the size of the crowd it is in (numpy's loops
    # for long and short arrays, contiguous or strided, must round alike).
    rng = np.random.default_rng(3)
    n = 2048
    raw = rng.normal(size=(2, n, 2, 4))
    # Zero components, of either sign: a sum of -0 terms must come out as the gathered one's.
    raw[rng.random(raw.shape) < 0.3] = 0.0
    raw[rng.random(raw.shape) < 0.1] = -0.0
    raw[..., 3] += 0.1 * (np.abs(raw).sum(axis=-1) == 0)
    a, b = (quat.component_major(quat.normalize(r), dtype) for r in raw)
    bits = np.uint32 if dtype == np.float32 else np.uint64

    def same_bits(x: np.ndarray, y: np.ndarray) -> None:
        np.testing.assert_array_equal(np.asarray(x).view(bits), np.asarray(y).view(bits))

    crowd = quat.mul(a, b)
    alone = np.stack([quat.mul(a[k], b[k]) for k in range(n)])
    same_bits(crowd, alone)
    strided = quat.mul(a[:, 1], b[:, 0])  # views with the components far apart, as in FK
    same_bits(strided, np.array([quat.mul(a[k, 1], b[k, 0]) for k in range(n)], dtype=dtype))
    with pytest.raises(ValueError, match="out must be"):
        quat.mul(a, b, out=quat.empty((n, 2), dtype=np.float16))
    expected = Rotation.from_quat(a.reshape(-1, 4)) * Rotation.from_quat(b.reshape(-1, 4))
    np.testing.assert_allclose(
        np.abs(quat.dot(crowd.reshape(-1, 4), expected.as_quat())), 1.0, atol=1e-5
    )


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_mul_through_complex_pairs_is_the_product_and_the_same_for_every_row(
    dtype: type,
) -> None:
    rng = np.random.default_rng(4)
    n = 3000
    a, b = (quat.component_major(quat.normalize(rng.normal(size=(n, 2, 4))), dtype) for _ in "ab")
    pair = quat.mul_pairs(a, b)
    assert pair.dtype == dtype and pair.flags.f_contiguous
    expected = Rotation.from_quat(a.reshape(-1, 4)) * Rotation.from_quat(b.reshape(-1, 4))
    tol = 1e-6 if dtype == np.float32 else 1e-14
    np.testing.assert_allclose(quat.dot(pair.reshape(-1, 4), expected.as_quat()), 1.0, atol=tol)
    np.testing.assert_allclose(pair, quat.mul(a, b), atol=tol)
    bits = np.uint32 if dtype == np.float32 else np.uint64
    for size in (1, 2, 3, 17, 1000):  # SIMD bodies, tails and lone elements alike
        for start in (0, 5):
            rows = slice(start, start + size)
            np.testing.assert_array_equal(
                quat.mul_pairs(a[rows], b[rows]).view(bits), pair[rows].view(bits)
            )
    one = quat.mul_pairs(a[7, 1], b[7, 1])  # a single quaternion
    np.testing.assert_array_equal(one.view(bits), pair[7, 1].view(bits))
    q = a[:5]
    np.testing.assert_array_equal(quat.from_pairs(*quat.to_pairs(q)), q)


@settings(max_examples=60, deadline=None)
@given(unit, vec)
def test_rotate_matches_scipy(q: np.ndarray, v: np.ndarray) -> None:
    q = quat.normalize(q)
    np.testing.assert_allclose(quat.rotate(q, v), Rotation.from_quat(q).apply(v), atol=1e-9)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("inverse", [False, True])
def test_rotate_of_a_crowd_is_bit_equal_to_each_vector_alone(dtype: type, inverse: bool) -> None:
    # A character's result must not depend on the size of the crowd it is in.
    rng = np.random.default_rng(5)
    n = 2000
    q = quat.component_major(quat.normalize(rng.normal(size=(n, 4))), dtype)
    v = quat.component_major(rng.normal(size=(n, 3)), dtype)
    turn = quat.rotate_inv if inverse else quat.rotate
    crowd = turn(q, v)
    alone = np.stack([turn(q[k], v[k]) for k in range(0, n, 7)])
    bits = np.uint32 if dtype == np.float32 else np.uint64
    np.testing.assert_array_equal(crowd[::7].view(bits), alone.view(bits))
    expected = Rotation.from_quat(q).apply(v, inverse=inverse)
    np.testing.assert_allclose(crowd, expected, atol=1e-5 if dtype == np.float32 else 1e-12)


@settings(max_examples=60, deadline=None)
@given(st.floats(-89, 89), st.floats(-179, 179), st.floats(-179, 179))
def test_euler_order_and_round_trip(p: float, h: float, r: float) -> None:
    q = quat.from_euler(p, h, r)
    expected = Rotation.from_euler("YXZ", [h, p, r], degrees=True).as_quat()
    assert _same_rotation(q, expected)
    back = quat.to_euler(q)
    np.testing.assert_allclose([float(x) for x in back], [p, h, r], atol=1e-7)


def test_sign_conventions() -> None:
    forward = np.array([0.0, 0.0, 1.0])
    down = quat.rotate(quat.from_euler(30, 0, 0), forward)
    assert down[1] < -0.4  # positive pitch looks down
    left = quat.rotate(quat.from_euler(0, 30, 0), forward)
    assert left[0] > 0.4  # positive heading turns to +X, the character's left
    top = quat.rotate(quat.from_euler(0, 0, 30), np.array([0.0, 1.0, 0.0]))
    assert top[0] < -0.4  # positive roll tips the top toward -X


@settings(max_examples=60, deadline=None)
@given(unit, unit, st.floats(0, 1))
def test_slerp_matches_scipy(a: np.ndarray, b: np.ndarray, t: float) -> None:
    from scipy.spatial.transform import Slerp

    a, b = quat.normalize(a), quat.normalize(b)
    # Half a turn apart (a dot product of 0) two arcs are equally short and either is right.
    assume(abs(np.dot(a, b)) > 1e-6)
    if np.dot(a, b) < 0:
        b = -b
    expected = Slerp([0, 1], Rotation.from_quat([a, b]))([t]).as_quat()[0]
    assert _same_rotation(quat.slerp(a, b, t), expected, tol=1e-7)


@settings(max_examples=60, deadline=None)
@given(unit, unit)
def test_angles_match_scipy(a: np.ndarray, b: np.ndarray) -> None:
    a, b = quat.normalize(a), quat.normalize(b)
    assert quat.angle(a) == pytest.approx(Rotation.from_quat(a).magnitude(), abs=1e-7)
    expected = (Rotation.from_quat(a).inv() * Rotation.from_quat(b)).magnitude()
    assert quat.angle_between(a, b) == pytest.approx(expected, abs=1e-7)


@settings(max_examples=60, deadline=None)
@given(vec, st.floats(-6, 6))
def test_axis_angle_and_power(axis: np.ndarray, ang: float) -> None:
    if np.linalg.norm(axis) <= quat.EPS:
        assert _same_rotation(quat.from_axis_angle(axis, ang), quat.identity())
        return
    q = quat.from_axis_angle(axis, ang)
    expected = Rotation.from_rotvec(axis / np.linalg.norm(axis) * ang)
    assert _same_rotation(q, expected.as_quat())
    half = quat.power(q, 0.5)
    assert _same_rotation(quat.mul(half, half), q)


@settings(max_examples=60, deadline=None)
@given(vec, vec)
def test_between_takes_u_to_v(u: np.ndarray, v: np.ndarray) -> None:
    if np.linalg.norm(u) < 1e-3 or np.linalg.norm(v) < 1e-3:
        return
    q = quat.between(u, v)
    got = quat.rotate(q, u / np.linalg.norm(u))
    np.testing.assert_allclose(got, v / np.linalg.norm(v), atol=1e-7)


def test_between_opposite_turns_about_vertical() -> None:
    q = quat.between([0.0, 0.0, 1.0], [0.0, 0.0, -1.0])
    assert np.all(np.isfinite(q))
    np.testing.assert_allclose(quat.rotate(q, [0.0, 0.0, 1.0]), [0.0, 0.0, -1.0], atol=1e-9)
    assert abs(q[1]) == pytest.approx(1.0)


@settings(max_examples=60, deadline=None)
@given(unit, unit, st.floats(0, 1))
def test_fast_slerp_is_close_to_slerp(a: np.ndarray, b: np.ndarray, t: float) -> None:
    a, b = quat.normalize(a), quat.normalize(b)
    assume(abs(np.dot(a, b)) > 1e-6)  # half a turn apart either arc is right (as above)
    exact = quat.slerp(a, b, t)
    assert quat.angle_between(quat.fast_slerp(a, b, np.float64(t)), exact) < 2e-3
    b_pos = np.where(b[3] < 0, -b, b)
    power = quat.fast_power(b_pos, np.float64(t))
    assert quat.angle_between(power, quat.slerp(quat.identity(), b_pos, t)) < 2e-3
    for t_exact in (0.0, 0.5, 1.0):
        got = quat.fast_slerp(a, b, np.float64(t_exact))
        assert quat.angle_between(got, quat.slerp(a, b, t_exact)) < 1e-7


def test_degenerate_inputs_are_finite() -> None:
    assert np.all(quat.normalize(np.zeros(4)) == quat.identity())
    assert np.all(np.isfinite(quat.from_axis_angle(np.zeros(3), 1.0)))
    assert np.all(np.isfinite(quat.between(np.zeros(3), [0.0, 0.0, 1.0])))
    assert np.all(np.isfinite(quat.power(quat.identity(), 0.3)))
    assert np.all(np.isfinite(quat.slerp(quat.identity(), quat.identity(), 0.5)))
    assert np.all(np.isfinite(quat.to_euler(quat.from_euler(90, 10, 5))))


def test_some_and_every_answer_as_any_and_all() -> None:
    rng = np.random.default_rng(8)
    for mask in (
        np.zeros(0, bool),
        np.zeros(5, bool),
        np.ones(5, bool),
        rng.random((40, 3)) < 0.02,
        np.asfortranarray(rng.random((30, 2, 4)) < 0.5)[:, 1],
    ):
        assert quat.some(mask) is bool(mask.any())
        assert quat.every(mask) is bool(mask.all())


def test_row_major_is_a_c_ordered_cast_copy() -> None:
    rng = np.random.default_rng(10)
    for a in (
        quat.component_major(rng.normal(size=(7, 3, 4)), np.float32),
        rng.normal(size=(5, 3)).astype(np.float32),
        rng.normal(size=4),
    ):
        out = quat.row_major(a)
        assert out.dtype == np.float64 and out.flags.c_contiguous
        np.testing.assert_array_equal(out, np.array(a, dtype=np.float64, order="C"))
        assert not np.shares_memory(out, a)


def test_the_direct_einsum_kernel_equals_numpys_einsum_bit_for_bit() -> None:
    rng = np.random.default_rng(23)
    for shape in ((4,), (7, 4), (30, 6, 4), (3, 2, 3)):
        a, b = rng.normal(size=shape), rng.normal(size=shape)
        for x, y in ((a, b), (np.asfortranarray(a), np.asfortranarray(b))):
            for dtype in (np.float32, np.float64):
                x, y = x.astype(dtype), y.astype(dtype)
                got = quat.einsum("...i,...i->...", x, y)
                np.testing.assert_array_equal(got, np.einsum("...i,...i->...", x, y))
                assert got.dtype == dtype
