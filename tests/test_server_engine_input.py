"""What a client sends in its engine's convention: skeletons, positions and rotations read in the
message's `coords`, and numbers that are numbers (the published schema's types, not coercions)."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from test_server_outbox import Sink, register_client, settle

from server.app import Client, RealizerServer, ServerConfig


def _client(server: RealizerServer) -> tuple[Client, Sink]:
    client = register_client(server, 1)
    return client, client.connection


async def _ask(server: RealizerServer, client: Client, sink: Sink, **message: Any) -> Any:
    """Sends one message; its reply (the last message sent to the client)."""
    server.handle_text(client, json.dumps(message))
    await settle(server)
    return json.loads(sink.sent[-1])


@pytest.mark.parametrize("engine", ["unity", "unreal", "godot"])
async def test_a_skeleton_reply_sent_back_in_its_coords_makes_the_same_character(
    engine: str,
) -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server)
    original = await _ask(server, client, sink, type="skeleton", character="Brad", coords=engine)
    made = await _ask(
        server, client, sink, type="character.create", name="Copy", skeleton=original, coords=engine
    )
    assert made["type"] == "ok", made
    for convention in ("gltf", engine):
        want = await _ask(
            server, client, sink, type="skeleton", character="Brad", coords=convention
        )
        got = await _ask(server, client, sink, type="skeleton", character="Copy", coords=convention)
        for a, b in zip(want["joints"], got["joints"], strict=True):
            assert a["name"] == b["name"] and a["parent"] == b["parent"]
            assert np.allclose(a["offset"], b["offset"], atol=1e-6), (convention, a, b)
            assert np.allclose(a["rotation"], b["rotation"], atol=1e-6), (convention, a, b)
        assert got["keys"] == want["keys"]
    await client.outbox.close()


async def test_a_bad_skeleton_in_engine_coords_is_still_a_bad_skeleton_error() -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server)
    reply = await _ask(
        server,
        client,
        sink,
        type="character.create",
        id=3,
        name="Broken",
        skeleton={"joints": [{"name": "a", "offset": "x"}], "keys": {}},
        coords="unity",
    )
    assert reply["id"] == 3 and reply["code"] == "bad_skeleton"
    assert "a.offset must be a list of 3 numbers" in reply["message"]
    await client.outbox.close()


@pytest.mark.parametrize(
    ("message", "where"),
    [
        ({"type": "pawn.set", "name": "p", "position": [True, 1, 1]}, "position.0"),
        ({"type": "pawn.set", "name": "p", "position": ["0.5", 1, 1]}, "position.0"),
        ({"type": "character.move", "name": "Brad", "rotation": [0, 0, 0, True]}, "rotation.3"),
        ({"type": "pose.set", "character": "Brad", "joints": {"spine1": [0, 0, 0, "1"]}}, "3"),
        ({"type": "subscribe", "feedback": "false"}, "feedback"),
        ({"type": "nvbg", "xml": "<act/>", "character": "Brad", "run": 0}, "run"),
        ({"type": "hello", "protocol": True}, "protocol"),
    ],
)
async def test_values_of_the_wrong_json_type_are_refused_not_coerced(
    message: dict[str, Any], where: str
) -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server)
    reply = await _ask(server, client, sink, id="r", **message)
    assert reply["type"] == "error" and reply["id"] == "r", reply
    assert reply["code"] == "invalid_message" and where in reply["message"], reply
    # Integers are numbers, as in the schema.
    ok = await _ask(server, client, sink, id="i", type="pawn.set", name="p", position=[0, 1, 2])
    assert ok == {"type": "ok", "id": "i", "pawn": "p"}
    await client.outbox.close()


async def test_a_boolean_id_is_no_id() -> None:
    server = RealizerServer(ServerConfig(port=0))
    client, sink = _client(server)
    reply = await _ask(server, client, sink, type="scene", id=True)
    assert reply["type"] == "error" and reply["id"] is None and "id" in reply["message"]
    await client.outbox.close()


@pytest.mark.parametrize("engine", ["gltf", "unity", "unreal", "godot"])
async def test_the_scene_gives_back_what_was_set_in_the_same_coords(engine: str) -> None:
    server = RealizerServer(ServerConfig(port=0, demo=False))
    client, sink = _client(server)
    position, rotation = [1.5, 20.0, -3.0], [0.1, 0.5, -0.2, 0.8]
    rotation = (np.asarray(rotation) / np.linalg.norm(rotation)).tolist()
    for kind in ("character.create", "pawn.set"):
        name = "C" if kind == "character.create" else "P"
        what = {"type": kind, "name": name, "position": position, "rotation": rotation}
        assert (await _ask(server, client, sink, coords=engine, **what))["type"] == "ok"
    scene = await _ask(server, client, sink, type="scene", coords=engine)
    assert scene["coords"] == engine
    for item in (scene["characters"][0], scene["pawns"][0]):
        assert np.allclose(item["position"], position) and np.allclose(item["rotation"], rotation)
    await client.outbox.close()


async def test_a_position_out_of_range_is_quoted_as_the_client_sent_it() -> None:
    server = RealizerServer(ServerConfig(port=0, demo=False))
    client, sink = _client(server)
    reply = await _ask(
        server,
        client,
        sink,
        type="pawn.set",
        id=5,
        name="far",
        position=[2e8, 0, 0],
        coords="unreal",
    )
    assert reply["id"] == 5 and reply["code"] == "bad_value"
    assert "[200000000.0, 0.0, 0.0] in unreal coords" in reply["message"], reply
    await client.outbox.close()
