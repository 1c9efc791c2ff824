"""Degenerate and invalid input: never NaN, clear errors naming what was wrong."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_gaze_engine import Scene

from gaze import defaults, quat
from gaze.keys import Key
from gaze.limits import swing_twist
from gaze.params import Bias, ControllerParams, Limits, Offset


def _finite_run(scene: Scene, ticks: int = 30) -> None:
    for _ in range(ticks):
        pose = scene.step(1.0 / 60.0)
        assert np.all(np.isfinite(pose))
        assert np.all(np.isfinite(scene.rig.world_pos)) and np.all(np.isfinite(scene.rig.world_rot))
        assert np.all(np.isfinite(scene.rig.error_deg))
        np.testing.assert_allclose(np.linalg.norm(pose, axis=-1), 1.0, atol=1e-9)


@pytest.mark.parametrize(
    "where", ["eyeball_left", "skullbase", "spine1", "base", "face_top_parent", "behind", "far"]
)
def test_degenerate_targets_give_finite_poses(where: str) -> None:
    scene = Scene()
    scene.rig.start(0, 0, ControllerParams(), order=0)
    if where == "behind":
        scene.targets[0, 0] = [0.0, 1.607, -3.0]
    elif where == "far":
        scene.targets[0, 0] = [1e9, -1e9, 1e9]
    else:
        scene.targets[0, 0] = scene.rig.world_pos[0, scene.sk.index(where)]
    _finite_run(scene)


def test_target_tracking_a_joint_centre_every_tick() -> None:
    scene = Scene()
    scene.rig.start(0, 0, ControllerParams(), order=0)
    for _ in range(30):
        scene.targets[0, 0] = scene.rig.world_pos[0, scene.sk.index("eyeball_right")]
        _finite_run(scene, 1)


def test_exactly_behind_turns_round_by_the_vertical() -> None:
    scene = Scene()
    scene.rig.start(0, 0, ControllerParams(), order=0)
    scene.targets[0, 0] = [0.0, 1.0, -5.0]
    scene.is_dir[0, 0] = False
    scene.targets[0, 0] = [0.0, 0.0, -1.0]
    scene.is_dir[0, 0] = True
    pose = scene.run(2.0)[0]
    pitch, heading, _ = quat.to_euler(pose[scene.sk.index("skullbase")])
    assert abs(float(heading)) > 10.0 and abs(float(pitch)) < 5.0


def test_a_target_exactly_behind_leaves_the_eyes_at_their_limits() -> None:
    # The eyes' aim at a direction exactly behind them is an exact half turn (w = z = 0),
    # which the clamp's cheap test must not clear as inside.
    scene = Scene()
    scene.rig.start(0, 0, ControllerParams(low=Key.EYES), order=0)
    scene.targets[0, 0] = [0.0, 0.0, -1.0]
    scene.is_dir[0, 0] = True
    pose = scene.run(0.5)[0]
    up, down, heading, _ = np.radians(defaults.LIMITS[Key.EYES])
    for name in ("eyeball_left", "eyeball_right"):
        sx, sy, _ = swing_twist(pose[scene.sk.index(name)])
        pitch = down if sx > 0 else up
        assert (sx / pitch) ** 2 + (sy / heading) ** 2 <= 1.0 + 1e-5
        assert math.hypot(sx, sy) > math.radians(20.0)  # turned as far as they may


def test_zero_offsets_and_zero_direction() -> None:
    scene = Scene()
    params = ControllerParams(offset=Offset(direction=0.0, angle=0.0, roll=0.0), bias={})
    scene.rig.start(0, 0, params, order=0)
    scene.targets[0, 0] = [0.0, 0.0, 0.0]
    scene.is_dir[0, 0] = True  # a zero direction
    _finite_run(scene)


def test_zero_limits_and_zero_speed_like_values_are_finite() -> None:
    scene = Scene()
    limits = {k: Limits(0.0, 0.0, 0.0, 0.0) for k in Key}
    params = ControllerParams(limits=limits, smoothing={k: 1.0 for k in Key}, head_speed=1e-6)
    scene.rig.start(0, 0, params, order=0)
    scene.targets[0, 0] = [1.0, 1.0, 1.0]
    _finite_run(scene)


@pytest.mark.parametrize(
    "params",
    [
        ControllerParams(head_speed=1e300, eye_speed=1e300),
        ControllerParams(time_hint=1e-300),
    ],
    ids=["speed_1e300", "time_hint_1e-300"],
)
def test_speeds_beyond_float32_are_stored_finite(params: ControllerParams) -> None:
    # Valid but huge speeds once overflowed the float32 state into infinity (a RuntimeWarning,
    # and key_values reporting an infinite speed); they turn as fast as any finite one.
    scene = Scene()
    scene.rig.start(0, 0, params, order=0)
    scene.targets[0, 0] = [1.0, 1.0, 1.0]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _finite_run(scene)
    speeds = [v["speed"] for v in scene.rig.key_values(0, 0).values()]
    assert all(math.isfinite(s) and s > 0 for s in speeds)


@settings(max_examples=25, deadline=None)
@given(
    st.lists(st.floats(-1e4, 1e4), min_size=3, max_size=3),
    st.floats(-180, 180),
    st.floats(0, 90),
    st.floats(-60, 60),
    st.booleans(),
)
def test_random_targets_offsets_and_biases_stay_finite(
    target: list[float], direction: float, angle: float, bias: float, is_dir: bool
) -> None:
    scene = Scene()
    params = ControllerParams(
        offset=Offset(direction=direction, angle=angle, roll=bias),
        bias={Key.HEAD: Bias(bias, -bias, bias), Key.BACK: Bias(heading=bias)},
    )
    scene.rig.start(0, 0, params, order=0)
    scene.targets[0, 0] = target
    scene.is_dir[0, 0] = is_dir
    _finite_run(scene, 5)


@pytest.mark.parametrize("name", ["root_pos", "root_rot", "base_pose", "targets", "additive"])
def test_non_finite_inputs_are_rejected_by_name(name: str) -> None:
    scene = Scene()
    scene.rig.start(0, 0, ControllerParams(), order=0)
    scene.additive = quat.identity((1, len(scene.sk.names)))
    arrays = {
        "root_pos": scene.root_pos,
        "root_rot": scene.root_rot,
        "base_pose": scene.base,
        "targets": scene.targets,
        "additive": scene.additive,
    }
    arrays[name][0].flat[0] = math.nan
    with pytest.raises(ValueError, match=name):
        scene.step(1.0 / 60.0)


def test_targets_of_idle_slots_may_be_nan() -> None:
    scene = Scene()
    scene.rig.start(0, 0, ControllerParams(), order=0)
    scene.targets[0, 1] = math.nan  # slot 1 is off
    _finite_run(scene, 3)


@pytest.mark.parametrize("dt", [0.0, -0.1, math.nan, math.inf, "0.1"])
def test_bad_dt_is_rejected(dt: object) -> None:
    scene = Scene()
    with pytest.raises(ValueError, match="dt"):
        scene.step(dt)  # type: ignore[arg-type]


def test_wrong_shapes_are_rejected_with_the_expected_shape() -> None:
    scene = Scene()
    with pytest.raises(ValueError, match=r"base_pose must have shape \(1, 10, 4\)"):
        scene.rig.step(
            0.1, scene.root_pos, scene.root_rot, scene.base[:, :5], scene.targets, scene.is_dir
        )
    with pytest.raises(ValueError, match="target_is_direction"):
        scene.rig.step(0.1, scene.root_pos, scene.root_rot, scene.base, scene.targets, [True])


def test_non_unit_quaternions_are_normalized() -> None:
    scene = Scene()
    scene.root_rot[0] = [0.0, 0.0, 0.0, 3.0]
    scene.base[0] *= 2.0
    scene.base[0, 0] = 0.0  # a zero quaternion counts as identity
    _finite_run(scene, 2)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"head_speed": 0.0}, "head_speed must be > 0"),
        ({"eye_speed": math.nan}, "eye_speed must be finite"),
        ({"time_hint": -1.0}, "time_hint must be > 0"),
        ({"smoothing": {"NECK": 1.5}}, r"smoothing\[NECK\] must be in \[0, 1\]"),
        ({"blend": {"EYES": -0.1}}, r"blend\[EYES\]"),
        ({"blend": {"ELBOW": 1.0}}, "unknown gaze key 'ELBOW'"),
        ({"low": "EYES", "high": "NECK"}, "low \\(EYES\\) must not be above high"),
        ({"low": "NECK", "priority": "BACK"}, "priority BACK must lie in the joint range"),
        ({"task_weights": {"HEAD": 2.0}}, r"task_weights\[HEAD\] must be in \[0, 1\]"),
        ({"bias": {"HEAD": (1, 2, 3)}}, r"bias\[HEAD\] must be a Bias"),
        ({"limits": {"HEAD": 5}}, r"limits\[HEAD\] must be a Limits"),
        ({"offset": 30}, "offset must be an Offset"),
    ],
)
def test_bad_params_name_the_field(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ControllerParams(**kwargs)


def test_bad_parts_name_the_field() -> None:
    with pytest.raises(ValueError, match=r"bias\.pitch must be finite"):
        Bias(pitch=math.inf)
    with pytest.raises(ValueError, match=r"limits\.heading must be a number"):
        Limits(heading="wide")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"offset\.angle"):
        Offset(angle=math.nan)
    assert Limits(pitch_up=-12.0).pitch_up == 12.0  # magnitudes


def test_bad_slot_calls_are_rejected() -> None:
    scene = Scene()
    with pytest.raises(ValueError, match="layer must be an integer in"):
        scene.rig.start(0, 9, ControllerParams(), order=0)
    with pytest.raises(ValueError, match="fade_in must be finite and >= 0"):
        scene.rig.start(0, 0, ControllerParams(), order=0, fade_in=-1.0)
    with pytest.raises(ValueError, match="params must be a ControllerParams"):
        scene.rig.start(0, 0, {"low": "EYES"}, order=0)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"to must be a number in \[0, 1\]"):
        scene.rig.fade(0, 0, to=2.0, seconds=1.0)
    scene.rig.remove_character(0)
    with pytest.raises(ValueError, match="row 0 holds no character"):
        scene.rig.start(0, 0, ControllerParams(), order=0)
