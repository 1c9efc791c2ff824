"""The head movements running on one rig group, kept as arrays rebuilt only when one starts
or ends, and summed per character each tick."""

from __future__ import annotations

import itertools

import numpy as np

from . import layers


class HeadMovements:
    """Running head movements of the characters of one rig group (M of them)."""

    def __init__(self) -> None:
        self._moves: dict[int, tuple[int, int, float, float, int, float]] = {}
        self._stops: dict[int, float] = {}
        self._ids = itertools.count()
        self._arrays: tuple[np.ndarray, ...] | None = None

    def start(
        self,
        row: int,
        lexeme: str,
        start: float,
        end: float,
        stroke: float,
        repetition: int,
        amount: float,
    ) -> int:
        """Add a movement of character row `row` over [start, end] (s, simulation time); its id."""
        reps = max(1, int(repetition))
        cycle = layers.cycle_seconds(end - start, reps)
        begin = layers.window_start(start, end, stroke, cycle * reps)
        move_id = next(self._ids)
        self._moves[move_id] = (row, layers.lexeme_code(lexeme), begin, cycle, reps, amount)
        self._arrays = None
        return move_id

    def interrupt(self, move_id: int, now: float) -> None:
        """Fade a movement out from `now`; `remove` it once the fade is over."""
        if move_id in self._moves:
            self._stops[move_id] = now
            self._arrays = None

    def remove(self, move_id: int) -> None:
        self._moves.pop(move_id, None)
        self._stops.pop(move_id, None)
        self._arrays = None

    def remove_row(self, row: int) -> None:
        """Forget every movement of a character row."""
        for move_id in [m for m, rec in self._moves.items() if rec[0] == row]:
            self.remove(move_id)

    def angles(self, t: float) -> layers.Moving | None:
        """The rows the movements turn at time t (K,), increasing, with their summed (pitch,
        heading, roll) degrees (K, 3); None when no movement runs."""
        if not self._moves:
            return None
        if self._arrays is None:
            ids = list(self._moves)
            recs = np.array([self._moves[m] for m in ids], dtype=float).reshape(-1, 6)
            stops = np.array([self._stops.get(m, np.inf) for m in ids])
            rows, row_of_move = np.unique(recs[:, 0].astype(np.int64), return_inverse=True)
            self._arrays = (
                rows,
                row_of_move,
                recs[:, 1].astype(np.int64),
                recs[:, 2],
                recs[:, 3],
                recs[:, 4],
                layers.amplitude_deg(recs[:, 1].astype(np.int64), recs[:, 5]),
                stops,
            )
        rows, row_of_move, lexeme, begin, cycle, reps, peak, stops = self._arrays
        weight = layers.fade_weight(t, stops)
        angles = layers.head_angles(t, lexeme, begin, cycle, reps, peak, weight)
        return layers.row_sums(rows, row_of_move, angles)
