"""Slow readers over a real loopback socket: the frames they read are recent, their feedback is
complete, and neither they nor a burst or a stall of the server cost anyone else a connection.

A frame's age is the server's tick when the client reads it minus the tick in the frame. The
clients here are paced by the server's ticks, never by wall-clock sleeps.
"""

from __future__ import annotations

import asyncio
import json
import socket
import time
from typing import Any

import pytest
from test_integration_harness import PATIENCE, Peer, running_server, url_of
from test_integration_stream import fat_skeleton
from websockets.asyncio.client import ClientConnection, connect

from server.app import RealizerServer
from server.outbox import MAX_UNREAD_FRAMES

READ_EVERY = 3  # server ticks between two reads of the slow client: it reads at 20 Hz of 60
READS = 60


async def _ticks_pass(server: RealizerServer, count: int) -> None:
    target = server.world.tick_index + count
    async with asyncio.timeout(PATIENCE):
        while server.world.tick_index < target:  # noqa: ASYNC110 - paced by the server's tick
            await asyncio.sleep(0.001)


def _tick_of(message: str | bytes) -> int | None:
    """The tick of a frame (None for any other message)."""
    if isinstance(message, bytes):
        return int.from_bytes(message[8:12], "little")
    if message.startswith('{"type":"frame"'):
        return int(json.loads(message)["tick"])
    return None


@pytest.mark.parametrize("max_queue", [2, 16])
async def test_a_slow_reader_reads_recent_frames_and_all_its_feedback(max_queue: int) -> None:
    async with running_server() as srv:
        driver = await Peer.connect(url_of(srv))
        for k in range(8):  # frames of about 9 kB
            await driver.ok(type="character.create", name=f"extra{k}", position=[k, 0, 3])
        normal = await Peer.connect(url_of(srv))
        await normal.ok(type="subscribe", frames="binary")
        # websockets' own queue holds max_queue messages ahead of the reader (16 by default).
        slow: ClientConnection = await connect(
            url_of(srv), compression=None, max_size=2**24, max_queue=max_queue
        )
        await slow.send(json.dumps({"type": "subscribe", "frames": "json", "feedback": True}))
        ages: list[int] = []
        others: list[dict[str, Any]] = []
        blocks = [f"b{k}" for k in range(6)]
        gaze = "<bml id='{}'><gaze target='bluebox' start='0' end='0.05'/></bml>"
        while len(ages) < READS:
            message = await asyncio.wait_for(slow.recv(), PATIENCE)
            tick = _tick_of(message)
            if tick is None:
                others.append(json.loads(message))
                continue
            ages.append(srv.world.tick_index - tick)
            if len(ages) % 10 == 0:  # a block every ten reads, six in all
                bml = gaze.format(blocks[len(ages) // 10 - 1])
                await driver.ws.send(json.dumps({"type": "bml", "character": "Brad", "bml": bml}))
            await _ticks_pass(srv, READ_EVERY)
        # Frames in flight: at most MAX_UNREAD_FRAMES unread by its websocket layer, the ones
        # that layer queues, one being read: the age stays within a few reads of them.
        bound = READ_EVERY * (MAX_UNREAD_FRAMES + max_queue + 4)
        assert max(ages) <= bound, ages
        # It was told it lagged, and by how much.
        skipped = [m for m in others if m["type"] == "frames.skipped"]
        assert skipped and all(m["skipped"] > 0 for m in skipped)
        # Feedback is not a frame: every block's end reaches it.
        async with asyncio.timeout(PATIENCE):
            while {m.get("block") for m in others if m.get("kind") == "block_end"} < set(blocks):
                message = await slow.recv()
                if _tick_of(message) is None:
                    others.append(json.loads(message))
        ends = [m["block"] for m in others if m.get("kind") == "block_end"]
        assert sorted(ends) == blocks  # each once
        # The other subscriber kept reading fresh frames all along.
        seen = normal.frames_seen
        await normal.wait_frame(lambda f, s=seen: normal.frames_seen > s)
        assert not normal.closed.is_set() and srv.dropped_clients == 0
        assert srv.world.tick_index - normal.frame.tick <= 8
        await slow.close()
        await normal.close()
        await driver.close()


async def test_a_stall_of_the_server_does_not_drop_a_reader_it_held_up() -> None:
    async with running_server(stuck_seconds=1.0, max_joints=8192) as srv:
        driver = await Peer.connect(url_of(srv))
        # Frames of about 200 kB through a small receive window: their sends wait for the
        # socket to drain while the reader reads.
        await driver.ok(type="character.create", name="fat", skeleton=fat_skeleton(6000))
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 16384)
        sock.setblocking(False)
        await asyncio.get_running_loop().sock_connect(sock, ("127.0.0.1", srv.port))
        reader = await Peer.connect(url_of(srv), sock=sock)
        await reader.ok(type="subscribe", frames="json")
        outbox = next(c.outbox for c in srv.clients.values() if c.subscription is not None)
        for _ in range(3):
            async with asyncio.timeout(PATIENCE):
                while not outbox.send_blocked:  # noqa: ASYNC110 - waits on the server's sender
                    await asyncio.sleep(0)
            # The loop stalls (a long message, a collection) mid-send.
            time.sleep(1.5)  # noqa: ASYNC251
            await _ticks_pass(srv, 2)
        assert not outbox.closed and srv.dropped_clients == 0, outbox.dropped_reason
        seen = reader.frames_seen
        await reader.wait_frame(lambda f, s=seen: reader.frames_seen > s)
        assert not reader.closed.is_set()
        await reader.close()
        await driver.close()


async def test_the_tick_runs_between_the_messages_of_one_clients_burst(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    async with running_server() as srv:
        handled: list[int] = []
        handle = srv.handle_text

        def slow_handle(client: Any, text: str, arrived: float | None = None) -> None:
            if '"scene"' in text:
                handled.append(srv.world.tick_index)
                time.sleep(0.03)  # each message costs more than a tick period
            handle(client, text, arrived)

        monkeypatch.setattr(srv, "handle_text", slow_handle)
        subscriber = await Peer.connect(url_of(srv))
        await subscriber.ok(type="subscribe", frames="binary")
        burst = await Peer.connect(url_of(srv))
        # Twelve messages sent without waiting: the server reads them all at once.
        for k in range(12):
            await burst.ws.send(json.dumps({"type": "scene", "id": k}))
        await burst.wait(lambda m: isinstance(m, dict) and m.get("id") == 11)
        assert len(handled) == 12
        # Ticks run while the burst is handled (a tick between at most every two or three of
        # them), not only after it: held back for all twelve, they would see one tick index.
        assert handled == sorted(handled) and len(set(handled)) >= 4, handled
        assert not subscriber.closed.is_set() and srv.dropped_clients == 0
        await subscriber.close()
        await burst.close()


async def test_a_burst_of_cheap_messages_is_answered_within_a_few_ticks_that_overrun(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    async with running_server() as srv:
        tick = srv.world.tick

        def slow_tick() -> Any:
            time.sleep(0.025)  # every tick overruns the 60 Hz period
            return tick()

        monkeypatch.setattr(srv.world, "tick", slow_tick)
        handled: list[int] = []
        handle = srv.handle_text

        def noting_handle(client: Any, text: str, arrived: float | None = None) -> None:
            if '"scene"' in text:
                handled.append(srv.world.tick_index)
            handle(client, text, arrived)

        monkeypatch.setattr(srv, "handle_text", noting_handle)
        burst = await Peer.connect(url_of(srv))
        for k in range(40):
            await burst.ws.send(json.dumps({"type": "scene", "id": k}))
        await burst.wait(lambda m: isinstance(m, dict) and m.get("id") == 39)
        # Answered a turn's worth at a time, not one message between two ticks (40 ticks at least).
        assert len(handled) == 40 and handled[-1] - handled[0] <= 15, handled
        await burst.close()
