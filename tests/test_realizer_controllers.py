"""BML gaze specs mapped onto controller parameters."""

from __future__ import annotations

import pytest

from bml.plan import GazeSpec, KeySettings, TargetSpec
from gaze.keys import Key
from gaze.params import Bias, Limits, Offset
from realizer.controllers import covers, gaze_params, has_offset, retarget_params


def _spec(**kw) -> GazeSpec:
    return GazeSpec(target=TargetSpec(name="bluebox"), **kw)


def test_range_priority_speeds_and_time_hint():
    params = gaze_params(
        _spec(
            low="NECK",
            high="EYES",
            priority="HEAD",
            head_speed=120.0,
            eye_speed=400.0,
            time_hint=0.8,
        )
    )
    assert (params.low, params.high, params.priority) == (Key.NECK, Key.EYES, Key.HEAD)
    assert (params.head_speed, params.eye_speed, params.time_hint) == (120.0, 400.0, 0.8)


def test_per_key_bias_blend_and_pitch_limits():
    params = gaze_params(
        _spec(
            keys={
                "NECK": KeySettings(pitch=-20.0, blend=0.5),
                "CHEST": KeySettings(pitch_min=-10.0, pitch_max=30.0),
            },
            smoothing={"BACK": 0.6, "EYES": 0.0},
        )
    )
    assert params.bias == {Key.NECK: Bias(pitch=-20.0)}
    assert params.blend == {Key.NECK: 0.5}
    # pitch-min is the pitch-down limit, pitch-max the pitch-up one (magnitudes).
    assert params.limits == {Key.CHEST: Limits(pitch_up=30.0, pitch_down=10.0)}
    assert params.smoothing == {Key.BACK: 0.6, Key.EYES: 0.0}


def test_offset_is_the_polar_aversion():
    params = gaze_params(_spec(offset_direction=90.0, offset_angle=15.0, offset_roll=5.0))
    assert params.offset == Offset(direction=90.0, angle=15.0, roll=5.0)
    assert has_offset(_spec(offset_angle=15.0))
    assert not has_offset(_spec(offset_direction=90.0))


def test_bad_values_raise_value_error_naming_the_field():
    with pytest.raises(ValueError, match="blend"):
        gaze_params(_spec(keys={"NECK": KeySettings(blend=2.0)}))


def test_a_handle_retarget_keeps_range_and_offset_unless_given():
    first = gaze_params(
        _spec(low="NECK", offset_direction=180.0, offset_angle=10.0, head_speed=100.0)
    )
    again = retarget_params(first, GazeSpec(target=None, eye_speed=300.0))
    assert (again.low, again.high) == (Key.NECK, Key.EYES)
    assert again.offset == Offset(direction=180.0, angle=10.0)
    assert (again.head_speed, again.eye_speed) == (100.0, 300.0)
    moved = retarget_params(first, GazeSpec(target=None, offset_direction=0.0, offset_angle=5.0))
    assert moved.offset == Offset(direction=0.0, angle=5.0)
    cleared = retarget_params(first, GazeSpec(target=None, offset_angle=0.0, offset_given=True))
    assert cleared.offset == Offset()


def test_covers_needs_the_whole_range_at_full_blend():
    whole = gaze_params(_spec())
    neck = gaze_params(_spec(low="NECK"))
    assert covers(whole, neck)
    assert not covers(neck, whole)
    half = gaze_params(_spec(keys={"HEAD": KeySettings(blend=0.5)}))
    assert not covers(half, neck)
