"""The per-client outbox; `Sink`, `register_client` and `settle` for other server tests."""

from __future__ import annotations

import asyncio
import json
import socket
from typing import Any

import pytest

from server import outbox
from server.app import Client, RealizerServer


class Sink:
    """A connection that keeps what is sent to it."""

    transport = None

    def __init__(self) -> None:
        self.sent: list[str | bytes] = []

    async def send(self, message: str | bytes) -> None:
        self.sent.append(message)


class _Transport:
    """The part of an asyncio transport an Outbox uses; `buffered` stands for the bytes its
    write buffer holds."""

    def __init__(self) -> None:
        self.aborted = False
        self.buffered = 0

    def abort(self) -> None:
        self.aborted = True

    def get_write_buffer_size(self) -> int:
        return self.buffered

    def get_extra_info(self, name: str) -> Any:
        return None


class _SlowConnection:
    """A client whose sends block until the test releases them."""

    def __init__(self) -> None:
        self.sent: list[str | bytes] = []
        self.gate = asyncio.Event()
        self.transport = _Transport()

    async def send(self, message: str | bytes) -> None:
        await self.gate.wait()
        self.sent.append(message)


async def test_a_slow_client_loses_frames_but_no_control_message() -> None:
    conn = _SlowConnection()
    box = outbox.Outbox(conn, stuck_seconds=60)
    box.send("reply-1")
    for k in range(50):
        box.offer_frame(f"frame-{k}", k)
        if k == 10:
            box.send("feedback-1")
    await asyncio.sleep(0)
    conn.gate.set()
    await asyncio.wait_for(box.flush(), 2)
    # Told how many it missed, just before the frame it gets instead.
    assert conn.sent == ["reply-1", "feedback-1", outbox.skip_notice(49, 49), "frame-49"]
    assert json.loads(conn.sent[2]) == {"type": "frames.skipped", "skipped": 49, "tick": 49}
    assert box.frames_dropped == 49 and box.frames_sent == 1
    await box.close()


async def test_a_frame_waits_until_what_was_sent_before_has_left_the_process() -> None:
    conn = Sink()
    conn.transport = _Transport()  # type: ignore[assignment]
    box = outbox.Outbox(conn, stuck_seconds=60)
    conn.transport.buffered = 5000  # an earlier frame still in the transport's buffer
    box.offer_frame("frame-1", 1)
    box.send("feedback-1")
    await asyncio.wait_for(box.flush(), 2)
    # Feedback is not a frame: it goes out whatever the socket holds; the frame waits.
    assert conn.sent == ["feedback-1"] and box.frame_waiting
    box.offer_frame("frame-2", 2)  # the next tick's frame replaces it
    await asyncio.wait_for(box.flush(), 2)
    assert conn.sent == ["feedback-1"]
    conn.transport.buffered = 0
    box.offer_frame("frame-3", 3)
    await asyncio.wait_for(box.flush(), 2)
    assert conn.sent == ["feedback-1", outbox.skip_notice(2, 3), "frame-3"]
    assert box.frames_sent == 1 and box.frames_dropped == 2 and not box.frame_waiting
    await box.close()


async def test_skipped_frames_are_noticed_at_most_once_a_second_and_all_counted() -> None:
    now = [0.0]
    conn = Sink()
    box = outbox.Outbox(conn, stuck_seconds=60, clock=lambda: now[0])
    notices: list[dict[str, Any]] = []
    for tick in range(1, 41):  # two frames a tick, one of them skipped: 20 ticks a second
        now[0] = (tick - 1) / 20
        box.offer_frame(f"skipped-{tick}", tick)
        box.offer_frame(f"frame-{tick}", tick)
        await asyncio.wait_for(box.flush(), 2)
    for message in conn.sent:
        if isinstance(message, str) and message.startswith("{"):
            notices.append(json.loads(message))
    assert [n["tick"] for n in notices] == [1, 21]  # the first skip, then a second later
    assert [n["skipped"] for n in notices] == [1, 20]
    assert box.skip_notices == 2 and box.frames_dropped == 40 and box.frames_sent == 40
    assert [m for m in conn.sent if not str(m).startswith("{")] == [
        f"frame-{t}" for t in range(1, 41)
    ]
    await box.close()


async def test_the_frame_sent_hook_gets_the_tick_of_each_frame_actually_sent() -> None:
    conn = _SlowConnection()
    box = outbox.Outbox(conn, stuck_seconds=60)
    ticks: list[int] = []
    box.on_frame_sent = ticks.append
    box.offer_frame("frame-1", 1)
    await asyncio.sleep(0)  # frame-1 is being sent
    box.offer_frame("frame-2", 2)
    box.offer_frame("frame-3", 3)  # replaces frame-2, which is never sent
    conn.gate.set()
    await asyncio.wait_for(box.flush(), 2)
    assert [m for m in conn.sent if not str(m).startswith("{")] == ["frame-1", "frame-3"]
    assert ticks == [1, 3]
    await box.close()


async def test_a_stuck_client_is_aborted() -> None:
    now = [0.0]
    conn = _SlowConnection()
    box = outbox.Outbox(conn, stuck_seconds=2.0, clock=lambda: now[0])
    drops: list[str] = []
    box.on_drop = drops.append
    box.offer_frame("frame-0")
    await asyncio.sleep(0)  # the sender is now blocked in send
    for _ in range(19):  # checked every tick-like 0.1 s: 1.9 s blocked
        now[0] += 0.1
        box.check_stuck()
    assert not box.closed and not conn.transport.aborted
    for _ in range(2):
        now[0] += 0.1
        box.check_stuck()
    assert conn.transport.aborted and box.closed
    box.check_stuck()
    assert len(drops) == 1  # dropped once, counted once
    assert "blocked for over 2 s" in drops[0] and drops[0] == box.dropped_reason
    box.send("ignored after the drop")
    await box.close()
    assert conn.sent == []


async def test_a_stall_of_the_server_is_not_counted_against_a_blocked_send() -> None:
    now = [0.0]
    conn = _SlowConnection()
    box = outbox.Outbox(conn, stuck_seconds=2.0, clock=lambda: now[0])
    box.offer_frame("frame-0")
    await asyncio.sleep(0)  # blocked in send, as any send of a big frame is for a while
    box.check_stuck()
    now[0] += 10.0  # the server ran one long message: nothing drained any socket meanwhile
    box.check_stuck()
    now[0] += 0.1
    box.check_stuck()
    assert not box.closed
    conn.gate.set()  # the client read: the send returned
    await asyncio.wait_for(box.flush(), 2)
    box.offer_frame("frame-1")
    await asyncio.wait_for(box.flush(), 2)
    now[0] += 10.0
    box.check_stuck()  # not sending: nothing counts
    assert not box.closed and conn.sent == ["frame-0", "frame-1"]
    await box.close()


class _PingingConnection(Sink):
    """A connection that answers pings only when the test says the client read them."""

    def __init__(self) -> None:
        super().__init__()
        self.pongs: list[asyncio.Future[float]] = []

    async def ping(self) -> asyncio.Future[float]:
        self.pongs.append(asyncio.get_running_loop().create_future())
        return self.pongs[-1]


async def test_no_frame_goes_out_while_too_many_sent_are_unread() -> None:
    now = [0.0]
    conn = _PingingConnection()
    box = outbox.Outbox(conn, stuck_seconds=60, max_unread=3, clock=lambda: now[0])
    for tick in range(1, 7):
        now[0] = tick  # a ping may follow every frame
        box.offer_frame(f"frame-{tick}", tick)
        await asyncio.wait_for(box.flush(), 2)
    # One ping at a time, after frame-1; three frames unread: frame-4 on are held, replaced.
    assert conn.sent == ["frame-1", "frame-2", "frame-3"] and len(conn.pongs) == 1
    assert box.frames_unread == 3 and box.frame_waiting
    box.send("feedback-1")  # feedback is not paced
    await asyncio.wait_for(box.flush(), 2)
    assert conn.sent[-1] == "feedback-1"
    conn.pongs[0].set_result(0.001)  # the client read frame-1
    box.offer_frame("frame-7", 7)
    await asyncio.wait_for(box.flush(), 2)
    assert box.frames_unread == 3  # frames 2, 3 and 7
    assert conn.sent[-2:] == [outbox.skip_notice(3, 7), "frame-7"]
    await box.close()


async def test_frames_faster_than_the_ping_spacing_keep_flowing_to_a_client_that_reads() -> None:
    # The clock stands still: every frame comes within PACE_PING_SECONDS of the last ping
    # (a tick faster than the spacing: --time-scale, a high --rate).
    conn = _PingingConnection()
    box = outbox.Outbox(conn, stuck_seconds=60, max_unread=3, clock=lambda: 0.0)
    for tick in range(1, 21):
        box.offer_frame(f"frame-{tick}", tick)
        await asyncio.wait_for(box.flush(), 2)
        for pong in conn.pongs:  # the client reads everything at once
            if not pong.done():
                pong.set_result(0.001)
    assert conn.sent == [f"frame-{tick}" for tick in range(1, 21)]
    # A ping after the first frame, then one after each frame that reached the bound.
    assert len(conn.pongs) == 1 + (20 - 1) // 3
    await box.close()


async def test_a_client_that_reads_no_frame_it_was_sent_is_dropped() -> None:
    now = [0.0]
    conn = _PingingConnection()
    box = outbox.Outbox(conn, stuck_seconds=1.0, clock=lambda: now[0])
    box.offer_frame("frame-1", 1)
    await asyncio.wait_for(box.flush(), 2)
    for _ in range(11):
        box.check_stuck()
        now[0] += 0.1
    assert not box.closed
    conn.pongs[0].set_result(0.5)  # it read: the wait starts again from nothing
    for _ in range(11):
        box.check_stuck()
        now[0] += 0.1
    assert not box.closed
    box.offer_frame("frame-2", 2)
    await asyncio.wait_for(box.flush(), 2)
    for _ in range(12):
        box.check_stuck()
        now[0] += 0.1
    assert box.dropped_reason == "not reading: frames sent stayed unread for over 1 s"
    await box.close()


async def test_a_client_whose_socket_stays_full_is_dropped() -> None:
    now = [0.0]
    conn = Sink()
    conn.transport = _Transport()  # type: ignore[assignment]
    box = outbox.Outbox(conn, stuck_seconds=1.0, clock=lambda: now[0])
    conn.transport.buffered = 100  # the kernel takes nothing more
    for _ in range(12):
        box.offer_frame("frame", 1)
        await asyncio.wait_for(box.flush(), 2)
        box.check_stuck()
        now[0] += 0.1
    assert box.dropped_reason == "not reading: its socket stayed full for over 1 s"
    assert conn.transport.aborted and conn.sent == []
    await box.close()


def test_the_kernel_holds_at_most_the_low_water_mark_unsent() -> None:
    option = getattr(socket, "TCP_NOTSENT_LOWAT", None)
    if option is None:
        pytest.skip("this platform has no TCP_NOTSENT_LOWAT")
    with socket.create_server(("127.0.0.1", 0)) as listener:
        client = socket.create_connection(listener.getsockname())
        served, _ = listener.accept()
        with client, served:

            class _Real:
                def get_extra_info(self, name: str) -> Any:
                    return served if name == "socket" else None

            assert outbox.limit_unsent(_Real())
            assert served.getsockopt(socket.IPPROTO_TCP, option) == outbox.UNSENT_LOWAT
    assert not outbox.limit_unsent(None)


async def test_too_many_waiting_messages_drop_the_client() -> None:
    conn = _SlowConnection()
    box = outbox.Outbox(conn, max_pending=3)
    for k in range(5):
        box.send(f"m{k}")
    assert box.closed and conn.transport.aborted
    assert "more than 3 messages" in (box.dropped_reason or "")
    await box.close()


def register_client(
    server: RealizerServer, number: int, connection: Any = None, **options: Any
) -> Client:
    """A client of `server` on `connection` (a new Sink if None), counted among its clients."""
    connection = Sink() if connection is None else connection
    client = Client(number, connection, outbox.Outbox(connection, **options), authenticated=True)
    server.register(client)
    return client


async def settle(server: RealizerServer) -> None:
    """Wait until every client's outbox has sent what it holds."""
    await asyncio.gather(*(c.outbox.flush() for c in server.clients.values()))
