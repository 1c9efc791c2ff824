"""Frame encoding: the schema, a tick's JSON, binary and compact frames, and their decoders.

A tick's snapshot is encoded at most once per (format, coords, character subset), whatever the
number of subscribers sharing that choice (`FrameEncoder`); each client's sender
(server.outbox) then sends the frame it is handed.  Binary and compact frames refer to
characters and joints by index into the current `Schema`, which `SchemaTracker` numbers anew
whenever the characters or skeletons change.

Binary frame layouts (little-endian; docs/protocol.md has the byte tables). Version 1:
    header  24 bytes  magic b"GZRF", u16 version, u16 coords code, u32 tick, f64 time,
                      u16 schema, u16 character count
    record  32 + 16 J bytes per character: u16 character index (into the schema), u16 J,
                      f32 position[3], f32 rotation[4] (x, y, z, w), f32 joints[J][4]
Version 2 (asked for with "binary_version": 2), with the face channels:
    header  28 bytes  version 1's, then u16 K (channels per character), u16 0
    record  32 + 16 J + 4 K bytes: version 1's, then f32 channels[K] (the schema's order)
Compact frames ("frames": "compact") are server.compact's: quantized, and deltas against the
frame a subscriber was sent last; this module quantizes a tick's poses for them once per
coords (`FrameEncoder.compact_state`).
"""

from __future__ import annotations

import dataclasses
import json
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from realizer.frames import frame_json
from realizer.snapshot import Snapshot
from server import compact, compact_streams, quantization
from server import coords as coords_mod

MAGIC = b"GZRF"
# The newest binary layout; a subscription gets version 1 unless it asks for this one.
BINARY_VERSION = 2
BINARY_VERSIONS = (1, 2)
HEADER = struct.Struct("<4sHHIdHH")
# Version 2's header: version 1's, then the channel count K and a reserved u16.
HEADER_V2 = struct.Struct("<4sHHIdHHHH")
RECORD_FIXED_BYTES = 32

# How compact frames decode, as the schema message of a compact subscriber states it.
COMPACT_ENCODING: dict[str, Any] = {
    "magic": compact.MAGIC.decode(),
    "version": compact.VERSION,
    "quaternion": (
        f"smallest three, 2 + 3 x {quantization.QUAT_BITS} bits in {quantization.QUAT_BYTES} bytes"
    ),
    "quaternion_error_deg": quantization.QUAT_ERROR_DEG,
    "position_step_m": quantization.POSITION_STEP,
    "keyframe_ticks": compact_streams.KEYFRAME_TICKS,
    "layout": "docs/protocol.md#compact-frame-layout",
}


@dataclass(frozen=True)
class Schema:
    """Character and joint name tables that binary frames refer to by index."""

    number: int
    characters: tuple[str, ...]
    joint_names: tuple[tuple[str, ...], ...]
    channel_names: tuple[str, ...] = ()

    def message(self, compact_frames: bool = False) -> str:
        """The JSON `schema` message sent to binary and compact subscribers before frames that
        use it; a compact subscriber's also says how compact frames decode."""
        sets: dict[tuple[str, ...], int] = {}
        entries = []
        for name, joints in zip(self.characters, self.joint_names, strict=True):
            entries.append({"name": name, "joints": sets.setdefault(joints, len(sets))})
        message: dict[str, Any] = {
            "type": "schema",
            "schema": self.number,
            "joint_sets": [list(s) for s in sets],
            "characters": entries,
            "channels": list(self.channel_names),
        }
        if compact_frames:
            message["compact"] = COMPACT_ENCODING
        return json.dumps(message, separators=(",", ":"))


class SchemaTracker:
    """Numbers the successive name tables; a new number whenever characters or skeletons change."""

    def __init__(self) -> None:
        self.current = Schema(0, (), ())

    def update(self, snapshot: Snapshot) -> None:
        """Adopts the snapshot's tables: `current` is replaced only if they differ."""
        if (
            snapshot.characters == self.current.characters
            and snapshot.joint_names == self.current.joint_names
            and snapshot.channel_names == self.current.channel_names
        ):
            return
        self.current = Schema(
            (self.current.number + 1) % 65536,
            snapshot.characters,
            snapshot.joint_names,
            snapshot.channel_names,
        )


@dataclass(frozen=True)
class _Converted:
    positions: np.ndarray  # (N, 3)
    rotations: np.ndarray  # (N, 4)
    joints: np.ndarray  # (sum of J_i, 4): every character's joints, one after the other


class FrameEncoder:
    """Encodes one snapshot; results are cached per (format, coords, subset)."""

    def __init__(
        self,
        snapshot: Snapshot,
        schema: Schema,
        quantize_caches: dict[str, quantization.QuantizeCache] | None = None,
    ) -> None:
        self.snapshot = snapshot
        self.schema = schema
        # Kept by the caller from tick to tick, one per coords: see `compact_state`.
        self._quantize_caches = quantize_caches
        self._index: dict[str, int] | None = None
        self._counts = np.diff(snapshot.starts)
        self._starts = snapshot.starts[:-1]
        self._converted: dict[str, _Converted] = {}
        self._quantized: dict[str, quantization.QuantizedState] = {}
        self._cache: dict[tuple[Any, ...], str | bytes] = {}

    def indices(self, names: Iterable[str] | None) -> np.ndarray:
        """Snapshot rows of the named characters that exist (all rows for None), `(K,)` int."""
        if names is None:
            return np.arange(len(self.snapshot.characters))
        if self._index is None:
            self._index = {name: i for i, name in enumerate(self.snapshot.characters)}
        index = self._index
        return np.array(sorted(index[n] for n in names if n in index), dtype=np.intp)

    def positions(self, coords: str) -> np.ndarray:
        """Every character's root position in `coords`, `(N, 3)` (regions are tested on it)."""
        return self._arrays(coords).positions

    def compact_state(self, coords: str, rows: np.ndarray) -> quantization.QuantizedState:
        """The quantized state of the characters `rows` (increasing) in `coords`.

        Once a stream has taken every character in `coords`, that state is kept: the states
        asked for after it in `coords` (regions, subsets) are parts of it, not quantized
        again. The state of every character is quantized through the `quantize_caches` entry
        of `coords`, if given (created if missing): only what changed since the tick that
        used it last is quantized again."""
        whole = self._quantized.get(coords)
        if whole is None:
            conv = self._arrays(coords)
            snap = self.snapshot
            # Rows are increasing and distinct: as many as the characters means all of them.
            everyone = len(rows) == len(snap.characters)
            cache = None
            if everyone and self._quantize_caches is not None:
                cache = self._quantize_caches.setdefault(coords, quantization.QuantizeCache())
            state = quantization.quantize(
                snap.tick,
                snap.time,
                self.schema.number,
                coords_mod.CODES[coords],
                rows,
                conv.positions,
                conv.rotations,
                conv.joints,
                snap.starts,
                cache,
            )
            if everyone:
                self._quantized[coords] = state
            return state
        return whole if len(rows) == len(whole.rows) else quantization.select(whole, rows)

    def _arrays(self, coords: str) -> _Converted:
        if coords not in self._converted:
            snap = self.snapshot
            self._converted[coords] = _Converted(
                coords_mod.position_to(coords, np.asarray(snap.positions).reshape(-1, 3)),
                coords_mod.quat_to(coords, np.asarray(snap.rotations).reshape(-1, 4)),
                coords_mod.quat_to(coords, snap.stacked),
            )
        return self._converted[coords]

    def json_frame(self, coords: str, names: frozenset[str] | None) -> str:
        """The JSON `frame` message for the subset `names` (None = every character).

        In glTF coords it is exactly the line `gaze-realizer render` writes for the same tick.
        """
        # A JSON frame does not name its convention, so the identity ones (gltf, godot) share it.
        key = ("json", "gltf" if coords_mod.is_identity(coords) else coords, names)
        cached = self._cache.get(key)
        if cached is None:
            snap = self.snapshot
            if not coords_mod.is_identity(coords):
                conv = self._arrays(coords)
                snap = dataclasses.replace(
                    snap, positions=conv.positions, rotations=conv.rotations, stacked=conv.joints
                )
            cached = frame_json(snap, names)
            self._cache[key] = cached
        return cached  # type: ignore[return-value]

    def binary_frame(self, coords: str, names: frozenset[str] | None, version: int = 1) -> bytes:
        """The binary frame for the subset `names` in layout `version` (1 or 2), laid out as
        in the module docstring."""
        if version not in BINARY_VERSIONS:
            raise ValueError(
                f"binary frame version must be one of {BINARY_VERSIONS}, got {version!r}"
            )
        key = ("binary", coords, names, version)
        cached = self._cache.get(key)
        if cached is None:
            cached = self._encode_binary(coords, self.indices(names), version)
            self._cache[key] = cached
        return cached  # type: ignore[return-value]

    def _encode_binary(self, coords: str, rows: np.ndarray, version: int) -> bytes:
        conv = self._arrays(coords)
        snap = self.snapshot
        fields = (
            MAGIC,
            version,
            coords_mod.CODES[coords],
            snap.tick % 2**32,
            snap.time,
            self.schema.number,
            len(rows),
        )
        k = len(snap.channel_names) if version == 2 else 0
        header = HEADER.pack(*fields) if version == 1 else HEADER_V2.pack(*fields, k, 0)
        counts = self._counts[rows]
        parts = [header]
        # Characters sharing a joint count are packed together: a record is 8 + 4 J (+ K)
        # 32-bit words (the two u16 as one little-endian u32, then floats), one row per
        # character.
        for count in np.unique(counts).tolist():
            group = rows[counts == count]
            n = len(group)
            out = np.empty((n, 8 + 4 * count + k), dtype="<f4")
            if k:
                out[:, 8 + 4 * count :] = snap.channels[group]
            out[:, :1].view("<u4")[:, 0] = (group & 0xFFFF) + (count << 16)
            if group[-1] - group[0] == n - 1:
                # Consecutive rows (every character, or a run of them): slices, no gather.
                first = int(group[0])
                start = int(self._starts[first])
                out[:, 1:4] = conv.positions[first : first + n]
                out[:, 4:8] = conv.rotations[first : first + n]
                joints = conv.joints[start : start + n * count]
                out[:, 8 : 8 + 4 * count] = joints.reshape(n, 4 * count)
            else:
                out[:, 1:4] = conv.positions[group]
                out[:, 4:8] = conv.rotations[group]
                if count:
                    gather = self._starts[group][:, None] + np.arange(count)
                    out[:, 8 : 8 + 4 * count] = conv.joints[gather].reshape(n, 4 * count)
            parts.append(out.tobytes())
        return b"".join(parts)


@dataclass(frozen=True)
class DecodedFrame:
    """A binary frame read back (used by tests, the CLI and the benchmark)."""

    coords: int
    tick: int
    time: float
    schema: int
    positions: dict[int, np.ndarray]  # character index -> (3,)
    rotations: dict[int, np.ndarray]  # character index -> (4,)
    joints: dict[int, np.ndarray]  # character index -> (J, 4)
    version: int = 1
    channels: dict[int, np.ndarray] = dataclasses.field(default_factory=dict)  # index -> (K,)


def decode_binary(data: bytes) -> DecodedFrame:
    """Parses a binary frame of either version; ValueError if it is not one."""
    if len(data) < HEADER.size:
        raise ValueError(f"binary frame too short: {len(data)} bytes, header is {HEADER.size}")
    magic, version, coords_code, tick, time, schema, count = HEADER.unpack_from(data, 0)
    if magic != MAGIC or version not in BINARY_VERSIONS:
        raise ValueError(f"not a gaze-realizer binary frame v1 or v2 (magic {magic!r}, v{version})")
    offset, k = HEADER.size, 0
    if version == 2:
        if len(data) < HEADER_V2.size:
            raise ValueError(f"binary frame v2 too short: {len(data)} bytes")
        k = HEADER_V2.unpack_from(data, 0)[7]
        offset = HEADER_V2.size
    positions, rotations, joints, channels = {}, {}, {}, {}
    for _ in range(count):
        index, n = struct.unpack_from("<HH", data, offset)
        floats = np.frombuffer(data, "<f4", 7 + 4 * n + k, offset + 4)
        positions[index] = floats[:3]
        rotations[index] = floats[3:7]
        joints[index] = floats[7 : 7 + 4 * n].reshape(n, 4)
        if version == 2:
            channels[index] = floats[7 + 4 * n :]
        offset += RECORD_FIXED_BYTES + 16 * n + 4 * k
    if offset != len(data):
        raise ValueError(f"binary frame has {len(data) - offset} trailing bytes")
    return DecodedFrame(
        coords_code, tick, time, schema, positions, rotations, joints, version, channels
    )


def decode_compact(data: bytes, decoder: compact.CompactDecoder) -> DecodedFrame:
    """Applies a compact frame to `decoder` (which holds the frames before it) and returns the
    pose it now holds as a version 1 frame; server.compact.CompactError if it is not one, or a
    delta on a frame the decoder does not hold (the decoder then unchanged)."""
    decoder.apply(data)
    assert decoder.tick is not None and decoder.schema is not None and decoder.coords is not None
    poses = decoder.poses
    return DecodedFrame(
        decoder.coords,
        decoder.tick,
        decoder.time,
        decoder.schema,
        {i: p.position for i, p in poses.items()},
        {i: p.rotation for i, p in poses.items()},
        {i: p.joints for i, p in poses.items()},
    )
