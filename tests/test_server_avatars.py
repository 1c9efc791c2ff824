"""Avatars through the protocol: character.create with an avatar skeleton or a model file of
`serve --avatars DIR`, the skeleton reply, and frames of the avatar's own bones."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from avatar_models import MIXAMO, VRM, model, vrm1, write_glb
from test_server_outbox import register_client, settle

from realizer.avatar_import import avatar_json
from server.app import RealizerServer, ServerConfig


def _say(server: RealizerServer, client: Any, **message: Any) -> None:
    server.handle_text(client, json.dumps(message))


def _replies(client: Any, kind: str) -> list[dict[str, Any]]:
    out = [json.loads(m) for m in client.connection.sent if isinstance(m, str)]
    return [m for m in out if m.get("type") == kind]


async def test_an_avatar_file_of_the_avatars_directory_becomes_a_character(tmp_path) -> None:
    doc = vrm1(model(VRM, 4, seed=4))
    write_glb(tmp_path / "alice.vrm", doc)
    server = RealizerServer(ServerConfig(port=0, demo=False, avatars=str(tmp_path)))
    client = register_client(server, 1)
    _say(server, client, type="character.create", name="Alice", avatar="alice.vrm", id=1)
    _say(server, client, type="character.create", name="Eve", avatar="../alice.vrm", id=2)
    _say(server, client, type="character.create", name="Eve", avatar="bob.vrm", id=3)
    _say(server, client, type="skeleton", character="Alice", id=4)
    _say(server, client, type="subscribe", characters=["Alice"], frames="json")
    server.tick()
    await settle(server)
    assert [r["id"] for r in _replies(client, "ok")][:1] == [1]
    errors = {e["id"]: e for e in _replies(client, "error")}
    assert (
        errors[2]["code"] == "bad_skeleton"
        and "file name in the avatars directory" in (errors[2]["message"])
    )
    assert "no model 'bob.vrm'" in errors[3]["message"] and "alice.vrm" in errors[3]["message"]
    skeleton = _replies(client, "skeleton")[0]
    names = [n["name"] for n in doc["nodes"][1:]]
    assert {j["name"] for j in skeleton["joints"]} == set(names)
    assert skeleton["avatar"]["source"] == "vrm1"
    frame = _replies(client, "frame")[-1]
    assert set(frame["characters"]["Alice"]["joints"]) == set(names)
    for client_ in server.clients.values():
        await client_.outbox.close()


async def test_an_avatar_skeleton_object_is_taken_in_its_models_axes(tmp_path) -> None:
    obj = avatar_json(write_glb(tmp_path / "m.glb", model(MIXAMO, 3)))
    server = RealizerServer(ServerConfig(port=0, demo=False))
    client = register_client(server, 1)
    # coords name the convention of position and rotation; the avatar stays in its own axes.
    _say(server, client, type="character.create", name="A", skeleton=obj, coords="unity", id=1)
    _say(server, client, type="character.create", name="B", avatar="m.glb", id=2)
    await settle(server)
    assert _replies(client, "ok")[0]["id"] == 1
    assert server.world.avatar("A").names == tuple(j["name"] for j in obj["joints"])
    rest = np.array([j["rotation"] for j in obj["joints"]])
    np.testing.assert_allclose(server.world.avatar("A").rest, rest, atol=1e-12)
    error = _replies(client, "error")[0]
    assert error["id"] == 2 and "--avatars DIR" in error["message"]
    for client_ in server.clients.values():
        await client_.outbox.close()
