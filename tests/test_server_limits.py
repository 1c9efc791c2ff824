"""The wire's limits (server.limits) and the world's as the service applies them: each refused
with a typed error naming it, and the other clients served meanwhile."""

from __future__ import annotations

import argparse
import asyncio
import json
from typing import Any

import pytest
from test_integration_harness import Peer, running_server, url_of
from test_realizer_limits import chain_skeleton
from test_server_outbox import Sink

from realizer.limits import MAX_JOINTS_WIRE, Limits
from server import app, protocol
from server.app import Client, RealizerServer, ServerConfig
from server.limits import TokenBucket
from server.outbox import Outbox
from server.protocol import MAX_JSON_VALUES


def _client(server: RealizerServer, number: int = 1) -> tuple[Client, Sink]:
    sink = Sink()
    client = Client(number, sink, Outbox(sink), authenticated=True)  # type: ignore[arg-type]
    server.clients[number] = client
    return client, sink


async def _replies(client: Client, sink: Sink) -> list[dict[str, Any]]:
    await client.outbox.flush()
    return [json.loads(m) for m in sink.sent if isinstance(m, str) and m.startswith("{")]


def test_a_bucket_gives_its_rate_on_average_and_its_burst_at_once() -> None:
    bucket = TokenBucket(10, 5, now=0.0)
    assert sum(bucket.take(1, 0.0) for _ in range(20)) == 5
    assert not bucket.take(1, 0.0)  # empty
    assert bucket.take(1, 0.05)  # half a token back: enough to go, the rest owed
    assert not bucket.take(1, 0.1)  # the debt paid off, nothing over
    assert bucket.take(1, 0.2)
    assert sum(bucket.take(1, 100.0) for _ in range(20)) == 5  # refilled to the burst only
    big = TokenBucket(10, 5, now=0.0)
    assert big.take(50, 0.0)  # one amount past the burst goes, then is paid for
    assert not big.ready(4.0) and big.ready(4.6)


async def test_messages_over_the_rate_are_dropped_and_told_once_a_second() -> None:
    server = RealizerServer(ServerConfig(port=0, max_messages_per_second=50))
    client, sink = _client(server)
    other, other_sink = _client(server, 2)
    for _ in range(120):
        server.handle_text(client, '{"type":"hello","id":1}', arrived=10.0)
    server.handle_text(other, '{"type":"hello","id":2}', arrived=10.0)
    replies = await _replies(client, sink)
    assert sum(r["type"] == "ok" for r in replies) == 50
    [notice] = [r for r in replies if r["type"] == "error"]
    assert notice["code"] == "rate_limited"
    assert "50 messages a second" in notice["message"] and "1 message(s)" in notice["message"]
    assert (await _replies(other, other_sink))[-1] == {"type": "ok", "id": 2, "protocol": 1}
    # A second on: the bucket has refilled and the next notice counts the drops since.
    server.handle_text(client, '{"type":"hello","id":3}', arrived=11.0)
    replies = await _replies(client, sink)
    assert replies[-1]["type"] == "ok"
    for _ in range(60):
        server.handle_text(client, '{"type":"hello","id":4}', arrived=11.0)
    notices = [r for r in await _replies(client, sink) if r["type"] == "error"]
    assert len(notices) == 2 and "70 message(s)" in notices[1]["message"]
    await client.outbox.close()
    await other.outbox.close()


async def test_bulk_replies_a_client_has_not_made_room_for_are_refused() -> None:
    server = RealizerServer(ServerConfig(port=0, max_reply_bytes_per_second=2000))
    for k in range(30):
        server.world.set_pawn(f"pawn{k}", (0.0, 1.0, float(k)))
    client, sink = _client(server)
    for k in range(50):  # a client that sends and never reads
        server.handle_text(client, json.dumps({"type": "scene", "id": k}), arrived=5.0)
    replies = await _replies(client, sink)
    scenes = [r for r in replies if r["type"] == "scene"]
    refused = [r for r in replies if r["type"] == "error"]
    assert len(scenes) == 1 and len(json.dumps(scenes[0])) > 2000  # one, past the burst
    assert len(refused) == 49 and {r["code"] for r in refused} == {"rate_limited"}
    assert "max_reply_bytes_per_second" in refused[0]["message"]
    # The bytes a flood made the server queue: the one reply, and short refusals.
    queued = sum(len(m) for m in sink.sent)
    assert queued < len(json.dumps(scenes[0])) + 49 * 300
    # Paid for by waiting: room again once the rate has covered the reply.
    wait = len(json.dumps(scenes[0])) / 2000 + 0.1
    server.handle_text(client, '{"type":"skeleton","character":"Brad","id":"s"}', arrived=5 + wait)
    assert (await _replies(client, sink))[-1]["type"] == "skeleton"
    await client.outbox.close()


async def test_the_world_limits_come_back_as_limit_errors_naming_them() -> None:
    config = ServerConfig(port=0, max_joints=30, max_pawns=2, max_blocks=2)
    server = RealizerServer(config)
    client, sink = _client(server)
    create = {"type": "character.create", "name": "Long", "skeleton": chain_skeleton(40)}
    server.handle_text(client, json.dumps({**create, "id": "c"}))
    # In other coords the skeleton is read (to convert it) only after the count is checked.
    server.handle_text(client, json.dumps({**create, "id": "u", "coords": "unity"}))
    server.handle_text(client, '{"type":"pawn.set","name":"cup","position":[0,1,1],"id":"p1"}')
    server.handle_text(client, '{"type":"pawn.set","name":"mug","position":[0,1,1],"id":"p2"}')
    for k in range(3):
        bml = f"<bml id='b{k}'><wait id='w' duration='1'/></bml>"
        server.handle_text(client, json.dumps({"type": "bml", "character": "Brad", "bml": bml}))
    replies = await _replies(client, sink)
    errors = {r.get("id"): r for r in replies if r["type"] == "error"}
    assert errors["c"]["code"] == errors["u"]["code"] == "limit"
    assert "max_joints" in errors["c"]["message"] and "42" in errors["c"]["message"]
    assert errors["p2"]["code"] == "limit" and "max_pawns" in errors["p2"]["message"]
    [blocks] = [r for r in replies if r["type"] == "error" and r.get("id") is None]
    assert blocks["code"] == "limit" and "max_blocks" in blocks["message"]
    assert [r["block"] for r in replies if r["type"] == "ok" and "block" in r] == ["b0", "b1"]
    await client.outbox.close()


async def test_a_pose_naming_more_joints_than_the_skeleton_is_refused_before_converting() -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server)
    joints = {f"j{k}": [0, 0, 0, 1] for k in range(50)}
    message = {"type": "pose.set", "character": "Brad", "joints": joints, "coords": "unity"}
    server.handle_text(client, json.dumps({**message, "id": 1}))
    [reply] = await _replies(client, sink)
    assert reply["code"] == "bad_value" and "50 joints; Brad has 10" in reply["message"]
    await client.outbox.close()


@pytest.mark.parametrize(
    ("text", "code", "words"),
    [
        ("[" * 50_000 + "]" * 50_000, "bad_json", "nested too deeply"),
        ('{"type":"hello","protocol":' + "9" * 5000 + "}", "bad_json", "digits"),
        ("vrExpress Brad all m\x01 <act><bml/></act>", "bad_message", "msgId"),
        ("vrSpeak Br\x00ad all m1 <bml/>", "bad_message", "agent"),
        ("vrAgentBML Brad m\x07 request <bml/>", "bad_message", "control"),
        ('{"type":"pawn.set","name":"c\\u0001p","position":[0,0,0]}', "bad_value", "printable"),
    ],
)
async def test_hostile_text_gets_a_typed_error(text: str, code: str, words: str) -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server)
    server.handle_text(client, text)
    [reply] = await _replies(client, sink)
    assert reply["code"] == code and words in reply["message"]
    await client.outbox.close()


def _args(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    app.add_arguments(parser)
    return parser.parse_args(list(argv))


def test_limit_options_reach_the_world_and_are_checked() -> None:
    config = app.config_from_args(
        _args("--max-joints", "100", "--max-blocks", "5", "--max-messages-per-second", "7")
    )
    limits = config.world_limits()
    assert (limits.joints, limits.blocks) == (100, 5)
    assert config.max_messages_per_second == 7
    assert app.RealizerServer(config).world.limits == limits
    with pytest.raises(ValueError, match="16 bits"):
        app.config_from_args(_args("--max-joints", str(MAX_JOINTS_WIRE + 1)))
    with pytest.raises(ValueError, match="--max-behaviours must be an integer in 1"):
        app.config_from_args(_args("--max-behaviours", "0"))


async def test_refused_and_flooding_clients_cost_the_others_nothing() -> None:
    async with running_server(max_joints=64, max_messages_per_second=200) as srv:
        flood = await Peer.connect(url_of(srv))
        calm = await Peer.connect(url_of(srv))
        reply = await flood.request(type="character.create", name="L", skeleton=chain_skeleton(80))
        assert reply["code"] == "limit"
        for _ in range(1000):
            await flood.ws.send('{"type":"scene"}')
        reply = await calm.request(
            type="bml", character="Brad", bml="<bml id='c'><gaze target='bluebox'/></bml>"
        )
        assert reply["type"] == "ok"
        async with asyncio.timeout(5):
            while srv.world.tick_index < 10:  # noqa: ASYNC110 - polls the server
                await asyncio.sleep(0.01)
        assert srv.health()["clients"] == 2
        await flood.close()
        await calm.close()


def test_a_message_of_too_many_json_values_is_refused_before_it_is_read(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    read: list[int] = []
    real = protocol.json.loads
    monkeypatch.setattr(protocol.json, "loads", lambda text: read.append(1) or real(text))
    flood = json.dumps({"type": "hello", "x": [0] * MAX_JSON_VALUES})
    with pytest.raises(protocol.ProtocolError) as info:
        protocol.parse_message(flood)
    assert info.value.code == "too_large" and str(MAX_JSON_VALUES) in info.value.message
    assert read == []
    # The largest skeleton the world takes, and a 1 MB BML string, are well within it.
    biggest = chain_skeleton(Limits().joints - 2)
    message = {"type": "character.create", "name": "big", "skeleton": biggest}
    assert protocol.parse_message(json.dumps(message)).name == "big"
    bml = "<bml id='b'><speech id='s'><text>" + "a, b: " * 150_000 + "</text></speech></bml>"
    assert len(bml) < 2**20
    with pytest.raises(protocol.ProtocolError, match="JSON values"):
        protocol.parse_message(json.dumps({"type": "bml", "character": "Brad", "bml": bml}))
    fine = "<bml id='b'><speech id='s'><text>" + "word " * 200_000 + "</text></speech></bml>"
    assert protocol.parse_message(json.dumps({"type": "bml", "character": "Brad", "bml": fine}))
