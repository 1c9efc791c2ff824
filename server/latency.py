"""BML-to-frame latency, stamped inside the server (`serve --latency-stats`, for benchmarks).

Every stamp is `time.monotonic()`, the clock a client on the same host can compare with. For
each accepted BML block the server keeps:

- `arrived`: the websocket message holding it was handed to the server's message handler;
- `queued`: parsed and queued for the next tick (`parse` = queued - arrived);
- the tick that started it (`wait` = its start - queued; `tick` = its length), and whether that
  was the first tick after arrival (`late_starts` counts those that were not: an APPEND block
  waiting its turn, or a bug);
- `first_sent` / `last_sent`: the first frame of that tick or a later one went out on the socket
  (the websocket send returned) to the first / the last of the clients that were streaming the
  character when the tick ran (`send_*` = that - end of the tick; `total_*` = that - arrived).

A block whose tick streams to nobody gives no sample; one whose subscribers go away before
receiving the frame is counted in `incomplete`.

`arrived` is when the event loop got to the message: one that reached the socket while a tick
was running is stamped after that tick. `GET /latency` lists each block's raw stamps, so that a
client on the same host can put its own send time in place of `arrived` (the benchmark does).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# A started block whose frame some subscriber has not been sent this many ticks later is given
# up (a client that unsubscribed, or is so slow it would be dropped anyway).
STALE_TICKS = 600

STAGES = ("parse", "wait", "tick", "send_first", "send_last", "total_first", "total_last")


@dataclass
class _Pending:
    character: str
    block: str
    arrived: float
    queued: float
    next_tick: int
    start_tick: int | None = None
    tick_started: float = 0.0
    tick_ended: float = 0.0
    waiting: set[int] = field(default_factory=set)
    first_sent: float | None = None
    last_sent: float = 0.0


class LatencyStats:
    """The stamps of the last `keep` blocks, summarised for GET /healthz."""

    def __init__(self, keep: int = 1000, max_pending: int = 1000) -> None:
        self._samples: deque[_Pending] = deque(maxlen=keep)
        self._pending: dict[tuple[str, str], _Pending] = {}
        # Started blocks whose frame has not reached every subscriber yet.
        self._sending: list[_Pending] = []
        self._max_pending = max_pending
        self.late_starts = 0
        self.incomplete = 0

    def queued(self, character: str, block: str, arrived: float, next_tick: int) -> None:
        """A block accepted from a message that arrived at `arrived`; `next_tick` will run next."""
        if len(self._pending) >= self._max_pending:
            # Blocks that never start (APPEND behind a long one) must not grow this for good.
            self._pending.pop(next(iter(self._pending)))
            self.incomplete += 1
        self._pending[(character, block)] = _Pending(
            character, block, arrived, time.monotonic(), next_tick
        )

    def started(self, character: str, block: str, tick: int, tick_started: float) -> None:
        """The block started on `tick`, which began at `tick_started`."""
        pending = self._pending.get((character, block))
        if pending is None or pending.start_tick is not None:
            return
        pending.start_tick = tick
        pending.tick_started = tick_started
        if tick > pending.next_tick:
            self.late_starts += 1

    def tick_done(self, tick: int, streaming: Iterable[tuple[int, frozenset[str] | None]]) -> None:
        """Frames of `tick` were offered to `streaming` (client number, characters or None)."""
        ended = time.monotonic()
        clients = list(streaming)
        stale = [p for p in self._sending if (p.start_tick or 0) < tick - STALE_TICKS]
        for pending in stale:
            self._sending.remove(pending)
            self.incomplete += 1
        for key, pending in list(self._pending.items()):
            if pending.start_tick != tick:
                continue
            del self._pending[key]
            pending.tick_ended = ended
            pending.waiting = {
                n for n, names in clients if names is None or pending.character in names
            }
            if pending.waiting:
                self._sending.append(pending)

    def frame_sent(self, client: int, tick: int) -> None:
        """Client `client`'s websocket send of the frame of `tick` returned just now."""
        if not self._sending:
            return
        now = time.monotonic()
        for pending in list(self._sending):
            if client not in pending.waiting or tick < (pending.start_tick or 0):
                continue
            pending.waiting.discard(client)
            if pending.first_sent is None:
                pending.first_sent = now
            if not pending.waiting:
                self._sending.remove(pending)
                pending.last_sent = now
                self._samples.append(pending)

    def client_gone(self, client: int) -> None:
        """A client disconnected: the frames it was still owed will never be sent."""
        for pending in list(self._sending):
            pending.waiting.discard(client)
            if not pending.waiting:
                self._sending.remove(pending)
                self.incomplete += 1

    def summary(self) -> dict[str, Any]:
        """p50 / p99 / max (ms) of each stage over the kept samples, and the counts."""
        out: dict[str, Any] = {
            "samples": len(self._samples),
            "late_starts": self.late_starts,
            "incomplete": self.incomplete,
        }
        if self._samples:
            table = np.array([_stages(p) for p in self._samples]) * 1000.0
            for i, stage in enumerate(STAGES):
                out[stage] = percentiles(table[:, i])
        return out

    def blocks(self) -> list[dict[str, Any]]:
        """The kept samples' raw stamps (s, time.monotonic()), oldest first: `GET /latency`."""
        return [
            {
                "character": p.character,
                "block": p.block,
                "tick": p.start_tick,
                "arrived": p.arrived,
                "queued": p.queued,
                "tick_started": p.tick_started,
                "tick_ended": p.tick_ended,
                "first_sent": p.first_sent,
                "last_sent": p.last_sent,
            }
            for p in self._samples
        ]


def percentiles(values: Iterable[float]) -> dict[str, float]:
    """p50, p99 and max of `values` (ms), to 4 decimals; zeros when there are none."""
    a = np.fromiter(values, dtype=float)
    if a.size == 0:
        a = np.zeros(1)
    return {
        "p50": round(float(np.percentile(a, 50)), 4),
        "p99": round(float(np.percentile(a, 99)), 4),
        "max": round(float(a.max()), 4),
    }


def _stages(p: _Pending) -> tuple[float, ...]:
    first_sent = p.first_sent if p.first_sent is not None else p.last_sent
    return (
        p.queued - p.arrived,
        p.tick_started - p.queued,
        p.tick_ended - p.tick_started,
        first_sent - p.tick_ended,
        p.last_sent - p.tick_ended,
        first_sent - p.arrived,
        p.last_sent - p.arrived,
    )
