"""Gaze targets resolved every tick from one joint table by a single gather.

The joint table stacks, each tick, the world transform of every pawn (source 0, one row per
pawn slot), the points of characters other realizer nodes own (source 1, one row per point,
realizer.remote) and of every joint of every character row of every rig (source g + 2 for rig
g, `capacity * J` rows). A slot's target is a world point, a world direction, or a reference
(source, row, joint a, joint b): the midpoint of two table rows, so a character's eyes are
the mid-eye point and a single joint or pawn is a = b. A reference may carry an object offset
`local` (3,) meters in the frame of table row `frame` of the same source and row (the joint
itself; the eyes' parent for the mid-eye point), so it follows that joint as it turns.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from gaze import quat

NONE, POINT, DIRECTION, REFERENCE = 0, 1, 2, 3
PAWN_SOURCE, REMOTE_SOURCE = 0, 1
FIRST_RIG_SOURCE = 2  # rig g is source FIRST_RIG_SOURCE + g


class Target(NamedTuple):
    """One slot's target: a fixed `point` (3,) (kind POINT), or a reference to the midpoint of
    table rows `joint_a` and `joint_b` of row `row` of source `source` (kind REFERENCE), moved
    by `local` (3,) in the frame of table row `frame` when given."""

    kind: int
    point: np.ndarray | None
    source: int
    row: int
    joint_a: int
    joint_b: int
    frame: int = 0
    local: np.ndarray | None = None


class JointTable:
    """The world positions `(T, 3)` of pawns, remote points and joints, laid out by source,
    and their world rotations `(T, 4)`, built only when a reference with an object offset asks
    for them."""

    def __init__(
        self,
        positions: np.ndarray,
        sizes: np.ndarray,
        widths: np.ndarray,
        rotations: Callable[[], np.ndarray],
    ) -> None:
        self.positions = positions
        self.widths = widths
        spans = sizes * widths
        self.offsets = np.concatenate(([0], np.cumsum(spans)[:-1])).astype(np.int64)
        self._rotations = rotations
        self._built: np.ndarray | None = None

    def rotations(self) -> np.ndarray:
        """World rotations `(T, 4)` of the table's rows, built on the first call."""
        if self._built is None:
            self._built = self._rotations()
        return self._built

    def points(
        self,
        source: np.ndarray,
        row: np.ndarray,
        joint_a: np.ndarray,
        joint_b: np.ndarray,
        frame: np.ndarray,
        local: np.ndarray,
    ) -> np.ndarray:
        """World points `(M, 3)` of M references (integer arrays `(M,)`, `local` `(M, 3)`)."""
        base = self.offsets[source] + row * self.widths[source]
        a = self.positions[base + joint_a]
        out = a + 0.5 * (self.positions[base + joint_b] - a)
        moved = np.flatnonzero(local.any(axis=1))  # an offset other than (0, 0, 0)
        if moved.size:
            turn = self.rotations()[base[moved] + frame[moved]]
            out[moved] += quat.rotate(turn, local[moved])
        return out


def resolve(
    table: JointTable,
    kind: np.ndarray,
    point: np.ndarray,
    refs: tuple[np.ndarray, ...],
) -> tuple[np.ndarray, np.ndarray]:
    """Per-slot targets for GazeRig.step: kind (C, L), point (C, L, 3) fixed points or
    directions, refs = (source, row, joint_a, joint_b, frame) each (C, L) and local
    (C, L, 3) -> (targets (C, L, 3), is_direction (C, L)). Only the slots that reference the
    table are gathered, so the cost follows the gazes running, not the slots allocated."""
    aims = point.copy()
    flat = aims.reshape(-1, 3)
    (slots,) = np.nonzero(kind.ravel() == REFERENCE)
    if slots.size:
        *ints, local = refs
        gathered = [r.ravel()[slots] for r in ints]
        flat[slots] = table.points(*gathered, local.reshape(-1, 3)[slots])
    return aims, kind == DIRECTION
