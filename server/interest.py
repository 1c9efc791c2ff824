"""Interest management: which characters a subscription receives, and how often.

A subscription may name a region, a sphere (a centre and a radius) or an axis-aligned box (two
corners), in its own coords: it then receives the characters whose root is inside it, and is
told when one enters or leaves (`region.enter`, `region.leave`). It may cap its rate
(`max_rate`, frames a second): it is then offered the frames of evenly spaced ticks only, so
that a distant viewer at 30 Hz costs half of one at 60. No I/O here: the server asks.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Region:
    """A sphere (`center`, `radius`) or an axis-aligned box (`low`, `high` corners)."""

    center: tuple[float, float, float] | None = None
    radius: float = 0.0
    low: tuple[float, float, float] | None = None
    high: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        sphere, box = self.center is not None, self.low is not None or self.high is not None
        if sphere == box:
            raise ValueError("a region is a sphere (center, radius) or a box (min, max)")
        if sphere and not (self.radius >= 0.0 and math.isfinite(self.radius)):
            raise ValueError(f"a region's radius must be finite and >= 0, got {self.radius}")
        if box:
            if self.low is None or self.high is None:
                raise ValueError("a box region needs both corners, min and max")
            if any(lo > hi for lo, hi in zip(self.low, self.high, strict=True)):
                raise ValueError(f"a box region's min {self.low} exceeds its max {self.high}")

    def contains(self, positions: np.ndarray) -> np.ndarray:
        """Which of the roots `positions` (N, 3) are inside, boundary included: `(N,)` bool."""
        p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        if self.center is not None:
            d = p - np.asarray(self.center)
            return np.einsum("ij,ij->i", d, d) <= self.radius * self.radius
        assert self.low is not None and self.high is not None
        return np.all((p >= np.asarray(self.low)) & (p <= np.asarray(self.high)), axis=1)


def phase(tick: int, rate: float, max_rate: float | None) -> int:
    """The rate-capped frame slot `tick` falls in: a subscription is offered a tick's frame
    only when its slot differs from that of the last tick it was offered. Without a cap, or
    with one at the tick rate or above, every tick is its own slot."""
    if max_rate is None or max_rate >= rate:
        return tick
    return math.floor(tick * max_rate / rate)


def announcements(before: frozenset[str], now: frozenset[str], tick: int) -> Iterable[str]:
    """The `region.enter` and `region.leave` messages (JSON) from the characters a subscriber
    had in its region, `before`, to those it has at `tick`, `now`; none if nothing changed."""
    entered, left = now - before, before - now
    for kind, names in (("region.leave", left), ("region.enter", entered)):
        if names:
            yield json.dumps(
                {"type": kind, "characters": sorted(names), "tick": tick}, separators=(",", ":")
            )


class Selections:
    """One tick's answers to "which characters does this subscription get", computed once per
    (coords, characters, region) whatever the number of subscriptions asking.

    `encoder` is the tick's server.encoding.FrameEncoder (its snapshot's rows and positions)."""

    def __init__(self, encoder: Any) -> None:
        self._encoder = encoder
        self._rows: dict[tuple[Any, ...], np.ndarray] = {}
        self._names: dict[tuple[Any, ...], frozenset[str]] = {}

    def rows(
        self, coords: str, characters: frozenset[str] | None, region: Region | None
    ) -> np.ndarray:
        """The snapshot rows (increasing) of `characters` (None: all) inside `region`."""
        key = (coords, characters, region)
        rows = self._rows.get(key)
        if rows is None:
            rows = self._encoder.indices(characters)
            if region is not None:
                # One vectorized pass over the roots; what follows is in the region's size.
                rows = rows[region.contains(self._encoder.positions(coords)[rows])]
            self._rows[key] = rows
        return rows

    def names(
        self, coords: str, characters: frozenset[str] | None, region: Region | None
    ) -> frozenset[str]:
        """The names of `rows(coords, characters, region)`."""
        key = (coords, characters, region)
        names = self._names.get(key)
        if names is None:
            everyone = self._encoder.snapshot.characters
            names = frozenset(everyone[i] for i in self.rows(coords, characters, region).tolist())
            self._names[key] = names
        return names
