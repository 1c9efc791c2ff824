"""The batched gaze controller: convergence, limits, speed, rates, priority, bias, aversion."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gaze import quat
from gaze.engine import GazeRig
from gaze.keys import Key
from gaze.limits import swing_twist
from gaze.params import Bias, ControllerParams, Offset
from gaze.skeleton import preset
from gaze.timing import hint_head_speed, smoothing_lag

# The engine computes in float32 (docs/gaze.md, "Precision"): agreement to this, in radians
# or meters, is agreement to its working precision.
F32 = 1e-6

Z = np.array([0.0, 0.0, 1.0])


class Scene:
    """One rig and the per-tick inputs of its characters (all rows at the origin, facing +Z)."""

    def __init__(self, skeleton: str = "smartbody", n: int = 1, layers: int = 2) -> None:
        self.sk = preset(skeleton)
        self.rig = GazeRig(self.sk, layers=layers, capacity=n)
        self.rows = [self.rig.add_character() for _ in range(n)]
        self.resize()

    def resize(self) -> None:
        c, n_layers, j = self.rig.capacity, self.rig.layers, len(self.sk.names)
        self.root_pos = np.zeros((c, 3))
        self.root_rot = quat.identity(c)
        self.base = quat.identity((c, j))
        self.targets = np.zeros((c, n_layers, 3))
        self.is_dir = np.zeros((c, n_layers), dtype=bool)
        self.additive: np.ndarray | None = None
        self.additive_rows: np.ndarray | None = None

    def step(self, dt: float, measure: Any = True) -> np.ndarray:
        return self.rig.step(
            dt,
            self.root_pos,
            self.root_rot,
            self.base,
            self.targets,
            self.is_dir,
            self.additive,
            additive_rows=self.additive_rows,
            measure=measure,
        )

    def run(self, seconds: float, rate: float = 60.0) -> np.ndarray:
        pose = None
        for _ in range(round(seconds * rate)):
            pose = self.step(1.0 / rate)
        assert pose is not None
        return pose

    def eye_errors(self, row: int = 0, layer: int = 0) -> np.ndarray:
        """Angle (deg) between each eye's +Z and the way to the slot's target."""
        out = []
        for e in self.sk.eyes:
            fwd = quat.rotate(self.rig.world_rot[row, e], Z)
            way = self.targets[row, layer] - self.rig.world_pos[row, e]
            out.append(math.degrees(math.acos(np.clip(fwd @ way / np.linalg.norm(way), -1, 1))))
        return np.array(out)


def _head_forward(scene: Scene, row: int = 0) -> np.ndarray:
    return quat.rotate(scene.rig.world_rot[row, scene.sk.key_joints[Key.HEAD][0]], Z)


def _angle(u: np.ndarray, v: np.ndarray) -> float:
    c = u @ v / (np.linalg.norm(u) * np.linalg.norm(v))
    return math.degrees(math.acos(np.clip(c, -1.0, 1.0)))


def _point(heading: float, pitch: float, dist: float, eye_height: float) -> np.ndarray:
    """A point at `dist` m from the eyes' height, `heading` left and `pitch` down (degrees)."""
    h, p = math.radians(heading), math.radians(pitch)
    return np.array(
        [
            dist * math.cos(p) * math.sin(h),
            eye_height - dist * math.sin(p),
            dist * math.cos(p) * math.cos(h),
        ]
    )


TARGETS = [(0, 0, 2.0), (40, 0, 1.5), (-60, 10, 3.0), (20, -25, 1.0), (-10, 30, 0.8), (75, 5, 2.5)]


@pytest.mark.parametrize("skeleton", ["smartbody", "humanoid"])
@pytest.mark.parametrize(("heading", "pitch", "dist"), TARGETS)
def test_eyes_converge_on_targets_inside_limits(
    skeleton: str, heading: float, pitch: float, dist: float
) -> None:
    scene = Scene(skeleton)
    scene.rig.start(0, 0, ControllerParams(), order=0)
    scene.targets[0, 0] = _point(heading, pitch, dist, 1.6)
    scene.run(3.0)
    errors = scene.eye_errors()
    assert np.all(errors < 0.5), errors
    assert scene.rig.acquired[0, 0]
    assert scene.rig.error_deg[0, 0] < 0.5


def test_near_target_makes_the_eyes_converge() -> None:
    scene = Scene("humanoid")
    scene.rig.start(0, 0, ControllerParams(low=Key.EYES), order=0)
    scene.targets[0, 0] = [0.0, 1.63, 0.3]
    scene.run(1.0)
    left, right = scene.sk.eyes
    lf = quat.rotate(scene.rig.world_rot[0, left], Z)
    rf = quat.rotate(scene.rig.world_rot[0, right], Z)
    assert lf[0] < -0.05 and rf[0] > 0.05  # each eye turns inward
    assert np.all(scene.eye_errors() < 0.5)


def _joint_speeds(head: float, eyes: float, weights: list[float]) -> list[float]:
    total = sum(weights)
    return [head * w / total for w in weights] + [eyes, eyes]


def _limits_per_joint(skeleton: str) -> list[tuple[float, float, float, float]]:
    table = {
        Key.BACK: (15, 15, 30, 10),
        Key.CHEST: (6, 6, 15, 5),
        Key.NECK: (25, 25, 60, 20),
        Key.HEAD: (20, 20, 45, 15),
        Key.EYES: (35, 35, 40, 0),
    }
    sk = preset(skeleton)
    out = []
    for key in Key:
        n = 1 if key == Key.EYES else len(sk.key_joints[key])
        out += [tuple(v / n for v in table[key])] * len(sk.key_joints[key])
    return out


@pytest.mark.parametrize("skeleton", ["smartbody", "humanoid"])
def test_limits_and_speeds_hold_on_every_tick(skeleton: str) -> None:
    scene = Scene(skeleton)
    sk = scene.sk
    scene.rig.start(0, 0, ControllerParams(), order=0)
    gaze_joints = list(sk.body_joints) + list(sk.eyes)
    nb = len(sk.body_joints)
    weights = [1.0 / (nb + 1 - i) for i in range(nb)]
    speeds = np.radians(_joint_speeds(180.0, 1000.0, weights))
    limits = np.radians(_limits_per_joint(skeleton))
    rate = 60.0
    prev = scene.base[0, gaze_joints].copy()
    rng = np.random.default_rng(3)
    worst_speed = worst_limit = 0.0
    for tick in range(360):
        if tick % 30 == 0:  # jump to a new target, some far outside the limits or behind
            h, p = rng.uniform(-180, 180), rng.uniform(-80, 80)
            scene.targets[0, 0] = _point(h, p, rng.uniform(0.5, 4.0), 1.6)
        pose = scene.step(1.0 / rate)[0, gaze_joints]
        moved = quat.angle_between(prev, pose)
        worst_speed = max(worst_speed, float(np.max(moved - speeds / rate)))
        sx, sy, tw = swing_twist(pose)
        a = np.where(sx > 0, limits[:, 1], limits[:, 0])
        ellipse = (sx / np.maximum(a, 1e-9)) ** 2 + (sy / limits[:, 2]) ** 2
        worst_limit = max(worst_limit, float(np.max(ellipse - 1.0)))
        assert np.all(np.abs(tw) <= limits[:, 3] + 1e-6), (tick, np.degrees(tw))
        prev = pose
    assert worst_speed <= F32
    assert worst_limit <= 1e-6


@pytest.mark.parametrize("skeleton", ["smartbody", "humanoid"])
def test_frame_rates_reach_the_same_pose(skeleton: str) -> None:
    poses = {}
    for rate in (30.0, 60.0, 120.0):
        scene = Scene(skeleton)
        scene.rig.start(0, 0, ControllerParams(), order=0)
        scene.targets[0, 0] = _point(70, 15, 2.0, 1.6)
        poses[rate] = scene.run(2.5, rate)[0]
    for rate in (30.0, 120.0):
        diff = np.degrees(quat.angle_between(poses[rate], poses[60.0]))
        assert np.all(diff < 0.5), (rate, diff)


def test_frame_rates_follow_the_same_path() -> None:
    """Halfway through a shift the pose is also nearly rate independent (speed and smoothing)."""
    poses = {}
    for rate in (30.0, 120.0):
        scene = Scene()
        scene.rig.start(0, 0, ControllerParams(), order=0)
        scene.targets[0, 0] = _point(80, 0, 2.0, 1.6)
        poses[rate] = scene.run(0.2, rate)[0]
    head = scene.sk.index("skullbase")
    assert quat.angle(poses[30.0][head]) > math.radians(3)  # mid-shift, not at rest
    assert math.degrees(quat.angle_between(poses[30.0][head], poses[120.0][head])) < 1.5


def test_lower_priority_commits_the_spine_more() -> None:
    amounts = {}
    for priority in (Key.EYES, Key.NECK, Key.CHEST):
        scene = Scene()
        scene.rig.start(0, 0, ControllerParams(priority=priority), order=0)
        scene.targets[0, 0] = _point(35, 10, 2.0, 1.6)
        pose = scene.run(3.0)[0]
        amounts[priority] = math.degrees(quat.angle(pose[scene.sk.index("spine1")]))
        assert np.all(scene.eye_errors() < 0.5)
    assert amounts[Key.CHEST] > amounts[Key.NECK] > amounts[Key.EYES] > 0.5


def test_priority_joint_acquires_the_target() -> None:
    scene = Scene()
    scene.rig.start(0, 0, ControllerParams(priority=Key.HEAD), order=0)
    target = _point(25, 5, 2.0, 1.6)
    scene.targets[0, 0] = target
    scene.run(3.0)
    assert scene.rig.error_deg[0, 0] < 1.0 and scene.rig.acquired[0, 0]
    head = scene.sk.index("skullbase")
    head_rot = scene.rig.world_rot[0, head]
    iod = np.linalg.norm(np.subtract(*scene.rig.world_pos[0, list(scene.sk.eyes)]))
    mid = scene.rig.world_pos[0, list(scene.sk.eyes)].mean(axis=0)
    front = mid + quat.rotate(head_rot, [0.0, 0.0, iod])
    assert _angle(quat.rotate(head_rot, Z), target - front) < 1.0


@pytest.mark.parametrize(
    "bias", [Bias(pitch=12.0), Bias(heading=-15.0), Bias(pitch=-8, heading=10)]
)
def test_head_bias_offsets_the_head_while_the_eyes_stay(bias: Bias) -> None:
    target = _point(20, 5, 2.0, 1.6)
    runs = {}
    for b in (None, bias):
        scene = Scene()
        params = ControllerParams(bias={} if b is None else {Key.HEAD: b})
        scene.rig.start(0, 0, params, order=0)
        scene.targets[0, 0] = target
        scene.run(3.0)
        head = scene.sk.index("skullbase")
        runs[b is None] = scene.rig.world_rot[0, head]
        assert np.all(scene.eye_errors() < 0.5)
    offset = quat.mul(quat.conj(runs[True]), runs[False])
    expected = quat.from_euler(bias.pitch, bias.heading, bias.roll)
    assert math.degrees(quat.angle_between(offset, expected)) < 1.0


def test_bias_roll_is_applied() -> None:
    scene = Scene()
    scene.rig.start(0, 0, ControllerParams(bias={Key.HEAD: Bias(roll=10.0)}), order=0)
    scene.targets[0, 0] = _point(0, 0, 2.0, 1.6)
    pose = scene.run(2.0)[0]
    _, _, roll = quat.to_euler(pose[scene.sk.index("skullbase")])
    assert float(roll) == pytest.approx(10.0, abs=1.0)


def test_an_offset_roll_rolls_the_keys_it_is_on() -> None:
    # sbm:roll: the aversion's roll about the joint's own forward axis (SmartBody's offset),
    # taken by the task weight as the rest of the offset is: the priority head's is 1.
    scene = Scene()
    offset = Offset(roll=12.0, keys=(Key.HEAD,))
    scene.rig.start(0, 0, ControllerParams(priority=Key.HEAD, offset=offset), order=0)
    scene.targets[0, 0] = _point(0, 0, 2.0, 1.6)
    pose = scene.run(2.0)[0]
    _, _, roll = quat.to_euler(pose[scene.sk.index("skullbase")])
    assert float(roll) == pytest.approx(12.0, abs=1.0)
    assert np.all(scene.eye_errors() < 0.5)  # a roll does not move the aim


def test_task_weights_override_the_chain_per_key() -> None:
    target = _point(35, 10, 2.0, 1.6)
    turns = {}
    for name, weights in [
        ("chain", None),
        ("no body", {Key.BACK: 0.0, Key.CHEST: 0.0}),
        ("full head", {Key.HEAD: 1.0}),
    ]:
        scene = Scene()
        scene.rig.start(0, 0, ControllerParams(task_weights=weights), order=0)
        scene.targets[0, 0] = target
        pose = scene.run(3.0)[0]
        body = [j for k in (Key.BACK, Key.CHEST) for j in scene.sk.key_joints[k]]
        head = scene.sk.key_joints[Key.HEAD][0]
        turns[name] = (float(np.degrees(quat.angle(pose[body])).max()), _head_forward(scene))
        assert np.all(scene.eye_errors() < 0.5), name  # the eyes take up what is left
    assert turns["chain"][0] > 0.5 and turns["no body"][0] < 1e-3
    way = target - scene.rig.world_pos[0, head]
    # A head of weight 1 faces the target; the chain's 1/2 leaves it well short.
    assert _angle(turns["full head"][1], way) < 2.0 < 5.0 < _angle(turns["chain"][1], way)


def test_acquired_is_an_error_of_one_degree_at_most() -> None:
    # Slow speeds, so the error passes through every value between 30 deg and 0 on the way.
    scene = Scene()
    scene.rig.start(0, 0, ControllerParams(head_speed=20.0, eye_speed=20.0), order=0)
    scene.targets[0, 0] = _point(30, 0, 2.0, 1.6)
    seen = []
    for _ in range(300):
        scene.step(1.0 / 60.0)
        seen.append((float(scene.rig.error_deg[0, 0]), bool(scene.rig.acquired[0, 0])))
    assert all(acquired == (error <= 1.0) for error, acquired in seen)
    assert sum(1.0 < error <= 3.0 for error, _ in seen) >= 3  # close to the line, not over it
    assert seen[-1][1]


@pytest.mark.parametrize(("direction", "angle"), [(0, 10), (90, 20), (225, 15), (180, 5)])
def test_aversion_leaves_the_eyes_off_target_by_the_angle(direction: float, angle: float) -> None:
    scene = Scene()
    offset = Offset(direction=direction, angle=angle)
    scene.rig.start(0, 0, ControllerParams(offset=offset), order=0)
    scene.targets[0, 0] = _point(10, 0, 2.0, 1.6)
    scene.run(3.0)
    errors = scene.eye_errors()
    assert np.all(np.abs(errors - angle) < 1.0), errors
    assert scene.rig.acquired[0, 0]  # acquired means: on the averted target


def test_aversion_direction_is_polar_in_the_body_frame() -> None:
    looks = {}
    for direction in (0, 90, 180, 270):
        scene = Scene()
        off = Offset(direction=direction, angle=15, keys=(Key.EYES,))
        scene.rig.start(0, 0, ControllerParams(low=Key.EYES, offset=off), order=0)
        scene.targets[0, 0] = [0.0, 1.607, 3.0]
        scene.run(1.0)
        looks[direction] = quat.rotate(scene.rig.world_rot[0, scene.sk.eyes[0]], Z)
    assert looks[0][1] > 0.2  # up
    assert looks[90][0] < -0.2  # the character's right is -X
    assert looks[180][1] < -0.2  # down
    assert looks[270][0] > 0.2  # left


def test_offset_only_on_chosen_keys() -> None:
    scene = Scene()
    off = Offset(direction=90, angle=20, keys=(Key.EYES,))
    scene.rig.start(0, 0, ControllerParams(offset=off), order=0)
    scene.targets[0, 0] = _point(0, 0, 2.0, 1.6)
    pose = scene.run(3.0)[0]
    spine = [scene.sk.index(n) for n in ("spine1", "spine2", "spine3", "spine4")]
    assert np.all(np.degrees(quat.angle(pose[spine])) < 0.5)
    assert np.all(np.abs(scene.eye_errors() - 20) < 1.0)


def test_target_circling_behind_is_tracked_without_a_jump() -> None:
    scene = Scene()
    sk = scene.sk
    scene.rig.start(0, 0, ControllerParams(), order=0)
    gaze_joints = list(sk.body_joints) + list(sk.eyes)
    nb = len(sk.body_joints)
    speeds = np.radians(_joint_speeds(180.0, 1000.0, [1.0 / (nb + 1 - i) for i in range(nb)]))
    rate, prev, worst = 60.0, None, 0.0
    head = sk.index("skullbase")
    headings, head_rots = [], []
    for tick in range(int(8 * rate)):
        a = 2 * math.pi * tick / (4 * rate)  # one turn in 4 s, passing behind twice
        scene.targets[0, 0] = [2.0 * math.sin(a), 1.6, 2.0 * math.cos(a)]
        pose = scene.step(1.0 / rate)[0]
        assert np.all(np.isfinite(pose))
        g = pose[gaze_joints]
        if prev is not None:
            worst = max(worst, float(np.max(quat.angle_between(prev, g) - speeds / rate)))
        prev = g
        head_rots.append(scene.rig.world_rot[0, head])
        headings.append(float(quat.to_euler(head_rots[-1])[1]))
    assert worst <= F32
    steps = np.degrees(quat.angle_between(np.array(head_rots[:-1]), np.array(head_rots[1:])))
    assert np.max(steps) < 180.0 / rate + 1e-6  # the whole head turns at most 180 deg/s
    assert max(headings) > 60 and min(headings) < -60  # it really follows round both sides


@pytest.mark.parametrize("axis", [(0, 1, 0), (1, 0, 0), (0, 0, 1)])
@pytest.mark.parametrize("heading", [20, 60, 120])
def test_time_hint_finishes_near_the_hint(heading: float, axis: tuple[int, int, int]) -> None:
    # The hint is measured in the head's frame: a character turned about any axis (one
    # lying down included) times its shifts alike.
    turn = quat.from_axis_angle(axis, math.radians(90.0))
    for hint in (0.5, 1.5):
        scene = Scene()
        scene.root_rot[0] = turn
        scene.rig.start(0, 0, ControllerParams(time_hint=hint), order=0)
        scene.targets[0, 0] = quat.rotate(turn, _point(heading, 0, 2.0, 1.6))
        rate = 60.0
        heads = []
        for _ in range(int((hint + 2.0) * rate)):
            scene.step(1.0 / rate)
            heads.append(scene.rig.world_rot[0, scene.sk.index("skullbase")].copy())
        left = quat.angle_between(np.array(heads), heads[-1])
        done = int(np.argmax(left < 0.05 * left[0])) / rate  # 95 % of the head's shift
        assert 0.8 * hint <= done <= 1.2 * hint, (hint, done)


def test_the_time_hint_leaves_the_smoothing_lag_out_of_the_head_speed() -> None:
    # One joint of weight 1 with limits that never bind: it travels the whole 30 deg, in the
    # hint minus the lag of its smoothing (the decaying average's time constant), and never
    # in less than half the hint.
    theta = math.radians(30.0)
    to_target = np.array([[math.sin(theta), 0.0, math.cos(theta)]] * 3)
    weights = np.ones((3, 1))
    limits = np.full((3, 1, 4), math.pi)
    keep = np.array([[0.0], [0.3], [0.3]])
    hint = np.array([0.5, 0.5, 0.05])
    lag = 1.0 / (30.0 * math.log(1.0 / 0.3))
    assert float(smoothing_lag(np.array(0.3))) == pytest.approx(lag, rel=1e-12)
    assert float(smoothing_lag(np.array(0.0))) == 0.0
    speed = hint_head_speed(to_target, weights, limits, keep, hint)
    np.testing.assert_allclose(speed, [theta / 0.5, theta / (0.5 - lag), theta / 0.025], rtol=1e-9)


def test_a_key_of_blend_zero_is_as_if_outside_the_range() -> None:
    """A key with blend 0 takes no share of the head speed and no part in a time hint: the
    joints that show move exactly as when that key is left out of the joint range."""
    poses = []
    for params in (
        ControllerParams(low=Key.CHEST, time_hint=0.6),
        ControllerParams(low=Key.BACK, blend={Key.BACK: 0.0}, time_hint=0.6),
        ControllerParams(low=Key.CHEST),
        ControllerParams(low=Key.BACK, blend={Key.BACK: 0.0}),
    ):
        scene = Scene()
        scene.rig.start(0, 0, params, order=0)
        scene.targets[0, 0] = _point(70, 10, 2.0, 1.6)
        poses.append(np.array([scene.step(1.0 / 60.0)[0] for _ in range(40)]))
    np.testing.assert_allclose(poses[1], poses[0], atol=F32)
    np.testing.assert_allclose(poses[3], poses[2], atol=F32)
    assert not np.allclose(poses[0], poses[2], atol=1e-3)  # the hint really changed the speed


def test_direction_target() -> None:
    scene = Scene()
    scene.rig.start(0, 0, ControllerParams(), order=0)
    direction = np.array([1.0, 0.2, 1.0])
    scene.targets[0, 0] = direction
    scene.is_dir[0, 0] = True
    scene.run(3.0)
    for e in scene.sk.eyes:
        assert _angle(quat.rotate(scene.rig.world_rot[0, e], Z), direction) < 0.5


def test_moving_root_is_respected() -> None:
    scene = Scene()
    scene.root_pos[0] = [5.0, 0.0, -3.0]
    scene.root_rot[0] = Rotation.from_euler("y", 120, degrees=True).as_quat()
    scene.rig.start(0, 0, ControllerParams(), order=0)
    scene.targets[0, 0] = scene.root_pos[0] + Rotation.from_quat(scene.root_rot[0]).apply(
        _point(30, 0, 2.0, 1.6)
    )
    scene.run(3.0)
    assert np.all(scene.eye_errors() < 0.5)
    np.testing.assert_allclose(scene.rig.world_pos[0, 0], [5.0, 0.9, -3.0], atol=1e-9)


def test_underlying_pose_passes_through_ungazed_joints() -> None:
    scene = Scene()
    nod = quat.from_euler(0, 0, 7)
    scene.base[0, scene.sk.index("base")] = nod
    scene.base[0, scene.sk.index("face_top_parent")] = nod
    pose = scene.run(0.5)[0]  # no controller running: the base pose is the output
    np.testing.assert_allclose(pose, scene.base[0], atol=1e-12)
    scene.rig.start(0, 0, ControllerParams(low=Key.NECK), order=0)
    scene.targets[0, 0] = _point(20, 0, 2.0, 1.6)
    pose = scene.run(1.0)[0]
    for name in ("base", "face_top_parent", "spine1", "spine3"):
        j = scene.sk.index(name)
        np.testing.assert_allclose(pose[j], scene.base[0, j], atol=1e-12)


def test_blend_weight_mixes_with_the_underlying_pose() -> None:
    target = _point(40, 0, 2.0, 1.6)
    head = preset("smartbody").index("skullbase")
    out = {}
    for blend in (1.0, 0.5):
        scene = Scene()
        scene.rig.start(0, 0, ControllerParams(blend={Key.HEAD: blend}), order=0)
        scene.targets[0, 0] = target
        out[blend] = quat.angle(scene.run(3.0)[0, head])
    assert out[0.5] == pytest.approx(0.5 * out[1.0], rel=0.15)


def test_moving_the_character_carries_its_gaze_along() -> None:
    """Root and target moved together: the pose does not change and the eyes stay on it."""
    scene = Scene()
    scene.rig.start(0, 0, ControllerParams(), order=0)
    scene.targets[0, 0] = _point(30, 5, 2.0, 1.6)
    before = scene.run(3.0)[0].copy()
    turn = Rotation.from_euler("y", -100, degrees=True)
    scene.root_pos[0] = [20.0, 0.0, 7.0]
    scene.root_rot[0] = turn.as_quat()
    scene.targets[0, 0] = scene.root_pos[0] + turn.apply(scene.targets[0, 0])
    after = scene.step(1.0 / 60.0)[0]
    assert np.all(np.degrees(quat.angle_between(before, after)) < 0.05)
    assert np.all(scene.eye_errors() < 0.5)


def test_a_new_character_placed_away_from_the_origin_gazes_from_its_place() -> None:
    scene = Scene()
    scene.root_pos[0] = [-8.0, 0.0, 3.0]
    scene.rig.start(0, 0, ControllerParams(low=Key.EYES), order=0)
    scene.targets[0, 0] = scene.root_pos[0] + _point(0, 0, 2.0, 1.607)
    scene.step(1.0 / 60.0)
    assert np.all(scene.eye_errors() < 0.5)  # no tick spent aiming from the origin


def test_settled_marks_a_gaze_its_limits_stop_short_and_only_that() -> None:
    reach, behind, chase = Scene(), Scene(), Scene()
    for scene in (reach, behind):
        scene.rig.start(0, 0, ControllerParams(low=Key.NECK), order=0)
    slow = ControllerParams(low=Key.NECK, head_speed=30.0, eye_speed=30.0)
    chase.rig.start(0, 0, slow, order=0)
    reach.targets[0, 0] = _point(30.0, 10.0, 2.0, 1.6)
    behind.targets[0, 0] = _point(179.0, 0.0, 2.0, 1.6)  # far past the neck's and eyes' limits
    settled_at = None
    chasing = 0
    for tick in range(120):
        # Swinging 40 degrees either way at up to 250 deg/s: chased, reversing, seldom caught.
        chase.targets[0, 0] = _point(40.0 * math.cos(2 * math.pi * tick / 60), 0.0, 2.0, 1.6)
        for scene in (reach, behind, chase):
            scene.step(1.0 / 60.0)
        assert not reach.rig.settled[0, 0] or reach.rig.acquired[0, 0]
        assert not chase.rig.settled[0, 0]
        chasing += not chase.rig.acquired[0, 0]
        if behind.rig.settled[0, 0] and settled_at is None:
            settled_at = tick
    assert reach.rig.acquired[0, 0] and not reach.rig.settled[0, 0]
    assert settled_at is not None and settled_at > 5
    assert behind.rig.settled[0, 0] and not behind.rig.acquired[0, 0]
    assert behind.rig.error_deg[0, 0] > 30.0
    assert chasing > 100


def test_a_tick_without_the_measure_moves_alike_and_keeps_the_last_measure() -> None:
    measured, unmeasured = Scene(), Scene()
    slow = ControllerParams(head_speed=60.0, eye_speed=60.0)  # a shift of many ticks
    for scene in (measured, unmeasured):
        scene.rig.start(0, 0, slow, order=0)
        scene.targets[0, 0] = _point(30.0, 10.0, 2.0, 1.6)
    for tick in range(90):
        pose = measured.step(1.0 / 60.0)
        off = unmeasured.step(1.0 / 60.0, measure=tick < 5)
        np.testing.assert_array_equal(pose, off)  # the measure changes no motion
    assert measured.rig.acquired[0, 0] and measured.rig.error_deg[0, 0] < 0.5
    # The last measure, of tick 4, in mid-shift: far off and not yet acquired.
    assert not unmeasured.rig.acquired[0, 0] and unmeasured.rig.error_deg[0, 0] > 5.0
    with pytest.raises(ValueError, match="measure must be True or False"):
        unmeasured.step(1.0 / 60.0, measure=1)
