"""Python's cyclic garbage collector, run between ticks instead of inside them.

CPython collects a generation whenever allocations pass its threshold, inside whatever runs
then: a tick, or a client message being parsed. During `gaze-realizer bench --server` a
collection of the young generations took about 1 ms and one of all about 20 ms, each added to
the tick it fell in (and so to the latency of the frame that tick streams). The server instead
freezes what exists when it starts (modules, the demo scene: `gc.freeze` keeps them out of
every later collection), turns automatic collection off, and after each tick, once the
frames it encoded have gone out (`app`), collects the generation CPython would have collected
by then (its thresholds, and its rule that a full collection waits until the objects new to
the oldest generation are a quarter of those it held after the last one), when the idle time
before the next tick allows; one that keeps not fitting is collected anyway once it is well
overdue, so garbage cycles never pile up.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable

# A due generation waits for idle time at most until its count is this many times its
# threshold: memory stays bounded even when every tick runs late.
OVERDUE_FACTOR = 4


class IdleCollector:
    """Collects between ticks. `start` takes over from automatic collection, `stop` gives it
    back; `collect(idle)` runs at most one generation, if it is due and fits in `idle` s.

    Collection is the process's: with several servers in one process (tests), the first to
    start takes it over and the last to stop gives it back.
    """

    _running_count = 0
    _was_enabled = True

    def __init__(self, clock: Callable[[], float] = time.perf_counter) -> None:
        self._clock = clock
        self._thresholds = gc.get_threshold()
        self._running = False
        # The last measured duration of each generation's collection (s): the estimate of the
        # next. Unknown (0) at first, so each generation is measured once when it comes due.
        self._cost = [0.0, 0.0, 0.0]
        # The oldest generation's size after the last full collection, and the count of
        # young collections at which a full one was last found not worth it yet.
        self._long_lived = 0
        self._full_refused_at: int | None = None
        self.collections = [0, 0, 0]
        self.deferred = 0

    @property
    def running(self) -> bool:
        return self._running

    def start(self) -> None:
        if self._running:
            return
        self._running = True
        cls = IdleCollector
        cls._running_count += 1
        if cls._running_count == 1:
            cls._was_enabled = gc.isenabled()
            gc.collect()  # so that no garbage is frozen
            gc.freeze()
            gc.disable()

    def stop(self) -> None:
        if not self._running:
            return
        self._running = False
        cls = IdleCollector
        cls._running_count -= 1
        if cls._running_count == 0:
            gc.unfreeze()
            if cls._was_enabled:
                gc.enable()

    def due(self) -> int | None:
        """The generation CPython would collect now (the oldest whose count passed its
        threshold, the oldest of all only by `full_collection_worthwhile`), or None."""
        counts = gc.get_count()
        for generation in (2, 1, 0):
            if counts[generation] > self._thresholds[generation] > 0:
                if generation == 2 and not self._full_worthwhile(counts[2]):
                    continue
                return generation
        return None

    def _full_worthwhile(self, count: int) -> bool:
        # Counting the oldest generation walks it, so it is done once per young collection.
        if self._full_refused_at == count:
            return False
        pending = len(gc.get_objects(generation=2)) - self._long_lived
        if full_collection_worthwhile(pending, self._long_lived):
            return True
        self._full_refused_at = count
        return False

    def collect(self, idle: float) -> int | None:
        """Collect the due generation if its last duration fits in `idle` seconds (or it is
        overdue); returns the generation collected, or None."""
        if not self._running:
            return None
        generation = self.due()
        if generation is None:
            return None
        count, threshold = gc.get_count()[generation], self._thresholds[generation]
        if self._cost[generation] > idle and count < OVERDUE_FACTOR * threshold:
            self.deferred += 1
            return None
        started = self._clock()
        gc.collect(generation)
        self._cost[generation] = self._clock() - started
        self.collections[generation] += 1
        if generation == 2:
            self._long_lived = len(gc.get_objects(generation=2))
            self._full_refused_at = None
        return generation


def full_collection_worthwhile(pending: int, long_lived: int) -> bool:
    """CPython's rule for a due full collection (Modules/gcmodule.c, collect_generations):
    only once the objects that reached the oldest generation since the last full collection,
    `pending`, are more than a quarter of the `long_lived` ones it left there."""
    return pending > long_lived / 4
