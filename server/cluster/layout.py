"""A realizer node's layout: what its tick arrays are of (server/cluster/wire.py carries the
arrays), and the error type of both.

The layout (character names, each one's joint names, the face channel names) changes rarely
and travels apart from the ticks: `encode_layout` gives it as UTF-8 JSON,
`{"version": 1, "characters": [...], "joint_sets": [[...], ...], "joints": [...],
"channels": [...]}`, each distinct joint-name list once in `joint_sets` (most characters
share a skeleton) and `joints[i]` the index of character i's list, with `layout_id` the first
8 bytes (little-endian) of its BLAKE2b digest: any change of a name gives another id. Each
tick chunk names the layout id its arrays follow, so a receiver holding another layout knows
it (`wire.NodeTick.snapshot`).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from realizer.snapshot import Snapshot

LAYOUT_VERSION = 1
# Sane bounds, checked before anything is allocated for what a peer says it sends.
MAX_CHARACTERS = 200_000
MAX_JOINTS = 65_535  # one character's, as in binary frames
MAX_CHANNELS = 1024
MAX_LAYOUT_BYTES = 64 << 20


class WireError(ValueError):
    """Bytes that are not a chunk or layout of this format, or input that cannot be encoded;
    the message says what was wrong."""


@dataclass(frozen=True)
class Layout:
    """What a node's tick arrays are of: `characters` (N,), `joint_names` per character, the
    face `channel_names` (K,), and `layout_id`, which changes with any of them."""

    characters: tuple[str, ...]
    joint_names: tuple[tuple[str, ...], ...]
    channel_names: tuple[str, ...]

    @cached_property
    def encoded(self) -> bytes:
        """The layout as UTF-8 JSON (the module docstring)."""
        sets: dict[tuple[str, ...], int] = {}
        joints = [sets.setdefault(names, len(sets)) for names in self.joint_names]
        doc = {
            "version": LAYOUT_VERSION,
            "characters": list(self.characters),
            "joint_sets": [list(s) for s in sets],
            "joints": joints,
            "channels": list(self.channel_names),
        }
        return json.dumps(doc, separators=(",", ":")).encode()

    @cached_property
    def layout_id(self) -> int:
        return int.from_bytes(hashlib.blake2b(self.encoded, digest_size=8).digest(), "little")

    @cached_property
    def counts(self) -> np.ndarray:
        """Each character's joint count `(N,)`."""
        return np.array([len(j) for j in self.joint_names], dtype=np.int64)


# The last layout encoded: a world's snapshots share their name tuples until characters come
# or go, so a node calling encode_layout every tick pays for the JSON only on a change.
_last: list = [None, None, None, None]


def encode_layout(snapshot: Snapshot) -> tuple[int, bytes]:
    """The layout of `snapshot` as (layout_id, bytes)."""
    names, joints, channels = snapshot.characters, snapshot.joint_names, snapshot.channel_names
    if not (_last[0] is names and _last[1] is joints and _last[2] is channels):
        _last[:] = [names, joints, channels, Layout(names, joints, channels)]
    layout = _last[3]
    return layout.layout_id, layout.encoded


def decode_layout(data: bytes) -> Layout:
    """A Layout from `encode_layout` bytes; WireError when they are not one."""
    if not isinstance(data, bytes | bytearray | memoryview):
        raise WireError(f"a layout is bytes, got {type(data).__name__}")
    if len(data) > MAX_LAYOUT_BYTES:
        raise WireError(f"a layout is at most {MAX_LAYOUT_BYTES} bytes, got {len(data)}")
    try:
        doc = json.loads(bytes(data).decode())
    except (UnicodeDecodeError, ValueError, RecursionError) as err:
        raise WireError(f"a layout is UTF-8 JSON: {err}") from None
    fields = {"version", "characters", "joint_sets", "joints", "channels"}
    if not isinstance(doc, dict) or set(doc) != fields:
        raise WireError(f"a layout is a JSON object of exactly {sorted(fields)}")
    if doc["version"] != LAYOUT_VERSION:
        raise WireError(f"layout version {doc['version']!r}; this node reads {LAYOUT_VERSION}")
    characters = _names(doc["characters"], "characters", MAX_CHARACTERS)
    channels = _names(doc["channels"], "channels", MAX_CHANNELS)
    sets = doc["joint_sets"]
    if not isinstance(sets, list) or len(sets) > MAX_CHARACTERS:
        raise WireError("layout joint_sets is a list of at most one per character")
    joint_sets = [_names(s, "joint set", MAX_JOINTS) for s in sets]
    index = doc["joints"]
    if (
        not isinstance(index, list)
        or len(index) != len(characters)
        or not all(type(i) is int and 0 <= i < len(joint_sets) for i in index)
    ):
        raise WireError("layout joints gives each character the index of one of joint_sets")
    return Layout(characters, tuple(joint_sets[i] for i in index), channels)


def _names(value: object, what: str, limit: int) -> tuple[str, ...]:
    if not isinstance(value, list) or len(value) > limit:
        raise WireError(f"layout {what} is a list of at most {limit} names")
    if not all(isinstance(v, str) for v in value):
        raise WireError(f"layout {what} holds a name that is not a string")
    return tuple(value)
