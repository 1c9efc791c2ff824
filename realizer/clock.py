"""The drift-free fixed-rate schedule, as pure arithmetic over times it is given.

Tick k is due at `t0 + k / rate`, computed from k every time, so rounding never accumulates
and a late tick never delays the ones after it. When the caller comes back late by a whole
period or more, that is one overrun; the ticks missed are run in a burst of at most
`max_burst` and the rest are skipped (counted), so a stall is never replayed at full length.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

# `now - t0` times `rate` may fall a hair below an integer for a time exactly on a tick.
_EPSILON = 1e-9


@dataclass
class TickSchedule:
    """Which ticks are due at a given time. `next_index` is the next tick not yet taken."""

    rate: float
    t0: float
    max_burst: int = 4
    next_index: int = 0
    overruns: int = 0
    skipped: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"rate must be a finite tick rate > 0 Hz, got {self.rate}")
        if not math.isfinite(self.t0):
            raise ValueError(f"t0 must be a finite time in seconds, got {self.t0}")
        if self.max_burst < 1:
            raise ValueError(f"max_burst must be at least 1, got {self.max_burst}")

    def due_time(self, index: int) -> float:
        """When tick `index` is due (s)."""
        return self.t0 + index / self.rate

    def wait(self, now: float) -> float:
        """Seconds from `now` until the next tick is due (0 when it already is)."""
        return max(0.0, self.due_time(self.next_index) - now)

    def take(self, now: float) -> int:
        """How many ticks to run now; advances past every tick due at `now`."""
        last_due = math.floor((now - self.t0) * self.rate + _EPSILON)
        due = last_due - self.next_index + 1
        if due <= 0:
            return 0
        if due > 1:
            self.overruns += 1
        run = min(due, self.max_burst)
        self.skipped += due - run
        self.next_index += due
        return run
