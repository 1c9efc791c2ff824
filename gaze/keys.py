"""The five gaze keys (paper 3.2): logical joints that hide the skeleton's decomposition."""

from __future__ import annotations

from enum import IntEnum


class Key(IntEnum):
    """A gaze key, ordered from the bottom of the chain to the eyes."""

    BACK = 0
    CHEST = 1
    NECK = 2
    HEAD = 3
    EYES = 4


# SmartBody's anatomical aliases (me_ct_gaze.cpp::key_index), uncombined 5-key mode.
ALIASES: dict[str, Key] = {
    "BACK": Key.BACK,
    "LUMBAR": Key.BACK,
    "CHEST": Key.CHEST,
    "THORAX": Key.CHEST,
    "NECK": Key.NECK,
    "CERVICAL": Key.NECK,
    "HEAD": Key.HEAD,
    "CRANIAL": Key.HEAD,
    "EYES": Key.EYES,
    "OPTICAL": Key.EYES,
}


def parse_key(name: str | Key) -> Key:
    """The key named `name` (case-insensitive, aliases allowed); ValueError lists valid names."""
    if isinstance(name, Key):
        return name
    if isinstance(name, str):
        key = ALIASES.get(name.strip().upper())
        if key is not None:
            return key
    raise ValueError(
        f"unknown gaze key {name!r}; expected one of {', '.join(ALIASES)} (case-insensitive)"
    )
