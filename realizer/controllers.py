"""BML gaze specifications (bml.plan.GazeSpec) mapped onto gaze controller parameters."""

from __future__ import annotations

import dataclasses

from bml.plan import GazeSpec
from gaze import profiles
from gaze.keys import Key, parse_key
from gaze.params import Bias, ControllerParams, Limits, Offset


def gaze_params(spec: GazeSpec, profile: str = profiles.SMARTBODY_2009) -> ControllerParams:
    """The ControllerParams of a gaze spec under a motion `profile`: joint range, priority,
    speeds, time hint, per-key smoothing, blend, bias and pitch limits (pitch-min ->
    pitch_down, pitch-max -> pitch_up), head and torso alignment, and the polar aversion
    offset. ValueError (from gaze.params) for values it rejects."""
    keys = {parse_key(name): settings for name, settings in spec.keys.items()}
    bias = {
        key: Bias(s.pitch or 0.0, s.heading or 0.0, s.roll or 0.0)
        for key, s in keys.items()
        if any(v is not None for v in (s.pitch, s.heading, s.roll))
    }
    limits = {
        key: Limits(pitch_up=s.pitch_max, pitch_down=s.pitch_min)
        for key, s in keys.items()
        if s.pitch_min is not None or s.pitch_max is not None
    }
    return ControllerParams(
        low=parse_key(spec.low),
        high=parse_key(spec.high),
        priority=parse_key(spec.priority) if spec.priority else None,
        limits=limits,
        head_speed=spec.head_speed,
        eye_speed=spec.eye_speed,
        time_hint=spec.time_hint,
        smoothing={parse_key(name): value for name, value in spec.smoothing.items()},
        blend={key: s.blend for key, s in keys.items() if s.blend is not None},
        bias=bias,
        offset=offset_of(spec),
        profile=profile,
        head_align=spec.head_align,
        torso_align=spec.torso_align,
    )


def offset_of(spec: GazeSpec) -> Offset:
    """The polar aversion offset a gaze spec asks for (degrees, 0 = UP, 90 = RIGHT)."""
    return Offset(direction=spec.offset_direction, angle=spec.offset_angle, roll=spec.offset_roll)


def has_offset(spec: GazeSpec) -> bool:
    """Whether the spec sets an offset at all, an angle of 0 included (which clears it); a
    handle keeps its offset otherwise."""
    return spec.offset_given or bool(spec.offset_angle or spec.offset_roll)


def retarget_params(current: ControllerParams, spec: GazeSpec) -> ControllerParams:
    """Parameters of a running handled gaze updated by a later spec on the same handle.

    The joint range and priority stay (a handle cannot change them); speeds, time hint,
    smoothing and per-key settings change only where the spec gives them; the offset
    stays unless the spec gives one.
    """
    new = gaze_params(spec, current.profile)
    return dataclasses.replace(
        current,
        head_speed=new.head_speed if spec.head_speed is not None else current.head_speed,
        eye_speed=new.eye_speed if spec.eye_speed is not None else current.eye_speed,
        time_hint=new.time_hint if spec.time_hint is not None else current.time_hint,
        smoothing={**current.smoothing, **new.smoothing},
        blend={**current.blend, **new.blend},
        bias={**current.bias, **new.bias},
        limits={**current.limits, **new.limits},
        offset=new.offset if has_offset(spec) else current.offset,
        head_align=new.head_align if spec.head_align is not None else current.head_align,
        torso_align=new.torso_align if spec.torso_align is not None else current.torso_align,
    )


def covers(upper: ControllerParams, lower: ControllerParams) -> bool:
    """Whether `upper` drives every key `lower` drives at full blend (so `lower` is hidden)."""
    keys = range(int(lower.low), int(lower.high) + 1)
    in_range = int(upper.low) <= int(lower.low) and int(upper.high) >= int(lower.high)
    return in_range and all(upper.blend.get(Key(k), 1.0) >= 0.9999 for k in keys)
