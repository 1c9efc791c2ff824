"""Compact frames: quantized poses, sent as keyframes or as deltas against an earlier frame.

Pure functions and small state holders over numpy arrays; no I/O (the server hands the bytes
to its Outboxes).  The values are server.quantization's; the byte layout is docs/protocol.md's
"Compact frame layout"; in short, little-endian:

    header  28 bytes  magic b"GZRC", u8 version (1), u8 flags (bit 0: keyframe), u16 coords
                      code, u32 tick, u32 base tick (the frame this one changes; its own tick
                      in a keyframe), f64 time, u16 schema, u16 record count
    record            u16 character index, u8 flags (bit 0: position, bit 1: rotation,
                      bit 2: gone), u16 J, ceil(J / 8) bytes of joint mask (bit j of byte
                      j // 8: joint j follows), then the position as i32[3] millimetres
                      (along the frame's coords' axes), the rotation as a 5-byte quaternion,
                      and each joint of the mask as a 5-byte quaternion, in joint order

A keyframe holds every character of the frame with all of its fields.  A delta holds only what
changed since its base frame, compared after quantization, so that a value changes only by a
quantization step or more: a character's record is there when something of it changed, a
character that is not in the base frame comes whole, and one that was in the base frame and is
no longer (left the subscriber's region, or was removed) comes as a record flagged gone.
A decoder that holds the base frame's pose thus holds exactly the quantized pose of the frame.
Which base a subscriber's delta has is server.compact_streams'.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

import numpy as np

from server.quantization import (
    QUAT_BYTES,
    CompactError,
    QuantizedState,
    dequantize_quats,
    position_step,
    segment_indices,
)

MAGIC = b"GZRC"
VERSION = 1
HEADER = struct.Struct("<4sBBHIIdHH")
RECORD_FIXED = struct.Struct("<HBH")
FLAG_KEYFRAME = 1
HAS_POSITION, HAS_ROTATION, GONE = 1, 2, 4


def _per_segment(flags: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """How many of `flags` are set in each segment starts[k]:starts[k + 1], `(len(starts) - 1,)`."""
    total = np.concatenate(([0], np.cumsum(flags, dtype=np.intp)))
    return total[starts[1:]] - total[starts[:-1]]


def encode(state: QuantizedState, base: QuantizedState | None = None) -> bytes:
    """The compact frame of `state`: a keyframe without `base`, else a delta against it.

    `base` must be a state of the same schema and coords (ValueError otherwise): a character's
    joints are compared joint by joint, so they must be the same skeleton's."""
    m = len(state.rows)
    counts = state.counts
    gone_rows = np.zeros(0, np.intp)
    if base is None:
        present = has_pos = has_rot = np.ones(m, bool)
        joint_on = np.ones(len(state.joints), bool)
        changed = counts
    elif base.schema != state.schema or base.coords != state.coords:
        raise ValueError("a delta's base must have the frame's schema and coords")
    elif np.array_equal(base.rows, state.rows) and np.array_equal(base.starts, state.starts):
        # The same characters (a stream's usual tick): every array compares element by element.
        has_pos = np.any(base.positions != state.positions, axis=1)
        has_rot = base.rotations != state.rotations
        joint_on = base.joints != state.joints
        changed = _per_segment(joint_on, state.starts)
        present = has_pos | has_rot | (changed > 0)
    else:
        # Characters in both: compare field by field. Others in the state come whole.
        at = np.searchsorted(base.rows, state.rows)
        at_clipped = np.minimum(at, max(len(base.rows) - 1, 0))
        shared = (
            (at < len(base.rows)) & (base.rows[at_clipped] == state.rows)
            if len(base.rows)
            else np.zeros(m, bool)
        )
        b = at_clipped[shared]
        has_pos = np.ones(m, bool)
        has_rot = np.ones(m, bool)
        joint_on = np.ones(len(state.joints), bool)
        has_pos[shared] = np.any(base.positions[b] != state.positions[shared], axis=1)
        has_rot[shared] = base.rotations[b] != state.rotations[shared]
        mine = segment_indices(state.starts[:-1][shared], counts[shared])
        theirs = segment_indices(base.starts[:-1][b], counts[shared])
        joint_on[mine] = base.joints[theirs] != state.joints[mine]
        changed = _per_segment(joint_on, state.starts)
        present = ~shared | has_pos | has_rot | (changed > 0)
        still = np.isin(base.rows, state.rows, assume_unique=True)
        gone_rows = base.rows[~still]
    sel = np.flatnonzero(present)
    if len(sel) < m:
        # Only the records present are laid out: their fields, and their joints' flags.
        segments = segment_indices(state.starts[:-1][sel], counts[sel])
        joint_on, joints = joint_on[segments], state.joints[segments]
        rows, positions, rotations = state.rows[sel], state.positions[sel], state.rotations[sel]
        counts, changed, has_pos, has_rot = counts[sel], changed[sel], has_pos[sel], has_rot[sel]
    else:
        rows, positions, rotations = state.rows, state.positions, state.rotations
        joints = state.joints
    mask_bytes = (counts + 7) // 8
    lengths = RECORD_FIXED.size + mask_bytes + 12 * has_pos + QUAT_BYTES * (has_rot + changed)
    ends = HEADER.size + np.cumsum(lengths)
    offsets = ends - lengths
    body_end = int(ends[-1]) if len(ends) else HEADER.size
    out = np.zeros(body_end + RECORD_FIXED.size * len(gone_rows), np.uint8)
    HEADER.pack_into(
        out,
        0,
        MAGIC,
        VERSION,
        FLAG_KEYFRAME if base is None else 0,
        state.coords,
        state.tick % 2**32,
        (state.tick if base is None else base.tick) % 2**32,
        state.time,
        state.schema,
        len(sel) + len(gone_rows),
    )
    out[offsets] = rows & 0xFF
    out[offsets + 1] = rows >> 8
    out[offsets + 2] = has_pos * HAS_POSITION + has_rot * HAS_ROTATION
    out[offsets + 3] = counts & 0xFF
    out[offsets + 4] = counts >> 8
    # Masks: each character's bits padded to whole bytes, packed least significant bit first.
    padded_starts = np.concatenate(([0], np.cumsum(mask_bytes * 8)[:-1]))
    bits = np.zeros(int(mask_bytes.sum()) * 8, bool)
    bits[segment_indices(padded_starts, counts)] = joint_on
    mask = np.packbits(bits, bitorder="little")
    out[segment_indices(offsets + RECORD_FIXED.size, mask_bytes)] = mask
    cursor = offsets + RECORD_FIXED.size + mask_bytes
    _scatter(out, cursor[has_pos], positions[has_pos].astype("<i4", copy=False), 12)
    cursor += 12 * has_pos
    _scatter(out, cursor[has_rot], rotations[has_rot], QUAT_BYTES)
    cursor += QUAT_BYTES * has_rot
    # A record's changed joints follow one another: the k-th of them all (in record order)
    # goes QUAT_BYTES * k past its record's cursor, less the changed ones of earlier records.
    before = np.cumsum(changed) - changed
    codes = joints[joint_on]
    where = np.repeat(cursor - QUAT_BYTES * before, changed) + QUAT_BYTES * np.arange(len(codes))
    _scatter(out, where, codes, QUAT_BYTES)
    gone = out[body_end:].reshape(-1, RECORD_FIXED.size)
    gone[:, 0] = gone_rows & 0xFF
    gone[:, 1] = gone_rows >> 8
    gone[:, 2] = GONE
    return out.tobytes()


def _scatter(out: np.ndarray, where: np.ndarray, values: np.ndarray, width: int) -> None:
    """Writes the first `width` little-endian bytes of each row of `values` (n integers, or n
    rows of them) to `out[where[k]:where[k] + width]`.

    One strided write per byte position: faster than a write through a (n, width) index."""
    if len(where) == 0:
        return
    data = values.astype(values.dtype.newbyteorder("<"), copy=False).view(np.uint8)
    data = data.reshape(len(where), -1)
    for k in range(width):
        out[where + k] = data[:, k]


@dataclass
class Pose:
    """One character as a decoder holds it: quantized root transform and joints, decoded."""

    position: np.ndarray  # (3,) metres
    rotation: np.ndarray  # (4,)
    joints: np.ndarray  # (J, 4)


@dataclass
class CompactDecoder:
    """Applies compact frames in order and holds the pose they add up to.

    A delta must be based on the frame applied last (CompactError otherwise, the held pose
    unchanged): a decoder never shows a pose that mixes frames it did not all receive."""

    tick: int | None = None
    time: float = 0.0
    schema: int | None = None
    coords: int | None = None
    poses: dict[int, Pose] = field(default_factory=dict)

    def apply(self, data: bytes) -> bool:
        """Reads one frame into the held pose; whether it was a keyframe."""
        if len(data) < HEADER.size:
            raise CompactError(f"compact frame too short: {len(data)} bytes")
        magic, version, flags, coords, tick, base, time, schema, count = HEADER.unpack_from(data, 0)
        if magic != MAGIC or version != VERSION:
            raise CompactError(f"not a compact frame v1 (magic {magic!r}, v{version})")
        keyframe = bool(flags & FLAG_KEYFRAME)
        if not keyframe and (self.tick is None or base != self.tick % 2**32):
            raise CompactError(
                f"delta frame of tick {tick} is based on tick {base}; the decoder holds "
                f"{'nothing' if self.tick is None else f'tick {self.tick}'}"
            )
        if not keyframe and schema != self.schema:
            raise CompactError(f"delta frame of schema {schema}; the decoder holds {self.schema}")
        poses = {} if keyframe else dict(self.poses)
        offset = HEADER.size
        step = position_step(coords)
        try:
            for _ in range(count):
                offset = _read_record(data, offset, poses, step)
        except (struct.error, IndexError, ValueError) as exc:
            raise CompactError(f"compact frame of tick {tick} is malformed: {exc}") from None
        if offset != len(data):
            raise CompactError(f"compact frame has {len(data) - offset} trailing bytes")
        self.tick, self.time, self.schema, self.coords, self.poses = (
            tick,
            time,
            schema,
            coords,
            poses,
        )
        return keyframe


def _read_record(data: bytes, offset: int, poses: dict[int, Pose], step: float) -> int:
    index, flags, count = RECORD_FIXED.unpack_from(data, offset)
    offset += RECORD_FIXED.size
    if flags & GONE:
        if poses.pop(index, None) is None:
            raise ValueError(f"character {index} gone but not held")
        return offset
    old = poses.get(index)
    whole = old is None
    mask_len = (count + 7) // 8
    bits = np.unpackbits(np.frombuffer(data, np.uint8, mask_len, offset), bitorder="little")
    on = bits[:count].astype(bool)
    offset += mask_len
    if whole and not (flags & HAS_POSITION and flags & HAS_ROTATION and on.all()):
        raise ValueError(f"character {index} is new but its record is not whole")
    if not whole and len(old.joints) != count:  # type: ignore[union-attr]
        raise ValueError(f"character {index} has {count} joints, held {len(old.joints)}")  # type: ignore[union-attr]
    if flags & HAS_POSITION:
        position = np.frombuffer(data, "<i4", 3, offset) * step
        offset += 12
    else:
        position = old.position  # type: ignore[union-attr]
    if flags & HAS_ROTATION:
        rotation = dequantize_quats(_read_codes(data, offset, 1))[0]
        offset += QUAT_BYTES
    else:
        rotation = old.rotation  # type: ignore[union-attr]
    joints = np.empty((count, 4)) if whole else old.joints.copy()  # type: ignore[union-attr]
    n = int(on.sum())
    if n:
        joints[on] = dequantize_quats(_read_codes(data, offset, n))
        offset += QUAT_BYTES * n
    poses[index] = Pose(position, rotation, joints)
    return offset


def _read_codes(data: bytes, offset: int, n: int) -> np.ndarray:
    raw = np.frombuffer(data, np.uint8, QUAT_BYTES * n, offset).reshape(n, QUAT_BYTES)
    wide = np.zeros((n, 8), np.uint8)
    wide[:, :QUAT_BYTES] = raw
    return wide.view("<u8")[:, 0]


@dataclass(frozen=True)
class Summary:
    """What a compact frame holds, without its values: `scan`'s answer."""

    keyframe: bool
    tick: int
    base: int
    schema: int
    present: list[int]  # characters with a record of values
    gone: list[int]  # characters flagged gone


def scan(data: bytes) -> Summary:
    """Walks a frame's records without decoding their values (a reader that only checks the
    frames' chain and who they hold, faster than `CompactDecoder`); CompactError if malformed."""
    if len(data) < HEADER.size:
        raise CompactError(f"compact frame too short: {len(data)} bytes")
    magic, version, flags, _, tick, base, _, schema, count = HEADER.unpack_from(data, 0)
    if magic != MAGIC or version != VERSION:
        raise CompactError(f"not a compact frame v1 (magic {magic!r}, v{version})")
    present, gone = [], []
    offset = HEADER.size
    for _ in range(count):
        if offset + RECORD_FIXED.size > len(data):
            raise CompactError("compact frame ends inside a record")
        index, record_flags, joints = RECORD_FIXED.unpack_from(data, offset)
        offset += RECORD_FIXED.size
        if record_flags & GONE:
            gone.append(index)
            continue
        mask_len = (joints + 7) // 8
        on = int.from_bytes(data[offset : offset + mask_len], "little").bit_count()
        offset += mask_len + 12 * bool(record_flags & HAS_POSITION)
        offset += QUAT_BYTES * (bool(record_flags & HAS_ROTATION) + on)
        present.append(index)
    if offset != len(data):
        raise CompactError(f"compact frame's records end at {offset}, not at {len(data)}")
    return Summary(bool(flags & FLAG_KEYFRAME), tick, base, schema, present, gone)
