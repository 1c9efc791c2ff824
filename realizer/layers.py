"""Head movements (BML `<head lexeme="NOD|SHAKE|TILT">`) added over the gaze output.

Each movement is a small pure function of time: `repetition` cycles of a smooth profile whose
size is `amount` times a share of the neck's range. It follows the behaviour's scheduled sync
points: the head leaves its rest at strokeStart, reaches the first stroke's extreme at the
stroke, and is back at rest at strokeEnd (the later strokes evenly between), so the feedback,
reported at those times, tells when the head moves. The result is passed to `GazeRig.step` as
`additive` local rotations on the neck and head joints, so the eyes re-solve after it and stay
on their target (VOR).
"""

from __future__ import annotations

import numpy as np

from gaze import quat

# Character rows (K,), increasing, and a value per row (K, ...).
Moving = tuple[np.ndarray, np.ndarray]

LEXEMES = ("NOD", "SHAKE", "TILT")
NOD, SHAKE, TILT = 0, 1, 2

# Active neck range of motion, gaze-physiology.md §2.5 (learnmuscles.com): flexion 50°,
# rotation 80° each side, lateral flexion 45° each side; as (pitch, heading, roll).
NECK_RANGE_DEG = np.array([50.0, 80.0, 45.0])
# amount = 1 uses 40 % of that range: a large but comfortable movement (a design choice).
FULL_AMOUNT_SHARE = 0.4
# An interrupted movement fades out over this long instead of snapping back.
INTERRUPT_FADE_S = 0.2


def lexeme_code(name: str) -> int:
    """The code of a head lexeme; ValueError naming the bad value and the valid ones."""
    try:
        return LEXEMES.index(name.upper())
    except ValueError:
        raise ValueError(f"unknown head lexeme {name!r}; expected one of {LEXEMES}") from None


def phase(
    t: float, stroke_start: np.ndarray, stroke: np.ndarray, stroke_end: np.ndarray, reps: np.ndarray
) -> np.ndarray:
    """Where M movements are in their cycles at time `t` (s): all inputs (M,) -> (M,) in
    [0, reps]. 0 (at rest) until strokeStart, half a cycle (the first extreme) at the stroke,
    `reps` (back at rest) from strokeEnd on, at a steady pace in between."""
    first = 0.5 * np.clip((t - stroke_start) / np.maximum(stroke - stroke_start, _TINY), 0.0, 1.0)
    later = np.clip((t - stroke) / np.maximum(stroke_end - stroke, _TINY), 0.0, 1.0)
    moving = np.where(t < stroke, first, 0.5 + later * (reps - 0.5))
    return np.where(t >= stroke_end, reps.astype(float), moving)


def amplitude_deg(lexeme: np.ndarray, amount: np.ndarray) -> np.ndarray:
    """Peak angle (degrees) of each movement: (M,) codes and (M,) amounts -> (M,)."""
    return np.clip(amount, 0.0, 1.0) * FULL_AMOUNT_SHARE * NECK_RANGE_DEG[lexeme]


def head_angles(
    u: np.ndarray,
    lexeme: np.ndarray,
    reps: np.ndarray,
    peak: np.ndarray,
    weight: np.ndarray,
) -> np.ndarray:
    """(pitch, heading, roll) degrees of M movements at phase `u` (cycles, from `phase`): all
    inputs (M,) -> (M, 3).

    A nod dips (positive pitch) and comes back once per cycle; a shake swings left and right
    once per cycle under an envelope that rises and falls over the whole movement; a tilt
    leans toward the character's right (positive roll) and back once over the movement.
    Every profile starts and ends at rest with zero velocity.
    """
    inside = (u > 0) & (u < reps)
    u = np.where(inside, u, 0.0)
    whole = u / np.maximum(reps, 1)
    out = np.zeros((lexeme.shape[0], 3))
    size = peak * weight * inside
    out[:, 0] = np.where(lexeme == NOD, size * np.sin(np.pi * u) ** 2, 0.0)
    out[:, 1] = np.where(lexeme == SHAKE, size * np.sin(2 * np.pi * u) * np.sin(np.pi * whole), 0.0)
    out[:, 2] = np.where(lexeme == TILT, size * np.sin(np.pi * whole) ** 2, 0.0)
    return out


def fade_weight(t: float, stop: np.ndarray) -> np.ndarray:
    """Weight of movements interrupted at `stop` (M,) (inf when not interrupted) at time t."""
    return np.clip((stop + INTERRUPT_FADE_S - t) / INTERRUPT_FADE_S, 0.0, 1.0)


def head_additive(angles: np.ndarray, chain: np.ndarray, joints: int) -> np.ndarray:
    """Local rotations spreading per-character head angles over the neck chain.

    angles (C, 3) degrees (pitch, heading, roll), chain (K,) joint indices, bottom to top ->
    additive rotations (C, joints, 4): identity off the chain, an equal share of the angles on
    every chain joint.
    """
    out = quat.identity((angles.shape[0], joints))
    if chain.size == 0:
        return out
    share = angles / chain.size
    per_joint = quat.from_euler(share[:, 0], share[:, 1], share[:, 2])  # (C, 4)
    out[:, chain] = per_joint[:, None, :]
    return out


def row_sums(rows: np.ndarray, owner: np.ndarray, values: np.ndarray) -> Moving:
    """Values of M items summed per character row, keeping only the rows that move.

    rows (R,) the distinct rows, increasing; owner (M,) each item's index into `rows`; values
    (M, k) -> the rows whose sum is not zero (K,) and those sums (K, k).
    """
    sums = np.zeros((rows.shape[0], values.shape[1]))
    np.add.at(sums, owner, values)
    moving = np.any(sums != 0.0, axis=1)
    return rows[moving], sums[moving]


def additive_layer(
    head: Moving | None,
    eyes: Moving | None,
    chain: np.ndarray,
    eye_joints: np.ndarray,
    joints: int,
) -> Moving | None:
    """The additive layer of a tick from the rows the head movements move with their angles
    (H,), (H, 3) over the neck chain, and the rows the saccades move with their eye offsets
    (E,), (E, 2) (pitch, heading degrees) on both eye joints, each None when nothing runs: the
    rows that move (K,) and their rotations (K, joints, 4), or None if no row moves. Rows at
    rest are never looked at, so one nod in a crowd costs one row."""
    given = [source for source in (head, eyes) if source is not None]
    if not given:
        return None
    rows = np.unique(np.concatenate([source[0] for source in given]))
    if len(rows) == 0:
        return None
    if head is not None:
        out = head_additive(_spread(rows, *head), chain, joints)
    else:
        out = quat.identity((len(rows), joints))
    if eyes is not None:
        e = _spread(rows, *eyes)
        out[:, eye_joints] = quat.from_euler(e[:, 0], e[:, 1], np.zeros(len(rows)))[:, None, :]
    return rows, out


def _spread(rows: np.ndarray, some: np.ndarray, values: np.ndarray) -> np.ndarray:
    """`values` of the rows `some` at their places among `rows` (a sorted superset), 0 elsewhere."""
    out = np.zeros((rows.shape[0], values.shape[1]))
    out[np.searchsorted(rows, some)] = values
    return out


# Spans below this are treated as empty, so that a ratio of tiny numbers cannot blow up.
_TINY = 1e-12
