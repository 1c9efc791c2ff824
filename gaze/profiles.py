"""Motion profiles: named sets of the engine's motion laws and defaults.

`smartbody-2009` is the controller of the paper as SmartBody ran it in October 2008: constant
speed limits, the 5-key limit table and per-frame smoothing (gaze.defaults). `human` moves by
the laws of gaze.laws (main-sequence saccades, head and torso recruited by amplitude, head and
torso latencies, pursuit with catch-up saccades) with limits nearer the human ranges and no
smoothing. Explicit parameters (speeds, time hints, smoothing, limits, biases) override what a
profile sets, in both. docs/gaze.md, "Profiles", says what each law does and where it comes from.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from gaze import defaults
from gaze.keys import Key

SMARTBODY_2009 = "smartbody-2009"
HUMAN = "human"


@dataclass(frozen=True)
class Profile:
    """A profile's defaults: per-key limits (pitch_up, pitch_down, heading, roll in degrees),
    speeds (deg/s: a constant limit in smartbody-2009, a ceiling in human, where the laws set
    the velocities) and smoothing; `human` says whether the gaze.laws move the joints."""

    name: str
    human: bool
    limits: Mapping[Key, tuple[float, float, float, float]]
    head_speed: float
    eye_speed: float
    smoothing: Mapping[Key, float]


PROFILES: Mapping[str, Profile] = MappingProxyType(
    {
        SMARTBODY_2009: Profile(
            name=SMARTBODY_2009,
            human=False,
            limits=MappingProxyType(dict(defaults.LIMITS)),
            head_speed=defaults.HEAD_SPEED,
            eye_speed=defaults.EYE_SPEED,
            smoothing=MappingProxyType(dict(defaults.SMOOTHING)),
        ),
        HUMAN: Profile(
            name=HUMAN,
            human=True,
            limits=MappingProxyType(dict(defaults.HUMAN_LIMITS)),
            head_speed=defaults.HUMAN_MAX_SPEED,
            eye_speed=defaults.HUMAN_MAX_SPEED,
            smoothing=MappingProxyType({k: 0.0 for k in Key}),
        ),
    }
)

# What a character gets when nothing names a profile (the realizer and the server).
DEFAULT_PROFILE = HUMAN


def profile(name: object) -> Profile:
    """The profile called `name`; ValueError naming the profiles there are."""
    found = PROFILES.get(name) if isinstance(name, str) else None
    if found is None:
        raise ValueError(f"unknown profile {name!r}; expected one of {', '.join(PROFILES)}")
    return found
