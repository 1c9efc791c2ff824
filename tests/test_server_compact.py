"""Compact frames (server.quantization, server.compact, server.compact_streams): the
quantization's error bound, decode(encode(x)) against the full binary frame, deltas that add up
to the right pose whatever frames a decoder skipped, and the byte budgets over a crowd that
tracks a moving target."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from realizer.snapshot import Snapshot
from realizer.world import MAX_COORDINATE, World
from server import compact, compact_streams, encoding, quantization
from server import coords as coords_mod


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = a / np.linalg.norm(a, axis=1)[:, None]
    dot = np.clip(np.abs(np.sum(a * b, axis=1)), 0.0, 1.0)
    return np.degrees(2.0 * np.arccos(dot))


def _adversarial() -> np.ndarray:
    h = math.sqrt(0.5)
    qs = [
        (0, 0, 0, 1),
        (0, 0, 0, -1),
        (1, 0, 0, 0),  # 180-degree turns: w = 0
        (0, -1, 0, 0),
        (0, 0, 1, 0),
        (h, h, 0, 0),  # two largest components tied
        (0, h, -h, 0),
        (0.5, 0.5, 0.5, 0.5),  # all four tied: the largest rebuilt from three of magnitude 1/2
        (-0.5, 0.5, -0.5, 0.5),
        (1e-9, 0, 0, 1),  # near identity
        (1e-4, -1e-4, 1e-4, 1),
        (h + 1e-7, h - 1e-7, 0, 0),
        (0, 0, math.sin(math.pi / 2 - 1e-6), math.cos(math.pi / 2 - 1e-6)),  # nearly 180 degrees
    ]
    out = np.array(qs, dtype=float)
    return np.concatenate([out, -out])


def test_the_stated_error_bound_is_within_a_tenth_of_a_degree_and_holds() -> None:
    assert quantization.QUAT_ERROR_DEG <= 0.1
    rng = np.random.default_rng(7)
    random = rng.normal(size=(100_000, 4))
    # Near the 1/sqrt(2) edges of the kept components' range, where rounding clips.
    h = math.sqrt(0.5)
    edges = np.array([[h, h, 0, 0]]) + rng.normal(scale=1e-4, size=(20_000, 4))
    qs = np.concatenate([random, edges, _adversarial()])
    qs = qs / np.linalg.norm(qs, axis=1)[:, None]
    decoded = quantization.dequantize_quats(quantization.quantize_quats(qs))
    errors = _angles_deg(qs, decoded)
    assert errors.max() <= quantization.QUAT_ERROR_DEG
    # The bound is not vacuous: the worst case found is within 2x of it.
    assert errors.max() > quantization.QUAT_ERROR_DEG / 2


def test_q_and_minus_q_have_one_code_and_codes_fit_40_bits() -> None:
    qs = _adversarial()
    n = len(qs) // 2
    codes = quantization.quantize_quats(qs)
    assert np.array_equal(codes[:n], codes[n:])
    assert int(codes.max()) < 2**38
    # Unnormalized input is normalized, not refused.
    assert np.array_equal(quantization.quantize_quats(qs * 3.0), codes)


@pytest.mark.parametrize(
    "bad", [(0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0), (math.inf, 0.0, 0.0, 1.0)]
)
def test_a_zero_or_non_finite_quaternion_is_refused(bad: tuple[float, ...]) -> None:
    with pytest.raises(ValueError, match="finite and non-zero"):
        quantization.quantize_quats(np.array([bad]))


def test_a_position_beyond_the_int32_range_is_refused() -> None:
    with pytest.raises(ValueError, match="within"):
        quantization.quantize_positions(np.array([[3e6, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="finite"):
        quantization.quantize_positions(np.array([[math.nan, 0.0, 0.0]]))


def _snapshot(rng: np.random.Generator, tick: int, counts: list[int]) -> Snapshot:
    n = len(counts)
    joints = [rng.normal(size=(j, 4)) for j in counts]
    joints = [j / np.linalg.norm(j, axis=1)[:, None] for j in joints]
    rotations = rng.normal(size=(n, 4))
    rotations /= np.linalg.norm(rotations, axis=1)[:, None]
    names = tuple(f"c{k}" for k in range(n))
    joint_names = tuple(tuple(f"j{i}" for i in range(j)) for j in counts)
    positions = rng.uniform(-1000.0, 1000.0, size=(n, 3))
    return Snapshot.from_joints(tick, tick / 60, names, positions, rotations, joints, joint_names)


def _state(
    snap: Snapshot, rows: np.ndarray | None = None, schema: int = 1
) -> quantization.QuantizedState:
    rows = np.arange(len(snap.characters)) if rows is None else rows
    return quantization.quantize(
        snap.tick,
        snap.time,
        schema,
        0,
        rows,
        np.asarray(snap.positions),
        np.asarray(snap.rotations),
        snap.stacked,
        snap.starts,
    )


def _assert_matches_full(decoder: compact.CompactDecoder, full: encoding.DecodedFrame) -> None:
    assert sorted(decoder.poses) == sorted(full.positions)
    for index, pose in decoder.poses.items():
        error = np.max(np.abs(pose.position - full.positions[index]))
        assert error <= quantization.POSITION_STEP / 2
        assert _angles_deg(full.rotations[index][None], pose.rotation[None]).max() <= (
            quantization.QUAT_ERROR_DEG
        )
        assert pose.joints.shape == full.joints[index].shape
        if len(pose.joints):
            errors = _angles_deg(full.joints[index].astype(float), pose.joints)
            assert errors.max() <= quantization.QUAT_ERROR_DEG


def test_a_keyframe_decodes_to_the_full_binary_frame_within_the_bounds() -> None:
    rng = np.random.default_rng(3)
    snap = _snapshot(rng, 5, [10, 0, 3, 17, 10, 1])
    # Adversarial joints: q and -q, 180-degree turns, near identity, in one skeleton.
    stacked = snap.stacked.copy()
    stacked[:10] = np.concatenate([_adversarial()[:5], -_adversarial()[:5]])
    snap = Snapshot(
        snap.tick, snap.time, snap.characters, snap.positions, snap.rotations, stacked,
        snap.starts, snap.joint_names,
    )  # fmt: skip
    full = encoding.decode_binary(
        encoding.FrameEncoder(snap, encoding.Schema(1, snap.characters, snap.joint_names))
        .binary_frame("gltf", None)
    )  # fmt: skip
    decoder = compact.CompactDecoder()
    assert decoder.apply(compact.encode(_state(snap))) is True
    assert decoder.tick == 5 and decoder.schema == 1
    _assert_matches_full(decoder, full)


def _walk(rng: np.random.Generator, snap: Snapshot, moving: np.ndarray, step: float) -> Snapshot:
    """The next tick: the joints of the `moving` characters turned a little, the rest still."""
    stacked = snap.stacked.copy()
    rows = np.repeat(np.arange(len(snap.characters)), np.diff(snap.starts))
    turn = moving[rows]
    stacked[turn] += rng.normal(scale=step, size=(int(turn.sum()), 4))
    stacked /= np.linalg.norm(stacked, axis=1)[:, None]
    positions = np.asarray(snap.positions).copy()
    positions[moving] += rng.normal(scale=0.01, size=(int(moving.sum()), 3))
    return Snapshot(
        snap.tick + 1, (snap.tick + 1) / 60, snap.characters, positions, snap.rotations,
        stacked, snap.starts, snap.joint_names,
    )  # fmt: skip


def test_deltas_add_up_to_exactly_the_quantized_pose_whatever_frames_are_skipped() -> None:
    rng = np.random.default_rng(11)
    snap = _snapshot(rng, 0, [10] * 30 + [4] * 10)
    moving = rng.random(len(snap.characters)) < 0.5
    states = [_state(snap)]
    for _ in range(30):
        snap = _walk(rng, snap, moving, 0.01)
        states.append(_state(snap))
    # Three subscribers: every frame; every third; a skipping pattern (joins at tick 4).
    for ticks in (list(range(31)), list(range(0, 31, 3)), [4, 5, 9, 10, 11, 17, 30]):
        decoder = compact.CompactDecoder()
        decoder.apply(compact.encode(states[ticks[0]]))
        for previous, tick in itertools.pairwise(ticks):
            assert decoder.apply(compact.encode(states[tick], states[previous])) is False
            truth = compact.CompactDecoder()
            truth.apply(compact.encode(states[tick]))
            assert decoder.tick == tick
            assert sorted(decoder.poses) == sorted(truth.poses)
            for index, pose in truth.poses.items():
                got = decoder.poses[index]
                assert np.array_equal(got.position, pose.position)
                assert np.array_equal(got.rotation, pose.rotation)
                assert np.array_equal(got.joints, pose.joints)


def test_a_delta_for_another_base_is_refused_and_the_pose_kept() -> None:
    rng = np.random.default_rng(2)
    snap = _snapshot(rng, 0, [10, 10])
    s0 = _state(snap)
    s1 = _state(_walk(rng, snap, np.array([True, True]), 0.05))
    s2 = _state(_walk(rng, snap, np.array([True, False]), 0.05))
    fresh = compact.CompactDecoder()
    with pytest.raises(compact.CompactError, match="holds nothing"):
        fresh.apply(compact.encode(s1, s0))
    decoder = compact.CompactDecoder()
    decoder.apply(compact.encode(s0))
    held = {k: v.joints.copy() for k, v in decoder.poses.items()}
    with pytest.raises(compact.CompactError, match="based on tick 1"):
        decoder.apply(compact.encode(s2, s1))
    assert decoder.tick == 0
    assert all(np.array_equal(held[k], v.joints) for k, v in decoder.poses.items())


def test_characters_entering_and_leaving_the_frame_come_whole_or_gone() -> None:
    rng = np.random.default_rng(5)
    snap = _snapshot(rng, 0, [10] * 6)
    before = _state(snap, np.array([0, 1, 2, 3]))
    after = _state(_walk(rng, snap, np.zeros(6, bool), 0.0), np.array([1, 3, 4, 5]))
    decoder = compact.CompactDecoder()
    decoder.apply(compact.encode(before))
    data = compact.encode(after, before)
    decoder.apply(data)
    assert sorted(decoder.poses) == [1, 3, 4, 5]
    truth = compact.CompactDecoder()
    truth.apply(compact.encode(after))
    for index in (4, 5):
        assert np.array_equal(decoder.poses[index].joints, truth.poses[index].joints)
    # Nothing of 1 and 3 changed: two whole records, two gone ones, nothing else.
    whole = compact.RECORD_FIXED.size + 2 + 12 + 5 * 11
    assert len(data) == compact.HEADER.size + 2 * whole + 2 * compact.RECORD_FIXED.size


@pytest.mark.parametrize(
    "data",
    [b"", b"GZRF" + bytes(24), compact.HEADER.pack(b"GZRC", 1, 1, 0, 0, 0, 0.0, 0, 1)],
)
def test_bytes_that_are_not_a_compact_frame_are_refused(data: bytes) -> None:
    with pytest.raises(compact.CompactError):
        compact.CompactDecoder().apply(data)


def test_a_truncated_frame_is_refused_and_never_half_applied() -> None:
    rng = np.random.default_rng(8)
    data = compact.encode(_state(_snapshot(rng, 0, [10, 10])))
    for cut in range(compact.HEADER.size, len(data), 7):
        decoder = compact.CompactDecoder()
        with pytest.raises(compact.CompactError):
            decoder.apply(data[:cut])
        assert decoder.poses == {} and decoder.tick is None


def test_a_stream_encodes_once_per_base_and_keyframes_when_it_must() -> None:
    rng = np.random.default_rng(4)
    snap = _snapshot(rng, compact_streams.KEYFRAME_TICKS - 2, [10] * 4)
    stream = compact_streams.CompactStream()
    stream.push(_state(snap))
    first = stream.current
    key = stream.frame(None)
    assert stream.frame(None) is key and stream.encodings == 1
    snap = _walk(rng, snap, np.ones(4, bool), 0.01)
    stream.push(_state(snap))
    delta = stream.frame(first)
    assert stream.frame(first) is delta and stream.encodings == 2
    assert not compact.HEADER.unpack_from(delta)[2] & compact.FLAG_KEYFRAME
    # A base the stream no longer holds, or one of an earlier keyframe period: a keyframe.
    other = _state(snap)
    assert compact.HEADER.unpack_from(stream.frame(other))[2] & compact.FLAG_KEYFRAME
    previous = stream.current
    stream.push(_state(_walk(rng, snap, np.ones(4, bool), 0.01)))  # tick KEYFRAME_TICKS
    assert compact.HEADER.unpack_from(stream.frame(previous))[2] & compact.FLAG_KEYFRAME
    # A new schema forgets the kept states.
    stream.push(_state(snap, schema=2))
    assert not stream.holds(previous)
    # Memory is bounded: only the last HISTORY states are kept.
    kept = [_state(snap, schema=2) for _ in range(compact_streams.HISTORY + 1)]
    for state in kept:
        stream.push(state)
    assert [stream.holds(s) for s in kept] == [False] + [True] * compact_streams.HISTORY


def _tracking_crowd(moving: int, resting: int, ticks: int) -> list[list[bytes]]:
    """The compact frames (keyframe, then deltas, periodic keyframes) of a crowd of `moving`
    characters gazing at a box that circles them and `resting` ones that do not gaze."""
    world = World(rate=60.0)
    world.set_pawn("box", (0.0, 1.5, 3.0))
    names = [f"m{k}" for k in range(moving)] + [f"r{k}" for k in range(resting)]
    for k, name in enumerate(names):
        world.add_character(name, position=(2.0 * (k % 10), 0.0, -2.0 * (k // 10)))
    for k in range(moving):
        block = '<bml id="b"><gaze id="g" target="box" influence="NECK" start="0" end="99"/></bml>'
        world.submit_bml(block, f"m{k}")
    for _ in range(60):  # settle: the gaze shifts reach the box
        world.tick()
    streams_of = [compact_streams.CompactStream(), compact_streams.CompactStream()]
    parts = [np.arange(moving), np.arange(moving, moving + resting)]
    out: list[list[bytes]] = [[], []]
    for t in range(ticks):
        angle = 2 * math.pi * t / 240  # the box circles at 0.25 turns a second
        world.set_pawn("box", (10 + 8 * math.cos(angle), 1.5, 3 + 8 * math.sin(angle)))
        world.tick()
        snap = world.snapshot()
        for stream, rows, frames in zip(streams_of, parts, out, strict=True):
            base = stream.current
            stream.push(_state(snap, rows))
            frames.append(stream.frame(base))
    return out


def test_byte_budgets_over_a_crowd_tracking_a_moving_target() -> None:
    moving, resting, ticks = 20, 20, 2 * compact_streams.KEYFRAME_TICKS
    frames_moving, frames_resting = _tracking_crowd(moving, resting, ticks)
    per_moving = sum(len(f) - compact.HEADER.size for f in frames_moving) / ticks / moving
    per_resting = sum(len(f) - compact.HEADER.size for f in frames_resting) / ticks / resting
    assert per_moving <= 60.0, per_moving
    assert per_resting <= 4.0, per_resting
    # The tracking characters do move in most frames (the budget is not met by standing still).
    assert per_moving > 20.0
    binary_record = encoding.RECORD_FIXED_BYTES + 16 * 10
    assert per_moving < binary_record / 3


@pytest.mark.parametrize("coords", ["gltf", "unity", "unreal", "godot"])
def test_positions_keep_a_millimetre_in_every_coords_out_to_the_worlds_edge(coords: str) -> None:
    ours = np.array([[MAX_COORDINATE, -MAX_COORDINATE, 0.4], [0.0012, 1.5, -3.25]])
    theirs = coords_mod.position_to(coords, ours)
    snap = Snapshot.from_joints(
        0, 0.0, ("a", "b"), theirs, np.array([[0, 0, 0, 1.0]] * 2), [np.zeros((0, 4))] * 2,
        ((), ()),
    )  # fmt: skip
    code = coords_mod.CODES[coords]
    state = quantization.quantize(0, 0.0, 1, code, np.arange(2), theirs, snap.rotations,
                             snap.stacked, snap.starts)  # fmt: skip
    decoder = compact.CompactDecoder()
    decoder.apply(compact.encode(state))
    for index in (0, 1):
        back = coords_mod.position_from(coords, decoder.poses[index].position)
        assert np.max(np.abs(back - ours[index])) <= quantization.POSITION_STEP / 2 + 1e-9


def test_scan_names_who_a_frame_holds_without_decoding_it() -> None:
    rng = np.random.default_rng(9)
    snap = _snapshot(rng, 0, [10] * 5 + [3])
    before = _state(snap, np.array([0, 1, 2, 5]))
    moved = _walk(rng, snap, np.array([False, True, False, False, False, True]), 0.05)
    after = _state(moved, np.array([1, 2, 3, 5]))
    summary = compact.scan(compact.encode(after, before))
    assert (summary.keyframe, summary.tick, summary.base) == (False, 1, 0)
    assert sorted(summary.present) == [1, 3, 5] and summary.gone == [0]
    assert sorted(compact.scan(compact.encode(after)).present) == [1, 2, 3, 5]
    with pytest.raises(compact.CompactError):
        compact.scan(compact.encode(after)[:-1])


def test_a_part_of_a_state_is_what_quantizing_its_characters_gives() -> None:
    rng = np.random.default_rng(13)
    snap = _snapshot(rng, 0, [10, 0, 3, 10, 7, 0, 10, 1])
    whole = _state(snap)
    for rows in (np.array([0, 2, 3, 7]), np.array([1, 5]), np.array([6]), np.zeros(0, np.intp)):
        part = quantization.select(whole, rows)
        fresh = _state(snap, rows)
        for name in ("rows", "positions", "rotations", "joints", "starts"):
            assert np.array_equal(getattr(part, name), getattr(fresh, name)), name
        delta = compact.encode(part, quantization.select(whole, rows))
        assert delta == compact.encode(fresh, fresh)
        assert compact.encode(part) == compact.encode(fresh)


def test_a_tick_is_quantized_once_per_coords_whatever_the_streams_asking(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    rng = np.random.default_rng(17)
    snap = _snapshot(rng, 0, [10] * 6 + [4] * 2)
    tracker = encoding.SchemaTracker()
    tracker.update(snap)
    calls: list[int] = []
    quantize = quantization.quantize

    def counting(*args: object) -> quantization.QuantizedState:
        calls.append(len(args[4]))  # type: ignore[arg-type]
        return quantize(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(quantization, "quantize", counting)
    encoder = encoding.FrameEncoder(snap, tracker.current)
    # A region's state asked first is quantized for itself: nobody has taken every character.
    first_part = encoder.compact_state("gltf", np.array([1, 4]))
    everyone = encoder.compact_state("gltf", np.arange(8))
    part = encoder.compact_state("gltf", np.array([0, 3, 6, 7]))
    again = encoder.compact_state("gltf", np.arange(8))
    unity = encoder.compact_state("unity", np.array([2, 5]))
    assert calls == [2, 8, 2]
    assert again is everyone
    monkeypatch.setattr(quantization, "quantize", quantize)
    for state, coords in ((first_part, "gltf"), (part, "gltf"), (unity, "unity")):
        fresh = encoding.FrameEncoder(snap, tracker.current).compact_state(coords, state.rows)
        assert compact.encode(state) == compact.encode(fresh)


def test_a_cache_quantizes_anew_only_what_changed_and_gives_the_same_codes(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    rng = np.random.default_rng(19)
    cache = quantization.QuantizeCache()
    q = rng.normal(size=(500, 4))
    assert np.array_equal(cache.quantize_quats("j", q), quantization.quantize_quats(q))
    quantize_quats = quantization.quantize_quats
    quantized: list[int] = []

    def counting(x: np.ndarray) -> np.ndarray:
        quantized.append(len(x))
        return quantize_quats(x)

    for _ in range(5):
        q = q.copy()
        moved = rng.random(len(q)) < 0.3
        q[moved] += rng.normal(scale=1e-3, size=(int(moved.sum()), 4))
        monkeypatch.setattr(quantization, "quantize_quats", counting)
        got = cache.quantize_quats("j", q)
        monkeypatch.setattr(quantization, "quantize_quats", quantize_quats)
        assert quantized.pop() == moved.sum()
        assert np.array_equal(got, quantization.quantize_quats(q))
    # Zeros of either sign compare equal and keep their code: they quantize alike.
    q[3] = (0.0, 0.6, 0.0, 0.8)
    cache.quantize_quats("j", q)
    q[3] = (-0.0, 0.6, -0.0, 0.8)
    assert np.array_equal(cache.quantize_quats("j", q), quantization.quantize_quats(q))
    # A caller changing its array in place after the call does not change what is cached.
    q[:] = _adversarial()[0]
    assert np.array_equal(cache.quantize_quats("j", q), quantization.quantize_quats(q))
    # A refused quaternion leaves the cache as it was; another shape is quantized afresh.
    bad = q.copy()
    bad[7] = math.nan
    with pytest.raises(ValueError, match="finite and non-zero"):
        cache.quantize_quats("j", bad)
    q[7] = _adversarial()[5]
    assert np.array_equal(cache.quantize_quats("j", q), quantization.quantize_quats(q))
    other = rng.normal(size=(40, 4))
    assert np.array_equal(cache.quantize_quats("j", other), quantization.quantize_quats(other))
    # Names are kept apart.
    assert np.array_equal(cache.quantize_quats("r", q[:40]), quantization.quantize_quats(q[:40]))
