"""Skeletons: presets, JSON loading and its errors, keys over 2- and 7-joint spines, FK."""

from __future__ import annotations

import math
import pickle
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gaze import quat
from gaze.engine import GazeRig
from gaze.keys import Key, parse_key
from gaze.limits import swing_twist
from gaze.params import Bias, ControllerParams, Limits
from gaze.skeleton import Skeleton, SkeletonError, forward_kinematics, preset

# The engine computes in float32 (docs/gaze.md, "Precision"): agreement to this, in radians
# or meters, is agreement to its working precision.
F32 = 1e-6

Z = np.array([0.0, 0.0, 1.0])


def test_parse_key_aliases_and_errors() -> None:
    assert parse_key("lumbar") is Key.BACK
    assert parse_key("Thorax") is Key.CHEST
    assert parse_key("CERVICAL") is Key.NECK
    assert parse_key("cranial") is Key.HEAD
    assert parse_key("optical") is Key.EYES
    with pytest.raises(ValueError, match=r"'SHOULDER'.*BACK"):
        parse_key("SHOULDER")


def test_presets_have_the_documented_geometry() -> None:
    sb = preset("smartbody")
    assert sb.names[:7] == ("base", "spine1", "spine2", "spine3", "spine4", "spine5", "skullbase")
    assert [sb.names[j] for j in sb.key_joints[Key.BACK]] == ["spine1", "spine2"]
    assert [sb.names[j] for j in sb.key_joints[Key.NECK]] == ["spine4", "spine5"]
    assert [sb.names[j] for j in sb.key_joints[Key.EYES]] == ["eyeball_left", "eyeball_right"]
    np.testing.assert_allclose(sb.offsets[sb.index("spine4")], [0.0, 0.2712006, 0.0])
    hu = preset("humanoid")
    pos, _ = forward_kinematics(hu, np.zeros((1, 3)), quat.identity(1), quat.identity((1, 8)))
    left, right = pos[0, hu.index("LeftEye")], pos[0, hu.index("RightEye")]
    assert left[0] > 0 > right[0]  # the left eye is at +X
    assert np.linalg.norm(left - right) == pytest.approx(0.063)
    assert 1.55 < left[1] < 1.7 and pos[0, hu.index("Hips")][1] == pytest.approx(1.0)
    with pytest.raises(SkeletonError, match="humanoid"):
        preset("robot")


def test_json_round_trip() -> None:
    sk = preset("humanoid")
    again = Skeleton.from_json(sk.to_json())
    assert again.names == sk.names
    np.testing.assert_array_equal(again.offsets, sk.offsets)
    assert dict(again.key_joints) == dict(sk.key_joints)


def _chain(n_spine: int) -> dict[str, Any]:
    joints: list[dict[str, Any]] = [{"name": "root", "parent": None, "offset": [0, 1.0, 0]}]
    parent = "root"
    for i in range(n_spine):
        joints.append({"name": f"s{i}", "parent": parent, "offset": [0, 0.4 / n_spine, 0]})
        parent = f"s{i}"
    joints += [
        {"name": "neck", "parent": parent, "offset": [0, 0.1, 0]},
        {"name": "head", "parent": "neck", "offset": [0, 0.08, 0]},
        {"name": "eyeL", "parent": "head", "offset": [0.032, 0.06, 0.08]},
        {"name": "eyeR", "parent": "head", "offset": [-0.032, 0.06, 0.08]},
    ]
    half = n_spine // 2
    return {
        "joints": joints,
        "keys": {
            "back": [f"s{i}" for i in range(half)],
            "CHEST": [f"s{i}" for i in range(half, n_spine)],
            "NECK": ["neck"],
            "HEAD": ["head"],
            "EYES": ["eyeL", "eyeR"],
        },
    }


def _run(
    sk: Skeleton,
    params: ControllerParams,
    target: np.ndarray,
    seconds: float = 3.0,
    direction: bool = False,
):
    rig = GazeRig(sk, layers=1, capacity=1)
    rig.add_character()
    rig.start(0, 0, params, order=0)
    j = len(sk.names)
    targets = np.broadcast_to(target, (1, 1, 3))
    root_pos, root_rot, base = np.zeros((1, 3)), quat.identity(1), quat.identity((1, j))
    is_dir = np.full((1, 1), direction)
    for _ in range(int(seconds * 60)):
        pose = rig.step(1 / 60, root_pos, root_rot, base, targets, is_dir)
    return rig, pose


@pytest.mark.parametrize("n_spine", [2, 7])
def test_spines_of_2_and_7_joints_work_through_the_keys(n_spine: int) -> None:
    sk = Skeleton.from_json(_chain(n_spine))
    target = np.array([1.0, 0.0, -2.0])  # far to the left, behind: every joint at its limit
    params = ControllerParams(limits={Key.BACK: Limits(heading=24.0)})
    rig, pose = _run(sk, params, target, direction=True)
    back = sk.key_joints[Key.BACK]
    chest = sk.key_joints[Key.CHEST]
    headings = {j: math.degrees(float(swing_twist(pose[0, j])[1])) for j in back + chest}
    # The key's limit is shared out so that its joints add up to it.
    assert sum(headings[j] for j in back) == pytest.approx(24.0, abs=0.05)
    assert sum(headings[j] for j in chest) == pytest.approx(15.0, abs=0.05)
    assert len({round(headings[j], 3) for j in back}) == 1
    # A reachable target is acquired by the eyes.
    rig, _ = _run(sk, ControllerParams(), np.array([0.5, 1.5, 2.0]))
    for e in sk.eyes:
        fwd = quat.rotate(rig.world_rot[0, e], Z)
        way = np.array([0.5, 1.5, 2.0]) - rig.world_pos[0, e]
        assert math.degrees(math.acos(min(1.0, fwd @ way / np.linalg.norm(way)))) < 0.5


def test_priority_key_without_joints_falls_back_to_the_top_selected_joint() -> None:
    """A priority key this skeleton lacks hands priority to the highest joint of the range,
    never to joints outside it."""
    obj = _chain(2)
    obj["keys"]["BACK"] = obj["keys"].pop("back") + obj["keys"].pop("CHEST")  # no chest
    sk = Skeleton.from_json(obj)
    top = sk.index("s1")
    params = ControllerParams(low=Key.BACK, high=Key.CHEST)  # priority: CHEST, absent
    heading = math.radians(10.0)
    target = np.array([2.0 * math.sin(heading), 1.6, 2.0 * math.cos(heading)])
    rig, _ = _run(sk, params, target)
    # The top back joint has task weight 1: it brings the ray between the eyes on target.
    eyes = rig.world_pos[0, list(sk.eyes)].mean(axis=0)
    fwd = quat.rotate(rig.world_rot[0, top], Z)
    way = target - eyes
    assert math.degrees(math.acos(min(1.0, fwd @ way / np.linalg.norm(way)))) < 0.5
    assert rig.error_deg[0, 0] < 0.5


def test_rest_rotations_do_not_change_the_motion() -> None:
    """A rig whose joints carry rest rotations gazes like the same rig without them."""
    plain = _chain(3)
    rotated = _chain(3)
    turn = Rotation.from_euler("xyz", [20, -70, 35], degrees=True)
    by_name = {j["name"]: j for j in rotated["joints"]}
    for name in ("s1", "neck"):  # give two joints a rest rotation, compensate their children
        by_name[name]["rotation"] = list(turn.as_quat())
        for child in rotated["joints"]:
            if child["parent"] == name:
                child["offset"] = list(turn.inv().apply(child["offset"]))
                child["rotation"] = list(turn.inv().as_quat())
    target = np.array([1.0, 1.9, 1.5])
    a_sk, b_sk = Skeleton.from_json(plain), Skeleton.from_json(rotated)
    a, _ = _run(a_sk, ControllerParams(), target)
    b, _ = _run(b_sk, ControllerParams(), target)
    np.testing.assert_allclose(a.world_pos, b.world_pos, atol=F32)
    _, zero_b = forward_kinematics(b_sk, np.zeros((1, 3)), quat.identity(1), b_sk.rest[None])
    aligned_b = quat.mul(b.world_rot, quat.conj(zero_b))
    assert np.all(quat.angle_between(a.world_rot, aligned_b) < F32)


BAD: list[tuple[Any, str]] = [
    ([], "JSON object"),
    ({"joints": []}, "non-empty list 'joints'"),
    ({"joints": [{"name": "a"}], "keys": {}}, "EYES must name exactly two"),
    ({"joints": [{"name": "a", "parent": "zz"}]}, "parent 'zz'"),
    ({"joints": [{"name": "a"}, {"name": "a", "parent": "a"}]}, "used twice"),
    ({"joints": [{"name": "a", "offset": [0, 1]}]}, "a.offset must be a list of 3"),
    ({"joints": [{"name": "a", "offset": [0, float("nan"), 1]}]}, "finite"),
    ({"joints": [{"name": "a", "rotation": [0, 0, 0, 0]}]}, "unit quaternion"),
    ({"joints": [{"name": "a"}]}, "object 'keys'"),
    ({"joints": [{"name": "a"}], "keys": {"SHOULDER": ["a"]}}, "unknown gaze key"),
    ({"joints": [{"name": "a"}], "keys": {"EYES": ["a", "b"]}}, "unknown joint"),
]


@pytest.mark.parametrize(("obj", "message"), BAD)
def test_invalid_json_skeletons_are_rejected_by_name(obj: Any, message: str) -> None:
    with pytest.raises(SkeletonError, match=message):
        Skeleton.from_json(obj)


def test_structural_errors_name_the_joints() -> None:
    obj = _chain(2)
    obj["keys"]["NECK"] = ["s0"]  # s0 also in BACK
    with pytest.raises(SkeletonError, match="'s0' belongs to both BACK and NECK"):
        Skeleton.from_json(obj)
    obj = _chain(2)
    obj["keys"]["EYES"] = ["eyeL", "eyeL"]
    with pytest.raises(SkeletonError, match="'eyeL' is listed twice in EYES"):
        Skeleton.from_json(obj)
    obj = _chain(2)
    obj["keys"]["HEAD"], obj["keys"]["NECK"] = ["neck"], ["head"]  # order broken
    with pytest.raises(SkeletonError, match="not an ancestor"):
        Skeleton.from_json(obj)
    obj = _chain(2)
    obj["keys"]["EYES"] = ["eyeL", "root"]
    with pytest.raises(SkeletonError, match="descendant of the top gaze joint"):
        Skeleton.from_json(obj)
    with pytest.raises(SkeletonError, match="unknown joint 'nose'"):
        preset("smartbody").index("nose")


def test_forward_kinematics_matches_scipy() -> None:
    sk = preset("smartbody")
    rng = np.random.default_rng(2)
    n, j = 4, len(sk.names)
    local = Rotation.random(n * j, random_state=3).as_quat().reshape(n, j, 4)
    root_pos = rng.normal(size=(n, 3))
    root_rot = Rotation.random(n, random_state=4).as_quat()
    pos, rot = forward_kinematics(sk, root_pos, root_rot, local)
    for c in range(n):
        world = [None] * j
        wpos = [None] * j
        for k, p in enumerate(sk.parents):
            pr = Rotation.from_quat(root_rot[c]) if p < 0 else world[p]
            pp = root_pos[c] if p < 0 else wpos[p]
            wpos[k] = pp + pr.apply(sk.offsets[k].copy())
            world[k] = pr * Rotation.from_quat(local[c, k])
            np.testing.assert_allclose(pos[c, k], wpos[k], atol=1e-12)
            assert abs(abs(np.dot(rot[c, k], world[k].as_quat())) - 1) < 1e-12


def test_key_values_read_back_from_the_joints() -> None:
    sk = Skeleton.from_json(_chain(7))  # BACK has 3 joints, CHEST 4
    rig = GazeRig(sk, layers=1, capacity=1)
    rig.add_character()
    limits = {Key.BACK: Limits(pitch_up=12.0, heading=27.0), Key.CHEST: Limits(roll=8.0)}
    rig.start(0, 0, ControllerParams(limits=limits, blend={"CHEST": 0.4}), order=0)
    values = rig.key_values(0, 0)
    assert values[Key.BACK]["limits"] == pytest.approx((12.0, 15.0, 27.0, 10.0))
    assert values[Key.CHEST]["limits"] == pytest.approx((6.0, 6.0, 15.0, 8.0))
    assert values[Key.EYES]["limits"] == pytest.approx((35.0, 35.0, 40.0, 0.0))
    assert values[Key.CHEST]["blend"] == pytest.approx(0.4)
    assert values[Key.NECK]["smoothing"] == pytest.approx(0.1)
    # Chain: 7 spine + neck + head below the eyes (index 9): weights 1/10 ... 1/2, eyes 1.
    assert values[Key.BACK]["task_weight"] == pytest.approx((1 / 10 + 1 / 9 + 1 / 8) / 3)
    assert values[Key.EYES]["task_weight"] == 1.0
    assert values[Key.EYES]["speed"] == pytest.approx(1000.0)
    total = sum(1 / (10 - i) for i in range(9))
    assert values[Key.HEAD]["speed"] == pytest.approx(180.0 * (1 / 2) / total)


def test_joints_below_the_eyes_follow_them() -> None:
    obj = _chain(3)
    obj["joints"].append({"name": "lidL", "parent": "eyeL", "offset": [0, 0.01, 0.012]})
    sk = Skeleton.from_json(obj)
    rig, pose = _run(sk, ControllerParams(), np.array([1.0, 1.9, 1.0]), seconds=1.0)
    eye, lid = sk.index("eyeL"), sk.index("lidL")
    assert quat.angle(pose[0, eye]) > 0.1  # the eye turned
    expected = quat.mul(rig.world_rot[0, eye], pose[0, lid])
    assert quat.angle_between(rig.world_rot[0, lid], expected) < F32
    offset = quat.rotate(rig.world_rot[0, eye], sk.offsets[lid])
    np.testing.assert_allclose(rig.world_pos[0, lid], rig.world_pos[0, eye] + offset, atol=F32)


def test_a_gaze_joint_may_be_the_skeleton_root() -> None:
    """A lowest gaze joint without a parent turns in the character's root frame: it gazes as
    the same joint under a parent that never moves, for a turned and moved character."""
    under = _chain(2)
    # The same rig without `root`: s0 is the root, its offset now the root's own.
    rooted = _chain(2)
    rooted["joints"] = rooted["joints"][1:]
    rooted["joints"][0] = {"name": "s0", "parent": None, "offset": [0, 1.2, 0]}
    turn = quat.from_euler(10.0, 70.0, -5.0)
    target = np.array([2.0, 1.9, 0.5])
    poses = []
    for obj in (under, rooted):
        sk = Skeleton.from_json(obj)
        rig = GazeRig(sk, layers=1, capacity=1)
        rig.add_character()
        rig.start(0, 0, ControllerParams(), order=0)
        j = len(sk.names)
        for _ in range(120):
            root = ([[0.5, 0.0, -1.0]], turn[None])
            rig.step(
                1 / 60, *root, quat.identity((1, j)), target[None, None], np.zeros((1, 1), bool)
            )
        poses.append(rig.world_rot[0, [sk.index(n) for n in ("s0", "s1", "head", "eyeL")]])
        assert rig.error_deg[0, 0] < 0.5
    assert np.all(quat.angle_between(poses[0], poses[1]) < 1e-5)


def test_a_rest_rotation_of_huge_components_keeps_its_direction() -> None:
    obj = _chain(2)
    obj["joints"][1]["rotation"] = [1e308, 1e308, 0.0, 0.0]
    sk = Skeleton.from_json(obj)
    np.testing.assert_allclose(sk.rest[1], [np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0])


@pytest.mark.parametrize("name", ["smartbody", "humanoid"])
def test_a_skeleton_and_parameters_pickle_exactly(name: str) -> None:
    """Pickled skeletons and parameters come back bit for bit (the rest rotations are not
    normalized again) and as read-only as they left."""
    sk = preset(name)
    back = pickle.loads(pickle.dumps(sk))
    assert back.names == sk.names and dict(back.key_joints) == dict(sk.key_joints)
    for field in ("parents", "offsets", "rest"):
        assert getattr(back, field).tobytes() == getattr(sk, field).tobytes()
        assert not getattr(back, field).flags.writeable
    with pytest.raises(TypeError):
        back.key_joints[Key.EYES] = ()  # type: ignore[index]
    params = ControllerParams(
        low=Key.NECK,
        limits={"HEAD": Limits(10.0, 12.0, 30.0, 5.0)},
        bias={Key.HEAD: Bias(pitch=3.0)},
        task_weights={"EYES": 1.0, "HEAD": 0.25},
    )
    again = pickle.loads(pickle.dumps(params))
    assert again == params and repr(again) == repr(params)


def test_the_full_body_preset_adds_smartbodys_limbs_to_the_same_gaze_chain() -> None:
    full, base = preset("smartbody-full"), preset("smartbody")
    assert full.names[: len(base.names)] == base.names
    assert np.allclose(full.offsets[: len(base.names)], base.offsets)
    assert full.key_joints == base.key_joints
    pos, _ = forward_kinematics(
        full,
        np.zeros((1, 3)),
        quat.identity(1),
        np.broadcast_to(full.rest, (1, len(full.names), 4)),
    )
    at = {name: pos[0, full.index(name)] for name in full.names}
    for side, sign in (("l", 1.0), ("r", -1.0)):
        # At rest: arms hanging at the sides (the character's left is +X), legs straight.
        assert sign * at[f"{side}_wrist"][0] > 0.1 and 0.8 < at[f"{side}_wrist"][1] < 0.95
        assert at[f"{side}_shoulder"][1] > at[f"{side}_elbow"][1] > at[f"{side}_wrist"][1]
        assert 0.0 < at[f"{side}_ankle"][1] < 0.15 and at[f"{side}_toe"][2] > at[f"{side}_ankle"][2]
    with pytest.raises(SkeletonError, match="smartbody-full"):
        preset("smartbody-legs")
