"""Default timings: what the block does not say, these say (each documented in docs/bml.md).

A behaviour's default sync points are separated by segments with a default length. A segment is
rigid (it keeps its length if it can: a gaze's acquisition time) or elastic (it absorbs what the
given times leave: a gaze's hold). `complete` fills the missing sync points from the given ones.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

# A typical conversational gaze shift; the prediction of a gaze's `ready` assumes it.
PREDICTED_SHIFT_DEG = 30.0
# A design choice between the eyes landing (~0.1 s) and the head settling (Pejsa 2015: ~1 s at
# 30 deg); only a prediction, the realizer reports the measured `ready`.
HEAD_SHIFT_S = 0.5
# Main sequence: D ~ 2.2 ms/deg * A + 21 ms (Carpenter 1988) gives ~0.09 s at 30 deg.
EYE_SHIFT_S = 0.1
# A temporary gaze without an end holds for this long after acquiring its target.
GAZE_HOLD_S = 2.0
# The rate commonly quoted for conversational English (a design choice; a character sets its own).
SPEECH_RATE_WPM = 150.0
# One cycle of a nod or a shake, and a tilt (design choices that look natural at amount 0.5).
HEAD_CYCLE_S = {"NOD": 0.6, "SHAKE": 0.7, "TILT": 1.0}
# A face action (faceLexeme, face, faceFacs) without times: 0.3 s to its attackPeak, held 1 s
# to relax, 0.3 s back (design choices: a deliberate expression, not a flicker).
FACE_ATTACK_S = 0.3
FACE_HOLD_S = 1.0
FACE_DECAY_S = 0.3
# A blink: closing 0.08 s, closed 0.02 s, reopening 0.18 s (gaze.lids' blink kinematics, after
# Stern, Walrath & Goldstein 1984 and Evinger et al. 1991; repeated here: bml/ knows no gaze/).
BLINK_SEGMENTS_S = (0.08, 0.02, 0.18)
# An unsupported behaviour is only scheduled so that references to it resolve.
OTHER_DURATION_S = 1.0
# A SmartBody saccade mode stays on this long when nothing ends it, so its block ends.
SACCADE_MODE_S = 2.0
# One explicit saccade (no mode) is a single fast eye movement.
SACCADE_S = 0.1
# Times beyond this are refused: nothing in BML plans days ahead, and it keeps numbers sane.
MAX_TIME_S = 1.0e6


@dataclass(frozen=True)
class Segment:
    """The default gap between two consecutive sync points."""

    length: float
    elastic: bool = True


def predicted_shift_s(
    *, eyes_only: bool, head_speed: float | None, eye_speed: float | None, time_hint: float | None
) -> float:
    """Predicted time for a gaze to acquire its target (its `ready`), in seconds."""
    if time_hint is not None:
        return time_hint
    speed = eye_speed if eyes_only else head_speed
    if speed is not None:
        # The controller turns at most `speed` deg/s, so a typical shift takes amplitude / speed.
        return max(EYE_SHIFT_S, PREDICTED_SHIFT_DEG / speed)
    return EYE_SHIFT_S if eyes_only else HEAD_SHIFT_S


def seconds_per_word(words_per_minute: float) -> float:
    """Speech without audio: every word takes the same time at the speaking rate."""
    return 60.0 / words_per_minute


def head_syncs(repetition: int) -> tuple[str, ...]:
    """The head sync points; stroke:2..stroke:N are the strokes of the later repetitions."""
    strokes = tuple(f"stroke:{n}" for n in range(2, repetition + 1))
    return ("start", "ready", "strokeStart", "stroke", *strokes, "strokeEnd", "relax", "end")


def head_segments(lexeme: str, repetition: int, cycle: float | None = None) -> list[Segment]:
    """Segments of a head movement of `repetition` cycles (start, ready, strokeStart, stroke,
    stroke:2.., strokeEnd, relax, end).

    The movement leaves its rest at strokeStart, peaks at the stroke half a cycle later, and is
    back at rest at strokeEnd: those gaps are rigid, at the lexeme's pace, so the default sync
    points are where the realizer's motion is. A head starts and ends at rest, so it needs no
    preparation or retraction: ready is strokeStart and relax strokeEnd unless the block says
    otherwise. The waits before and after are elastic and empty, so a longer span puts the
    movement in its middle rather than slowing it down. `cycle` (s) replaces the lexeme's
    pace (SmartBody's head `velocity` and fractional `repeats`).
    """
    cycle = HEAD_CYCLE_S[lexeme] if cycle is None else cycle
    wait, hold = Segment(0.0), Segment(0.0, elastic=False)
    half = Segment(0.5 * cycle, elastic=False)
    strokes = [Segment(cycle, elastic=False) for _ in range(repetition - 1)]
    return [wait, hold, half, *strokes, half, hold, wait]


def fraction_segments(syncs: tuple[str, ...], duration: float) -> list[Segment]:
    """Evenly spaced elastic segments over `duration` (unsupported behaviours)."""
    count = max(1, len(syncs) - 1)
    return [Segment(duration / count) for _ in syncs[1:]]


def complete(
    times: list[float | None], segments: list[Segment], floor: float | None
) -> list[float]:
    """Fill the missing times of one behaviour's sync points.

    `times` (S,) holds the known times (at least one) and None elsewhere; `segments` (S-1,) the
    default gaps. Between two known times the gaps are fitted to the span; before the first and
    after the last they keep their default lengths, squeezed so as not to go below `floor`.
    """
    known = [i for i, t in enumerate(times) if t is not None]
    if not known:
        raise ValueError("complete needs at least one known time")
    out: list[float] = [0.0 if t is None else t for t in times]
    first, last = known[0], known[-1]
    for a, b in itertools.pairwise(known):
        _fit(out, a, b, segments[a:b])
    t = out[first]
    lengths = [s.length for s in segments[:first]]
    total = sum(lengths)
    scale = 1.0
    if floor is not None and t - total < floor and total > _TINY:
        scale = min(1.0, max(0.0, t - floor) / total)
    for i in range(first - 1, -1, -1):
        t -= lengths[i] * scale
        out[i] = t if floor is None or out[first] < floor else max(t, floor)
    t = out[last]
    for i in range(last + 1, len(times)):
        t += segments[i - 1].length
        out[i] = t
    return out


def _fit(out: list[float], a: int, b: int, segments: list[Segment]) -> None:
    span = out[b] - out[a]
    rigid = sum(s.length for s in segments if not s.elastic)
    elastic = sum(s.length for s in segments if s.elastic)
    stretch = sum(1 for s in segments if s.elastic)
    if span >= rigid and elastic > _TINY:
        gaps = [s.length * (span - rigid) / elastic if s.elastic else s.length for s in segments]
    elif span >= rigid and stretch:
        # Elastic segments that are empty by default (a head movement's waits) share what the
        # rigid ones leave equally.
        gaps = [(span - rigid) / stretch if s.elastic else s.length for s in segments]
    else:
        # Too little room (or nothing elastic): share the span in proportion to the lengths,
        # the rigid ones only when even they do not fit.
        weights = [s.length if span >= rigid or not s.elastic else 0.0 for s in segments]
        total = sum(weights)
        if total <= _TINY:
            weights, total = [1.0] * len(segments), float(len(segments))
        gaps = [span * min(1.0, w / total) for w in weights]
    t = out[a]
    for i, gap in enumerate(gaps[:-1]):
        t = min(t + gap, out[b]) if span >= 0 else t + gap
        out[a + i + 1] = t


# Lengths below this are treated as zero, so that ratios of tiny numbers cannot blow up.
_TINY = 1e-12
