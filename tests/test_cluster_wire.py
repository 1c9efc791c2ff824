"""server.cluster.wire: a node's tick as chunks and back, bit for bit in float32; layouts
and their ids; out of order, lost and garbled chunks."""

from __future__ import annotations

import contextlib
import json
import random
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from realizer.face import CHANNELS
from realizer.snapshot import Snapshot
from realizer.world import World
from server.cluster import wire
from server.cluster.wire import (
    Layout,
    TickAssembler,
    WireError,
    decode_layout,
    encode_layout,
    encode_tick,
)


def random_snapshot(n: int, seed: int = 0, tick: int = 5) -> Snapshot:
    rng = np.random.default_rng(seed)
    joints = [rng.normal(size=(int(rng.integers(1, 13)), 4)) for _ in range(n)]
    return Snapshot.from_joints(
        tick,
        tick / 60,
        tuple(f"c{i}" for i in range(n)),
        rng.normal(size=(n, 3)) * 10,
        rng.normal(size=(n, 4)),
        joints,
        tuple(tuple(f"j{k}" for k in range(len(j))) for j in joints),
        rng.random(size=(n, len(CHANNELS))),
    )


def layout_of(snap: Snapshot) -> Layout:
    return decode_layout(encode_layout(snap)[1])


def deliver(chunks: list[bytes], assembler: TickAssembler | None = None) -> wire.NodeTick:
    """Every chunk to an assembler: None until the last, then the tick."""
    assembler = TickAssembler() if assembler is None else assembler
    results = [assembler.add(c) for c in chunks]
    assert results[:-1] == [None] * (len(chunks) - 1)
    assert results[-1] is not None
    return results[-1]


def assert_bit_exact(got: Snapshot, sent: Snapshot) -> None:
    assert (got.tick, got.time, got.characters) == (sent.tick, sent.time, sent.characters)
    assert (got.joint_names, got.channel_names) == (sent.joint_names, sent.channel_names)
    np.testing.assert_array_equal(got.starts, sent.starts)
    for field in ("positions", "rotations", "stacked", "channels"):
        mine, theirs = getattr(got, field), getattr(sent, field).astype(np.float32)
        assert mine.dtype == np.float32 and mine.shape == theirs.shape, field
        assert mine.tobytes() == theirs.tobytes(), field


@pytest.mark.parametrize("n, max_payload", [(0, 200), (1, 400), (1000, 4000)])
def test_a_snapshot_and_points_round_trip_bit_exact_over_many_chunks(n, max_payload):
    snap = random_snapshot(n, seed=n)
    layout_id, _ = encode_layout(snap)
    keys = [f"c{i}:j0" for i in range(min(n, 40))] + ["c0"]
    where = np.random.default_rng(1).normal(size=(len(keys), 3))
    chunks = encode_tick("node-a", 77, snap, layout_id, (keys, where), max_payload)
    assert all(len(c) <= max_payload for c in chunks)
    if n == 1000:
        assert len(chunks) > 40
    tick = deliver(chunks)
    assert (tick.node, tick.slot, tick.layout_id) == ("node-a", 77, layout_id)
    assert_bit_exact(tick.snapshot(layout_of(snap)), snap)
    assert list(tick.points) == keys
    for key, point in zip(keys, where, strict=True):
        assert tick.points[key].tobytes() == point.tobytes()  # float64, exact


def test_chunks_in_any_order_make_the_same_tick():
    snap = random_snapshot(300, seed=3)
    layout_id, _ = encode_layout(snap)
    chunks = encode_tick("n", 1, snap, layout_id, {"c1": (1.0, 2.0, 3.0)}, 2000)
    random.Random(4).shuffle(chunks)
    tick = deliver(chunks)
    assert_bit_exact(tick.snapshot(layout_of(snap)), snap)
    assert tick.points["c1"].tolist() == [1.0, 2.0, 3.0]


def test_a_lost_chunk_drops_its_tick_and_the_next_complete_slot_comes_out():
    assembler = TickAssembler()
    first, second = random_snapshot(200, seed=1, tick=10), random_snapshot(200, seed=2, tick=11)
    one = encode_tick("n", 10, first, encode_layout(first)[0], None, 1500)
    two = encode_tick("n", 11, second, encode_layout(second)[0], None, 1500)
    lost = one.pop(3)
    assert all(assembler.add(c) is None for c in one)
    tick = deliver(two, assembler)
    assert tick.slot == 11
    assert_bit_exact(tick.snapshot(layout_of(second)), second)
    assert assembler.add(lost) is None  # late: its slot is gone
    assert all(assembler.add(c) is None for c in two)  # a delivered slot is not delivered again


def test_an_incomplete_slot_is_dropped_by_a_newer_one_arriving_first():
    assembler = TickAssembler()
    snap = random_snapshot(100, seed=5)
    layout_id, _ = encode_layout(snap)
    old = encode_tick("n", 4, snap, layout_id, None, 1000)
    new = encode_tick("n", 5, snap, layout_id, None, 1000)
    assert assembler.add(old[0]) is None
    assert assembler.add(new[0]) is None
    assert all(assembler.add(c) is None for c in old[1:])  # slot 4 was dropped
    assert deliver(new[1:], assembler).slot == 5


def test_nodes_assemble_apart_when_their_chunks_interleave():
    a, b = random_snapshot(50, seed=6), random_snapshot(70, seed=7)
    ca = encode_tick("a", 9, a, encode_layout(a)[0], None, 600)
    cb = encode_tick("b", 9, b, encode_layout(b)[0], None, 600)
    assembler, done = TickAssembler(), {}
    for i in range(max(len(ca), len(cb))):
        for chunks in (ca, cb):
            if i < len(chunks) and (tick := assembler.add(chunks[i])) is not None:
                done[tick.node] = tick
    assert_bit_exact(done["a"].snapshot(layout_of(a)), a)
    assert_bit_exact(done["b"].snapshot(layout_of(b)), b)


def test_points_alone_travel_without_a_snapshot():
    points = {"Alice": (0.1, 1.6, 2.0), "Alice:skullbase": (0.1, 1.5, 2.0)}
    tick = deliver(encode_tick("n", 3, None, 0, points, 150))
    assert {k: v.tolist() for k, v in tick.points.items()} == {
        k: list(v) for k, v in points.items()
    }
    with pytest.raises(WireError, match="no snapshot"):
        tick.snapshot(layout_of(random_snapshot(0)))
    empty = deliver(encode_tick("n", 4, None, 0, None, 80))
    assert empty.points == {} and empty.counts is None


def test_the_layout_id_follows_every_name_and_a_tick_knows_its_layout():
    snap = random_snapshot(20, seed=8)
    layout_id, data = encode_layout(snap)
    assert decode_layout(data) == Layout(snap.characters, snap.joint_names, snap.channel_names)
    assert decode_layout(data).layout_id == layout_id
    same = random_snapshot(20, seed=8, tick=99)  # other numbers, other tuples, same names
    assert encode_layout(same)[0] == layout_id
    renamed_joint = list(snap.joint_names)
    renamed_joint[3] = (*renamed_joint[3][:-1], "other")
    changes = [
        Layout(snap.characters[:-1], snap.joint_names[:-1], snap.channel_names),
        Layout((*snap.characters[:-1], "zz"), snap.joint_names, snap.channel_names),
        Layout(snap.characters, tuple(renamed_joint), snap.channel_names),
        Layout(snap.characters, snap.joint_names, snap.channel_names[:-1]),
    ]
    assert len({layout_id} | {c.layout_id for c in changes}) == 1 + len(changes)
    tick = deliver(encode_tick("n", 1, snap, layout_id, None, 100_000))
    for other in changes:
        with pytest.raises(WireError, match="layout"):
            tick.snapshot(other)


def test_a_worlds_snapshot_and_points_travel_whole():
    w = World()
    w.add_character("Brad")
    w.add_character("Rachel", position=(0.0, 0.0, 2.0))
    w.tick()
    snap = w.snapshot()
    layout_id, data = encode_layout(snap)
    assert encode_layout(w.snapshot()) == (layout_id, data)  # the same tuples: cached
    keys = ["Brad", "Rachel:skullbase"]
    points, found = w.points(keys)
    assert found.all()
    tick = deliver(encode_tick("n", 1, snap, layout_id, (keys, points), 1200))
    assert_bit_exact(tick.snapshot(decode_layout(data)), snap)
    np.testing.assert_array_equal(np.array([tick.points[k] for k in keys]), points)


def valid_chunks() -> list[bytes]:
    snap = random_snapshot(12, seed=9)
    return encode_tick("n", 2, snap, encode_layout(snap)[0], {"c0": (1.0, 2.0, 3.0)}, 500)


def patched(chunk: bytes, offset: int, fmt: str, value) -> bytes:
    data = bytearray(chunk)
    struct.pack_into(fmt, data, offset, value)
    return bytes(data)


def _nan_in_body(chunk: bytes) -> bytes:
    n = struct.unpack_from("<H", chunk, 6)[0]
    c = struct.unpack_from("<I", chunk, 52)[0]
    return patched(chunk, wire.HEADER.size + n + 2 * c, "<f", float("nan"))


@pytest.mark.parametrize(
    "garble, words",
    [
        (lambda c: c[:40], "truncated"),
        (lambda c: b"XXXX" + c[4:], "magic"),
        (lambda c: patched(c, 4, "<B", 9), "version"),
        (lambda c: patched(c, 5, "<B", 0x80), "flags"),
        (lambda c: c + b"\0", "do not add up"),
        (lambda c: c[:-1], "do not add up"),
        (lambda c: patched(c, 44, "<I", 10**9), "characters"),
        (lambda c: patched(c, 42, "<H", 0), "chunk"),
        (lambda c: patched(c, 56, "<I", 10**9), "joint rows"),
        (lambda c: patched(c, 60, "<I", 5000), "channels"),
        (lambda c: patched(c, 24, "<d", float("nan")), "time"),
        (_nan_in_body, "not finite"),
        (lambda c: 12345, "bytes"),
    ],
)
def test_a_malformed_chunk_is_a_wire_error_saying_what(garble, words):
    with pytest.raises(WireError, match=words):
        TickAssembler().add(garble(valid_chunks()[0]))


def test_a_chunk_disagreeing_with_its_slot_drops_the_slot():
    chunks = valid_chunks()
    assert len(chunks) > 2
    assembler = TickAssembler()
    assert assembler.add(chunks[0]) is None
    with pytest.raises(WireError, match="disagrees"):
        assembler.add(patched(chunks[1], 16, "<Q", 999))  # another snapshot tick
    assert all(assembler.add(c) is None for c in chunks[1:])


# A position beyond float32's range: infinite once cast.
FAR_OUT = Snapshot.from_joints(
    0, 0.0, ("a",), np.full((1, 3), 1e39), np.zeros((1, 4)), [np.zeros((1, 4))], (("j",),)
)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"max_payload": 80}, "max_payload"),
        ({"points": {"k": (np.nan, 0.0, 0.0)}}, "finite"),
        ({"points": {"": (0.0, 0.0, 0.0)}}, "point key"),
        ({"points": (["a", "b"], np.zeros((1, 3)))}, "points"),
        ({"points": "a"}, "points"),
        ({"node": ""}, "node name"),
        ({"slot": -1}, "slot"),
        ({"snapshot": FAR_OUT}, "finite"),
    ],
)
def test_what_cannot_be_encoded_is_a_wire_error(kwargs, words):
    args = {"node": "n", "slot": 1, "snapshot": random_snapshot(3), "layout_id": 1}
    args |= {"points": None, "max_payload": 1000} | kwargs
    with pytest.raises(WireError, match=words):
        encode_tick(**args)


def _only_wire_errors(assembler: TickAssembler, data: bytes) -> None:
    with contextlib.suppress(WireError):
        assembler.add(data)


@given(st.binary(max_size=400))
def test_random_bytes_are_only_ever_wire_errors(data):
    _only_wire_errors(TickAssembler(), data)
    _only_wire_errors(TickAssembler(), b"GZNT\x01" + data)
    with contextlib.suppress(WireError):
        decode_layout(data)


CHUNKS = valid_chunks()


@given(
    st.lists(
        st.tuples(
            st.integers(0, len(CHUNKS) - 1),
            st.integers(0, 600),
            st.integers(0, 255),
            st.sampled_from(["set", "cut", "insert"]),
        ),
        max_size=12,
    )
)
def test_garbled_chunks_are_only_ever_wire_errors_or_ticks(edits):
    assembler = TickAssembler()
    for index, at, value, how in edits:
        data = bytearray(CHUNKS[index])
        at %= len(data)
        if how == "set":
            data[at] = value
        elif how == "cut":
            del data[at:]
        else:
            data.insert(at, value)
        _only_wire_errors(assembler, bytes(data))
        _only_wire_errors(assembler, CHUNKS[index])


JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=10), inner, max_size=5)
    ),
)


@given(JSON)
def test_garbled_layouts_are_only_ever_wire_errors(doc):
    good = json.loads(encode_layout(random_snapshot(2))[1])
    for data in (doc, {**good, "joints": doc}, {**good, "joint_sets": doc}):
        with contextlib.suppress(WireError):
            decode_layout(json.dumps(data).encode())
