"""The examples of docs/protocol.md, sent as written to a fresh demo server: the replies are the
documented ones."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from test_integration_harness import FAST, Peer, running_server, url_of

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def _examples() -> list[tuple[list[dict[str, Any]], list[dict[str, Any]]]]:
    """(the client messages, the replies) of each pair of JSON blocks of the "## Examples"
    section, in order: the scene, then removing the subscribed character."""
    section = DOC.read_text("utf-8").split("## Examples", 1)[1].split("\n## ", 1)[0]
    blocks = [
        [json.loads(line) for line in block.splitlines()]
        for block in re.findall(r"```json\n(.*?)```", section, re.S)
    ]
    assert len(blocks) == 4, "the examples are two pairs of JSON blocks: sent, then replies"
    return [(blocks[0], blocks[1]), (blocks[2], blocks[3])]


def _check(messages: list[Any], documented: list[dict[str, Any]], schema: Any = None) -> None:
    """The replies of `documented` that the server's history does not vary are among
    `messages` as written."""
    for want in documented:
        if want["type"] == "ok":
            [got] = [m for m in messages if m.get("type") == "ok" and m["id"] == want["id"]]
            assert got == want
        elif want["type"] == "schema":  # its number depends on the server's history
            assert {**schema, "schema": want["schema"]} == want
        elif want["type"] == "character.removed":  # and so does the time
            [got] = [m for m in messages if m.get("type") == want["type"]]
            assert {**got, "time": want["time"]} == want


async def test_the_protocol_examples_get_the_documented_replies() -> None:
    (sent, documented), (removal, removed) = _examples()
    async with running_server(time_scale=FAST) as server:
        peer = await Peer.connect(url_of(server))
        for message in sent:
            await peer.ws.send(json.dumps(message))
        schema = await peer.wait(lambda m: isinstance(m, dict) and m.get("type") == "schema")
        await peer.block_ended("Utah", "b1")
        start = len(peer.messages)
        for message in removal:
            await peer.ws.send(json.dumps(message))
        await peer.wait(lambda m: m.get("type") == "ok" and m["id"] == removal[-1]["id"], start)
        await peer.close()
    _check(peer.messages[:start], documented, schema)
    # The schema follows the subscription's ok; a tick may come before or after the bml's.
    order = [(m["type"], m.get("id")) for m in peer.messages if m["type"] in ("ok", "schema")]
    assert order.index(("schema", None)) > order.index(("ok", 3))
    after = [m for m in peer.messages[start:] if m["type"] != "schema"]
    _check(after, removed)
    assert [m["type"] for m in after] == [m["type"] for m in removed]
