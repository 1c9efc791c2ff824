"""Eye saccades (SmartBody `<saccade mode="LISTEN|TALK|THINK">`): the "Eyes Alive" model.

While a saccade behaviour runs, the eyes alternate between mutual gaze (on the gaze target)
and short looks away from it. Each look away has a random direction and magnitude from the
statistics of Lee, Badler & Badler 2002, as shipped in SmartBody's me_ct_saccade.cpp
(gaze-physiology.md §1.4); each move is a saccade whose duration follows the main sequence.
A behaviour's whole schedule is drawn when it starts, from a seed fixed by its character,
block and behaviour ids and its start tick, so a render is repeatable. The offsets are added
over the gaze output on the eye joints (the additive layer), so they ride on whatever the gaze
does.
"""

from __future__ import annotations

import itertools
import math
import zlib

import numpy as np

from . import layers

MODES = ("LISTEN", "TALK", "THINK")

# Lee, Badler & Badler 2002 (SmartBody me_ct_saccade.cpp): share of saccades (%) per direction
# bin 0, 45, ..., 315 degrees, read here in our polar convention (0 = UP, 90 = RIGHT).
DIRECTION_PERCENT = np.array([15.54, 6.46, 17.69, 7.44, 16.80, 7.89, 20.38, 7.79])
# Lee et al. 2002: magnitude A (deg) has occurrence P = 15.7 exp(-A / 6.9); clipped at 10 deg
# listening, 12 deg talking/thinking; halved for up/down, x0.75 on the diagonals.
MAGNITUDE_SCALE_DEG = 6.9
MAGNITUDE_CAP_DEG = {"LISTEN": 10.0, "TALK": 12.0, "THINK": 12.0}
BIN_CAP_FACTOR = np.array([0.5, 0.75, 1.0, 0.75, 0.5, 0.75, 1.0, 0.75])
# Lee et al. 2002 gaze durations, mean and variance in frames of their 30 fps video:
# (mutual, away). THINK looks away for the long spells and back briefly (a design choice:
# the source's thinking values are ad hoc).
FRAME_S = 1.0 / 30.0
DURATIONS_FRAMES = {
    "LISTEN": ((237.5, 47.1), (13.0, 7.1)),
    "TALK": ((93.9, 94.9), (27.8, 24.0)),
    "THINK": ((27.8, 24.0), (93.9, 94.9)),
}
MIN_SPELL_S = 2 * FRAME_S


def saccade_seconds(amplitude_deg: np.ndarray) -> np.ndarray:
    """Main-sequence duration (s) of saccades of `amplitude_deg` (...)."""
    # SmartBody me_ct_saccade.cpp after Lee et al. 2002: D = 25 ms + 2.4 ms/deg * A
    return 0.025 + 0.0024 * np.abs(amplitude_deg)


def minimum_jerk(s: np.ndarray) -> np.ndarray:
    """Progress 0..1 of a minimum-jerk move at normalised time s (clipped to 0..1)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def magnitude_deg(u: np.ndarray, cap: np.ndarray) -> np.ndarray:
    """Magnitudes from uniform draws u in (0, 1]: A = -6.9 ln(u), clipped at `cap` (...)."""
    return np.minimum(-MAGNITUDE_SCALE_DEG * np.log(np.maximum(u, 1e-12)), cap)


def polar_to_pitch_heading(direction_deg: np.ndarray, angle_deg: np.ndarray) -> np.ndarray:
    """Eye (pitch, heading) degrees (..., 2) for a polar offset: 0 = UP, 90 = RIGHT.

    Up is negative pitch (positive looks down); right is negative heading (positive turns left).
    """
    d = np.radians(direction_deg)
    return np.stack([-angle_deg * np.cos(d), -angle_deg * np.sin(d)], axis=-1)


def schedule(mode: str, start: float, end: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Moves of one saccade behaviour over [start, end] s: (times (K,), targets (K, 2)).

    Move k starts at times[k] and heads for targets[k] (eye pitch, heading in degrees); the
    first move (at `start`) is to mutual gaze (0, 0), and the behaviour ends on mutual gaze:
    a look away still under way at `end` comes back in a saccade that lands at `end`.
    """
    rng = np.random.default_rng(seed)
    (mutual_mean, mutual_var), (away_mean, away_var) = DURATIONS_FRAMES[mode]
    bins = DIRECTION_PERCENT / DIRECTION_PERCENT.sum()
    times, offsets = [start], [(0.0, 0.0)]
    t, away, back = start, False, 0.0
    while True:
        mean, var = (away_mean, away_var) if away else (mutual_mean, mutual_var)
        t += max(MIN_SPELL_S, rng.normal(mean, math.sqrt(var)) * FRAME_S)
        if t >= end:
            break
        away = not away
        if away:
            b = int(rng.choice(8, p=bins))
            cap = MAGNITUDE_CAP_DEG[mode] * BIN_CAP_FACTOR[b]
            amount = float(magnitude_deg(rng.uniform(0.0, 1.0), cap))
            back = float(saccade_seconds(amount))
            if t + 2.0 * back > end:
                # No time to get there and back before the end: stay on mutual gaze.
                away = False
                break
            offsets.append(tuple(polar_to_pitch_heading(np.float64(45.0 * b), amount)))
            times.append(t)
        else:
            # The behaviour's end removes the offset at once, so a return must land by then.
            offsets.append((0.0, 0.0))
            times.append(min(t, end - back))
    if away:
        times.append(end - back)
        offsets.append((0.0, 0.0))
    return np.array(times), np.array(offsets, dtype=float).reshape(-1, 2)


def seed_of(*parts: str) -> int:
    """A seed fixed by names (not Python's per-process hash)."""
    return zlib.crc32(":".join(parts).encode())


class Saccades:
    """Running saccade behaviours of the characters of one rig group, evaluated together."""

    # Each behaviour's move times are shifted by its index times this span, so one sorted
    # array and one searchsorted serve every behaviour at once.
    _SPAN = 1e7

    def __init__(self) -> None:
        # run id -> (row, move start times (K,), move origins (K, 2), move goals (K, 2))
        self._runs: dict[int, tuple[int, np.ndarray, np.ndarray, np.ndarray]] = {}
        self._ids = itertools.count()
        self._flat: tuple[np.ndarray, ...] | None = None

    def start(self, row: int, mode: str | None, start: float, end: float, seed: int) -> int:
        """Saccades for character row `row` over [start, end] s (simulation time); an id."""
        name = (mode or "LISTEN").upper()
        if name not in MODES:
            raise ValueError(f"unknown saccade mode {mode!r}; expected one of {MODES}")
        times, goals = schedule(name, start, end, seed)
        # Each move starts from the previous one's goal (the first from mutual gaze).
        origins = np.zeros_like(goals)
        origins[1:] = goals[:-1]
        run_id = next(self._ids)
        self._runs[run_id] = (row, times, origins, goals)
        self._flat = None
        return run_id

    def interrupt(self, run_id: int, t: float) -> float:
        """Cut a behaviour short at time `t`: the eyes come back to mutual gaze from where they
        are, in one saccade, instead of jumping there. Returns the seconds until they land
        (0 when they are there already, and the behaviour is gone); `remove` it after that."""
        rec = self._runs.get(run_id)
        k = -1 if rec is None else int(np.searchsorted(rec[1], t, side="right")) - 1
        if rec is None or k < 0:
            self.remove(run_id)
            return 0.0
        row, times, origins, goals = rec
        here = _position(origins[k], goals[k], t - times[k])
        if not np.any(here):
            self.remove(run_id)
            return 0.0
        if not np.any(goals[k]):  # on the way back already: that saccade ends as it would
            self._runs[run_id] = (row, times[: k + 1], origins[: k + 1], goals[: k + 1])
            self._flat = None
            return max(0.0, float(times[k] + _durations(origins[k], goals[k]) - t))
        self._runs[run_id] = (
            row,
            np.append(times[: k + 1], t),
            np.vstack((origins[: k + 1], here)),
            np.vstack((goals[: k + 1], np.zeros(2))),
        )
        self._flat = None
        return float(_durations(here, np.zeros(2)))

    def remove(self, run_id: int) -> None:
        self._runs.pop(run_id, None)
        self._flat = None

    def remove_row(self, row: int) -> None:
        for run_id in [r for r, rec in self._runs.items() if rec[0] == row]:
            self.remove(run_id)

    def offsets(self, t: float) -> layers.Moving | None:
        """The rows whose eyes are off the target at time t (K,), increasing, with their eye
        (pitch, heading) offsets (K, 2) degrees; None when idle."""
        if not self._runs:
            return None
        if self._flat is None:
            self._flat = self._flatten()
        keys, times, origin, goal, duration, first, rows, row_of_run = self._flat
        n = first.shape[0]
        query = np.arange(n) * self._SPAN + (t - times[first])
        k = np.searchsorted(keys, query, side="right") - 1
        k = np.maximum(k, first)
        per_run = _position(origin[k], goal[k], t - times[k], duration[k])
        return layers.row_sums(rows, row_of_run, per_run)

    def _flatten(self) -> tuple[np.ndarray, ...]:
        runs = list(self._runs.values())
        rows, row_of_run = np.unique(
            np.array([r[0] for r in runs], dtype=np.int64), return_inverse=True
        )
        times = np.concatenate([r[1] for r in runs])
        origin = np.concatenate([r[2] for r in runs])
        goal = np.concatenate([r[3] for r in runs])
        counts = np.array([len(r[1]) for r in runs])
        first = np.concatenate(([0], np.cumsum(counts)[:-1]))
        owner = np.repeat(np.arange(len(runs)), counts)
        duration = _durations(origin, goal)
        keys = owner * self._SPAN + (times - times[first][owner])
        return keys, times, origin, goal, duration, first, rows, row_of_run


def _durations(origin: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Main-sequence durations (s) `(...)` of the moves from `origin` to `goal` `(..., 2)`."""
    return saccade_seconds(np.linalg.norm(goal - origin, axis=-1))


def _position(
    origin: np.ndarray,
    goal: np.ndarray,
    elapsed: np.ndarray | float,
    duration: np.ndarray | None = None,
) -> np.ndarray:
    """Eye offsets `(..., 2)` of moves from `origin` to `goal` `(..., 2)` after `elapsed` s."""
    if duration is None:
        duration = _durations(origin, goal)
    progress = minimum_jerk(np.asarray(elapsed) / duration)[..., None]
    return origin + (goal - origin) * progress
