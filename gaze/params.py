"""A gaze controller's parameters (paper Table 1), per controller and per key.

Degrees, seconds and degrees per second. Mappings accept Key members or key names and are
stored keyed by Key. Every value is checked on construction: ValueError naming the field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any

from gaze import profiles
from gaze.keys import Key, parse_key


def _finite(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{what} must be a number, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"{what} must be finite, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class Limits:
    """A key's joint limits in degrees (magnitudes; signs are ignored). None = the default."""

    pitch_up: float | None = None
    pitch_down: float | None = None
    heading: float | None = None
    roll: float | None = None

    def __post_init__(self) -> None:
        for name in ("pitch_up", "pitch_down", "heading", "roll"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, abs(_finite(value, f"limits.{name}")))


@dataclass(frozen=True)
class Bias:
    """A key's postural bias in degrees: its notion of forward is rotated by this."""

    pitch: float = 0.0
    heading: float = 0.0
    roll: float = 0.0

    def __post_init__(self) -> None:
        for name in ("pitch", "heading", "roll"):
            _finite(getattr(self, name), f"bias.{name}")


@dataclass(frozen=True)
class Offset:
    """A targeting offset (aversion): polar `direction` (0 = UP, 90 = RIGHT), `angle`, `roll`.

    `keys` are the keys that avert; None = every active key.
    """

    direction: float = 0.0
    angle: float = 0.0
    roll: float = 0.0
    keys: tuple[Key, ...] | None = None

    def __post_init__(self) -> None:
        for name in ("direction", "angle", "roll"):
            _finite(getattr(self, name), f"offset.{name}")
        if self.keys is not None:
            object.__setattr__(self, "keys", tuple(parse_key(k) for k in self.keys))


def _keyed(value: Any, what: str) -> Mapping[Key, Any]:
    if not isinstance(value, Mapping):
        raise ValueError(f"{what} must be a mapping from gaze keys, got {type(value).__name__}")
    out: dict[Key, Any] = {}
    for k, v in value.items():
        try:
            out[parse_key(k)] = v
        except ValueError as exc:
            raise ValueError(f"{what}: {exc}") from None
    return MappingProxyType(out)


@dataclass(frozen=True)
class ControllerParams:
    """Everything one gaze controller needs besides its target.

    `profile` names the motion laws and defaults (gaze.profiles); `head_align` and
    `torso_align` (human profile, 0..1) turn the head and torso further toward the target than
    the amplitude laws do, 1 fully onto it (None: as the laws say).
    """

    low: Key = Key.BACK
    high: Key = Key.EYES
    priority: Key | None = None
    task_weights: Mapping[Key, float] | None = None
    limits: Mapping[Key, Limits] = field(default_factory=dict)
    head_speed: float | None = None
    eye_speed: float | None = None
    time_hint: float | None = None
    smoothing: Mapping[Key, float] = field(default_factory=dict)
    blend: Mapping[Key, float] = field(default_factory=dict)
    bias: Mapping[Key, Bias] = field(default_factory=dict)
    offset: Offset = field(default_factory=Offset)
    profile: str = profiles.SMARTBODY_2009
    head_align: float | None = None
    torso_align: float | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        profiles.profile(self.profile)  # ValueError naming the profiles there are
        for name in ("head_align", "torso_align"):
            value = getattr(self, name)
            if value is not None and not 0.0 <= _finite(value, name) <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value!r}")
        set_(self, "low", _key_field(self.low, "low"))
        set_(self, "high", _key_field(self.high, "high"))
        if self.low > self.high:
            raise ValueError(f"low ({self.low.name}) must not be above high ({self.high.name})")
        if self.priority is not None:
            set_(self, "priority", _key_field(self.priority, "priority"))
            if not self.low <= self.priority <= self.high:
                raise ValueError(
                    f"priority {self.priority.name} must lie in the joint range "
                    f"{self.low.name}..{self.high.name}"
                )
        if self.task_weights is not None:
            weights = _keyed(self.task_weights, "task_weights")
            for k, v in weights.items():
                if not 0.0 <= _finite(v, f"task_weights[{k.name}]") <= 1.0:
                    raise ValueError(f"task_weights[{k.name}] must be in [0, 1], got {v!r}")
            set_(self, "task_weights", weights)
        limits = _keyed(self.limits, "limits")
        for k, v in limits.items():
            if not isinstance(v, Limits):
                raise ValueError(f"limits[{k.name}] must be a Limits, got {type(v).__name__}")
        set_(self, "limits", limits)
        for name in ("head_speed", "eye_speed", "time_hint"):
            value = getattr(self, name)
            if value is not None and _finite(value, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        for name in ("smoothing", "blend"):
            mapping = _keyed(getattr(self, name), name)
            for k, v in mapping.items():
                if not 0.0 <= _finite(v, f"{name}[{k.name}]") <= 1.0:
                    raise ValueError(f"{name}[{k.name}] must be in [0, 1], got {v!r}")
            set_(self, name, mapping)
        bias = _keyed(self.bias, "bias")
        for k, v in bias.items():
            if not isinstance(v, Bias):
                raise ValueError(f"bias[{k.name}] must be a Bias, got {type(v).__name__}")
        set_(self, "bias", bias)
        if not isinstance(self.offset, Offset):
            raise ValueError(f"offset must be an Offset, got {type(self.offset).__name__}")

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # Pickled (and copied) as plain dicts, built and checked again on arrival: the
        # read-only mappings themselves do not pickle.
        values = (getattr(self, f.name) for f in fields(self))
        return (ControllerParams, tuple(dict(v) if isinstance(v, Mapping) else v for v in values))

    @property
    def priority_key(self) -> Key:
        """The key expected to acquire the target: `priority`, or the top of the range."""
        return self.high if self.priority is None else self.priority


def _key_field(value: Any, what: str) -> Key:
    try:
        return parse_key(value)
    except ValueError as exc:
        raise ValueError(f"{what}: {exc}") from None
