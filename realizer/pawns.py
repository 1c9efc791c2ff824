"""Pawns: named transforms in the world, usable as gaze targets."""

from __future__ import annotations

import numpy as np


class PawnTable:
    """Pawn transforms in rows that stay put while the pawn lives (removed rows are reused).

    positions (P, 3) and rotations (P, 4), P = capacity >= 1.
    """

    def __init__(self, capacity: int = 8) -> None:
        self.positions = np.zeros((capacity, 3))
        self.rotations = np.tile([0.0, 0.0, 0.0, 1.0], (capacity, 1))
        self.rows: dict[str, int] = {}
        self._free = list(range(capacity - 1, -1, -1))

    @property
    def capacity(self) -> int:
        return self.positions.shape[0]

    def set(self, name: str, position: np.ndarray, rotation: np.ndarray) -> int:
        """Create or move pawn `name`; its row."""
        row = self.rows.get(name)
        if row is None:
            if not self._free:
                self._grow()
            row = self._free.pop()
            self.rows[name] = row
        self.positions[row] = position
        self.rotations[row] = rotation
        return row

    def remove(self, name: str) -> int:
        """Forget pawn `name` (it must exist); the row it had."""
        row = self.rows.pop(name)
        self._free.append(row)
        return row

    def _grow(self) -> None:
        old = self.capacity
        self.positions = np.concatenate([self.positions, np.zeros((old, 3))])
        self.rotations = np.concatenate([self.rotations, np.tile([0.0, 0.0, 0.0, 1.0], (old, 1))])
        self._free.extend(range(2 * old - 1, old - 1, -1))
