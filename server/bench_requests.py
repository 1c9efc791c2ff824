"""A benchmark's websocket client side: its session, one request, and many in flight.

Populating a crowd one request at a time takes minutes once the server's tick fills most of
its period (the server then answers about one request per tick), so crowds go in paced
batches (`pipelined`).
"""

from __future__ import annotations

import asyncio
import json
import time
from typing import Any

from websockets.asyncio.client import ClientConnection, connect

BATCH = 50  # requests in flight at once
RATE = 500.0  # requests a second at most (the server's default limit is 1000 per client)


async def session(port: int, **options: Any) -> ClientConnection:
    """A connection to the server on loopback `port`, past its hello."""
    ws = await connect(f"ws://127.0.0.1:{port}/", compression=None, max_size=2**26, **options)
    await ws.recv()  # hello
    return ws


async def _replies(ws: ClientConnection, sent: dict[str, dict]) -> dict[str, dict]:
    """Reads until every message in `sent` (by id) is answered, frames and other messages
    passing by; their replies by id, or a RuntimeError if the server refused one."""
    replies: dict[str, dict] = {}
    while len(replies) < len(sent):
        raw = await ws.recv()
        if isinstance(raw, bytes):
            continue
        reply = json.loads(raw)
        rid = reply.get("id")
        if rid in sent:
            if reply["type"] == "error":
                raise RuntimeError(f"server refused {sent[rid]['type']}: {reply['message']}")
            replies[rid] = reply
    return replies


async def request(ws: ClientConnection, message: dict) -> dict:
    """Sends `message` and returns its reply (a RuntimeError if the server refused it)."""
    await ws.send(json.dumps({**message, "id": "q"}))
    return (await _replies(ws, {"q": message}))["q"]


async def pipelined(ws: ClientConnection, messages: list[dict]) -> None:
    """Sends `messages` in batches of `BATCH`, each batch's replies awaited before the next,
    at most `RATE` a second; a RuntimeError if the server refused one."""
    for start in range(0, len(messages), BATCH):
        batch = {f"p{start + k}": m for k, m in enumerate(messages[start : start + BATCH])}
        began = time.monotonic()
        for rid, message in batch.items():
            await ws.send(json.dumps({**message, "id": rid}))
        await _replies(ws, batch)
        await asyncio.sleep(max(0.0, len(batch) / RATE - (time.monotonic() - began)))
