"""How much one request may make the world hold or do: the sizes it refuses beyond.

Each limit bounds the work of the message that would pass it, or of every tick after it: a
skeleton's joints and depth (parsing, and forward kinematics on every tick, one step per depth
level), distinct skeletons (the tick steps one rig per skeleton), behaviours per block (parsing,
scheduling and the prediction at its start), blocks pending or running per character (each is
checked when a block ends), pawns (the joint table every tick gathers from). A request past one
gets `WorldError("limit", ...)` naming the limit, its value and what was asked; docs/limits.md
holds the table of defaults and the server options that set them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from gaze.skeleton import Skeleton

from .errors import WorldError

# Binary frames give each character record's joint count in 16 bits (server/encoding.py).
MAX_JOINTS_WIRE = 65535


@dataclass(frozen=True)
class Limits:
    """The world's limits (see the module docstring); each an integer >= 1."""

    joints: int = 512  # per skeleton: reading one costs about 8 µs a joint, on the tick
    skeleton_depth: int = 64  # joints from the root to the deepest one, the root counted
    skeletons: int = 64  # distinct skeletons of the characters there are
    behaviours: int = 32  # per block
    blocks: int = 64  # pending (queued, or APPEND waiting) and running, per character
    pawns: int = 1000

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise WorldError(
                    "bad_value", f"limit {f.name} must be an integer >= 1, got {value!r}"
                )
        if self.joints > MAX_JOINTS_WIRE:
            raise WorldError(
                "bad_value",
                f"limit joints must be at most {MAX_JOINTS_WIRE} (binary frames count a "
                f"character's joints in 16 bits), got {self.joints}",
            )


def refused(what: str, asked: int, name: str, limit: int) -> WorldError:
    """The `limit` error for `asked` of `what` beyond limit `name` = `limit`."""
    return WorldError("limit", f"{what}: {asked}; the limit is {limit} ({name})")


def check_skeleton_json(obj: Any, limits: Limits) -> None:
    """Refuses skeleton JSON with more joints than `limits.joints`, before it is read."""
    if isinstance(obj, Mapping):
        joints = obj.get("joints")
        if isinstance(joints, list) and len(joints) > limits.joints:
            raise refused("joints in the skeleton", len(joints), "max_joints", limits.joints)


def check_skeleton(skeleton: Skeleton, limits: Limits) -> None:
    """Refuses a skeleton beyond `limits.joints` joints or `limits.skeleton_depth` levels."""
    count = len(skeleton.names)
    if count > limits.joints:
        raise refused("joints in the skeleton", count, "max_joints", limits.joints)
    depth = len(skeleton.levels)
    if depth > limits.skeleton_depth:
        raise refused(
            "depth of the skeleton (joints from the root down to its deepest joint)",
            depth,
            "max_skeleton_depth",
            limits.skeleton_depth,
        )
