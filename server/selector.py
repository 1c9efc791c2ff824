"""An event loop whose timers fire on time, for the fixed-rate tick.

epoll_wait counts whole milliseconds, and the standard library's EpollSelector rounds every
wait up to the next one, so that it never returns early: a tick due in 3.2 ms was woken after
4 ms, and later still by the wake-up itself (measured with the server's loop: 0.74 ms late at
the median, 1.26 ms at p99, which every frame and so every BML-to-frame latency carried). This
selector rounds the whole milliseconds down instead and sleeps the last fraction of one
precisely, after checking without waiting that no socket is ready: timers fire within the OS's
timer slack (about 0.05 ms), sockets are seen as soon as they are ready, except during that
last fraction of a millisecond before a timer is due.
"""

from __future__ import annotations

import asyncio
import math
import selectors
import time
from typing import Any

if hasattr(selectors, "EpollSelector"):

    class PreciseEpollSelector(selectors.EpollSelector):
        """`selectors.EpollSelector` with waits good to the timer slack, not to the
        millisecond."""

        def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
            if timeout is None or timeout <= 0:
                return super().select(timeout)
            whole = whole_milliseconds(timeout)
            if whole > 0:
                # Wakes at most a millisecond early; asyncio then asks again for what is left.
                return super().select(whole)
            ready = super().select(0)
            if ready:
                return ready
            time.sleep(timeout)
            return super().select(0)


def whole_milliseconds(timeout: float) -> float:
    """The wait (s) that epoll, rounding up to whole milliseconds, makes floor(timeout) ms.

    Half a millisecond under: k ms as `k * 1e-3` is often a hair over k ms in binary, and
    rounding up would then wait k + 1 (0.009 s is 9.000000000000001 ms).
    """
    ms = math.floor(timeout * 1e3)
    return (ms - 0.5) * 1e-3 if ms >= 1 else 0.0


def new_event_loop() -> asyncio.AbstractEventLoop:
    """An asyncio loop on `PreciseEpollSelector` (the default loop where there is no epoll:
    kqueue and select take their waits finer than a millisecond)."""
    if not hasattr(selectors, "EpollSelector"):
        return asyncio.new_event_loop()
    return asyncio.SelectorEventLoop(PreciseEpollSelector())


def run(main: Any) -> Any:
    """`asyncio.run(main)` on `new_event_loop()`."""
    with asyncio.Runner(loop_factory=new_event_loop) as runner:
        return runner.run(main)
