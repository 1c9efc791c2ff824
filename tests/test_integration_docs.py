"""The examples of docs/protocol.md, sent as written to a fresh demo server: the replies are the
documented ones."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from test_integration_harness import FAST, Peer, running_server, url_of

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def _examples() -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(the client messages, the replies) of the "## Examples" section."""
    section = DOC.read_text("utf-8").split("## Examples", 1)[1]
    sent, replies = re.findall(r"```json\n(.*?)```", section, re.S)[:2]
    return [json.loads(line) for line in sent.splitlines()], [
        json.loads(line) for line in replies.splitlines()
    ]


async def test_the_protocol_examples_get_the_documented_replies() -> None:
    sent, documented = _examples()
    async with running_server(time_scale=FAST) as server:
        peer = await Peer.connect(url_of(server))
        for message in sent:
            await peer.ws.send(json.dumps(message))
        schema = await peer.wait(lambda m: isinstance(m, dict) and m.get("type") == "schema")
        await peer.block_ended("Utah", "b1")
        await peer.close()
    for want in documented:
        if want["type"] == "ok":
            [got] = [m for m in peer.messages if m.get("type") == "ok" and m["id"] == want["id"]]
            assert got == want
        elif want["type"] == "schema":  # its number depends on the server's history
            assert {**schema, "schema": want["schema"]} == want
    # The schema follows the subscription's ok; a tick may come before or after the bml's.
    order = [(m["type"], m.get("id")) for m in peer.messages if m["type"] in ("ok", "schema")]
    assert order.index(("schema", None)) > order.index(("ok", 3))
