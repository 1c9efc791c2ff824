"""The bytes one realizer node sends the others each tick: its snapshot and the points of its
characters others gaze at, split into chunks a message bus can carry. Pure bytes in and out.

The names the arrays are of travel apart, as a layout (server/cluster/layout.py), whose id
each chunk gives.

A tick is one or more chunks, each a datagram of its own. All numbers are little-endian; a
chunk is a 72-byte header then its body:

    offset size  field
     0      4    magic b"GZNT"
     4      1    version, 1
     5      1    flags: 1 = the tick carries a snapshot, 2 = the tick carries points
     6      2    u16 n: bytes of the node's name (UTF-8)
     8      8    u64 slot: the wall-clock tick index the tick belongs to
    16      8    u64 tick: the snapshot's tick (0 without a snapshot)
    24      8    f64 time: the snapshot's simulation time, s (0 without a snapshot)
    32      8    u64 layout_id the snapshot follows
    40      2    u16 index of this chunk within the tick, from 0
    42      2    u16 m: chunks of the tick
    44      4    u32 N: characters of the whole tick
    48      4    u32 a: the first character of this chunk
    52      4    u32 c: characters in this chunk (a .. a + c - 1)
    56      4    u32 R: joint rows in this chunk (the sum of its characters' joint counts)
    60      4    u32 K: face channels per character
    64      4    u32 P: points in this chunk
    68      4    u32 B: bytes of this chunk's point keys
    72      n    the node's name
    then   2c    u16 joint count of each of the chunk's characters
          12c    f32 root positions (c, 3)
          16c    f32 root rotations (c, 4), [x, y, z, w]
          16R    f32 local joint rotations (R, 4), character after character
          4cK    f32 face channels (c, K)
          2P     u16 UTF-8 length of each point key
           B     the keys ("Name" or "Name:joint"), one after another
          24P    f64 point world positions (P, 3), meters

Characters are split into chunks by ranges in order, then points: chunk i + 1 starts where
chunk i ended. Points stay float64: they are gaze targets, resolved in float64 where they
arrive. Floats that are not finite are refused on both sides.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from realizer.snapshot import Snapshot

from .layout import (
    MAX_CHANNELS,
    MAX_CHARACTERS,
    MAX_JOINTS,
    Layout,
    WireError,
    decode_layout,
    encode_layout,
)

__all__ = [
    "Layout",
    "NodeTick",
    "TickAssembler",
    "WireError",
    "decode_layout",
    "encode_layout",
    "encode_tick",
]

MAGIC = b"GZNT"
VERSION = 1
HAS_SNAPSHOT, HAS_POINTS = 1, 2
HEADER = struct.Struct("<4sBBHQQdQHHIIIIIII")
# Sane bounds a chunk's counts are checked against before anything is allocated for them.
MAX_NODE_NAME = 255
MAX_CHUNKS = 4096
MAX_JOINT_ROWS = 20_000_000
MAX_POINTS = 200_000
MAX_KEY_BYTES = 1024
# Nodes a TickAssembler keeps a partial tick for, and the bytes of one partial tick.
MAX_NODES = 256
MAX_PENDING_BYTES = 64 << 20

F32, F64, U16 = np.dtype("<f4"), np.dtype("<f8"), np.dtype("<u2")


@dataclass(frozen=True)
class NodeTick:
    """One node's whole tick: `node`, `slot`, `tick`, `time`, `layout_id`; without a snapshot
    `counts` is None; else joint `counts` (N,), `positions` (N, 3), `rotations` (N, 4),
    `stacked` (ΣJ, 4), `channels` (N, K), float32; point `keys` (P,), `point_positions`
    (P, 3) float64."""

    node: str
    slot: int
    tick: int
    time: float
    layout_id: int
    counts: np.ndarray | None
    positions: np.ndarray
    rotations: np.ndarray
    stacked: np.ndarray
    channels: np.ndarray
    keys: tuple[str, ...]
    point_positions: np.ndarray

    @property
    def points(self) -> dict[str, np.ndarray]:
        """Each point key's world position (3,)."""
        return dict(zip(self.keys, self.point_positions, strict=True))

    def snapshot(self, layout: Layout) -> Snapshot:
        """The tick's snapshot named by `layout` (float32 arrays); WireError when the tick has
        none or follows another layout."""
        if self.counts is None:
            raise WireError(f"the tick of node {self.node!r} at slot {self.slot} has no snapshot")
        if layout.layout_id != self.layout_id:
            raise WireError(
                f"the tick of node {self.node!r} follows layout {self.layout_id:#x}, "
                f"not {layout.layout_id:#x}: fetch its layout again"
            )
        if len(layout.channel_names) != self.channels.shape[1] or not np.array_equal(
            layout.counts, self.counts
        ):
            raise WireError(f"the tick of node {self.node!r} does not fit its layout's counts")
        starts = np.concatenate(([0], np.cumsum(self.counts))).astype(np.intp)
        return Snapshot(
            self.tick,
            self.time,
            layout.characters,
            self.positions,
            self.rotations,
            self.stacked,
            starts,
            layout.joint_names,
            self.channels,
            layout.channel_names,
        )


def encode_tick(
    node: str,
    slot: int,
    snapshot: Snapshot | None,
    layout_id: int,
    points: Mapping[str, Sequence[float]] | tuple[Sequence[str], np.ndarray] | None,
    max_payload: int,
) -> list[bytes]:
    """One node's tick as chunks of at most `max_payload` bytes each: `snapshot` (None: only
    points) and `points`, a dict of key -> (3,) or (keys (P,), positions (P, 3)). WireError
    for what cannot be encoded (module docstring: the bounds, finite numbers)."""
    name = _text(node, "node name", MAX_NODE_NAME)
    for value, what in ((slot, "slot"), (layout_id, "layout_id")):
        if type(value) is not int or not 0 <= value < 1 << 64:
            raise WireError(f"{what} is an integer in [0, 2**64), got {value!r}")
    keys, where = _points(points)
    flags = HAS_POINTS if keys else 0
    tick, time, counts = 0, 0.0, np.zeros(0, dtype=np.int64)
    arrays = [np.zeros((0, w), F32) for w in (3, 4, 4, 0)]
    if snapshot is not None:
        flags |= HAS_SNAPSHOT
        tick, time = snapshot.tick, float(snapshot.time)
        counts = np.diff(snapshot.starts).astype(np.int64)
        with np.errstate(over="ignore"):  # a value beyond float32 is refused just below
            arrays = [
                np.ascontiguousarray(a, dtype=F32)
                for a in (
                    snapshot.positions,
                    snapshot.rotations,
                    snapshot.stacked,
                    snapshot.channels,
                )
            ]
    positions, rotations, stacked, channels = arrays
    n, k = len(counts), channels.shape[1]
    if n > MAX_CHARACTERS or k > MAX_CHANNELS or (n and counts.max() > MAX_JOINTS):
        raise WireError(
            f"{n} characters of up to {counts.max(initial=0)} joints and {k} channels are "
            f"beyond the wire's {MAX_CHARACTERS}, {MAX_JOINTS} and {MAX_CHANNELS}"
        )
    if not (np.isfinite(time) and all(np.isfinite(a).all() for a in arrays)):
        raise WireError("a snapshot to send holds numbers that are not finite float32")
    starts = np.concatenate(([0], np.cumsum(counts)))
    key_bytes = [key.encode() for key in keys]
    sizes = np.concatenate(
        (2 + 4 * (7 + k) + 16 * counts, [2 + len(b) + 24 for b in key_bytes])
    ).astype(np.int64)
    budget = max_payload - HEADER.size - len(name) if type(max_payload) is int else -1
    if budget <= 0 or (len(sizes) and sizes.max() > budget):
        raise WireError(
            f"max_payload {max_payload!r} cannot hold a chunk of node {node!r}: it needs "
            f"{HEADER.size + len(name) + int(sizes.max(initial=0))} bytes"
        )
    cum = np.concatenate(([0], np.cumsum(sizes)))
    bounds = [0]
    while bounds[-1] < len(sizes):  # a loop over chunks; each takes what fits
        bounds.append(int(np.searchsorted(cum, cum[bounds[-1]] + budget, side="right")) - 1)
    if len(bounds) < 2:
        bounds.append(0)
    if len(bounds) - 1 > MAX_CHUNKS:
        raise WireError(f"the tick needs {len(bounds) - 1} chunks, more than {MAX_CHUNKS}")
    counts16 = counts.astype(U16)
    key_lengths = np.array([len(b) for b in key_bytes], dtype=U16)
    chunks = []
    for i, (lo, hi) in enumerate(pairwise(bounds)):
        a, b = min(lo, n), min(hi, n)
        p, q = max(lo - n, 0), max(hi - n, 0)
        keys_here = b"".join(key_bytes[p:q])
        rows = stacked[starts[a] : starts[b]]
        try:
            header = HEADER.pack(
                MAGIC, VERSION, flags, len(name), slot, tick, time, layout_id, i, len(bounds) - 1,
                n, a, b - a, len(rows), k, q - p, len(keys_here),
            )  # fmt: skip
        except struct.error as err:
            raise WireError(f"the snapshot's tick {tick!r} is not a u64: {err}") from None
        parts = (counts16[a:b], positions[a:b], rotations[a:b], rows, channels[a:b])
        tail = (key_lengths[p:q].tobytes(), keys_here, where[p:q].tobytes())
        chunks.append(b"".join((header, name, *(x.tobytes() for x in parts), *tail)))
    return chunks


@dataclass
class _Pending:
    """The chunks of one node's slot that have arrived, by index."""

    slot: int
    first: tuple
    chunks: dict[int, tuple]
    size: int = 0


class TickAssembler:
    """Chunks from any nodes in, whole ticks out. Per node it keeps one partial tick, of its
    newest slot: a chunk of a newer slot drops an incomplete older one, chunks of a slot
    delivered or dropped are ignored. It keeps at most MAX_NODES nodes (the one heard from
    least recently goes) and MAX_PENDING_BYTES of a partial tick."""

    def __init__(self) -> None:
        self._pending: dict[str, _Pending] = {}
        self._done: dict[str, int] = {}  # each node's newest slot delivered or dropped

    def add(self, chunk: bytes) -> NodeTick | None:
        """The whole tick once this chunk completes it, else None; WireError when the chunk
        is malformed or disagrees with the others of its slot (its slot is dropped then)."""
        head, body = _parse(chunk)
        node, slot, index, count = head[0], head[1], head[6], head[7]
        if slot <= self._done.get(node, -1):
            return None
        pending = self._pending.pop(node, None)
        if pending is not None and slot > pending.slot:
            self._done[node] = pending.slot  # an incomplete older tick: dropped
            pending = None
        if pending is None:
            pending = _Pending(slot, head, {})
        self._pending[node] = pending  # last in the dict: the node heard from most recently
        while len(self._pending) > MAX_NODES:
            del self._pending[next(iter(self._pending))]
        if slot < pending.slot:
            return None
        if head[:6] + head[7:] != pending.first[:6] + pending.first[7:]:
            self._drop(node, slot)
            raise WireError(f"chunk {index} of node {node!r} slot {slot} disagrees with its tick")
        pending.size += len(chunk)
        if pending.size > MAX_PENDING_BYTES:
            self._drop(node, slot)
            raise WireError(f"node {node!r} slot {slot} is over {MAX_PENDING_BYTES} bytes")
        pending.chunks.setdefault(index, body)
        if len(pending.chunks) < count:
            return None
        self._drop(node, slot)
        return _assemble(head, [pending.chunks[i] for i in range(count)])

    def _drop(self, node: str, slot: int) -> None:
        del self._pending[node]
        self._done[node] = slot
        while len(self._done) > MAX_NODES:
            del self._done[next(iter(self._done))]


def _parse(chunk: bytes) -> tuple[tuple, tuple]:
    """A chunk's header (node, slot, tick, time, layout_id, flags, index, count, N, K) and
    body (first, counts, positions, rotations, stacked, channels, keys, points)."""
    if not isinstance(chunk, bytes | bytearray | memoryview):
        raise WireError(f"a chunk is bytes, got {type(chunk).__name__}")
    data = bytes(chunk)
    if len(data) < HEADER.size:
        raise WireError(f"truncated: a chunk has a {HEADER.size}-byte header, got {len(data)}")
    fields = HEADER.unpack_from(data)
    magic, version, flags, n, slot, tick, time, layout, index, count = fields[:10]
    total, first, c, r, k, p, b = fields[10:]
    if magic != MAGIC:
        raise WireError(f"not a tick chunk: magic {magic!r}, expected {MAGIC!r}")
    if version != VERSION:
        raise WireError(f"tick chunk version {version}; this node reads {VERSION}")
    if flags & ~(HAS_SNAPSHOT | HAS_POINTS):
        raise WireError(f"unknown flags {flags:#x} in a tick chunk")
    checks = (
        (n > MAX_NODE_NAME, f"a node name of {n} bytes (at most {MAX_NODE_NAME})"),
        (not 0 <= index < count <= MAX_CHUNKS, f"chunk {index} of {count} (at most {MAX_CHUNKS})"),
        (total > MAX_CHARACTERS, f"{total} characters (at most {MAX_CHARACTERS})"),
        (first + c > total, f"characters {first}..{first + c - 1} of {total}"),
        (r > MAX_JOINT_ROWS, f"{r} joint rows (at most {MAX_JOINT_ROWS})"),
        (k > MAX_CHANNELS, f"{k} channels (at most {MAX_CHANNELS})"),
        (p > MAX_POINTS or b > p * MAX_KEY_BYTES, f"{p} points of {b} key bytes"),
        (not flags & HAS_SNAPSHOT and (total or r or k), "arrays in a tick without a snapshot"),
        (not flags & HAS_POINTS and p, "points in a tick without points"),
        (not np.isfinite(time), f"time {time}"),
    )
    for bad, what in checks:
        if bad:
            raise WireError(f"bad tick chunk: {what}")
    sizes = (n, 2 * c, 12 * c, 16 * c, 16 * r, 4 * c * k, 2 * p, b, 24 * p)
    if HEADER.size + sum(sizes) != len(data):
        raise WireError(
            f"lengths do not add up: the header gives {HEADER.size + sum(sizes)} bytes, "
            f"the chunk has {len(data)}"
        )
    at = np.cumsum((HEADER.size, *sizes))
    node = _decode(data[at[0] : at[1]], "node name")
    counts = np.frombuffer(data, U16, c, at[1]).astype(np.int64)
    if counts.sum() != r:
        raise WireError(f"joint counts add up to {counts.sum()}, the header says {r} rows")
    floats = [
        np.frombuffer(data, F32, size // 4, int(offset)).reshape(rows, width)
        for size, offset, rows, width in zip(
            sizes[2:6], at[2:6], (c, c, r, c), (3, 4, 4, k), strict=True
        )
    ]
    lengths = np.frombuffer(data, U16, p, at[6]).astype(np.int64)
    if lengths.sum() != b or (p and lengths.max() > MAX_KEY_BYTES):
        raise WireError(f"point key lengths add up to {lengths.sum()}, the header says {b}")
    ends = at[7] + np.cumsum(lengths)
    keys = tuple(_decode(data[e - w : e], "point key") for e, w in zip(ends, lengths, strict=True))
    where = np.frombuffer(data, F64, 3 * p, at[8]).reshape(p, 3)
    if not (all(np.isfinite(f).all() for f in floats) and np.isfinite(where).all()):
        raise WireError(f"node {node!r} slot {slot} chunk {index} holds numbers not finite")
    head = (node, slot, tick, time, layout, flags, index, count, total, k)
    return head, (first, counts, *floats, keys, where)


def _assemble(head: tuple, bodies: list[tuple]) -> NodeTick:
    node, slot, tick, time, layout, flags, _, _, total, _ = head
    expected = np.cumsum([0] + [len(body[1]) for body in bodies])
    if [body[0] for body in bodies] != expected[:-1].tolist() or expected[-1] != total:
        raise WireError(f"the chunks of node {node!r} slot {slot} do not cover its characters")
    joined = [np.concatenate([body[j] for body in bodies]) for j in range(1, 6)]
    if not flags & HAS_SNAPSHOT:
        joined[0] = None
    keys = tuple(key for body in bodies for key in body[6])
    where = np.concatenate([body[7] for body in bodies])
    return NodeTick(node, slot, tick, time, layout, *joined, keys, where)


def _points(points: object) -> tuple[tuple[str, ...], np.ndarray]:
    """Point keys (P,) and positions (P, 3) float64 from either form encode_tick takes."""
    if points is None:
        keys, where = (), np.zeros((0, 3))
    elif isinstance(points, Mapping) or (isinstance(points, tuple) and len(points) == 2):
        keys, values = (
            (tuple(points), list(points.values())) if isinstance(points, Mapping) else points
        )
        keys = tuple(keys)
        try:
            where = (
                np.asarray(values, dtype=float).reshape(-1, 3) if len(keys) else np.zeros((0, 3))
            )
        except (TypeError, ValueError):
            raise WireError(
                f"{len(keys)} points need positions ({len(keys)}, 3) of numbers"
            ) from None
    else:
        raise WireError("points are a dict of key -> (3,) or (keys, positions (P, 3))")
    if where.shape != (len(keys), 3) or not np.isfinite(where).all():
        raise WireError(f"{len(keys)} points need finite positions ({len(keys)}, 3)")
    if len(keys) > MAX_POINTS:
        raise WireError(f"{len(keys)} points, more than {MAX_POINTS}")
    for key in keys:
        _text(key, "point key", MAX_KEY_BYTES)
    return keys, np.ascontiguousarray(where, dtype=F64)


def _text(value: object, what: str, limit: int) -> bytes:
    if not isinstance(value, str):
        raise WireError(f"a {what} is a string, got {value!r}")
    try:
        encoded = value.encode()
    except UnicodeEncodeError:
        raise WireError(f"a {what} is UTF-8 text, got {value!r}") from None
    if not encoded or len(encoded) > limit:
        raise WireError(f"a {what} is 1 to {limit} bytes of UTF-8, got {len(encoded)}")
    return encoded


def _decode(data: bytes, what: str) -> str:
    try:
        return data.decode()
    except UnicodeDecodeError:
        raise WireError(f"a {what} that is not UTF-8: {data[:40]!r}") from None
