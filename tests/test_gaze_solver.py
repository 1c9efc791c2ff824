"""The forward-ray solve and the limit clamp, checked geometrically."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gaze import quat
from gaze.limits import clamp, closest_on_ellipse, swing_twist
from gaze.solver import aim, aim_from_centre

Z = np.array([0.0, 0.0, 1.0])


def test_turned_ray_passes_through_the_target() -> None:
    rng = np.random.default_rng(1)
    origin = rng.normal(size=(2000, 3)) * 0.2
    target = rng.normal(size=(2000, 3)) * 3.0
    q = aim(target, origin)
    start = quat.rotate(q, origin)
    direction = quat.rotate(q, Z)
    way = target - start
    miss = np.linalg.norm(way - np.sum(way * direction, -1)[:, None] * direction, axis=-1)
    reachable = np.linalg.norm(target, axis=1) > 1.2 * np.hypot(origin[:, 0], origin[:, 1])
    assert reachable.sum() > 1500
    assert np.max(miss[reachable]) < 1e-9


def test_aim_is_continuous_through_the_buffer_zone() -> None:
    origin = np.array([0.0, 0.3, 0.1])
    worst = []
    for n in (2000, 8000):
        dist = np.linspace(0.01, 1.0, n)
        target = np.stack((0.4 * dist, 0.2 * dist, 0.9 * dist), axis=-1)
        q = aim(target, np.broadcast_to(origin, target.shape))
        assert np.all(np.isfinite(q))
        worst.append(float(np.max(quat.angle_between(q[:-1], q[1:]))))
    assert worst[0] < 0.02 and worst[1] < 0.3 * worst[0]  # steps shrink with the spacing
    # Well inside the ray's distance the joint points +Z straight at the target.
    inside = quat.rotate(q[0], Z)
    np.testing.assert_allclose(inside, target[0] / np.linalg.norm(target[0]), atol=1e-9)


def test_eye_aim_is_the_shortest_arc() -> None:
    rng = np.random.default_rng(2)
    target = rng.normal(size=(500, 3))
    q = aim(target, np.zeros((500, 3)))
    expected = [Rotation.align_vectors([t], [Z])[0] for t in target]
    for got, rot in zip(q, expected, strict=True):
        assert abs(abs(np.dot(got, rot.as_quat())) - 1.0) < 1e-7


def test_swing_twist_splits_a_rotation_of_either_sign_into_a_swing_after_a_twist() -> None:
    # q = swing * twist, the swing about an axis in XY, the twist about +Z within half a turn
    # either way; q and -q are one rotation and split alike.
    rng = np.random.default_rng(3)
    q = Rotation.from_rotvec(rng.normal(size=(1000, 3)) * 1.2).as_quat()
    sx, sy, tw = swing_twist(q)
    zero = np.zeros_like(tw)
    swing = Rotation.from_rotvec(np.stack((sx, sy, zero), axis=-1))
    twist = Rotation.from_rotvec(np.stack((zero, zero, tw), axis=-1))
    assert np.max((swing * twist * Rotation.from_quat(q).inv()).magnitude()) < 1e-12
    assert np.all(np.abs(tw) <= np.pi)
    assert np.max(np.abs(tw)) > 3.0  # twists near half a turn are in the sample
    for got, want in zip(swing_twist(-q), (sx, sy, tw), strict=True):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_a_half_turn_about_an_axis_in_xy_is_all_swing() -> None:
    # z = w = 0 (a target straight behind): no twist, the swing a half turn about that axis.
    heading = np.radians([0.0, 30.0, 90.0, 135.0, 200.0, 290.0])
    axis = np.stack((np.cos(heading), np.sin(heading), np.zeros_like(heading)), axis=-1)
    sx, sy, tw = swing_twist(quat.from_axis_angle(axis, np.full(heading.shape, np.pi)))
    np.testing.assert_allclose(np.stack((sx, sy), axis=-1), np.pi * axis[:, :2], atol=1e-12)
    np.testing.assert_array_equal(tw, 0.0)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_clamp_takes_either_sign_of_a_rotation_and_leaves_its_input_alone(dtype: type) -> None:
    rng = np.random.default_rng(9)
    q = quat.component_major(Rotation.from_rotvec(0.5 * rng.normal(size=(400, 3))).as_quat(), dtype)
    limits = quat.component_major(
        np.radians(rng.uniform([5, 5, 5, 0], [60, 60, 80, 40], (400, 4))), dtype
    )
    flipped = q.copy()
    flipped[::2] *= -1.0  # the same rotations, half of them with w < 0
    before = flipped.copy()
    out = clamp(flipped, limits)
    np.testing.assert_array_equal(flipped, before)  # without overwrite the input is kept
    assert np.all(out[:, 3] >= 0.0)
    kept = q.copy()
    np.testing.assert_array_equal(out, clamp(q, limits))
    np.testing.assert_array_equal(q, kept)
    inside = np.all(out == q, axis=1)
    assert 20 < inside.sum() < 380  # both kinds are in the sample


def test_exact_half_turns_are_clamped_too() -> None:
    # z = w = 0: no twist axis, the swing a half turn; the cheap test must not clear them.
    q = np.array([[0.0, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [0.6, 0.8, 0.0, 0.0]])
    limits = np.radians(np.array([[30.0, 20.0, 40.0, 10.0]] * 3))
    for dtype in (np.float32, np.float64):
        sx, sy, tw = swing_twist(clamp(q.astype(dtype), limits.astype(dtype)))
        a = np.where(sx > 0, limits[:, 1], limits[:, 0])
        ellipse = (sx / a) ** 2 + (sy / limits[:, 2]) ** 2
        np.testing.assert_allclose(ellipse, 1.0, atol=1e-5)  # on the limit, not past it
        np.testing.assert_allclose(tw, 0.0, atol=1e-6)
        # swing_twist reads any length alike: the rebuilt rotation must be a unit one.
        out = clamp(q.astype(dtype), limits.astype(dtype))
        np.testing.assert_allclose(quat.dot(out, out), 1.0, atol=1e-6)


def test_clamp_takes_integers_and_the_ellipse_projection_broadcasts() -> None:
    out = clamp(np.array([[0, 0, 0, 1]]), np.radians([[30.0, 30.0, 30.0, 30.0]]))
    assert out.dtype == np.float64 and np.array_equal(out, [[0.0, 0.0, 0.0, 1.0]])
    x, y = np.array([1.0, 2.0]), np.array([3.0, 0.5])
    cx, cy = closest_on_ellipse(x, y, 0.5, 0.2)
    ex, ey = closest_on_ellipse(x, y, np.full(2, 0.5), np.full(2, 0.2))
    np.testing.assert_array_equal(cx, ex)
    np.testing.assert_array_equal(cy, ey)
    np.testing.assert_allclose((cx / 0.5) ** 2 + (cy / 0.2) ** 2, 1.0, atol=1e-9)
    # A scalar operand is shared by every row, in any place (here x, then b).
    a, b = np.array([0.5, 0.3]), np.full(2, 0.2)
    want = np.stack(closest_on_ellipse(np.full(2, 1.0), y, a, b))
    np.testing.assert_array_equal(np.stack(closest_on_ellipse(1.0, y, a, b)), want)
    np.testing.assert_array_equal(np.stack(closest_on_ellipse(np.full(2, 1.0), y, a, 0.2)), want)


@pytest.mark.parametrize(
    ("shape", "limit_shape"),
    [((7, 4), (4,)), ((2, 4), (4,)), ((2, 3, 4), (4,)), ((3, 3, 4), (3, 4))],
    ids=["one-joint", "one-joint-two-rows", "frames-by-joints", "per-joint"],
)
def test_limits_shared_by_many_rotations_clamp_each_as_its_own_copy_would(
    shape: tuple[int, ...], limit_shape: tuple[int, ...]
) -> None:
    # One joint's limits for a batch (or each joint's for every frame) broadcast over the
    # rotations: the result is the clamp with the limits written out row by row.
    rng = np.random.default_rng(12)
    q = Rotation.from_rotvec(rng.normal(size=(*shape[:-1], 3)) * 1.2).as_quat()
    limits = np.radians(rng.uniform([5, 5, 5, 0], [60, 60, 80, 40], size=limit_shape))
    out = clamp(q, limits)
    assert out.shape == q.shape
    np.testing.assert_array_equal(out, clamp(q, np.broadcast_to(limits, q.shape).copy()))
    assert not np.allclose(out, np.where(q[..., 3:] < 0, -q, q))  # some rows were clamped


def test_clamped_rotations_lie_inside_wide_twist_limits_too() -> None:
    # Roll limits past a quarter turn (up to beyond half a turn) with large swings and twists:
    # the cheap test that lets rotations skip the exact split must never clear one outside.
    rng = np.random.default_rng(11)
    n = 20000
    q = Rotation.from_rotvec(rng.normal(size=(n, 3))).as_quat()
    limits = np.radians(rng.uniform([5, 5, 5, 0], [60, 60, 80, 200], size=(n, 4)))
    sx, sy, tw = swing_twist(clamp(q, limits))
    a = np.where(sx > 0, limits[:, 1], limits[:, 0])
    assert np.all((sx / a) ** 2 + (sy / limits[:, 2]) ** 2 <= 1.0 + 1e-9)
    assert np.all(np.abs(tw) <= np.minimum(limits[:, 3], np.pi) + 1e-12)


def test_rotations_within_their_limits_come_back_exactly() -> None:
    # Only rotations past a limit are rebuilt: one inside, however near the boundary that
    # the cheap test cannot clear it, comes back bit for bit (no rounding drift per tick).
    rng = np.random.default_rng(13)
    q = Rotation.from_rotvec(rng.normal(size=(4000, 3)) * 0.6).as_quat()
    q = np.where(q[:, 3:] < 0, -q, q)
    limits = np.radians(rng.uniform([5, 5, 5, 0], [60, 60, 80, 40], size=(4000, 4)))
    qx, qy, qt = swing_twist(q)
    qa = np.where(qx > 0, limits[:, 1], limits[:, 0])
    keep = ((qx / qa) ** 2 + (qy / limits[:, 2]) ** 2 < 1.0) & (np.abs(qt) < limits[:, 3])
    assert keep.sum() > 50
    np.testing.assert_array_equal(clamp(q, limits)[keep], q[keep])
    # A twist exactly at its limit is within it: the eyes' aims (pure swings, z = 0) under a
    # roll limit of 0 come back bit for bit too.
    rotvec = rng.normal(size=(4000, 3)) * 0.6
    rotvec[:, 2] = 0.0
    q = Rotation.from_rotvec(rotvec).as_quat()
    limits[:, 3] = 0.0
    qx, qy, _ = swing_twist(q)
    qa = np.where(qx > 0, limits[:, 1], limits[:, 0])
    keep = (qx / qa) ** 2 + (qy / limits[:, 2]) ** 2 < 1.0
    assert keep.sum() > 50
    np.testing.assert_array_equal(clamp(q, limits)[keep], q[keep])


def test_clamp_matches_a_brute_force_nearest_point() -> None:
    rng = np.random.default_rng(4)
    q = Rotation.from_rotvec(rng.normal(size=(3000, 3)) * 0.6).as_quat()
    limits = np.radians(rng.uniform([5, 5, 5, 0], [60, 60, 80, 40], size=(3000, 4)))
    out = clamp(q, limits)
    sx, sy, tw = swing_twist(out)
    a = np.where(sx > 0, limits[:, 1], limits[:, 0])
    assert np.all((sx / a) ** 2 + (sy / limits[:, 2]) ** 2 <= 1.0 + 1e-9)
    assert np.all(np.abs(tw) <= limits[:, 3] + 1e-12)
    qx, qy, qt = swing_twist(q)
    over = np.abs(qt) > limits[:, 3]
    assert over.sum() > 50
    np.testing.assert_allclose(tw[over], np.copysign(limits[over, 3], qt[over]), atol=1e-9)
    qa = np.where(qx > 0, limits[:, 1], limits[:, 0])
    inside = (qx / qa) ** 2 + (qy / limits[:, 2]) ** 2 < 1.0
    untwisted = np.abs(qt) < limits[:, 3]
    keep = inside & untwisted
    assert keep.sum() > 50
    np.testing.assert_allclose(out[keep], np.where(q[keep, 3:] < 0, -q[keep], q[keep]))
    x, y = rng.uniform(-3, 3, 500), rng.uniform(-3, 3, 500)
    ea, eb = rng.uniform(0.05, 1, 500), rng.uniform(0.05, 1, 500)
    outside = (x / ea) ** 2 + (y / eb) ** 2 > 1
    cx, cy = closest_on_ellipse(x, y, ea, eb)
    theta = np.linspace(0, 2 * np.pi, 20001)
    brute = np.min(
        np.hypot(
            ea[:, None] * np.cos(theta) - x[:, None], eb[:, None] * np.sin(theta) - y[:, None]
        ),
        axis=1,
    )
    assert np.all(np.hypot(cx - x, cy - y)[outside] <= brute[outside] + 1e-9)


def test_the_eyes_aim_from_their_centre_as_the_general_solve_does() -> None:
    rng = np.random.default_rng(5)
    target = rng.normal(size=(400, 2, 3))
    target[0, 0] = 0.0  # at the centre: aim ahead
    target[1, 1] = (0.0, 0.0, -2.0)  # exactly behind: turn about +Y
    target[2, 0] = (1e-12, 0.0, -1.0)  # all but behind
    got = aim_from_centre(target)
    want = aim(target, np.zeros_like(target))
    assert np.all(quat.angle_between(got, want) < 1e-12)
    np.testing.assert_allclose(quat.dot(got, got), 1.0, atol=1e-12)
    np.testing.assert_array_equal(got[1, 1], [0.0, 1.0, 0.0, 0.0])


def test_unit_directions_aim_as_the_same_directions_measured_would() -> None:
    rng = np.random.default_rng(6)
    target = rng.normal(size=(400, 6, 3)).astype(np.float32)
    target[1, 1] = (0.0, 0.0, -1.0)  # exactly behind: turn about +Y
    target[2, 0] = (0.0, 0.0, 1.0)  # straight ahead: no turn
    target /= np.linalg.norm(target, axis=-1, keepdims=True)
    got = aim_from_centre(target, unit=True)
    want = aim_from_centre(target)
    assert got.dtype == np.float32
    assert np.all(quat.angle_between(got, want) < 1e-5)
    np.testing.assert_allclose(quat.dot(got, got), 1.0, atol=1e-5)
    np.testing.assert_array_equal(got[1, 1], [0.0, 1.0, 0.0, 0.0])
    np.testing.assert_array_equal(got[2, 0], [0.0, 0.0, 0.0, 1.0])


def test_a_roll_limit_of_half_a_turn_or_more_leaves_every_twist_alone() -> None:
    # A twist is at most half a turn: larger roll limits (magnitudes, any size) must not
    # wrap round and clamp it, let alone to the other side.
    twists = np.radians([-179.0, -120.0, -90.0, 45.0, 90.0, 170.0])
    q = quat.from_axis_angle(np.broadcast_to(Z, (6, 3)), twists)
    for roll in (180.0, 200.0, 300.0, 359.0, 400.0, 720.0):
        out = clamp(q, np.broadcast_to(np.radians([30.0, 30.0, 30.0, roll]), (6, 4)))
        np.testing.assert_allclose(swing_twist(out)[2], twists, atol=1e-12)


@pytest.mark.parametrize("swing", [0.0, 0.2])
def test_a_twist_past_its_limit_is_clipped_to_the_bound_on_its_own_side(swing: float) -> None:
    # -60 deg of twist with a 10 deg roll limit ends at -10 deg, not at +10: |twist| <= limit
    # alone would take either. With a swing inside its ellipse too, which the clamp keeps.
    twists = np.radians([-60.0, -11.0, 11.0, 60.0, -170.0, 170.0])
    limits = np.broadcast_to(np.radians([30.0, 30.0, 30.0, 10.0]), (6, 4))
    tilt = quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), swing)
    q = quat.mul(
        np.broadcast_to(tilt, (6, 4)), quat.from_axis_angle(np.broadcast_to(Z, (6, 3)), twists)
    )
    sx, sy, tw = swing_twist(clamp(q, limits))
    np.testing.assert_allclose(tw, np.copysign(np.radians(10.0), twists), atol=1e-12)
    qx, qy, _ = swing_twist(q)
    np.testing.assert_allclose(np.stack((sx, sy)), np.stack((qx, qy)), atol=1e-12)


def test_clamp_holds_flat_ellipses_too() -> None:
    # Limits of very different pitch and heading (a near-locked heading, say) make a flat
    # ellipse, on which six Newton steps from below stop short of it: the clamped swing
    # must still lie on or inside the ellipse, and next to the nearest point.
    rng = np.random.default_rng(6)
    n = 20000
    flat = rng.uniform(0.1, 3.0, n)
    wide = rng.uniform(30.0, 89.0, n)
    swap = rng.random(n) < 0.5
    ea, eb = np.radians(np.where(swap, flat, wide)), np.radians(np.where(swap, wide, flat))
    angle, radius = rng.uniform(0, 2 * np.pi, n), rng.uniform(0.0, 3.0, n)
    x, y = radius * np.cos(angle), radius * np.sin(angle)
    outside = (x / ea) ** 2 + (y / eb) ** 2 > 1
    x, y, ea, eb = x[outside], y[outside], ea[outside], eb[outside]
    cx, cy = closest_on_ellipse(x, y, ea, eb)
    assert np.all((cx / ea) ** 2 + (cy / eb) ** 2 <= 1.0 + 1e-12)
    # The exact nearest point, by Newton's method run to convergence.
    a2, b2 = ea * ea, eb * eb
    t = np.maximum(np.maximum(ea * np.abs(x) - a2, eb * np.abs(y) - b2), 0.0)
    for _ in range(200):
        u, v = ea * np.abs(x) / (t + a2), eb * np.abs(y) / (t + b2)
        t += (u * u + v * v - 1.0) / (2.0 * (u * u / (t + a2) + v * v / (t + b2)))
    near_x, near_y = a2 * x / (t + a2), b2 * y / (t + b2)
    assert np.max(np.hypot(cx - near_x, cy - near_y)) < 1e-3


def test_float32_projections_are_as_near_the_converged_point_as_float32_allows() -> None:
    # Float32 takes fewer Newton steps on round ellipses (limits.ROUND_STEPS up to
    # ROUND_RATIO:1), six on flatter ones: either way the point must be as near the exact
    # nearest point as float32 rounding lets it be (with one step fewer, p99 is 1.4e-5 rad).
    rng = np.random.default_rng(9)
    n = 60000
    ratio = np.exp(rng.uniform(0.0, np.log(20.0), n))  # 1:1 to 20:1
    long = np.radians(rng.uniform(5.0, 80.0, n))
    swap = rng.random(n) < 0.5
    ea, eb = np.where(swap, long, long / ratio), np.where(swap, long / ratio, long)
    angle, radius = rng.uniform(0, 2 * np.pi, n), rng.uniform(0.0, np.pi, n)
    x, y = radius * np.cos(angle), radius * np.sin(angle)
    outside = (x / ea) ** 2 + (y / eb) ** 2 > 1.0001
    x, y, ea, eb = (v[outside].astype(np.float32) for v in (x, y, ea, eb))
    cx, cy = closest_on_ellipse(x, y, ea, eb)
    assert cx.dtype == np.float32
    x, y, ea, eb = (v.astype(np.float64) for v in (x, y, ea, eb))
    a2, b2 = ea * ea, eb * eb
    t = np.maximum(np.maximum(ea * np.abs(x) - a2, eb * np.abs(y) - b2), 0.0)
    for _ in range(200):
        u, v = ea * np.abs(x) / (t + a2), eb * np.abs(y) / (t + b2)
        t += (u * u + v * v - 1.0) / (2.0 * (u * u / (t + a2) + v * v / (t + b2)))
    error = np.hypot(cx - a2 * x / (t + a2), cy - b2 * y / (t + b2))
    for flat in (False, True):
        part = error[(np.maximum(ea, eb) > 2.5 * np.minimum(ea, eb)) == flat]
        assert np.quantile(part, 0.99) < 1.5e-6
        assert np.quantile(part, 0.999) < 1.5e-5
