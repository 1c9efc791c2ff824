"""Per-client senders: each client's `Outbox`.

An Outbox holds a queue of control messages (replies, feedback: never dropped) and a single
slot holding only the newest frame, drained by the client's own sender task.  A frame is handed
to the connection only once everything sent before it has left the process (the kernel holding
at most `UNSENT_LOWAT` unsent bytes, TCP_NOTSENT_LOWAT) and fewer than `max_unread` frames sent
are not known to be read by the client (a websocket ping follows frames; its pong says the
client's websocket layer read them, whose receive buffers would otherwise hold seconds of
frames): a client that reads slowly gets a recent frame when it reads, not a backlog of old
ones, and is told how many it missed (`frames.skipped`).  One whose send stays blocked, or
whose frames stay unread, longer than `stuck_seconds` of the server's own running time is
aborted.  Compact frames (server.compact) are deltas against the frame a subscriber was sent
last, which is why an Outbox remembers the tag of the frame it took to send (`taken_tag`).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import socket
from collections import deque
from collections.abc import Awaitable, Callable
from typing import Any, Protocol

from websockets.exceptions import ConnectionClosed

# Unsent bytes the kernel may hold for a connection (TCP_NOTSENT_LOWAT). Without a bound its
# send buffer grows to megabytes (tcp_wmem): seconds of frames a slow reader would read late.
# 16 KiB keeps the writer's wake-ups per megabyte few on a fast link.
UNSENT_LOWAT = 16 * 1024
# At most one `frames.skipped` notice per this many seconds, so that telling a client it lags
# does not add much to what it has to read.
SKIP_NOTICE_SECONDS = 1.0
# Frames sent and not known to be read (answered pings) before no more are handed out: full
# rate up to a round trip of about (8 - 3) / 60 s, a slow reader's frames a few reads old.
MAX_UNREAD_FRAMES = 8
# A frame is followed by a websocket ping at most this often; its pong says the client's
# websocket layer has read everything sent before it.
PACE_PING_SECONDS = 0.05
# The most one check of a blocked send adds to its blocked time: checks come every tick, so a
# longer gap is the server itself stalled (a long message, a collection), not the client.
MAX_CHECK_GAP = 0.25


class Connection(Protocol):
    """The part of a websockets ServerConnection an Outbox uses (and `ping`, if it has one)."""

    async def send(self, message: str | bytes) -> None: ...

    @property
    def transport(self) -> Any: ...


def limit_unsent(transport: Any) -> bool:
    """Bounds the bytes the kernel holds unsent for this connection to `UNSENT_LOWAT`; whether
    the platform allowed it (Linux and macOS do)."""
    sock = transport.get_extra_info("socket") if transport is not None else None
    option = getattr(socket, "TCP_NOTSENT_LOWAT", None)
    if sock is None or option is None or sock.family not in (socket.AF_INET, socket.AF_INET6):
        return False
    try:
        sock.setsockopt(socket.IPPROTO_TCP, option, UNSENT_LOWAT)
    except OSError:
        return False
    return True


def skip_notice(skipped: int, tick: int) -> str:
    """The `frames.skipped` message: `skipped` frames were replaced unsent since the previous
    notice; the frame that follows is that of `tick`."""
    return json.dumps(
        {"type": "frames.skipped", "skipped": skipped, "tick": tick}, separators=(",", ":")
    )


class Outbox:
    """One client's outgoing messages: control messages in order, plus the newest frame only."""

    def __init__(
        self,
        connection: Connection,
        *,
        stuck_seconds: float = 5.0,
        max_pending: int = 10_000,
        max_unread: int | None = MAX_UNREAD_FRAMES,
        clock: Callable[[], float] | None = None,
    ) -> None:
        self._connection = connection
        self._control: deque[str | bytes] = deque()
        self._frame: str | bytes | None = None
        self._frame_tick = 0
        self._frame_tag: Any = None
        # The tag of the frame last taken from the slot to be sent (`offer_frame`): what a
        # compact subscriber's next delta is based on.
        self.taken_tag: Any = None
        self._transport = connection.transport
        limit_unsent(self._transport)
        # Pacing by pings needs a connection that can ping (test doubles may not).
        self._ping: Callable[[], Awaitable[Awaitable[float]]] | None = (
            getattr(connection, "ping", None) if max_unread is not None else None
        )
        self._max_unread = max_unread or 0
        # The ping sent after a frame and not answered yet: (when, frames_sent then, its pong).
        self._pace: tuple[float, int, asyncio.Future[float]] | None = None
        self._pinged_at: float | None = None
        self._frames_read = 0  # frames_sent when the last answered ping was sent
        # Called with a frame's tick once its send returned (`serve --latency-stats`).
        self.on_frame_sent: Callable[[int], None] | None = None
        # Called once, with the reason, when the client is dropped: the server, which knows
        # which client this is, counts and logs the drop.
        self.on_drop: Callable[[str], None] | None = None
        self._wake = asyncio.Event()
        self._idle = asyncio.Event()
        self._idle.set()
        self._stuck_seconds = stuck_seconds
        self._max_pending = max_pending
        self._clock = clock or asyncio.get_running_loop().time
        self._sending_since: float | None = None
        # How long the send or the ping waited on has been waiting, summed over the checks of
        # `check_stuck`.
        self._waited = 0.0
        self._checked_at: float | None = None
        self._skipped_unnoticed = 0
        self._noticed_at: float | None = None
        self.frames_sent = 0
        self.frames_dropped = 0
        self.skip_notices = 0
        self.dropped_reason: str | None = None
        self._task = asyncio.create_task(self._run(), name="outbox")

    @property
    def closed(self) -> bool:
        return self.dropped_reason is not None or self._task.done()

    @property
    def frame_waiting(self) -> bool:
        """Whether a frame has been offered and not sent yet."""
        return self._frame is not None

    @property
    def send_blocked(self) -> bool:
        """Whether a send (or ping) is under way, waiting for the socket to drain."""
        return self._sending_since is not None

    @property
    def frames_unread(self) -> int:
        """Frames sent that the client's websocket layer is not known to have read."""
        self._answered()
        return self.frames_sent - self._frames_read

    def send(self, message: str | bytes) -> None:
        """Queues a reply or feedback message; none is ever skipped."""
        if self.closed:
            return
        if len(self._control) >= self._max_pending:
            self.drop(f"more than {self._max_pending} messages waiting to be sent")
            return
        self._control.append(message)
        self._wake.set()
        self._idle.clear()

    def offer_frame(self, frame: str | bytes, tick: int = 0, tag: Any = None) -> None:
        """Replaces any frame not yet sent by `frame`, the frame of `tick`; `tag` becomes
        `taken_tag` when it is taken to be sent."""
        if self.closed:
            return
        if self._frame is not None:
            self.frames_dropped += 1
            self._skipped_unnoticed += 1
        self._frame = frame
        self._frame_tick = tick
        self._frame_tag = tag
        self._wake.set()
        self._idle.clear()

    def withdraw_frame(self) -> None:
        """Forgets the frame not yet sent, if any (counted as dropped): it shows a scene the
        client is about to be told has changed."""
        if self._frame is not None:
            self._frame = None
            self.frames_dropped += 1

    def check_stuck(self) -> None:
        """Drops the client if it has not read for too long; called every tick.

        Not reading: a send (or ping) blocked, a pace ping unanswered, or a frame held while the
        transport's buffer does not drain. Each check in such a wait adds the time since the
        previous check, but at most `MAX_CHECK_GAP`: while the server itself stalls no socket
        is drained and no pong read, and that must not cost a client that reads.
        """
        now = self._clock()
        last, self._checked_at = self._checked_at, now
        if self.closed:
            return
        self._answered()
        if self.send_blocked:
            what = "a send stayed blocked"
        elif self._pace is not None:
            what = "frames sent stayed unread"
        elif self._frame is not None and not self._transport_empty():
            what = "its socket stayed full"
        else:
            self._waited = 0.0
            return
        if last is not None:
            self._waited += min(now - last, MAX_CHECK_GAP)
        if self._waited > self._stuck_seconds:
            self.drop(f"not reading: {what} for over {self._stuck_seconds:g} s")

    def drop(self, reason: str) -> None:
        """Aborts the connection at once: closing politely would wait on its full buffer."""
        if self.dropped_reason is not None:
            return
        self.dropped_reason = reason
        if self.on_drop is not None:
            self.on_drop(reason)
        transport = self._connection.transport
        if transport is not None:
            transport.abort()
        self._task.cancel()
        self._idle.set()

    async def flush(self) -> None:
        """Waits until every control message is sent, and the frame too unless the client is
        not ready for it (or the client is dropped)."""
        await self._idle.wait()

    async def close(self) -> None:
        """Stops the sender task."""
        self._task.cancel()
        self._idle.set()
        with contextlib.suppress(asyncio.CancelledError, ConnectionClosed):
            await self._task

    def _answered(self) -> None:
        """Takes in the pong of the pace ping, if it came."""
        pace = self._pace
        if pace is not None and pace[2].done():
            self._pace = None
            self._waited = 0.0
            if not pace[2].cancelled() and pace[2].exception() is None:
                self._frames_read = pace[1]

    def ready_for_frame(self) -> bool:
        """Whether the client can take a frame now: the transport's buffer is empty (the kernel,
        bounded by TCP_NOTSENT_LOWAT, took everything sent) and fewer than `max_unread` frames
        sent are not known to be read (answered pings). A frame waits in its slot, replaced
        by newer ones, until then; the next tick's offer looks again."""
        if not self._transport_empty():
            return False
        return self._ping is None or self.frames_unread < self._max_unread

    def _transport_empty(self) -> bool:
        transport = self._transport
        return transport is None or transport.get_write_buffer_size() == 0

    async def _run(self) -> None:
        try:
            while True:
                await self._wake.wait()
                self._wake.clear()
                while True:
                    if self._control:
                        await self._send(self._control.popleft())
                    elif self._frame is not None and self.ready_for_frame():
                        await self._send_frame()
                    else:
                        break
                self._idle.set()
        except ConnectionClosed:
            self._idle.set()

    async def _send_frame(self) -> None:
        frame, self._frame = self._frame, None
        assert frame is not None
        self.taken_tag = self._frame_tag
        tick = self._frame_tick
        now = self._clock()
        if self._skipped_unnoticed and (
            self._noticed_at is None or now - self._noticed_at >= SKIP_NOTICE_SECONDS
        ):
            notice = skip_notice(self._skipped_unnoticed, tick)
            self._skipped_unnoticed = 0
            self._noticed_at = now
            self.skip_notices += 1
            await self._send(notice)
        await self._send(frame)
        self.frames_sent += 1
        if self.on_frame_sent is not None:
            self.on_frame_sent(tick)
        if (
            self._ping is not None
            and self._pace is None
            and (
                self._pinged_at is None
                or now - self._pinged_at >= PACE_PING_SECONDS
                # The last frame allowed unread: without a ping after it none would follow,
                # no frame being sent until one is answered (ticks faster than the spacing).
                or self.frames_unread >= self._max_unread
            )
        ):
            # One ping at a time: its pong says every frame sent before it was read.
            self._pinged_at = now
            pong = await self._blocking(self._ping())
            self._pace = (now, self.frames_sent, asyncio.ensure_future(pong))

    async def _blocking(self, sending: Awaitable[Any]) -> Any:
        """Awaits a send, timed for `check_stuck`."""
        self._sending_since = self._clock()
        self._waited = 0.0
        try:
            return await sending
        finally:
            self._sending_since = None

    async def _send(self, message: str | bytes) -> None:
        await self._blocking(self._connection.send(message))
