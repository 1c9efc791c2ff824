"""The engine's fast paths equal their plain reference forms: memory layout, batch size and
the cheap tests that skip work must never change a result."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gaze import quat
from gaze.limits import clamp, twist_bound
from gaze.motion import pursue, step_bound
from gaze.skeleton import Skeleton, forward_kinematics, preset
from gaze.solver import aim

# A few float64 ulps of a unit quantity: what reordering a sum can change.
ROUNDING = 1e-15


def _random_quats(rng: np.random.Generator, shape: tuple[int, ...], spread: float) -> np.ndarray:
    rotvec = rng.normal(size=(*shape, 3)) * spread
    return Rotation.from_rotvec(rotvec.reshape(-1, 3)).as_quat().reshape(*shape, 4)


def test_speed_step_equals_a_slerp_by_the_allowed_angle() -> None:
    rng = np.random.default_rng(11)
    a = _random_quats(rng, (4000,), 1.0)
    b = _random_quats(rng, (4000,), 1.0)
    b[::3] *= -1.0  # the other hemisphere: the same rotations, the shortest way must be taken
    b[1::7] = a[1::7]  # already there
    speed = rng.uniform(0.1, 20.0, 4000)  # rad/s
    dt = 1.0 / 60.0
    got, _ = pursue(b, a, None, step_bound(speed, dt), None)
    theta = quat.angle_between(a, b)
    allowed = np.minimum(speed * dt, np.pi)
    expected = np.where(
        (theta <= allowed)[:, None], b, quat.slerp(a, b, allowed / np.maximum(theta, 1e-300))
    )
    assert np.all(quat.angle_between(got, expected) < 1e-9)
    np.testing.assert_allclose(np.linalg.norm(got, axis=-1), 1.0, atol=1e-12)
    within = theta <= allowed
    assert 100 < within.sum() < 3900  # both branches are exercised
    np.testing.assert_array_equal(np.abs(got[within]), np.abs(b[within]))  # b itself, exactly


def test_without_a_smoothing_fraction_the_output_is_the_speed_limited_state() -> None:
    # An output state `y` with no fraction `s` to smooth it by is no smoothing, as none at all.
    rng = np.random.default_rng(13)
    goal, m, y = (_random_quats(rng, (200,), 0.7) for _ in range(3))
    bound = step_bound(rng.uniform(0.5, 10.0, 200), 1.0 / 60.0)
    alone, _ = pursue(goal, m, None, bound, None)
    m_next, y_next = pursue(goal, m, y, bound, None)
    np.testing.assert_array_equal(m_next, alone)
    assert y_next is m_next


def test_results_agree_across_memory_layouts() -> None:
    # quat.dot's einsum sums in an order that follows the memory layout, so layouts agree to
    # rounding; within the engine's one layout results are exact (the batch-of-one tests).
    rng = np.random.default_rng(12)
    q = _random_quats(rng, (300, 6), 0.7)
    limits = np.radians(rng.uniform([2, 2, 2, 0], [40, 40, 60, 30], size=(300, 6, 4)))
    f_q, f_lim = quat.component_major(q), quat.component_major(limits)
    assert f_q.flags.f_contiguous and not q.flags.f_contiguous
    reference = clamp(q, limits)
    for args in ((f_q, f_lim), (f_q, limits), (q, f_lim), (f_q[:, 1:4], f_lim[:, 1:4])):
        got = clamp(*args)
        want = reference if args[0].shape[1] == 6 else reference[:, 1:4]
        np.testing.assert_allclose(got, want, rtol=0, atol=ROUNDING)
    # the bound the engine passes in gives the same as the one clamp computes itself
    np.testing.assert_allclose(
        clamp(f_q, f_lim, twist_bound(limits[..., 3])), reference, rtol=0, atol=ROUNDING
    )

    goal = _random_quats(rng, (300, 6), 0.7)
    bound = step_bound(rng.uniform(0.5, 10.0, (300, 6)), 1.0 / 30.0)
    smooth = rng.uniform(0.0, 1.0, (300, 6))
    m_ref, y_ref = pursue(goal, q, goal, bound, smooth)
    m_f, y_f = pursue(
        quat.component_major(goal),
        f_q,
        quat.component_major(goal),
        np.asfortranarray(bound),
        np.asfortranarray(smooth),
    )
    np.testing.assert_allclose(m_f, m_ref, rtol=0, atol=ROUNDING)
    np.testing.assert_allclose(y_f, y_ref, rtol=0, atol=ROUNDING)

    target = rng.normal(size=(300, 6, 3))
    target[0, 0] = 0.0  # at the centre
    target[1, 1] = (0.0, 0.0, 0.05)  # inside the ray's buffer zone
    origin = np.broadcast_to(np.array([0.03, 0.2, 0.1]), (300, 6, 3))
    np.testing.assert_allclose(
        aim(quat.component_major(target), quat.component_major(origin)),
        aim(target, origin),
        rtol=0,
        atol=ROUNDING,
    )


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_forward_kinematics_of_a_big_crowd_equals_each_character_alone(dtype: type) -> None:
    rng = np.random.default_rng(13)
    sk = preset("smartbody")
    n = 5000  # a big crowd, composed and turned in whole-crowd calls
    local = quat.normalize(rng.normal(size=(n, len(sk.names), 4))).astype(dtype)
    root_pos = rng.normal(size=(n, 3))
    root_rot = quat.normalize(rng.normal(size=(n, 4)))
    pos, rot = forward_kinematics(sk, root_pos, root_rot, local)
    for row in (0, 1234, n - 1):
        one = slice(row, row + 1)
        p1, r1 = forward_kinematics(sk, root_pos[one], root_rot[one], local[one])
        np.testing.assert_array_equal(pos[one], p1)
        np.testing.assert_array_equal(rot[one], r1)
    # and the chain is composed as the definition says, joint by joint
    j = sk.index("skullbase")
    parent = int(sk.parents[j])
    tol = 1e-6 if dtype == np.float32 else 1e-15
    np.testing.assert_allclose(rot[:, j], quat.mul(rot[:, parent], local[:, j]), atol=tol)
    np.testing.assert_allclose(
        pos[:, j], pos[:, parent] + quat.rotate(rot[:, parent], sk.offsets[j]), atol=tol * 1e3
    )


def _eyes_apart() -> Skeleton:
    """The humanoid with a jaw listed between the eyes: they are no run of joints."""
    sk = preset("humanoid")
    left = sk.eyes[0]
    order = [*range(left + 1), len(sk.names), *range(left + 1, len(sk.names))]
    names = (*sk.names, "Jaw")
    parents = np.append(sk.parents, sk.index("Head"))
    keys = {k: tuple(order.index(j) for j in v) for k, v in sk.key_joints.items()}
    return Skeleton(
        names=tuple(names[i] for i in order),
        parents=np.array([order.index(parents[i]) if parents[i] >= 0 else -1 for i in order]),
        offsets=np.vstack((sk.offsets, [0.0, -0.05, 0.08]))[order],
        rest=np.vstack((sk.rest, quat.identity()))[order],
        key_joints=keys,
    )


@pytest.mark.parametrize("skeleton", ["smartbody", "eyes apart"])
def test_the_eyes_world_rotations_after_a_tick_are_forward_kinematics_bit_for_bit(
    skeleton: str,
) -> None:
    # Only the eyes move after the tick's forward kinematics, so the engine composes theirs
    # alone (quat.mul_pairs, in place where the eyes are a run of joints): it must give what
    # a whole pass gives.
    from gaze.engine import GazeRig
    from gaze.params import ControllerParams

    sk = preset(skeleton) if skeleton == "smartbody" else _eyes_apart()
    assert (sk.eyes[1] - sk.eyes[0] == 1) == (skeleton == "smartbody")
    rig = GazeRig(sk, layers=1, capacity=3)
    for row in range(3):
        rig.add_character()
        rig.start(row, 0, ControllerParams(), order=0)
    root_pos = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 2.0]])
    root_rot = quat.from_euler([0.0, 0.0, 10.0], [0.0, 30.0, 180.0], [0.0, 0.0, 0.0])
    targets = np.array([[[0.3, 1.7, 1.0]], [[-1.0, 1.2, 2.0]], [[0.0, 1.5, 0.5]]])
    base = quat.identity((3, len(sk.names)))
    for _ in range(5):
        pose = rig.step(1 / 60, root_pos, root_rot, base, targets, np.zeros((3, 1), bool))
    local = quat.component_major(pose, np.float32)  # the float32 pose the rig holds
    pos, rot = forward_kinematics(sk, root_pos, root_rot, local)
    np.testing.assert_array_equal(rig.world_rot, rot)
    np.testing.assert_array_equal(rig.world_pos, pos)
    assert quat.angle(pose[:, sk.eyes[0]]).max() > 0.05  # the eyes did turn


def _run_rig(rows_used: int, capacity: int, free: tuple[int, ...], ticks: int = 40) -> np.ndarray:
    """The local pose of a character at row 0 gazing at a moving target, among others."""
    from gaze.engine import GazeRig
    from gaze.params import ControllerParams

    sk = preset("smartbody")
    rig = GazeRig(sk, layers=2, capacity=capacity)
    for _ in range(rows_used):
        rig.add_character()
    for row in free:
        rig.remove_character(row)
    live = [r for r in range(rows_used) if r not in free]
    for row in live:
        rig.start(row, 0, ControllerParams(), order=0)
    c = rig.capacity
    targets = np.zeros((c, 2, 3))
    base = quat.identity((c, len(sk.names)))
    pose = np.empty(0)
    for tick in range(ticks):
        a = 0.1 * tick
        for k, row in enumerate(live):
            targets[row, 0] = (2.0 * np.sin(a + k), 1.6, 1.0 + np.cos(a + k))
        pose = rig.step(
            1.0 / 60.0, np.zeros((c, 3)), quat.identity(c), base, targets, np.zeros((c, 2), bool)
        )
    return pose[0]


def test_a_crowd_below_capacity_or_with_gaps_moves_each_character_as_alone() -> None:
    alone = _run_rig(1, 1, ())
    run_of_rows = _run_rig(5, 16, ())  # rows 0-4 of 16: the slices path
    with_gaps = _run_rig(5, 16, (1, 3))  # rows 0, 2, 4: the gathers path
    np.testing.assert_array_equal(run_of_rows, alone)
    np.testing.assert_array_equal(with_gaps, alone)
    assert quat.angle(alone[preset("smartbody").index("skullbase")]) > 0.05  # it did move


def test_forward_kinematics_of_levels_that_are_not_one_run_of_joints() -> None:
    from gaze.skeleton import Skeleton

    sk = preset("humanoid")
    # A joint under the hips listed last: depth 1 is joints (1, 8), which no slice covers.
    extra = Skeleton(
        names=(*sk.names, "Tail"),
        parents=np.append(sk.parents, 0),
        offsets=np.vstack((sk.offsets, [0.0, -0.1, -0.1])),
        rest=np.vstack((sk.rest, quat.identity())),
        key_joints=sk.key_joints,
    )
    assert not isinstance(extra.level_steps[1][0], slice)
    rng = np.random.default_rng(14)
    n, j = 7, len(extra.names)
    local = quat.normalize(rng.normal(size=(n, j, 4)))
    root_pos = rng.normal(size=(n, 3))
    root_rot = quat.normalize(rng.normal(size=(n, 4)))
    pos, rot = forward_kinematics(extra, root_pos, root_rot, local)
    for joint in range(j):
        parent = int(extra.parents[joint])
        p_rot = root_rot if parent < 0 else rot[:, parent]
        p_pos = root_pos if parent < 0 else pos[:, parent]
        np.testing.assert_allclose(rot[:, joint], quat.mul(p_rot, local[:, joint]), atol=1e-15)
        np.testing.assert_allclose(
            pos[:, joint], p_pos + quat.rotate(p_rot, extra.offsets[joint]), atol=1e-12
        )


def test_precomputed_and_conjugate_free_kernels_equal_their_plain_forms() -> None:
    rng = np.random.default_rng(15)
    q = _random_quats(rng, (500, 3), 1.5)
    v = rng.normal(size=(500, 3, 3))
    np.testing.assert_allclose(quat.rotate_inv(q, v), quat.rotate(quat.conj(q), v), atol=1e-14)
    back = quat.rotate(q, quat.rotate_inv(q, v))
    np.testing.assert_allclose(back, v, atol=1e-12)

    b = _random_quats(rng, (500, 3), 1.5)
    out = quat.empty((500, 3))
    assert quat.mul(q, b, out=out) is out
    np.testing.assert_array_equal(out, quat.mul(q, b))

    # The slerp correction as a polynomial in the dot product, against the fit's own form.
    t = rng.uniform(0.0, 1.0, (500, 3))
    d = np.abs(quat.dot(q, b))
    h = t - 0.5
    k_a = 1.0904 + d * (-3.2452 + d * (3.55645 - d * 1.43519))
    k_b = 0.848013 + d * (-1.06021 + d * 0.215638)
    fit = t + t * h * (t - 1.0) * (k_a * h * h + k_b)
    c = quat.slerp_poly(t)
    np.testing.assert_allclose(c[..., 0] + d * (c[..., 1] + d * (c[..., 2] + d * c[..., 3])), fit)
    pos = q * np.copysign(1.0, q[..., 3:4])
    np.testing.assert_array_equal(quat.fast_power_poly(pos, c), quat.fast_power(pos, t))
    np.testing.assert_array_equal(quat.fast_slerp_poly(q, b, c), quat.fast_slerp(q, b, t))
    assert np.all(quat.angle_between(quat.fast_slerp(q, b, t), quat.slerp(q, b, t)) < 2e-3)


def test_the_smoothed_output_is_the_smoothed_point_held_to_one_speed_step() -> None:
    # Fast joints reach the smoothed point itself; slow ones are held one step from where
    # the output was.
    rng = np.random.default_rng(31)
    y = quat.component_major(_random_quats(rng, (500, 6), 0.7))
    m = quat.component_major(quat.mul(y, _random_quats(rng, (500, 6), 0.02)))  # a small lag
    smooth = np.asfortranarray(rng.uniform(0.1, 0.9, (500, 6)))
    for speed, within in ((20.0, True), (0.2, False)):
        bound = np.asfortranarray(step_bound(np.full((500, 6), speed), 1.0 / 60.0))
        _, got = pursue(m, m, y, bound, smooth)
        y_next = quat.fast_slerp_poly(y, m, quat.slerp_poly(smooth))
        if within:
            np.testing.assert_array_equal(got, y_next)
        else:  # one step along the shortest arc toward the smoothed point
            turned, whole = quat.angle_between(y, got), quat.angle_between(y, y_next)
            assert np.count_nonzero(whole > 0.2 / 60.0) > 1000  # most are held
            np.testing.assert_allclose(turned, np.minimum(whole, 0.2 / 60.0), atol=1e-9)
            rest = quat.angle_between(got, y_next)
            np.testing.assert_allclose(turned + rest, whole, atol=1e-9)


def test_a_joint_without_smoothing_outputs_its_state_in_a_batch_with_smoothed_ones() -> None:
    # s = 1 is no smoothing: bit for bit the state, as in a batch that smooths nothing, so a
    # joint's motion does not depend on the others in its batch.
    rng = np.random.default_rng(37)
    goal, m, y = (quat.component_major(_random_quats(rng, (300, 6), 0.7)) for _ in range(3))
    bound = np.asfortranarray(step_bound(rng.uniform(0.5, 10.0, (300, 6)), 1.0 / 60.0))
    smooth = np.where(rng.random((300, 6)) < 0.5, 1.0, rng.uniform(0.1, 0.9, (300, 6)))
    m_next, y_next = pursue(goal, m, y, bound, np.asfortranarray(smooth))
    alone, _ = pursue(goal, m, None, bound, None)
    unsmoothed = smooth == 1.0
    np.testing.assert_array_equal(y_next[unsmoothed], alone[unsmoothed])
    np.testing.assert_array_equal(m_next, alone)
    # and the smoothed ones as in a batch where every joint smooths
    _, smoothed = pursue(goal, m, y, bound, np.asfortranarray(np.where(unsmoothed, 0.5, smooth)))
    np.testing.assert_array_equal(y_next[~unsmoothed], smoothed[~unsmoothed])


def test_a_run_of_rows_is_found_only_when_each_row_comes_once() -> None:
    from gaze.engine import _row_run

    assert _row_run(np.array([3, 4, 5, 6])) == slice(3, 7)
    assert _row_run(np.array([7])) == slice(7, 8)
    assert _row_run(np.array([], dtype=np.int64)) is None
    assert _row_run(np.array([0, 1, 3])) is None  # a gap
    assert _row_run(np.array([0, 1, 1, 2])) is None  # a row with two slots
    assert _row_run(np.array([0, 1, 1, 3])) is None  # both: the span alone would pass


def test_a_joint_of_weight_one_takes_the_aim_itself_in_any_batch() -> None:
    from gaze.motion import weighted_goal, whole_weights

    rng = np.random.default_rng(41)
    ray = quat.component_major(_random_quats(rng, (300, 3), 0.6), np.float32)
    ray *= np.copysign(1.0, ray[..., 3:4])  # aims are shortest arcs
    limits = np.asfortranarray(np.broadcast_to(np.radians([20.0, 20.0, 45.0, 15.0]), (300, 3, 4)))
    limits = limits.astype(np.float32)
    kept = ray.copy()
    whole = np.ones((300, 3), np.float32)
    assert whole_weights(whole) is True
    np.testing.assert_array_equal(weighted_goal(ray, None, whole, None, limits), clamp(ray, limits))
    np.testing.assert_array_equal(ray, kept)  # the caller's aim is not written into
    mixed = np.where(rng.random((300, 3)) < 0.5, np.float32(1.0), np.float32(0.4))
    assert whole_weights(mixed) is None and whole_weights(mixed * 0.5) is False
    got = weighted_goal(ray, None, mixed, None, limits)
    full = mixed == 1.0
    alone_whole = weighted_goal(ray, None, whole, None, limits, whole=True)
    alone_part = weighted_goal(ray, None, np.full_like(mixed, 0.4), None, limits, whole=False)
    np.testing.assert_array_equal(got[full], alone_whole[full])
    np.testing.assert_array_equal(got[~full], alone_part[~full])


def test_an_averted_aim_takes_its_share_as_the_same_rotation_given_as_the_aim() -> None:
    # The offset turns the aim, and the product is brought back to w >= 0 (the shortest arc)
    # before the share is taken: a share of -q would go the long way round.
    from gaze.motion import weighted_goal

    rng = np.random.default_rng(43)
    ray = _random_quats(rng, (400,), 0.6)
    ray *= np.copysign(1.0, ray[..., 3:4])  # aims are shortest arcs
    offset = _random_quats(rng, (400,), 1.5)
    averted = quat.mul(ray, offset)
    assert np.any(averted[..., 3] < 0.0)  # some products leave the aim's hemisphere
    averted *= np.copysign(1.0, averted[..., 3:4])
    limits = np.broadcast_to(np.radians([20.0, 20.0, 45.0, 15.0]), (400, 4))
    weight = rng.uniform(0.2, 0.9, 400)
    got = weighted_goal(ray, offset, weight, None, limits)
    np.testing.assert_allclose(got, weighted_goal(averted, None, weight, None, limits), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(got, axis=-1), 1.0, atol=1e-12)


def test_characters_of_other_priorities_and_weights_in_one_crowd_move_as_alone() -> None:
    # A priority joint in the body has weight 1 (its phase mixes weights) and a ray that
    # starts off its centre (the measure turns two vectors): neither may change a neighbour.
    from gaze.engine import GazeRig
    from gaze.keys import Key
    from gaze.params import ControllerParams

    sk = preset("smartbody")
    kinds = [ControllerParams(), ControllerParams(priority=Key.HEAD), ControllerParams()]

    def run(rows: list[int]) -> tuple[np.ndarray, np.ndarray]:
        rig = GazeRig(sk, layers=1, capacity=len(rows))
        for k, row in enumerate(rows):
            rig.add_character()
            rig.start(k, 0, kinds[row], order=0)
        n = len(rows)
        targets = np.array([[[0.8 - 0.5 * r, 1.4 + 0.1 * r, 1.5]] for r in rows])
        base = quat.identity((n, len(sk.names)))
        for _ in range(20):
            pose = rig.step(
                1 / 60, np.zeros((n, 3)), quat.identity(n), base, targets, np.zeros((n, 1), bool)
            )
        return pose, rig.error_deg[:, 0].copy()

    pose, error = run([0, 1, 2])
    for k in range(3):
        alone_pose, alone_error = run([k])
        np.testing.assert_array_equal(pose[k], alone_pose[0])
        np.testing.assert_array_equal(error[k], alone_error[0])
    assert error[1] < 5.0 and quat.angle(pose[1, sk.index("skullbase")]) > 0.02  # it moved
