"""Characters another realizer node owns, as gaze targets: their latest points in one source
of the joint table (realizer.targets), so that they resolve in the same single gather as pawns
and local joints.

A remote character `Bob` declared with joints `j_0 ... j_{J-1}` holds J + 1 contiguous rows of
the table: its first row is its mid-eye point (key `"Bob"`), row `first + 1 + k` its joint k
(key `"Bob:j_k"`). A gaze at it is the reference (REMOTE_SOURCE, first, m, m) with m the key's
row within the character, the same form as a local character's (source, row, joint), so the
gather needs no case of its own and a forgotten remote's gazes freeze by one (source, row)
match, as a removed character's do. It is a source of its own rather than rows of the pawn
source because pawn rows are one per name of `World.pawns`, which `scene()` lists and
`max_pawns` counts, while a remote's points come and go together, many to a name.

Only positions travel between nodes: every row's rotation is the identity, so an object
offset on a remote target is applied in world axes, not in the remote joint's frame.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from . import targets
from .errors import WorldError
from .limits import refused

# Parsed key lists kept at once (a node asks for a few lists, the same ones every tick).
MAX_CACHED_KEYS = 16
INITIAL_ROWS = 8


@dataclass(frozen=True)
class RemoteCharacter:
    """A declared remote character: its first row and each joint's row within it (1 + k)."""

    first: int
    joints: dict[str, int]

    @property
    def rows(self) -> int:
        return 1 + len(self.joints)


class RemoteTable:
    """The points of remote characters: positions `(R, 3)` world meters, rotations `(R, 4)`
    all identity, `keys` `(R,)` the key each row answers to (None for a free row)."""

    def __init__(self) -> None:
        self.positions = np.zeros((INITIAL_ROWS, 3))
        self.rotations = np.tile([0.0, 0.0, 0.0, 1.0], (INITIAL_ROWS, 1))
        self.keys = np.full(INITIAL_ROWS, None, dtype=object)
        self.characters: dict[str, RemoteCharacter] = {}
        self._free: list[tuple[int, int]] = [(0, INITIAL_ROWS)]  # (first row, length)
        self._parsed: dict[tuple, np.ndarray] = {}
        self._wanted_rows = np.zeros(0, dtype=np.int64)
        self._wanted: frozenset[str] = frozenset()

    @property
    def capacity(self) -> int:
        return self.positions.shape[0]

    def declare(
        self, name: str, joints: Sequence[str], position: np.ndarray, max_joints: int
    ) -> None:
        """Add remote `name` (checked by the caller) with its joint names, every point at
        `position` (3,). WorldError: bad_value (joint names), limit (more than `max_joints`)."""
        names = _joint_names(name, joints, max_joints)
        count = 1 + len(names)
        first = self._take(count)
        rows = slice(first, first + count)
        self.positions[rows] = position
        self.keys[first] = name
        self.keys[first + 1 : first + count] = [f"{name}:{j}" for j in names]
        self.characters[name] = RemoteCharacter(first, {j: 1 + k for k, j in enumerate(names)})
        self._changed()

    def forget(self, name: str) -> int:
        """Drop remote `name` (it must exist); the first row it had."""
        remote = self.characters.pop(name)
        self.keys[remote.first : remote.first + remote.rows] = None
        self._free.append((remote.first, remote.rows))
        self._changed()
        return remote.first

    def target(
        self, name: str, joint: str | None, local: np.ndarray | None
    ) -> tuple[targets.Target | None, str]:
        """The slot target of remote `name` (its mid-eye point, or `joint`), or (None, what is
        wrong). The offset `local` (3,) is in world axes (the rows' rotations are identity)."""
        remote = self.characters[name]
        at = 0 if joint is None else remote.joints.get(joint)
        if at is None:
            return None, f"character {name!r} has no joint {joint!r}"
        source, first = targets.REMOTE_SOURCE, remote.first
        return targets.Target(targets.REFERENCE, None, source, first, at, at, at, local), ""

    def rows_of(self, keys: Sequence[str]) -> np.ndarray:
        """Rows `(K,)` of keys `"Name"` / `"Name:joint"`, -1 for a key naming no declared
        remote point; parsed once per key list until remotes come or go."""
        key = hashable(keys)
        rows = self._parsed.get(key)
        if rows is None:
            if len(self._parsed) >= MAX_CACHED_KEYS:
                self._parsed.clear()
            rows = np.array([self._row_of(k) for k in key], dtype=np.int64)
            self._parsed[key] = rows
        return rows

    def update(self, keys: Sequence[str], positions: np.ndarray, bound: float) -> None:
        """Set the points of `keys` to `positions` (K, 3); unknown keys and rows not finite or
        beyond ±`bound` m are skipped, so the engine never sees them."""
        rows = self.rows_of(keys)
        ok = (rows >= 0) & np.all(np.abs(positions) <= bound, axis=1)  # False for nan
        self.positions[rows[ok]] = positions[ok]

    def wanted(self, rows: np.ndarray) -> frozenset[str]:
        """The keys of table rows `rows` (any order, repeats); the last set again when the rows
        are the same as last time."""
        unique = np.unique(rows)
        if not np.array_equal(unique, self._wanted_rows):
            self._wanted_rows = unique
            self._wanted = frozenset(self.keys[unique].tolist())
        return self._wanted

    def _row_of(self, key: object) -> int:
        if not isinstance(key, str):
            return -1
        name, sep, joint = key.partition(":")
        remote = self.characters.get(name)
        if remote is None:
            return -1
        at = remote.joints.get(joint) if sep else 0
        return -1 if at is None else remote.first + at

    def _changed(self) -> None:
        self._parsed.clear()
        # The same rows may name other keys now.
        self._wanted_rows = np.zeros(0, dtype=np.int64)
        self._wanted = frozenset()

    def _take(self, count: int) -> int:
        """The first of `count` free contiguous rows (first fit, else the table grows)."""
        self._free.sort()
        merged: list[tuple[int, int]] = []
        for first, length in self._free:  # adjacent free ranges joined
            if merged and merged[-1][0] + merged[-1][1] == first:
                merged[-1] = (merged[-1][0], merged[-1][1] + length)
            else:
                merged.append((first, length))
        self._free = merged
        for i, (first, length) in enumerate(merged):
            if length >= count:
                rest = (first + count, length - count)
                self._free[i : i + 1] = [rest] if rest[1] else []
                return first
        old = self.capacity
        grown = max(2 * old, old + count)
        self.positions = np.concatenate([self.positions, np.zeros((grown - old, 3))])
        self.rotations = np.concatenate(
            [self.rotations, np.tile([0.0, 0.0, 0.0, 1.0], (grown - old, 1))]
        )
        self.keys = np.concatenate([self.keys, np.full(grown - old, None, dtype=object)])
        self._free.append((old, grown - old))
        return self._take(count)


def hashable(keys: Sequence[str]) -> tuple:
    """`keys` as a tuple to cache by; WorldError bad_value when one cannot be (a list, say)."""
    key = tuple(keys)
    try:
        hash(key)
    except TypeError:
        raise WorldError("bad_value", f"point keys are strings, got {keys!r}") from None
    return key


def _joint_names(name: str, joints: object, max_joints: int) -> tuple[str, ...]:
    """A remote's joint names, checked: a sequence of distinct non-empty printable strings."""
    if isinstance(joints, str | bytes) or not isinstance(joints, Sequence):
        raise WorldError(
            "bad_value", f"the joints of remote {name!r} are a list of names, got {joints!r}"
        )
    if len(joints) > max_joints:
        raise refused(f"joints of remote character {name!r}", len(joints), "max_joints", max_joints)
    for j in joints:
        if not isinstance(j, str) or not j or not j.isprintable():
            raise WorldError(
                "bad_value",
                f"a joint name of remote {name!r} is a non-empty printable string, got {j!r}",
            )
    if len(set(joints)) != len(joints):
        raise WorldError("bad_value", f"remote {name!r} names a joint twice: {list(joints)!r}")
    return tuple(joints)
