"""Layered controllers, fades, the additive layer (VOR), determinism and batch equivalence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_gaze_engine import Scene, _point

from gaze import quat
from gaze.keys import Key
from gaze.layering import blend_layers, layer_plan
from gaze.params import ControllerParams

# The engine computes in float32 (docs/gaze.md, "Precision"): agreement to this, in radians
# or meters, is agreement to its working precision.
F32 = 1e-6

Z = np.array([0.0, 0.0, 1.0])


def _joint_names(scene: Scene, keys: tuple[Key, ...]) -> list[int]:
    return [j for k in keys for j in scene.sk.key_joints[k]]


def test_glance_overrides_only_its_keys_and_the_base_takes_them_back() -> None:
    scene = Scene()
    base_target = _point(-30, 0, 2.0, 1.6)
    glance_target = _point(40, 10, 2.0, 1.6)
    scene.rig.start(0, 0, ControllerParams(), order=0)
    scene.targets[0, 0] = base_target
    alone = scene.run(3.0)[0].copy()
    low = _joint_names(scene, (Key.BACK, Key.CHEST))
    high = _joint_names(scene, (Key.NECK, Key.HEAD, Key.EYES))

    scene.rig.start(0, 1, ControllerParams(low=Key.NECK), order=1)
    scene.targets[0, 1] = glance_target
    with_glance = scene.run(3.0)[0].copy()
    np.testing.assert_allclose(with_glance[low], alone[low], atol=F32)  # untouched below
    assert np.all(np.degrees(quat.angle_between(with_glance[high[:-2]], alone[high[:-2]])) > 1)
    assert np.all(scene.eye_errors(layer=1) < 0.5)  # the glance owns the eyes

    scene.rig.stop(0, 1)
    back = scene.run(3.0)[0]
    assert np.all(np.degrees(quat.angle_between(back, alone)) < 0.5)
    assert np.all(scene.eye_errors(layer=0) < 0.5)


def test_lower_order_does_not_override_higher() -> None:
    scene = Scene()
    scene.rig.start(0, 1, ControllerParams(), order=5)
    scene.rig.start(0, 0, ControllerParams(low=Key.NECK), order=1)
    scene.targets[0, 1] = _point(-30, 0, 2.0, 1.6)
    scene.targets[0, 0] = _point(40, 0, 2.0, 1.6)
    scene.run(3.0)
    assert np.all(scene.eye_errors(layer=1) < 0.5)
    assert np.all(scene.eye_errors(layer=0) > 10)


def test_two_controllers_on_mutually_exclusive_joints() -> None:
    scene = Scene()
    torso = ControllerParams(low=Key.BACK, high=Key.CHEST)
    head = ControllerParams(low=Key.NECK, high=Key.EYES)
    scene.rig.start(0, 0, torso, order=0)
    scene.rig.start(0, 1, head, order=1)
    scene.targets[0, 0] = _point(50, 0, 2.0, 1.6)  # the chest turns one way
    scene.targets[0, 1] = _point(-40, 0, 2.0, 1.6)  # the head and eyes the other
    pose = scene.run(3.0)[0]
    spine3 = scene.sk.index("spine3")
    assert float(quat.to_euler(pose[spine3])[1]) > 3.0
    skull = scene.sk.index("skullbase")
    assert float(quat.to_euler(scene.rig.world_rot[0, skull])[1]) < -3.0
    assert np.all(scene.eye_errors(layer=1) < 0.5)

    alone = Scene()
    alone.rig.start(0, 0, torso, order=0)
    alone.targets[0, 0] = scene.targets[0, 0]
    low = _joint_names(scene, (Key.BACK, Key.CHEST))
    np.testing.assert_allclose(alone.run(3.0)[0][low], pose[low], atol=F32)


def test_fade_in_ramps_the_weight_over_the_given_time() -> None:
    scene = Scene()
    scene.rig.start(0, 0, ControllerParams(), order=0, fade_in=0.5)
    scene.targets[0, 0] = _point(40, 0, 2.0, 1.6)
    weights = []
    for _ in range(60):
        scene.step(1.0 / 60.0)
        weights.append(float(scene.rig.weight[0, 0]))
    assert weights[0] == pytest.approx(1.0 / 30.0)
    assert weights[14] == pytest.approx(0.5)
    assert weights[29] == pytest.approx(1.0)
    assert np.all(np.diff(weights) >= 0)


def test_fade_is_rate_independent_and_fades_out_to_the_base_pose() -> None:
    final = {}
    for rate in (30.0, 120.0):
        scene = Scene()
        scene.rig.start(0, 0, ControllerParams(), order=0)
        scene.targets[0, 0] = _point(40, 0, 2.0, 1.6)
        scene.run(2.0, rate)
        scene.rig.fade(0, 0, to=0.0, seconds=1.0)
        scene.run(0.5, rate)
        final[rate] = float(scene.rig.weight[0, 0])
        pose = scene.run(0.6, rate)[0]
        assert scene.rig.weight[0, 0] == 0.0
        np.testing.assert_allclose(pose, scene.base[0], atol=1e-12)
    assert final[30.0] == pytest.approx(0.5) and final[120.0] == pytest.approx(0.5)


def test_fade_to_partial_weight_blends_halfway() -> None:
    scene = Scene()
    scene.rig.start(0, 0, ControllerParams(low=Key.HEAD, high=Key.HEAD), order=0)
    scene.targets[0, 0] = _point(40, 0, 2.0, 1.6)
    head = scene.sk.index("skullbase")
    full = quat.angle(scene.run(2.0)[0, head])
    scene.rig.fade(0, 0, to=0.5, seconds=0.0)
    half = quat.angle(scene.run(0.1)[0, head])
    assert half == pytest.approx(0.5 * full, rel=0.02)


X = np.array([1.0, 0.0, 0.0])


@pytest.mark.parametrize("depth", [1, 2])
def test_blending_over_a_base_stored_with_w_below_zero_takes_the_short_way(depth: int) -> None:
    # (0, 0, 0, -1) is the identity: a 40 deg slot at half weight over it ends at 20 deg, as
    # over (0, 0, 0, 1). A blend that ignored the sign would end 160 deg away.
    turned = quat.from_axis_angle(X, math.radians(40.0))
    for base_w in (1.0, -1.0):
        base = np.array([[[0.0, 0.0, 0.0, base_w]]])  # (C=1, K=1, 4)
        if depth == 1:
            plan = layer_plan(np.array([0]), np.array([0]), np.array([0]))
            alpha, rot = np.array([[0.5]]), turned[None, None]
        else:  # a second slot of weight 0 below: the stacked closed form
            plan = layer_plan(np.array([0, 0]), np.array([0, 1]), np.array([0, 1]))
            alpha, rot = np.array([[0.0], [0.5]]), np.stack((turned, turned))[:, None]
        assert plan.depth == depth
        rows, out = blend_layers(plan, alpha, rot, base)
        assert rows.tolist() == [0]
        want = quat.from_axis_angle(X, math.radians(20.0))
        assert math.degrees(quat.angle_between(out[0, 0], want)) < 1e-9


def test_a_base_pose_given_with_w_below_zero_moves_the_rig_alike() -> None:
    poses = []
    for sign in (1.0, -1.0):
        scene = Scene()
        scene.base[0] *= sign  # the same rest pose, every rotation as -q
        params = ControllerParams(low=Key.NECK, blend={Key.NECK: 0.5, Key.HEAD: 0.5})
        scene.rig.start(0, 0, params, order=0)
        scene.targets[0, 0] = _point(40, 10, 2.0, 1.6)
        poses.append(scene.run(2.0)[0])
    head = scene.sk.index("skullbase")
    assert math.degrees(quat.angle(poses[0][head])) > 5.0  # it moved: the blend was seen
    assert np.all(np.degrees(quat.angle_between(poses[1], poses[0])) < 1e-3)


def test_eyes_hold_their_target_through_an_additive_nod() -> None:
    """VOR: a nod added over the gaze moves the head; the eyes stay on target every tick."""
    scene = Scene()
    scene.rig.start(0, 0, ControllerParams(), order=0)
    scene.targets[0, 0] = _point(15, 5, 2.0, 1.6)
    scene.run(3.0)
    head = scene.sk.index("skullbase")
    j = len(scene.sk.names)
    worst, moved = 0.0, 0.0
    before = scene.rig.world_rot[0, head].copy()
    for tick in range(60):
        nod = quat.from_euler(15.0 * math.sin(2 * math.pi * tick / 30.0), 0.0, 0.0)
        scene.additive = quat.identity((1, j))
        scene.additive[0, head] = nod
        scene.step(1.0 / 60.0)
        moved = max(moved, math.degrees(quat.angle_between(before, scene.rig.world_rot[0, head])))
        worst = max(worst, float(np.max(scene.eye_errors())))
    assert moved > 10.0  # the nod really moves the head
    assert worst < 0.5


def test_same_inputs_give_the_same_outputs() -> None:
    runs = []
    for _ in range(2):
        scene = Scene(n=3)
        for r in range(3):
            scene.rig.start(r, 0, ControllerParams(time_hint=0.8), order=0)
        scene.targets[:, 0] = [_point(10 * r - 20, 5, 2.0, 1.6) for r in range(3)]
        runs.append(scene.run(1.0))
    assert np.array_equal(runs[0], runs[1])


def test_a_character_in_a_batch_of_100_moves_exactly_as_alone() -> None:
    rng = np.random.default_rng(7)

    def configure(scene: Scene, row: int, seed: int) -> None:
        local = np.random.default_rng(seed)
        scene.rig.start(row, 0, ControllerParams(), order=0)
        scene.targets[row, 0] = _point(local.uniform(-90, 90), local.uniform(-20, 20), 2.0, 1.6)
        if seed % 3 == 0:
            scene.rig.start(row, 1, ControllerParams(low=Key.NECK), order=1, fade_in=0.3)
            scene.targets[row, 1] = _point(local.uniform(-90, 90), 0, 1.0, 1.6)

    batch = Scene(n=100)
    seeds = rng.integers(0, 1000, 100)
    for row in range(100):
        configure(batch, row, int(seeds[row]))
    pose_batch = batch.run(1.0)
    for row in (0, 3, 42, 99):
        alone = Scene(n=1)
        configure(alone, 0, int(seeds[row]))
        pose_alone = alone.run(1.0)
        assert np.array_equal(pose_alone[0], pose_batch[row])
        assert np.array_equal(alone.rig.world_rot[0], batch.rig.world_rot[row])


def test_additive_for_some_rows_equals_the_whole_crowds() -> None:
    """Nods given for the nodding rows alone move the crowd exactly as a full additive
    array that is identity elsewhere."""
    nodding = np.array([2, 25, 26, 50])
    scenes = [Scene(n=60), Scene(n=60)]
    for scene in scenes:
        for row in range(60):
            scene.rig.start(row, 0, ControllerParams(), order=0)
            scene.targets[row, 0] = _point(3.0 * row - 90.0, 5.0, 2.0, 1.6)
    j = len(scenes[0].sk.names)
    head = scenes[0].sk.key_joints[Key.HEAD][0]
    eye = scenes[0].sk.eyes[0]
    poses = []
    for tick in range(30):
        sparse = quat.identity((len(nodding), j))
        sparse[:, head] = quat.from_euler(10.0 * math.sin(tick / 5.0) + nodding, 0.0, 0.0)
        sparse[:, eye] = quat.from_euler(0.0, 4.0, 0.0)
        dense = quat.identity((60, j))
        dense[nodding] = sparse
        scenes[0].additive = dense
        scenes[1].additive, scenes[1].additive_rows = sparse, nodding
        poses = [scene.step(1.0 / 60.0) for scene in scenes]
        np.testing.assert_array_equal(poses[1], poses[0])
    np.testing.assert_array_equal(scenes[1].rig.world_rot, scenes[0].rig.world_rot)
    # The nodding rows really differ from a still neighbour aiming the same way.
    alone = Scene(n=60)
    for row in range(60):
        alone.rig.start(row, 0, ControllerParams(), order=0)
    alone.targets[:] = scenes[0].targets
    still = alone.run(0.5)
    assert not np.allclose(still[25], poses[0][25])
    np.testing.assert_array_equal(still[24], poses[0][24])


@pytest.mark.parametrize(
    ("rows", "message"),
    [([1, 1], "increase strictly"), ([5], "within 0..1"), ([0.5], "row indices")],
)
def test_bad_additive_rows_are_named(rows: list[float], message: str) -> None:
    scene = Scene(n=2)
    scene.additive = quat.identity((len(rows), len(scene.sk.names)))
    scene.additive_rows = np.array(rows)
    with pytest.raises(ValueError, match=message):
        scene.step(1.0 / 60.0)


def test_rows_grow_and_are_reused() -> None:
    scene = Scene(n=1)
    scene.rig.start(0, 0, ControllerParams(), order=0)
    scene.targets[0, 0] = _point(30, 0, 2.0, 1.6)
    scene.run(1.0)
    held = scene.rig.world_rot[0].copy()
    rows = [scene.rig.add_character() for _ in range(5)]
    assert scene.rig.capacity >= 6 and rows == [1, 2, 3, 4, 5]
    np.testing.assert_array_equal(scene.rig.world_rot[0], held)
    scene.rig.remove_character(3)
    assert not scene.rig.alive[3] and scene.rig.add_character() == 3
    with pytest.raises(ValueError, match="row"):
        scene.rig.start(scene.rig.capacity, 0, ControllerParams(), order=0)


def test_update_keeps_the_motion_state() -> None:
    scene = Scene()
    scene.rig.start(0, 0, ControllerParams(low=Key.EYES), order=0)
    scene.targets[0, 0] = _point(30, 0, 2.0, 1.6)
    scene.run(1.0)
    eyes_before = scene.rig.world_rot[0, list(scene.sk.eyes)].copy()
    scene.rig.update(0, 0, ControllerParams(low=Key.HEAD, head_speed=50.0))
    pose = scene.step(1.0 / 60.0)
    eyes_after = scene.rig.world_rot[0, list(scene.sk.eyes)]
    assert np.all(np.degrees(quat.angle_between(eyes_before, eyes_after)) < 1.0)  # no jump
    head = scene.sk.index("skullbase")
    first = quat.angle(pose[0, head])
    assert 0.0 < first <= math.radians(50.0 / 60.0) + 1e-9  # the head starts at its new speed
    with pytest.raises(ValueError, match="not running"):
        scene.rig.update(0, 1, ControllerParams())


def test_the_layer_plan_stacks_each_rows_slots_by_order_then_layer() -> None:
    rng = np.random.default_rng(21)
    for trial in range(300):
        m = int(rng.integers(0, 25))
        if trial % 3:
            rows = np.sort(rng.integers(0, 8, m))
        else:  # a row each, in row order: the plan's shortcut
            rows = np.sort(rng.choice(40, m, replace=False))
        order, layer = rng.integers(0, 3, m), rng.permutation(m)
        plan = layer_plan(rows, order, layer)
        unique = len(set(rows.tolist())) == m
        assert plan.dense == (m > 0 and unique)
        if plan.dense:
            assert list(plan.sort) == list(range(m)) and plan.depth == 1
        assert list(plan.rows) == sorted(set(rows.tolist()))
        assert plan.depth == (max(np.bincount(rows)) if m else 0)
        for k in range(m):  # the slot sits in its row's stack below every slot above it
            assert plan.rows[plan.seg[k]] == rows[k]
            same = rows == rows[k]
            below = same & ((order < order[k]) | ((order == order[k]) & (layer < layer[k])))
            assert plan.rank[k] == np.count_nonzero(below)


def _moving_crowd(n: int) -> Scene:
    scene = Scene(n=n)
    for row in range(n):
        scene.rig.start(row, 0, ControllerParams(time_hint=0.6), order=0)
        scene.targets[row, 0] = _point(25.0 * row - 40.0, 10.0, 2.0, 1.6)
    scene.rig.start(1, 1, ControllerParams(low=Key.NECK), order=1, fade_in=0.4)
    scene.targets[1, 1] = _point(-60.0, 0.0, 1.0, 1.6)
    return scene


def test_checked_input_changes_nothing_and_advance_is_step() -> None:
    one, two = _moving_crowd(3), _moving_crowd(3)
    one.targets[2, 0] = np.nan
    with pytest.raises(ValueError, match="targets"):
        one.step(1.0 / 60.0)
    one.targets[2, 0] = two.targets[2, 0]
    for _ in range(10):
        inputs = one.rig.checked(
            1.0 / 60.0, one.root_pos, one.root_rot, one.base, one.targets, one.is_dir
        )
        np.testing.assert_array_equal(one.rig.advance(inputs), two.step(1.0 / 60.0))
    capacity = one.rig.capacity
    while one.rig.capacity == capacity:  # the rig grows: inputs checked before no longer fit
        one.rig.add_character()
    with pytest.raises(ValueError, match="rows"):
        one.rig.advance(inputs)
