"""Gaze targets resolved every tick from one joint table by a single gather.

The joint table stacks, each tick, the world position of every pawn (source 0, one row per
pawn slot) and of every joint of every character row of every rig (source g + 1 for rig g,
`capacity * J` rows). A slot's target is a world point, a world direction, or a reference
(source, row, joint a, joint b): the midpoint of two table rows, so a character's eyes are
the mid-eye point and a single joint or pawn is a = b.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

NONE, POINT, DIRECTION, REFERENCE = 0, 1, 2, 3
PAWN_SOURCE = 0


class Target(NamedTuple):
    """One slot's target: a fixed `point` (3,) (kind POINT), or a reference to the midpoint of
    table rows `joint_a` and `joint_b` of row `row` of source `source` (kind REFERENCE)."""

    kind: int
    point: np.ndarray | None
    source: int
    row: int
    joint_a: int
    joint_b: int


def table_layout(sizes: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """First table row of each source: sizes (S,) rows per source x widths (S,) -> (S,)."""
    spans = sizes * widths
    return np.concatenate(([0], np.cumsum(spans)[:-1])).astype(np.int64)


def gather_points(
    table: np.ndarray,
    offsets: np.ndarray,
    widths: np.ndarray,
    source: np.ndarray,
    row: np.ndarray,
    joint_a: np.ndarray,
    joint_b: np.ndarray,
) -> np.ndarray:
    """World points of target references: table (T, 3); offsets, widths (S,); source, row,
    joint_a, joint_b (...) integer arrays of one shape -> (..., 3)."""
    base = offsets[source] + row * widths[source]
    a = table[base + joint_a]
    return a + 0.5 * (table[base + joint_b] - a)


def resolve(
    table: np.ndarray,
    offsets: np.ndarray,
    widths: np.ndarray,
    kind: np.ndarray,
    point: np.ndarray,
    refs: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray]:
    """Per-slot targets for GazeRig.step: kind (C, L), point (C, L, 3) fixed points or
    directions, refs = (source, row, joint_a, joint_b) each (C, L) -> (targets (C, L, 3),
    is_direction (C, L)). Only the slots that reference the table are gathered, so the cost
    follows the gazes running, not the slots allocated."""
    aims = point.copy()
    flat = aims.reshape(-1, 3)
    (slots,) = np.nonzero(kind.ravel() == REFERENCE)
    if slots.size:
        source, row, joint_a, joint_b = (r.ravel()[slots] for r in refs)
        flat[slots] = gather_points(table, offsets, widths, source, row, joint_a, joint_b)
    return aims, kind == DIRECTION
