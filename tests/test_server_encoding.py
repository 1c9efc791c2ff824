"""Frame encoding (JSON and binary, per coords and subset) and the schema."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_realizer_frames import assert_reference_text

from realizer.frames import frame_dict
from realizer.snapshot import Snapshot
from realizer.world import World
from server import coords, encoding


def _snapshot(tick: int = 7) -> Snapshot:
    rng = np.random.default_rng(tick)
    joints = (
        Rotation.random(3, random_state=rng).as_quat(),
        Rotation.random(5, random_state=rng).as_quat(),
        Rotation.random(3, random_state=rng).as_quat(),
    )
    return Snapshot.from_joints(
        tick=tick,
        time=tick / 60,
        characters=("Brad", "Rachel", "Utah"),
        positions=rng.normal(size=(3, 3)),
        rotations=Rotation.random(3, random_state=rng).as_quat(),
        joints=joints,
        joint_names=(("a", "b", "c"), ("a", "b", "c", "d", "e"), ("a", "b", "c")),
    )


def _encoder(snap: Snapshot) -> encoding.FrameEncoder:
    tracker = encoding.SchemaTracker()
    tracker.update(snap)
    return encoding.FrameEncoder(snap, tracker.current)


@pytest.mark.parametrize("engine", ["gltf", "unity", "unreal", "godot"])
def test_binary_frame_round_trips_every_character(engine: str) -> None:
    snap = _snapshot()
    data = _encoder(snap).binary_frame(engine, None)
    frame = encoding.decode_binary(data)
    assert (frame.tick, frame.schema, frame.coords) == (7, 1, coords.CODES[engine])
    assert frame.time == pytest.approx(7 / 60)
    assert sorted(frame.joints) == [0, 1, 2]
    expected_size = encoding.HEADER.size + sum(32 + 16 * len(j) for j in snap.joints)
    assert len(data) == expected_size
    for i in range(3):
        want = coords.quat_to(engine, snap.joints[i])
        assert np.allclose(frame.joints[i], want, atol=1e-6)
        assert np.allclose(frame.positions[i], coords.position_to(engine, snap.positions[i]))
        assert np.allclose(frame.rotations[i], coords.quat_to(engine, snap.rotations[i]))


def test_binary_header_is_byte_exact() -> None:
    data = _encoder(_snapshot(tick=300)).binary_frame("unreal", frozenset({"Rachel"}))
    assert data[:4] == b"GZRF"
    assert int.from_bytes(data[4:6], "little") == 1  # version
    assert int.from_bytes(data[6:8], "little") == 2  # coords code of unreal
    assert int.from_bytes(data[8:12], "little") == 300
    assert np.frombuffer(data[12:20], "<f8")[0] == pytest.approx(5.0)
    assert int.from_bytes(data[22:24], "little") == 1  # one character
    assert int.from_bytes(data[24:26], "little") == 1  # Rachel's index in the schema
    assert int.from_bytes(data[26:28], "little") == 5  # her joint count
    assert len(data) == 24 + 32 + 16 * 5


def test_a_subset_of_scattered_characters_holds_the_same_records_as_the_full_frame() -> None:
    # Brad and Utah share a joint count but are not consecutive rows: the gathering path.
    encoder = _encoder(_snapshot())
    full = encoding.decode_binary(encoder.binary_frame("unity", None))
    part = encoding.decode_binary(encoder.binary_frame("unity", frozenset({"Brad", "Utah"})))
    assert sorted(part.joints) == [0, 2]
    for i in (0, 2):
        assert np.array_equal(part.joints[i], full.joints[i])
        assert np.array_equal(part.positions[i], full.positions[i])
        assert np.array_equal(part.rotations[i], full.rotations[i])


def test_json_frame_holds_local_rotations_by_joint_name() -> None:
    snap = _snapshot()
    frame = json.loads(_encoder(snap).json_frame("unity", frozenset({"Utah", "Nobody"})))
    assert frame["type"] == "frame" and frame["tick"] == 7
    assert list(frame["characters"]) == ["Utah"]
    utah = frame["characters"]["Utah"]
    assert list(utah["joints"]) == ["a", "b", "c"]
    assert np.allclose(utah["joints"]["b"], coords.quat_to("unity", snap.joints[2][1]), atol=1e-6)
    assert np.allclose(utah["position"], coords.position_to("unity", snap.positions[2]), atol=1e-6)


def test_gltf_json_frame_is_the_offline_renderer_line() -> None:
    snap = _snapshot()
    line = json.dumps(frame_dict(snap), separators=(",", ":"))
    assert _encoder(snap).json_frame("gltf", None) == line


@pytest.mark.parametrize("engine", list(coords.CODES))
def test_json_frames_are_the_reference_frame_of_the_converted_pose(engine: str) -> None:
    world = World()
    world.set_pawn("box", (-0.4, 1.5, 1.2))
    for k in range(5):
        # Unreal's centimetres give positions of four integer digits.
        world.add_character(f"c{k}", ("humanoid", "smartbody")[k % 2], position=(9.5 * k, 0, k))
        world.submit_bml(
            f'<bml id="b{k}"><gaze id="g" target="box" influence="BACK" start="0" end="5"/></bml>',
            f"c{k}",
        )
    for _ in range(15):
        world.tick()
    snap = world.snapshot()
    converted = Snapshot(
        snap.tick,
        snap.time,
        snap.characters,
        coords.position_to(engine, snap.positions),
        coords.quat_to(engine, snap.rotations),
        coords.quat_to(engine, snap.stacked),
        snap.starts,
        snap.joint_names,
        snap.channels,
    )
    encoder = _encoder(snap)
    for names in (None, frozenset({"c4", "c1"}), frozenset({"c2", "Nobody"}), frozenset()):
        assert_reference_text(encoder.json_frame(engine, names), converted, names)


def test_each_encoding_is_built_once_per_tick() -> None:
    enc = _encoder(_snapshot())
    assert enc.binary_frame("gltf", None) is enc.binary_frame("gltf", None)
    assert enc.json_frame("gltf", None) is enc.json_frame("gltf", None)
    assert enc.binary_frame("gltf", None) != enc.binary_frame("unity", None)


def test_schema_changes_only_when_tables_change() -> None:
    tracker = encoding.SchemaTracker()
    tracker.update(_snapshot(1))
    first = tracker.current
    tracker.update(_snapshot(2))
    # The same object, not an equal one: the server tells a client's schema is current by identity.
    assert tracker.current is first
    message = json.loads(first.message())
    assert message["schema"] == 1
    assert message["joint_sets"] == [["a", "b", "c"], ["a", "b", "c", "d", "e"]]
    assert [c["joints"] for c in message["characters"]] == [0, 1, 0]
    fewer = _snapshot(3)
    object.__setattr__(fewer, "characters", ("Brad", "Rachel", "Zed"))
    tracker.update(fewer)
    assert tracker.current.number == 2 and tracker.current.characters == ("Brad", "Rachel", "Zed")


def test_decode_rejects_what_is_not_a_frame() -> None:
    with pytest.raises(ValueError, match="too short"):
        encoding.decode_binary(b"GZRF")
    with pytest.raises(ValueError, match="not a gaze-realizer binary frame"):
        encoding.decode_binary(b"XXXX" + bytes(20))
