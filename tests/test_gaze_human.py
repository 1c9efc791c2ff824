"""gaze.human and the human profile in the engine: directions, pursuit, frame rates, limits."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from gaze import human, quat
from gaze.engine import GazeRig
from gaze.keys import Key
from gaze.params import ControllerParams
from gaze.skeleton import preset

Z = np.array([0.0, 0.0, 1.0])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def test_slerp_dir_is_the_great_circle() -> None:
    rng = np.random.default_rng(3)
    a, b = _unit(rng.normal(size=(200, 3))), _unit(rng.normal(size=(200, 3)))
    keep = np.einsum("ij,ij->i", a, b) > -0.4  # the front branch: the back one is tested below
    a, b = a[keep], b[keep]
    f = rng.uniform(0.0, 1.0, len(a))
    got = human.slerp_dir(a, b, f)
    for i in range(len(a)):
        turn, _ = Rotation.align_vectors([b[i]], [a[i]])
        path = Slerp([0.0, 1.0], Rotation.concatenate([Rotation.identity(), turn]))
        assert np.allclose(got[i], path(f[i]).apply(a[i]), atol=1e-9)
    assert np.allclose(np.linalg.norm(got, axis=-1), 1.0)
    assert np.allclose(human.slerp_dir(a, a, f), a)  # no turn, no NaN


def test_a_target_crossing_behind_is_still_gone_round_the_way_set_out_on() -> None:
    a = np.array([[0.0, 0.0, 1.0]])
    start = np.array([[0.05, 0.0, -1.0]])  # behind, a little to the left (+X)
    side = human.side_of(a, _unit(start))
    crossed = _unit(np.array([[-0.05, 0.0, -1.0]]))  # now a little to the right
    halfway = human.slerp_dir(a, crossed, np.array([0.5]), side)
    assert halfway[0, 0] > 0.9  # still turning by the left, not flipping to the right
    flipped = human.slerp_dir(a, crossed, np.array([0.5]))
    assert flipped[0, 0] < -0.9  # without the side, the shortest way


def test_toward_moves_at_most_its_step() -> None:
    a = np.array([[0.0, 0.0, 1.0]])
    b = _unit(np.array([[1.0, 0.0, 1.0]]))
    step = human.toward(a, b, math.radians(5.0))
    # by the chord: a little short of the angle asked for, never beyond it
    assert 4.7 <= math.degrees(human.angle(a, step)[0]) <= 5.0
    assert np.allclose(human.toward(a, b, 10.0), b)


class Rig:
    """One smartbody character at the origin, one human controller, target points per tick."""

    def __init__(self, **params: object) -> None:
        self.sk = preset("smartbody")
        self.rig = GazeRig(self.sk, layers=2, capacity=1)
        self.rig.add_character()
        self.rig.start(0, 0, ControllerParams(profile="human", **params), order=0)
        eyes = list(self.sk.eyes)
        self.mid = self.rig.world_pos[0, eyes].mean(axis=0).astype(float)

    def step(self, dt: float, target: np.ndarray) -> None:
        targets = np.zeros((1, 2, 3))
        targets[0, 0] = target
        j = len(self.sk.names)
        self.rig.step(
            dt,
            np.zeros((1, 3)),
            quat.identity(1),
            quat.identity((1, j)),
            targets,
            np.zeros((1, 2), bool),
        )

    def eye_error(self, target: np.ndarray) -> float:
        e = self.sk.eyes[0]
        forward = quat.rotate(self.rig.world_rot[0, e].astype(float), Z)
        way = _unit(target - self.rig.world_pos[0, e])
        return math.degrees(math.acos(min(1.0, float(forward @ way))))


def _around(mid: np.ndarray, degrees: float) -> np.ndarray:
    a = math.radians(degrees)
    return mid + 3.0 * np.array([math.sin(a), 0.0, math.cos(a)])


@pytest.mark.parametrize("speed", [10.0, 40.0])
def test_pursuit_keeps_a_moving_target_within_two_degrees(speed: float) -> None:
    r = Rig(low=Key.NECK)
    dt = 1.0 / 60.0
    worst = 0.0
    for k in range(round(4.0 / dt)):
        target = _around(r.mid, -40.0 + speed * k * dt)
        r.step(dt, target)
        if k * dt > 0.5:  # past the first shift
            worst = max(worst, r.eye_error(target))
    assert worst < 2.0


def test_a_target_outrunning_pursuit_is_caught_up_by_saccades() -> None:
    r = Rig(low=Key.NECK)
    dt = 1.0 / 120.0
    errors = []
    for k in range(round(1.5 / dt)):
        target = _around(r.mid, -60.0 + 120.0 * k * dt)  # 120 deg/s, beyond pursuit's 80
        r.step(dt, target)
        errors.append(r.eye_error(target))
    # behind by more than pursuit's lag alone would allow, yet never far: caught up again
    assert max(errors[60:]) < 8.0
    assert np.mean(errors[60:]) < 4.0


@pytest.mark.parametrize("rate", [30.0, 120.0])
def test_frame_rates_end_in_the_same_pose(rate: float) -> None:
    poses = {}
    for hz in (60.0, rate):
        r = Rig()
        target = _around(r.mid, 50.0)
        for _ in range(round(1.5 * hz)):
            r.step(1.0 / hz, target)
        poses[hz] = r.rig.world_rot[0].astype(float).copy()
    worst = np.degrees(quat.angle_between(poses[60.0], poses[rate])).max()
    assert worst < 0.5


def test_a_time_hint_sets_when_the_head_has_turned() -> None:
    for hint in (0.6, 1.2):
        r = Rig(low=Key.NECK, time_hint=hint)
        head = r.sk.key_joints[Key.HEAD][-1]
        target = _around(r.mid, 60.0)
        dt = 1.0 / 240.0
        yaw = []
        for _ in range(round(2.5 / dt)):
            r.step(dt, target)
            forward = quat.rotate(r.rig.world_rot[0, head].astype(float), Z)
            yaw.append(math.degrees(math.atan2(forward[0], forward[2])))
        yaw = np.array(yaw)
        done = np.flatnonzero(yaw >= 0.95 * yaw[-1])[0] * dt
        assert done == pytest.approx(hint, rel=0.2)


def test_explicit_smoothing_still_smooths_in_the_human_profile() -> None:
    def head_yaw_at(seconds: float, **params: object) -> float:
        r = Rig(low=Key.NECK, **params)
        head = r.sk.key_joints[Key.HEAD][-1]
        for _ in range(round(seconds * 60)):
            r.step(1.0 / 60.0, _around(r.mid, 60.0))
        forward = quat.rotate(r.rig.world_rot[0, head].astype(float), Z)
        return math.degrees(math.atan2(forward[0], forward[2]))

    plain = head_yaw_at(0.3)
    smoothed = head_yaw_at(0.3, smoothing={Key.NECK: 0.9, Key.HEAD: 0.9})
    assert smoothed < 0.7 * plain
    assert head_yaw_at(3.0, smoothing={Key.NECK: 0.9, Key.HEAD: 0.9}) == pytest.approx(
        head_yaw_at(3.0), abs=0.5
    )


@pytest.mark.parametrize("heading", [30.0, 70.0, 170.0])
@pytest.mark.parametrize(
    "params", [{}, {"head_align": 1.0, "torso_align": 1.0}, {"priority": Key.CHEST}]
)
def test_a_shift_comes_to_rest(heading: float, params: dict) -> None:
    # Every joint aiming wholly at the target (aligned head and torso) is where a parallel
    # solve against last tick's pose could swing back and forth: it must settle.
    r = Rig(**params)
    target = _around(r.mid, heading)
    poses = []
    for _ in range(150):
        r.step(1.0 / 60.0, target)
        poses.append(r.rig.world_rot[0].astype(float).copy())
    last = [np.degrees(quat.angle_between(a, b)).max() for a, b in itertools.pairwise(poses[-30:])]
    assert max(last) < 0.01


def test_the_eyes_stay_within_their_limits_on_every_tick() -> None:
    r = Rig(low=Key.HEAD)
    limits = r.rig.key_values(0, 0)[Key.EYES]["limits"]  # pitch up, pitch down, heading, roll
    for k in range(180):
        r.step(1.0 / 60.0, _around(r.mid, 120.0 * math.sin(k / 30.0)))
        for e in r.sk.eyes:
            pitch, heading, _ = quat.to_euler(r.rig._local[0, e].astype(float))
            assert abs(heading) <= limits[2] + 0.3
            assert -limits[0] - 0.3 <= pitch <= limits[1] + 0.3


def test_the_human_profiles_rows_do_not_depend_on_each_other() -> None:
    # A crowd moves each of its rows as a batch of one would: bit for bit.
    sk = preset("smartbody")
    j = len(sk.names)
    crowd = GazeRig(sk, layers=2, capacity=3)
    alone = GazeRig(sk, layers=2, capacity=1)
    for _ in range(3):
        crowd.add_character()
    alone.add_character()
    params = [
        ControllerParams(profile="human"),
        ControllerParams(),
        ControllerParams(profile="human", low=Key.NECK),
    ]
    for row, p in enumerate(params):
        crowd.start(row, 0, p, order=0)
    alone.start(0, 0, params[2], order=0)
    for k in range(90):
        targets = np.zeros((3, 2, 3))
        for row in range(3):
            targets[row, 0] = (2.0 * math.sin(k / 20.0 + row), 1.6, 2.0)
        crowd.step(
            1 / 60,
            np.zeros((3, 3)),
            quat.identity(3),
            quat.identity((3, j)),
            targets,
            np.zeros((3, 2), bool),
        )
        alone.step(
            1 / 60,
            np.zeros((1, 3)),
            quat.identity(1),
            quat.identity((1, j)),
            targets[2:],
            np.zeros((1, 2), bool),
        )
    assert np.array_equal(crowd.world_rot[2], alone.world_rot[0])


def test_bad_profiles_are_refused_naming_the_ones_there_are() -> None:
    with pytest.raises(ValueError, match=r"expected one of smartbody-2009, human"):
        ControllerParams(profile="robot")
    with pytest.raises(ValueError, match="head_align"):
        ControllerParams(profile="human", head_align=2.0)
