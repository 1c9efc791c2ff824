"""Random and hostile client messages: every one gets an ok or a clear error, never an internal
failure, and the world keeps ticking without NaN."""

from __future__ import annotations

import asyncio
import json
import random
from typing import Any

import numpy as np
from test_server_streams import Sink

from server.app import Client, RealizerServer, ServerConfig
from server.protocol import MESSAGE_TYPES
from server.streams import Outbox

FIELDS = (
    "name",
    "character",
    "characters",
    "position",
    "rotation",
    "skeleton",
    "joints",
    "bml",
    "xml",
    "frames",
    "feedback",
    "coords",
    "token",
    "protocol",
    "run",
    "id",
)
VALUES: tuple[Any, ...] = (
    "Brad",
    "Rachel",
    "bluebox",
    "nobody",
    "",
    "a:b",
    "*",
    "json",
    "binary",
    "unity",
    0,
    -1,
    1e308,
    3.5,
    True,
    None,
    [],
    [0, 0],
    [1, 2, 3],
    [0, 0, 0, 0],
    [0, 0, 0, 1],
    [1e308, 1e308, 1e308],
    ["x", 1, None],
    {},
    {"joints": []},
    {"joints": [{"name": "a"}], "keys": {"EYES": ["a"]}},
    {"spine1": [0, 0, 0, 1]},
    {"spine1": [0, 0, 0, 0]},
    "<bml id='f'><gaze target='bluebox'/></bml>",
    "<bml id='g'><gaze target='nowhere' start='-1'/></bml>",
    "<bml><gaze/></bml>",
    "<bml id='h' composition='REPLACE'/>",
    "<bml id='i'><head lexeme='NOD' start='0' end='1e9'/></bml>",
    "<bml id='j'><gaze target='Rachel' sbm:joint-range='EYES NECK'/></bml>",
    '<gaze style="GWT_EyeHead_head_bowed" target="Rachel"/>',
    "<<<",
    "\x00\ufffd",
)
RAW_LINES = (
    "vrSpeak Brad all m1 <bml><gaze target='bluebox'/></bml>",
    "vrSpeak Brad",
    "vrAgentBML Rachel m2 request <bml id='x'><gaze target='Brad'/></bml>",
    "vrAgentBML Nobody m3 request <bml/>",
    "vrExpress Brad all m4 <act><bml><gaze target='Rachel'/></bml></act>",
    "vrExpress nonsense",
    "<bml id='raw' characterId='Brad'/>",
    "<bml",
    "hello there",
    "",
    "{}",
    "[]",
    "null",
    '{"type": null}',
    '{"type": 5}',
)


# A valid message of each type, to be mutated: reaches past validation into the world.
BASES: dict[str, dict[str, Any]] = {
    "hello": {},
    "auth": {"token": "t"},
    "character.create": {"name": "Fuzz", "position": [0, 0, 2]},
    "character.remove": {"name": "Fuzz"},
    "character.move": {"name": "Fuzz", "position": [1, 0, 2], "rotation": [0, 1, 0, 0]},
    "pawn.set": {"name": "cup", "position": [0, 1, 1]},
    "pawn.remove": {"name": "cup"},
    "pose.set": {"character": "Brad", "joints": {"spine1": [0, 0.1, 0, 1]}},
    "bml": {"character": "Brad", "bml": "<bml id='b'><gaze target='cup'/></bml>"},
    "nvbg": {"character": "Rachel", "xml": "<gaze target='Brad'/>"},
    "subscribe": {"characters": ["Brad"], "frames": "binary", "coords": "unreal"},
    "unsubscribe": {},
    "skeleton": {"character": "Rachel", "coords": "godot"},
    "scene": {},
}


def _message(rng: random.Random) -> str:
    if rng.random() < 0.15:
        return rng.choice(RAW_LINES)
    kind = rng.choice((*MESSAGE_TYPES, "dance", ""))
    body: dict[str, Any] = {"type": kind}
    if kind in BASES and rng.random() < 0.6:
        body.update(BASES[kind])
        mutations = rng.randint(0, 2)
    else:
        mutations = rng.randint(0, 5)
    for name in rng.sample(FIELDS, mutations):
        body[name] = rng.choice(VALUES)
    return json.dumps(body)


async def test_no_message_causes_an_internal_error_or_breaks_the_world() -> None:
    server = RealizerServer(ServerConfig(port=0, max_characters=30))
    sink = Sink()
    client = Client(1, sink, Outbox(sink), authenticated=True)  # type: ignore[arg-type]
    server.clients[1] = client
    rng = random.Random(20261213)
    for k in range(1500):
        server.handle_text(client, _message(rng))
        if k % 10 == 0:
            server.tick()
        await asyncio.sleep(0)
    await client.outbox.flush()
    replies = [json.loads(m) for m in sink.sent if isinstance(m, str) and m.startswith("{")]
    internal = [r for r in replies if r.get("code") == "internal"]
    assert internal == []
    errors = [r for r in replies if r["type"] == "error"]
    assert len(errors) > 300  # the fuzz does reach the error paths
    assert all(r["message"] and r["code"] for r in errors)
    for _ in range(30):
        server.tick()
    snapshot = server.world.snapshot()
    assert all(np.all(np.isfinite(j)) for j in snapshot.joints)
    assert np.all(np.isfinite(snapshot.positions))
    await client.outbox.close()
