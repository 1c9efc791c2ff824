"""The server driven in-process, ticks by hand: what each client is sent (schemas, frames,
feedback), what is counted, what is refused, and how much encoding a tick does."""

from __future__ import annotations

import asyncio
import json
import logging
from typing import Any

import numpy as np
import pytest
from test_server_outbox import Sink, register_client, settle

from realizer.errors import WorldError
from realizer.feedback import Feedback
from realizer.world import World
from server import encoding, outbox
from server.app import Client, RealizerServer, ServerConfig

GAZE = '<bml id="{id}"><gaze id="g" target="bluebox" start="0" end="{end}"/></bml>'


def _client(server: RealizerServer, number: int, **outbox: Any) -> tuple[Client, Sink]:
    client = register_client(server, number, **outbox)
    return client, client.connection


def _say(server: RealizerServer, client: Client, **message: Any) -> None:
    server.handle_text(client, json.dumps(message))


def _json(sink: Sink, kind: str) -> list[dict[str, Any]]:
    out = []
    for m in sink.sent:
        if isinstance(m, str) and json.loads(m).get("type") == kind:
            out.append(json.loads(m))
    return out


def _kinds(sink: Sink) -> list[str]:
    """What a client was sent in order: "binary" for a binary frame, else the message type."""
    return ["binary" if isinstance(m, bytes) else json.loads(m)["type"] for m in sink.sent]


async def _close(server: RealizerServer) -> None:
    for client in server.clients.values():
        await client.outbox.close()


# ---------------------------------------------------------------- schema


async def _tick(server: RealizerServer) -> None:
    """One tick, and everything it queued sent."""
    server.tick()
    await settle(server)


async def test_a_binary_subscriber_gets_one_schema_and_it_is_that_of_its_frames(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server, 1)
    snapshots = _count_calls(monkeypatch, server.world, "snapshot")
    await _tick(server)
    # Characters change while nobody streams, so no snapshot brings the schema up to date.
    _say(server, client, type="character.create", name="Late", skeleton="humanoid")
    await _tick(server)
    assert snapshots == []
    _say(server, client, type="subscribe", frames="binary")
    await _tick(server)
    await _tick(server)
    assert len(snapshots) == 2
    assert _kinds(sink) == ["ok", "ok", "schema", "binary", "binary"]
    [schema] = _json(sink, "schema")
    assert [c["name"] for c in schema["characters"]] == ["Brad", "Rachel", "Late"]
    for data in sink.sent[3:]:
        frame = encoding.decode_binary(data)  # type: ignore[arg-type]
        assert frame.schema == schema["schema"] and sorted(frame.joints) == [0, 1, 2]
        assert frame.joints[2].shape == (8, 4)  # Late's humanoid joints
    await _close(server)


async def test_a_later_subscriber_gets_the_current_schema_and_both_get_each_new_one_once() -> None:
    server = RealizerServer(ServerConfig(port=0))
    first, first_sink = _client(server, 1)
    second, second_sink = _client(server, 2)
    _say(server, first, type="subscribe", frames="binary")
    await _tick(server)
    _say(server, first, type="character.create", name="Utah", skeleton="humanoid")
    _say(server, second, type="subscribe", frames="binary", coords="unity")
    await _tick(server)
    await _tick(server)
    _say(server, first, type="character.remove", name="Rachel")
    await _tick(server)
    once, change = ["schema", "binary"], ["ok", "schema", "binary"]
    assert _kinds(first_sink) == ["ok", *once, *change, "binary", *change]
    assert _kinds(second_sink) == ["ok", *once, "binary", *once]
    names = [[c["name"] for c in s["characters"]] for s in _json(second_sink, "schema")]
    assert names == [["Brad", "Rachel", "Utah"], ["Brad", "Utah"]]
    assert _json(second_sink, "schema") == _json(first_sink, "schema")[1:]
    await _close(server)


async def test_subscribing_again_starts_with_the_schema_again() -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server, 1)
    _say(server, client, type="subscribe", frames="binary")
    await _tick(server)
    _say(server, client, type="subscribe", frames="binary", characters=["Brad"])
    await _tick(server)
    assert _kinds(sink) == ["ok", "schema", "binary", "ok", "schema", "binary"]
    assert len({s["schema"] for s in _json(sink, "schema")}) == 1
    await _close(server)


# ---------------------------------------------------------------- dropped clients


class _Blocked:
    """A connection whose sends never return: messages pile up in its outbox."""

    class _Transport:
        def abort(self) -> None:
            pass

        def get_write_buffer_size(self) -> int:
            return 0

        def get_extra_info(self, name: str) -> Any:
            return None

    def __init__(self) -> None:
        self.transport = self._Transport()

    async def send(self, message: str | bytes) -> None:
        await asyncio.Event().wait()


def _drop_warnings(caplog: pytest.LogCaptureFixture) -> list[str]:
    return [
        r.getMessage()
        for r in caplog.records
        if r.name == "gaze_realizer.server" and r.levelno == logging.WARNING
    ]


async def test_a_client_with_too_many_waiting_messages_counts_as_dropped(
    caplog: pytest.LogCaptureFixture,
) -> None:
    server = RealizerServer(ServerConfig(port=0))
    conn = _Blocked()
    client = Client(3, conn, outbox.Outbox(conn, max_pending=3), authenticated=True)  # type: ignore[arg-type]
    server.register(client)
    with caplog.at_level(logging.WARNING, logger="gaze_realizer.server"):
        for _ in range(5):
            _say(server, client, type="scene")
    assert client.outbox.closed and "more than 3 messages" in (client.outbox.dropped_reason or "")
    assert server.health()["dropped_clients"] == 1
    assert _drop_warnings(caplog) == ["client 3 dropped: more than 3 messages waiting to be sent"]
    await client.outbox.close()


async def test_a_stuck_client_counts_once_and_is_logged_once_by_its_number(
    caplog: pytest.LogCaptureFixture,
) -> None:
    server = RealizerServer(ServerConfig(port=0))
    now = [0.0]
    conn = _Blocked()
    box = outbox.Outbox(conn, stuck_seconds=1.0, clock=lambda: now[0])
    client = Client(7, conn, box, authenticated=True)  # type: ignore[arg-type]
    server.register(client)
    _say(server, client, type="scene")
    await asyncio.sleep(0)  # its sender is now blocked in send
    with caplog.at_level(logging.WARNING, logger="gaze_realizer.server"):
        for _ in range(13):  # a tick every 0.1 s: blocked 1.2 s, then one more tick
            now[0] += 0.1
            server.tick()
    assert box.closed and server.health()["dropped_clients"] == 1
    assert _drop_warnings(caplog) == [
        "client 7 dropped: not reading: a send stayed blocked for over 1 s"
    ]
    await box.close()


class _Gated(Sink):
    """A connection whose sends wait until `gate` is set: it holds a shutdown in its flush."""

    def __init__(self) -> None:
        super().__init__()
        self.gate = asyncio.Event()

    async def send(self, message: str | bytes) -> None:
        await self.gate.wait()
        await super().send(message)


@pytest.mark.parametrize("style", ["json", "vh"])
async def test_a_block_submitted_while_shutting_down_ends_interrupted(style: str) -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server, 1)
    slow = _Gated()
    other = Client(2, slow, outbox.Outbox(slow), authenticated=True)  # type: ignore[arg-type]
    server.register(other)
    other.send_json({"type": "note"})  # something to flush, so the shutdown waits on it
    stopping = asyncio.create_task(server.stop())
    await asyncio.sleep(0)  # it runs up to the flush, which waits on the gated client
    assert server._stopped and not stopping.done()
    if style == "json":
        _say(server, client, type="bml", id=1, character="Brad", bml=GAZE.format(id="late", end=9))
    else:
        server.handle_text(client, "vrSpeak Brad user late " + GAZE.format(id="late", end=9))
    await client.outbox.flush()
    slow.gate.set()
    await stopping
    if style == "json":
        assert _kinds(sink) == ["ok", "feedback"]
        [end] = _json(sink, "feedback")
        assert end["kind"] == "block_end" and end["status"] == "interrupted"
    else:
        assert sink.sent == ["vrAgentBML Brad late end interrupted"]


APPENDED = (
    '<bml id="{id}" composition="APPEND"><gaze id="g" target="bluebox" start="0" end="1"/></bml>'
)


async def test_shutdown_ends_blocks_in_the_order_they_were_planned() -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server, 1)
    vh, vh_sink = _client(server, 2)
    watcher, watched = _client(server, 3)
    _say(server, watcher, type="subscribe", frames="none")
    for name in ("Brad", "Rachel"):
        _say(server, client, type="bml", character=name, bml=GAZE.format(id=f"{name}1", end=9))
    server.handle_text(vh, "vrSpeak Brad user vh1 " + GAZE.format(id="vh1", end=9))
    server.tick()
    # Queued behind the running blocks, submitted since the last tick (not admitted yet).
    for name in ("Brad", "Rachel"):
        _say(server, client, type="bml", character=name, bml=APPENDED.format(id=f"{name}2"))
    server.handle_text(vh, "vrSpeak Brad user vh2 " + APPENDED.format(id="vh2"))
    await server.stop()
    planned = ["Brad1", "vh1", "Brad2", "vh2", "Rachel1", "Rachel2"]

    def ends(box: Sink) -> list[tuple[str, str, str]]:
        fb = _json(box, "feedback")
        return [(f["character"], f["block"], f["status"]) for f in fb if f["kind"] == "block_end"]

    want = [("Rachel" if b.startswith("Rachel") else "Brad", b, "interrupted") for b in planned]
    assert ends(watched) == want
    assert ends(sink) == [w for w in want if not w[1].startswith("vh")]
    assert vh_sink.sent == [
        "vrAgentBML Brad vh1 start",
        "vrAgentBML Brad vh1 end interrupted",
        "vrAgentBML Brad vh2 end interrupted",
    ]


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize("character", ["Brad", None])
async def test_bml_with_a_lone_surrogate_is_invalid_bml_saying_so(character: str | None) -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server, 1)
    bml = '<bml id="b" characterId="Brad"><gaze id="g" target="blue\ud800box"/></bml>'
    message = {"type": "bml", "id": 7, "bml": bml}
    if character:
        message["character"] = character
    _say(server, client, **message)
    await settle(server)
    [error] = _json(sink, "error")
    assert error["id"] == 7 and error["code"] == "bad_bml"
    assert "lone surrogate U+D800" in error["message"]
    assert f"character {bml.index(chr(0xD800)) + 1}" in error["message"]
    if character:  # a named character is told of the refused document, as for any bad BML
        [warning] = _json(sink, "feedback")
        assert warning["kind"] == "warning" and "U+D800" in warning["xml"]
    await _close(server)


async def test_a_vrexpress_line_whose_act_is_not_xml_is_answered_in_vh_form() -> None:
    # The header is read once, by vhmsg; what follows it is the NVBG rules' to refuse.
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server, 1)
    server.handle_text(client, "vrExpress Rachel Brad m1 hello")
    await settle(server)
    [reply] = sink.sent
    assert reply.startswith("vrAgentBML Rachel m1 end error the request is not usable XML")
    # The same line in an nvbg message is read the same way and refused in the same words.
    _say(server, client, type="nvbg", id=7, xml="vrExpress Rachel Brad m1 hello")
    await settle(server)
    error = json.loads(sink.sent[-1])
    assert (error["type"], error["code"], error["id"]) == ("error", "bad_nvbg", 7)
    assert reply.endswith(error["message"])
    _say(server, client, type="nvbg", id=8, xml="vrExpress Rachel <act/>")
    await settle(server)
    assert json.loads(sink.sent[-1])["message"].startswith("expected 'vrExpress <agent>")
    await _close(server)


@pytest.mark.parametrize("coords", ["gltf", "unity", "unreal"])
async def test_rotations_are_judged_by_the_worlds_threshold(coords: str) -> None:
    server = RealizerServer(ServerConfig(port=0, demo=False))
    client, sink = _client(server, 1)
    near_unit, degenerate = [0.0, 0.0, 0.0, 1.0 + 1e-7], [0.0, 0.0, 0.0, 5e-7]
    _say(server, client, type="character.create", id=1, name="A", rotation=near_unit, coords=coords)
    _say(
        server,
        client,
        type="pawn.set",
        id=2,
        name="p",
        position=[0, 1, 1],
        rotation=degenerate,
        coords=coords,
    )
    await settle(server)
    ok, error = json.loads(sink.sent[0]), json.loads(sink.sent[1])
    assert ok == {"type": "ok", "id": 1, "character": "A"}
    assert error["code"] == "bad_value" and "rotation of pawn p" in error["message"]
    world = World()
    world.add_character("A", "humanoid", rotation=near_unit)
    with pytest.raises(WorldError, match="unit quaternion"):
        world.set_pawn("p", (0.0, 0.0, 0.0), degenerate)
    await _close(server)


@pytest.mark.parametrize("coords", ["gltf", "unity"])
async def test_a_rotation_of_huge_components_keeps_its_direction(coords: str) -> None:
    # Their squares overflow: normalized as given they made the zero quaternion, streamed as is.
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server, 1)
    huge = [1e308, 0.0, 0.0, 1e308]  # a half turn about x: the same in glTF and Unity
    _say(server, client, type="character.move", id=1, name="Brad", rotation=huge, coords=coords)
    _say(server, client, type="pose.set", id=2, character="Brad", joints={"spine1": huge})
    await settle(server)
    assert [json.loads(m)["type"] for m in sink.sent] == ["ok", "ok"]
    half = np.sqrt(0.5)
    [brad] = [c for c in server.world.scene()["characters"] if c["name"] == "Brad"]
    np.testing.assert_allclose(brad["rotation"], [half, 0.0, 0.0, half])
    server.world.tick()  # the snapshot holds the pose of the last tick
    snapshot = server.world.snapshot()
    row = snapshot.starts[snapshot.characters.index("Brad")]
    spine1 = row + server.world.skeleton("Brad").index("spine1")
    np.testing.assert_allclose(snapshot.stacked[spine1], [half, 0.0, 0.0, half], atol=1e-6)
    await _close(server)


# ---------------------------------------------------------------- work per tick


def _count_calls(monkeypatch: pytest.MonkeyPatch, owner: object, name: str) -> list[int]:
    """Wraps `owner.name` to count its calls; the list's length is the count."""
    calls: list[int] = []
    wrapped = getattr(owner, name)

    def counting(*args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        return wrapped(*args, **kwargs)

    monkeypatch.setattr(owner, name, counting)
    return calls


async def test_a_catch_up_burst_encodes_one_frame_but_sends_every_ticks_feedback(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    server = RealizerServer(ServerConfig(port=0))
    control, control_sink = _client(server, 1)
    watcher, watcher_sink = _client(server, 2)
    _say(server, watcher, type="subscribe", frames="binary")
    snapshots = _count_calls(monkeypatch, server.world, "snapshot")
    encodes = _count_calls(monkeypatch, encoding.FrameEncoder, "_encode_binary")
    # A block that starts and ends within the burst: 0.05 s is 3 ticks at 60 Hz.
    _say(server, control, type="bml", character="Brad", bml=GAZE.format(id="quick", end=0.05))
    tick = server.world.tick_index
    server.run_ticks(4)
    await settle(server)
    assert server.world.tick_index == tick + 4
    assert len(snapshots) == 1 and len(encodes) == 1
    [frame] = [encoding.decode_binary(m) for m in watcher_sink.sent if isinstance(m, bytes)]
    assert frame.tick == tick + 4
    for sink in (control_sink, watcher_sink):  # the submitter, and a follower of Brad
        kinds = [(f["kind"], f["block"]) for f in _json(sink, "feedback")]
        assert ("block_start", "quick") in kinds and ("block_end", "quick") in kinds
    assert server.health()["tick_ms"]["samples"] == 4
    server.run_ticks(1)  # a tick on time still streams its frame
    await settle(server)
    assert len(encodes) == 2
    await _close(server)


async def test_json_frames_are_encoded_once_per_convention_group(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    server = RealizerServer(ServerConfig(port=0))
    dumps = _count_calls(monkeypatch, encoding, "frame_json")
    sinks = []
    for number, coords in enumerate(["gltf", "gltf", "godot", "unity", "unity", "gltf"], 1):
        client, sink = _client(server, number)
        _say(server, client, type="subscribe", frames="json", coords=coords)
        sinks.append(sink)
    server.tick()
    await settle(server)
    assert len(dumps) == 2  # gltf and godot share one text, unity has its own
    frames = [[m for m in sink.sent if '"type":"frame"' in m] for sink in sinks]
    assert all(len(f) == 1 for f in frames)
    assert frames[0] == frames[1] == frames[2] == frames[5] != frames[3] == frames[4]
    await _close(server)


def _feedback(character: str, block: str) -> Feedback:
    return Feedback(character, f"<blockProgress id='{block}:start'/>", "block_start", block)


class _CountingScans(dict):
    """The server's client table, counting the walks over every client."""

    scans = 0

    def values(self):  # type: ignore[no-untyped-def]
        self.scans += 1
        return super().values()


async def test_feedback_goes_to_the_followers_of_its_character_only() -> None:
    server = RealizerServer(ServerConfig(port=0))
    clients = {n: _client(server, n) for n in range(1, 7)}
    subscriptions: dict[int, dict[str, Any]] = {
        1: {"characters": ["Brad"]},
        2: {"characters": ["Rachel"]},
        3: {"characters": "*"},
        4: {"characters": ["Brad", "Rachel"], "feedback": False},
        5: {"characters": ["Brad", "Rachel"]},
        6: {"characters": ["Brad"]},
    }
    for n, sub in subscriptions.items():
        _say(server, clients[n][0], type="subscribe", frames="none", **sub)
    _say(server, clients[6][0], type="subscribe", frames="none", characters=["Rachel"])
    _say(server, clients[5][0], type="unsubscribe")
    server.clients = _CountingScans(server.clients)
    server.router.route([_feedback("Brad", "b1"), _feedback("Rachel", "r1")])
    assert server.clients.scans == 0  # the followers are looked up, not searched for
    await settle(server)
    told = {n: [f["block"] for f in _json(sink, "feedback")] for n, (_, sink) in clients.items()}
    assert told == {1: ["b1"], 2: ["r1"], 3: ["b1", "r1"], 4: [], 5: [], 6: ["r1"]}
    await _close(server)


async def test_a_follower_that_submitted_the_block_is_told_once() -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server, 1)
    _say(server, client, type="subscribe", frames="none", characters=["Brad"])
    _say(server, client, type="bml", character="Brad", bml=GAZE.format(id="mine", end=0.05))
    for _ in range(6):
        server.tick()
    await settle(server)
    kinds = [f["kind"] for f in _json(sink, "feedback") if f["block"] == "mine"]
    assert kinds.count("block_start") == 1 and kinds.count("block_end") == 1
    await _close(server)


async def test_no_frame_showing_a_removed_character_follows_the_notice() -> None:
    server = RealizerServer(ServerConfig(port=0))
    client = register_client(server, 1)
    subscribe = {"type": "subscribe", "id": 1, "characters": ["Brad"], "frames": "json"}
    server.handle_text(client, json.dumps(subscribe))
    await settle(server)
    server.tick()  # a frame showing Brad waits to be sent
    server.handle_text(client, json.dumps({"type": "character.remove", "id": 2, "name": "Brad"}))
    await settle(server)
    seen = [json.loads(m) for m in client.connection.sent]
    told = next(k for k, m in enumerate(seen) if m["type"] == "character.removed")
    assert not any("Brad" in m["characters"] for m in seen[told:] if m["type"] == "frame")
    assert client.outbox.frames_dropped == 1  # the withdrawn one, counted as dropped
