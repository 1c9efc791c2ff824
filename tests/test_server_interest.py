"""Compact subscribers and interest management, the server driven in-process, ticks by hand:
keyframes on subscribing, after skipped frames and periodically; one encoding per tick per
shared choice; regions with their enter and leave announcements; the rate cap; a
subscription's cost in what it receives."""

from __future__ import annotations

import itertools
import json
import math
from typing import Any

import numpy as np
import pytest
from test_server_outbox import Sink, _Transport, register_client, settle

from server import compact, compact_streams, encoding, interest, quantization
from server.app import Client, RealizerServer, ServerConfig

GAZE = '<bml id="{id}"><gaze id="g" target="bluebox" start="0" end="99"/></bml>'


def _client(server: RealizerServer, number: int) -> tuple[Client, Sink]:
    sink = Sink()
    sink.transport = _Transport()  # type: ignore[assignment]
    client = register_client(server, number, sink)
    return client, sink


async def _say(server: RealizerServer, client: Client, **message: Any) -> dict[str, Any]:
    """Sends `message`; the client's last reply to it."""
    sink = client.connection
    before = len(sink.sent)  # type: ignore[attr-defined]
    server.handle_text(client, json.dumps(message))
    await settle(server)
    replies = [json.loads(m) for m in sink.sent[before:] if isinstance(m, str)]  # type: ignore[attr-defined]
    return replies[-1] if replies else {}


async def _tick(server: RealizerServer, move: bool = True) -> None:
    """One tick with the box moved (so that gazing characters move), everything sent."""
    if move:
        t = server.world.tick_index
        angle = 2 * math.pi * t / 90
        server.world.set_pawn("bluebox", (0.8 * math.cos(angle), 1.2, 0.75 + math.sin(angle)))
    server.tick()
    await settle(server)


def _messages(sink: Sink, kind: str) -> list[dict[str, Any]]:
    return [
        json.loads(m) for m in sink.sent if isinstance(m, str) and json.loads(m)["type"] == kind
    ]


def _frames(sink: Sink) -> list[bytes]:
    return [m for m in sink.sent if isinstance(m, bytes)]


def _is_key(frame: bytes) -> bool:
    return bool(compact.HEADER.unpack_from(frame)[2] & compact.FLAG_KEYFRAME)


def _tick_of(frame: bytes) -> int:
    return compact.HEADER.unpack_from(frame)[4]


def _assert_same_pose(decoder: compact.CompactDecoder, full: encoding.DecodedFrame) -> None:
    assert decoder.tick == full.tick
    assert sorted(decoder.poses) == sorted(full.joints)
    for index, pose in decoder.poses.items():
        assert np.max(np.abs(pose.position - full.positions[index])) <= 0.0005 + 1e-9
        dots = np.abs(np.sum(pose.joints * full.joints[index], axis=1))
        angles = np.degrees(2 * np.arccos(np.clip(dots, 0.0, 1.0)))
        assert angles.max() <= quantization.QUAT_ERROR_DEG


async def _gazing_server(**config: Any) -> tuple[RealizerServer, Client]:
    server = RealizerServer(ServerConfig(port=0, **config))
    control, _ = _client(server, 1)
    for name in ("Brad", "Rachel"):
        await _say(server, control, type="bml", character=name, bml=GAZE.format(id=name))
    return server, control


async def _close(server: RealizerServer) -> None:
    for client in server.clients.values():
        await client.outbox.close()


async def test_a_compact_subscriber_is_told_how_to_decode_and_sees_the_full_frames_pose() -> None:
    server, _ = await _gazing_server()
    viewer, sink = _client(server, 2)
    reference, full_sink = _client(server, 3)
    assert (await _say(server, viewer, type="subscribe", frames="compact", id=1))["type"] == "ok"
    await _say(server, reference, type="subscribe", frames="binary")
    for _ in range(20):
        await _tick(server)
    [schema] = _messages(sink, "schema")
    assert schema["compact"]["quaternion_error_deg"] == quantization.QUAT_ERROR_DEG
    assert schema["compact"]["magic"] == "GZRC"
    frames, full = _frames(sink), _frames(full_sink)
    assert len(frames) == len(full) == 20
    assert _is_key(frames[0]) and not any(_is_key(f) for f in frames[1:])
    decoder = compact.CompactDecoder()
    for data, reference_data in zip(frames, full, strict=True):
        decoder.apply(data)
        _assert_same_pose(decoder, encoding.decode_binary(reference_data))
    # Deltas are much smaller than the full frame while both characters gaze.
    assert max(len(f) for f in frames[1:]) < len(full[-1]) / 2
    await _close(server)


async def test_a_subscriber_joining_mid_stream_or_skipping_frames_never_shows_a_wrong_pose() -> (
    None
):
    server, _ = await _gazing_server()
    early, early_sink = _client(server, 2)
    reference, full_sink = _client(server, 3)
    await _say(server, early, type="subscribe", frames="compact")
    await _say(server, reference, type="subscribe", frames="binary")
    for _ in range(5):
        await _tick(server)
    late, late_sink = _client(server, 4)
    await _say(server, late, type="subscribe", frames="compact")
    for k in range(40):
        # The early subscriber's socket stays full now and then: frames replaced unsent.
        early.connection.transport.buffered = 1 if k % 7 in (2, 3, 4) else 0  # type: ignore[attr-defined]
        await _tick(server)
    assert early.outbox.frames_dropped > 0
    full = {encoding.decode_binary(f).tick: encoding.decode_binary(f) for f in _frames(full_sink)}
    for sink in (early_sink, late_sink):
        frames = _frames(sink)
        assert _is_key(frames[0])
        decoder = compact.CompactDecoder()
        for data in frames:
            decoder.apply(data)  # a delta on a base it does not hold would raise
            _assert_same_pose(decoder, full[decoder.tick])
    # After skipped frames the early one still gets deltas (against the frame it took last).
    early_frames = _frames(early_sink)
    assert sum(map(_is_key, early_frames)) == 1
    ticks = [_tick_of(f) for f in early_frames]
    assert any(b - a > 1 for a, b in itertools.pairwise(ticks))
    await _close(server)


async def test_a_keyframe_comes_periodically_and_after_a_resubscription() -> None:
    server, _ = await _gazing_server()
    viewer, sink = _client(server, 2)
    await _say(server, viewer, type="subscribe", frames="compact")
    for _ in range(compact_streams.KEYFRAME_TICKS + 5):
        await _tick(server)
    keys = [_tick_of(f) for f in _frames(sink) if _is_key(f)]
    assert keys == [1, compact_streams.KEYFRAME_TICKS]
    await _say(server, viewer, type="subscribe", frames="compact")
    await _tick(server)
    assert _is_key(_frames(sink)[-1])
    await _close(server)


async def test_subscribers_sharing_a_choice_share_one_encoding_per_tick() -> None:
    server, _ = await _gazing_server()
    sinks = []
    for number in range(2, 6):
        client, sink = _client(server, number)
        await _say(server, client, type="subscribe", frames="compact", coords="unity")
        sinks.append(sink)
    await _tick(server)
    assert len(server.router.compact_streams) == 1
    stream = server.router.compact_streams.stream(("unity", None, None))
    assert stream is not None
    for _ in range(10):
        await _tick(server)
    # A keyframe, then one delta a tick: the same bytes to all four.
    assert stream.encodings == 11
    for sink in sinks[1:]:
        assert _frames(sink) == _frames(sinks[0])
    await _close(server)


async def test_the_rate_cap_offers_evenly_spaced_ticks() -> None:
    server, _ = await _gazing_server()
    counts = {}
    for number, rate in ((2, 30.0), (3, 15.0), (4, 60.0), (5, 1000.0)):
        client, sink = _client(server, number)
        await _say(server, client, type="subscribe", frames="compact", max_rate=rate)
        counts[rate] = sink
    for _ in range(24):
        await _tick(server)
    # Ticks 1 to 24: 30 Hz gets ticks 1, 2, 4, ..., 24 (slots 0 to 12), 15 Hz 1, 4, 8, ..., 24.
    assert {rate: len(_frames(s)) for rate, s in counts.items()} == {
        30.0: 13,
        15.0: 7,
        60.0: 24,
        1000.0: 24,
    }
    ticks = [_tick_of(f) for f in _frames(counts[30.0])]
    assert set(np.diff(ticks[1:]).tolist()) == {2}
    # Deltas against the frame two ticks back: still only one keyframe.
    assert sum(map(_is_key, _frames(counts[30.0]))) == 1
    await _close(server)


def test_interest_phase_without_a_cap_is_every_tick() -> None:
    assert [interest.phase(t, 60.0, None) for t in range(4)] == [0, 1, 2, 3]
    assert [interest.phase(t, 60.0, 20.0) for t in range(7)] == [0, 0, 0, 1, 1, 1, 2]


@pytest.mark.parametrize("frames", ["compact", "binary", "json"])
async def test_a_region_streams_whom_it_holds_and_announces_arrivals_and_departures(
    frames: str,
) -> None:
    server, control = await _gazing_server()
    viewer, sink = _client(server, 2)
    sphere = {"center": [0.0, 0.0, 0.0], "radius": 1.0}
    reply = await _say(server, viewer, type="subscribe", frames=frames, region=sphere)
    assert reply["type"] == "ok"
    await _tick(server)
    # Rachel (1.5 m away) walks in, then Brad walks out.
    await _say(server, control, type="character.move", name="Rachel", position=[0.0, 0.0, 0.5])
    await _tick(server)
    await _say(server, control, type="character.move", name="Brad", position=[5.0, 0.0, 0.0])
    await _tick(server)
    await _tick(server)
    enters = [(m["characters"], m["tick"]) for m in _messages(sink, "region.enter")]
    leaves = [(m["characters"], m["tick"]) for m in _messages(sink, "region.leave")]
    assert enters == [(["Brad"], 1), (["Rachel"], 2)]
    assert leaves == [(["Brad"], 3)]
    # Each frame holds exactly the characters in the region at its tick.
    index = {"Brad": 0, "Rachel": 1}
    expected = [{"Brad"}, {"Brad", "Rachel"}, {"Rachel"}, {"Rachel"}]
    if frames == "json":
        shown = [
            set(m["characters"]) for m in (json.loads(x) for x in sink.sent) if m["type"] == "frame"
        ]
    elif frames == "binary":
        shown = [set(encoding.decode_binary(f).joints) for f in _frames(sink)]
        expected = [{index[n] for n in e} for e in expected]
    else:
        decoder, shown = compact.CompactDecoder(), []
        for data in _frames(sink):
            decoder.apply(data)
            shown.append(set(decoder.poses))
        expected = [{index[n] for n in e} for e in expected]
    assert shown == expected
    await _close(server)


async def test_a_box_region_is_in_the_subscribers_coords() -> None:
    server, _control = await _gazing_server()
    viewer, sink = _client(server, 2)
    # Unreal coords are centimetres with X forward: Rachel at glTF z = 1.5 m is x = 150 cm.
    box = {"min": [100.0, -10.0, -10.0], "max": [200.0, 10.0, 10.0]}
    await _say(server, viewer, type="subscribe", frames="compact", coords="unreal", region=box)
    await _tick(server)
    assert [m["characters"] for m in _messages(sink, "region.enter")] == [["Rachel"]]
    await _close(server)


@pytest.mark.parametrize(
    ("region", "says"),
    [
        ({"center": [0, 0, 0], "radius": -1.0}, "radius"),
        ({"min": [0, 0, 0], "max": [1, -1, 1]}, "exceeds max"),
        ({"center": [0, 0, 0], "radius": 1.0, "min": [0, 0, 0]}, "unexpected field"),
        ({"center": [0, 0]}, "region"),
        ({"center": [1e300, 0, 0], "radius": 1.0}, "region"),
        ({"min": [0, 0, 0], "max": [1, 1, 1e10]}, "region"),
    ],
)
async def test_a_bad_region_or_rate_is_refused_with_a_typed_error(
    region: dict[str, Any], says: str
) -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, _ = _client(server, 1)
    reply = await _say(server, client, type="subscribe", frames="compact", region=region, id=7)
    assert reply["type"] == "error" and reply["id"] == 7
    assert reply["code"] in ("invalid_message", "missing_field") and says in reply["message"]
    reply = await _say(server, client, type="subscribe", max_rate=0.0, id=8)
    assert reply["type"] == "error" and "max_rate" in reply["message"]
    await _close(server)


async def test_a_subscriptions_cost_is_in_what_it_receives_not_in_the_crowd() -> None:
    server, control = await _gazing_server(max_characters=400)
    for k in range(300):
        await _say(server, control, type="character.create", name=f"c{k}", position=[3.0 * k, 0, 9])
    small, small_sink = _client(server, 2)
    # Three of the crowd (c0, c1, c2: x = 0, 3, 6 m) in a box.
    box = {"min": [-1.0, -1.0, 8.0], "max": [7.0, 1.0, 10.0]}
    await _say(server, small, type="subscribe", frames="compact", region=box)
    for _ in range(3):
        await _tick(server)
    [key] = [("gltf", None, sub.region) for sub in [small.subscription] if sub is not None]
    stream = server.router.compact_streams.stream(key)
    assert stream is not None and stream.current is not None
    # Quantized, compared and encoded: the three characters in the region only.
    assert stream.current.rows.tolist() == [2, 3, 4]
    assert len(stream.current.joints) == 30
    key_bytes = len(_frames(small_sink)[0])
    record = compact.RECORD_FIXED.size + 2 + 12 + 5 * 11
    assert key_bytes == compact.HEADER.size + 3 * record
    await _close(server)


async def test_a_stream_is_forgotten_once_no_subscription_shares_it() -> None:
    server, _ = await _gazing_server()
    near, _ = _client(server, 2)
    far, _ = _client(server, 3)
    await _say(server, near, type="subscribe", frames="compact")
    await _say(server, far, type="subscribe", frames="compact", coords="unity", max_rate=1.0)
    for _ in range(3):
        await _tick(server)
    assert len(server.router.compact_streams) == 2  # the rate-capped one's kept between its frames
    await _say(server, far, type="subscribe", frames="json")
    await _tick(server)
    assert len(server.router.compact_streams) == 1
    await _say(server, near, type="unsubscribe")
    await _tick(server)
    await _say(server, far, type="unsubscribe")
    await _tick(server)
    assert len(server.router.compact_streams) == 0
    await _close(server)


def test_a_region_holds_its_boundary_and_refuses_to_be_both_or_neither() -> None:
    sphere = interest.Region(center=(0.0, 0.0, 0.0), radius=2.0)
    box = interest.Region(low=(0.0, 0.0, 0.0), high=(1.0, 1.0, 1.0))
    points = np.array([[2.0, 0.0, 0.0], [2.0, 0.1, 0.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.01]])
    assert sphere.contains(points).tolist() == [True, False, True, True]
    assert box.contains(points).tolist() == [False, False, True, False]
    for bad in (
        {},
        {"center": (0.0, 0.0, 0.0), "low": (0.0, 0.0, 0.0), "high": (1.0, 1.0, 1.0)},
        {"low": (0.0, 0.0, 0.0)},
        {"low": (0.0, 2.0, 0.0), "high": (1.0, 1.0, 1.0)},
        {"center": (0.0, 0.0, 0.0), "radius": -1.0},
    ):
        with pytest.raises(ValueError, match="region"):
            interest.Region(**bad)  # type: ignore[arg-type]
