"""The head movements running on one rig group, kept as arrays rebuilt only when one starts
or ends, and summed per character each tick."""

from __future__ import annotations

import itertools

import numpy as np

from . import layers


class HeadMovements:
    """Running head movements of the characters of one rig group (M of them)."""

    def __init__(self) -> None:
        self._moves: dict[int, tuple[int, int, float, float, float, int, float]] = {}
        self._stops: dict[int, float] = {}
        self._ids = itertools.count()
        self._arrays: tuple[np.ndarray, ...] | None = None

    def start(
        self,
        row: int,
        lexeme: str,
        stroke_start: float,
        stroke: float,
        stroke_end: float,
        repetition: int,
        amount: float,
    ) -> int:
        """Add a movement of character row `row` that leaves its rest at `stroke_start`, reaches
        its first extreme at `stroke` and is back at rest at `stroke_end` (s, simulation time);
        its id."""
        reps = max(1, int(repetition))
        code = layers.lexeme_code(lexeme)
        move_id = next(self._ids)
        self._moves[move_id] = (row, code, stroke_start, stroke, stroke_end, reps, amount)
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
            recs = np.array([self._moves[m] for m in ids], dtype=float).reshape(-1, 7)
            stops = np.array([self._stops.get(m, np.inf) for m in ids])
            rows, row_of_move = np.unique(recs[:, 0].astype(np.int64), return_inverse=True)
            code = recs[:, 1].astype(np.int64)
            self._arrays = (
                rows,
                row_of_move,
                code,
                recs[:, 2],
                recs[:, 3],
                recs[:, 4],
                recs[:, 5],
                layers.amplitude_deg(code, recs[:, 6]),
                stops,
            )
        rows, row_of_move, lexeme, stroke_start, stroke, stroke_end, reps, peak, stops = (
            self._arrays
        )
        u = layers.phase(t, stroke_start, stroke, stroke_end, reps)
        angles = layers.head_angles(u, lexeme, reps, peak, layers.fade_weight(t, stops))
        return layers.row_sums(rows, row_of_move, angles)
