"""`gaze-realizer send` and `watch` against servers that hang up or are not ours: a clear
message and exit code 2, never a traceback."""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path

import pytest
from test_integration_harness import PATIENCE
from websockets.asyncio.server import ServerConnection, serve

from server.client import ClientError, send_bml
from server.watch import watch

REPO = Path(__file__).resolve().parents[1]
BML = '<bml id="b"><gaze id="g" target="bluebox"/></bml>'
HELLO = {"type": "hello", "protocol": 1, "server": "gaze-realizer", "rate": 60.0}


@contextlib.asynccontextmanager
async def fake_server(handler: Callable[[ServerConnection], Awaitable[None]]) -> AsyncIterator[str]:
    """A websocket server on a free port running `handler` per connection; its URL."""
    async with serve(handler, "127.0.0.1", 0, compression=None) as server:
        port = server.sockets[0].getsockname()[1]
        yield f"ws://127.0.0.1:{port}/"


async def hang_up_at_once(ws: ServerConnection) -> None:
    await ws.close(1011, "going away")


async def hang_up_on_auth(ws: ServerConnection) -> None:
    await ws.send(json.dumps({**HELLO, "auth_required": True}))
    await ws.recv()
    await ws.close(1008, "no")


async def say_hello_in_text(ws: ServerConnection) -> None:
    await ws.send("Welcome!")
    await ws.wait_closed()


async def test_send_exits_2_with_a_message_when_the_server_hangs_up_before_hello(
    tmp_path: Path,
) -> None:
    bml = tmp_path / "b.xml"
    bml.write_text(BML, "utf-8")
    async with fake_server(hang_up_at_once) as url:
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "server.cli",
            "send",
            str(bml),
            "--url",
            url,
            cwd=REPO,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.PIPE,
        )
        async with asyncio.timeout(PATIENCE):
            out, err = await proc.communicate()
    assert proc.returncode == 2, (out, err)
    text = err.decode()
    assert "closed the connection" in text and "Traceback" not in text


@pytest.mark.parametrize(
    ("handler", "expected"),
    [
        (hang_up_at_once, "closed the connection on connecting"),
        (hang_up_on_auth, "closed the connection on connecting"),
        (say_hello_in_text, "not a gaze-realizer server: expected a JSON 'hello' message"),
    ],
)
async def test_send_and_watch_turn_a_failed_handshake_into_a_client_error(
    handler: Callable[[ServerConnection], Awaitable[None]], expected: str
) -> None:
    async with fake_server(handler) as url:
        with pytest.raises(ClientError, match=expected):
            await send_bml(url, BML, "Brad", wait=True, token="t")
        with pytest.raises(ClientError, match=expected):
            await watch(url, "Brad", token="t", seconds=5)
