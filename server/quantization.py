"""Quantization for compact frames: a tick's poses as the integers compact frames carry.

Pure functions and small state holders over numpy arrays; no I/O.  A quaternion is "smallest
three" in 40 bits (read as a little-endian integer): bits 0-1 the index of its
largest-magnitude component, which is dropped (made positive first: q and -q are one rotation),
then three 12-bit fields, lowest bits first, holding the other components in x, y, z, w order,
each v standing for (v / 4095 - 1/2) * sqrt(2); the dropped one is sqrt(1 - (sum of their
squares)). `QUAT_ERROR_DEG` bounds the angle between a unit quaternion and its decoded self;
`POSITION_STEP` (1 mm, whatever the coords' unit) is the position's resolution (error at most
half of it).  `quantize` turns a snapshot's arrays into a `QuantizedState`, what server.compact
encodes; `QuantizeCache` makes a series of ticks cost what moved.

`CompactError`, the error of compact frames that server.compact's decoder raises, is defined
here, below server.compact, because `position_step` raises it too, for a coords code it does
not know (one read from a frame's header).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from server import coords as coords_mod

QUAT_BYTES = 5
QUAT_BITS = 12
_LEVELS = (1 << QUAT_BITS) - 1
_SQRT2 = math.sqrt(2.0)
# One quantization step of a component (its range is [-1/sqrt(2), 1/sqrt(2)]).
QUAT_STEP = _SQRT2 / _LEVELS
# Rounding moves each of the three components by at most QUAT_STEP / 2, so the three by at most
# sqrt(3) * QUAT_STEP / 2 together; the rebuilt largest one (at least 1/2) by at most sqrt(3)
# times that again, whence |dq| <= sqrt(3) * QUAT_STEP and an angle of at most
# 2 * asin(|dq|) ~= 2 sqrt(3) QUAT_STEP = 0.0685 degrees. The stated bound keeps a margin.
QUAT_ERROR_DEG = 0.08
POSITION_STEP = 0.001  # metres
_COORDS_NAMES = {code: name for name, code in coords_mod.CODES.items()}


class CompactError(ValueError):
    """Bytes that are not a compact frame, or a delta the decoder has no base for."""


def quantize_quats(q: np.ndarray) -> np.ndarray:
    """Unit quaternions `(n, 4)` [x, y, z, w] -> their 40-bit codes `(n,)` uint64.

    Quaternions are normalized first; ValueError for a zero or non-finite one."""
    q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
    # Summed column by column: twice as fast as a reduction along rows of four. An overflow is
    # an infinite norm, refused below.
    with np.errstate(over="ignore"):
        levels = q * q
        norms = (levels[:, 0] + levels[:, 2]) + (levels[:, 1] + levels[:, 3])
    np.sqrt(norms, out=norms)
    if not (np.isfinite(norms).all() and norms.all()):
        raise ValueError("quaternions must be finite and non-zero")
    n = len(q)
    np.abs(q, out=levels)
    largest = np.argmax(levels, axis=1)
    # Each row's largest component in q flattened: a 1-D take, not a 2-D fancy index.
    flat = np.arange(0, 4 * n, 4) + largest
    # Normalizing, making the largest component positive and scaling to levels in one product.
    scale = (_LEVELS / _SQRT2) / norms
    np.copysign(scale, q.ravel().take(flat), out=scale)
    np.multiply(q, scale[:, None], out=levels)
    levels += _LEVELS / 2
    np.rint(levels, out=levels)
    np.clip(levels, 0, _LEVELS, out=levels)
    # A row's four levels as u16 fields of one little-endian u64 (a view, no loop over
    # components): the dropped field cut out by shifts, the three left packed to 12 bits.
    packed = levels.astype("<u2", order="C").view("<u8")[:, 0].astype(np.uint64)
    cut = (largest * 16).astype(np.uint64)
    below = packed & ((np.uint64(1) << cut) - np.uint64(1))
    # The fields above the dropped one come down by 16 bits (in two shifts: none by 64).
    kept = below | (((packed >> np.uint64(16)) >> cut) << cut)
    fields = (
        (kept & np.uint64(0xFFF))
        | ((kept >> np.uint64(4)) & np.uint64(0xFFF << 12))
        | ((kept >> np.uint64(8)) & np.uint64(0xFFF << 24))
    )
    return (fields << np.uint64(2)) | largest.astype(np.uint64)


def dequantize_quats(codes: np.ndarray) -> np.ndarray:
    """40-bit codes `(n,)` -> unit quaternions `(n, 4)` [x, y, z, w], largest component >= 0."""
    codes = np.asarray(codes, dtype=np.uint64)
    mask = np.uint64(_LEVELS)
    largest = (codes & np.uint64(3)).astype(np.intp)
    kept = np.stack(
        [(codes >> np.uint64(2 + k * QUAT_BITS)) & mask for k in range(3)], axis=1
    ).astype(np.float64)
    kept = (kept / _LEVELS - 0.5) * _SQRT2
    out = np.empty((len(codes), 4))
    rows = np.arange(len(codes))
    keep = np.arange(3)[None, :] + (np.arange(3)[None, :] >= largest[:, None])
    out[rows[:, None], keep] = kept
    out[rows, largest] = np.sqrt(np.maximum(0.0, 1.0 - np.sum(kept * kept, axis=1)))
    return out / np.linalg.norm(out, axis=1)[:, None]


class QuantizeCache:
    """The quaternions of a series of ticks quantized last, and their codes.

    A code depends on its quaternion's own four floats only, so a tick's quaternions are
    quantized again only where a float differs from the last tick's: a crowd whose joints
    mostly hold still (a tracking gaze turns the neck, not the spine) costs what moves."""

    def __init__(self) -> None:
        self._last: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def quantize_quats(self, name: str, q: np.ndarray) -> np.ndarray:
        """`quantize_quats(q)`, from the codes of the last `q` given under `name` where equal."""
        q = np.asarray(q, dtype=np.float64).reshape(-1, 4)
        last = self._last.get(name)
        if last is None or last[0].shape != q.shape:
            codes = quantize_quats(q)
        else:
            # Four bools a row, read as one u32: non-zero where any component differs.
            changed = np.flatnonzero(np.ascontiguousarray(q != last[0]).view(np.uint32))
            codes = last[1].copy()
            codes[changed] = quantize_quats(q[changed])
        # A copy: the caller's array may change after it is quantized.
        self._last[name] = (q.copy(), codes)
        return codes


def position_step(coords: int) -> float:
    """One millimetre in the units of the coords of code `coords` (0.1 for unreal's cm)."""
    name = _COORDS_NAMES.get(coords)
    if name is None:
        raise CompactError(f"unknown coords code {coords}")
    return POSITION_STEP * coords_mod.units_per_meter(name)


def quantize_positions(p: np.ndarray, step: float = POSITION_STEP) -> np.ndarray:
    """Positions `(n, 3)` -> int32 multiples of `step` (their unit's millimetre); ValueError
    beyond the int32 range."""
    mm = np.rint(np.asarray(p, dtype=np.float64).reshape(-1, 3) / step)
    if not np.all(np.abs(mm) < 2**31):
        raise ValueError("positions must be finite and within +-2147 km")
    return mm.astype("<i4")


@dataclass(frozen=True)
class QuantizedState:
    """One frame's content, quantized: the characters `rows` (sorted snapshot indices), their
    root transforms, and their joints (character k's are `joints[starts[k]:starts[k + 1]]`)."""

    tick: int
    time: float
    schema: int
    coords: int
    rows: np.ndarray  # (M,) intp, increasing
    positions: np.ndarray  # (M, 3) int32 mm
    rotations: np.ndarray  # (M,) uint64 codes
    joints: np.ndarray  # (sum of J, ) uint64 codes
    starts: np.ndarray  # (M + 1,) intp

    @property
    def counts(self) -> np.ndarray:
        """Joints per character, `(M,)`."""
        return np.diff(self.starts)


def quantize(
    tick: int,
    time: float,
    schema: int,
    coords: int,
    rows: np.ndarray,
    positions: np.ndarray,
    rotations: np.ndarray,
    joints: np.ndarray,
    starts: np.ndarray,
    cache: QuantizeCache | None = None,
) -> QuantizedState:
    """The quantized state of characters `rows` (increasing): `positions` (N, 3), `rotations`
    (N, 4) and `starts` (N + 1) index the whole snapshot, `joints` is its stacked (ΣJ, 4); all
    in the convention of code `coords` (server.coords.CODES). With `cache` the codes are the
    same, and only the quaternions that changed since its last call are quantized: one cache
    kept across the ticks of a stream of states makes a tick cost what moved."""
    rows = np.asarray(rows, dtype=np.intp)
    if len(rows) and rows[-1] - rows[0] == len(rows) - 1:
        # A run of rows (every character, most often): slices, no gathers.
        first, end = int(rows[0]), int(rows[-1]) + 1
        own_positions, own_rotations = positions[first:end], rotations[first:end]
        own_starts = (starts[first : end + 1] - starts[first]).astype(np.intp)
        own_joints = joints[starts[first] : starts[end]]
    else:
        counts = (starts[1:] - starts[:-1])[rows]
        own_positions, own_rotations = positions[rows], rotations[rows]
        own_starts = np.concatenate(([0], np.cumsum(counts))).astype(np.intp)
        own_joints = joints[segment_indices(starts[:-1][rows], counts)]
    if cache is None:
        root_codes, joint_codes = quantize_quats(own_rotations), quantize_quats(own_joints)
    else:
        root_codes = cache.quantize_quats("roots", own_rotations)
        joint_codes = cache.quantize_quats("joints", own_joints)
    return QuantizedState(
        tick,
        time,
        schema,
        coords,
        rows,
        quantize_positions(own_positions, position_step(coords)),
        root_codes,
        joint_codes,
        own_starts,
    )


def select(state: QuantizedState, rows: np.ndarray) -> QuantizedState:
    """The part of `state` that is the characters `rows` (increasing, each one of
    `state.rows`): what `quantize` gives for them, without quantizing again."""
    rows = np.asarray(rows, dtype=np.intp)
    at = np.searchsorted(state.rows, rows)
    counts = state.counts[at]
    return QuantizedState(
        state.tick,
        state.time,
        state.schema,
        state.coords,
        rows,
        state.positions[at],
        state.rotations[at],
        state.joints[segment_indices(state.starts[:-1][at], counts)],
        np.concatenate(([0], np.cumsum(counts))).astype(np.intp),
    )


def segment_indices(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """The indices starts[k] .. starts[k] + counts[k] - 1 of every k, one after the other."""
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.intp)
    offsets = np.repeat(starts - np.concatenate(([0], np.cumsum(counts)[:-1])), counts)
    return (offsets + np.arange(total)).astype(np.intp)
