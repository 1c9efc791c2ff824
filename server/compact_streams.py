"""The compact streams a server shares among its compact subscribers, and the states they keep.

A stream is one (coords, subset, region) choice: it keeps the last `HISTORY` quantized states
(server.quantization) and encodes each tick's frames (server.compact) once per base, a keyframe
or a delta against one kept state, whatever the number of subscribers; `CompactStreams` gives
each subscriber the frame based on the one its Outbox took to send last.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Hashable, Iterable
from typing import Any

from server.compact import encode
from server.quantization import QuantizedState

# A keyframe at least this often (in ticks), whatever the deltas: a client that lost its state
# some way the server cannot see recovers within it.
KEYFRAME_TICKS = 120
# Quantized states a stream keeps: a delta can be based on a frame at most this many frames old
# (a subscriber that skipped more gets a keyframe). Bounds a stream's memory.
HISTORY = 8


class CompactStream:
    """The compact frames of one (coords, subset, region) choice, shared by its subscribers.

    Keeps the last `HISTORY` quantized states; each tick's frames are encoded once per base
    (keyframe, or delta against one kept state) whatever the number of subscribers."""

    def __init__(self) -> None:
        self._states: deque[QuantizedState] = deque(maxlen=HISTORY)
        self._frames: dict[int | None, bytes] = {}
        self.encodings = 0  # frames encoded, for tests and the benchmark

    @property
    def current(self) -> QuantizedState | None:
        """The newest state, if any."""
        return self._states[-1] if self._states else None

    def push(self, state: QuantizedState) -> None:
        """Makes `state` the current one; states of another schema or coords are forgotten."""
        current = self.current
        if current is not None and (current.schema, current.coords) != (
            state.schema,
            state.coords,
        ):
            self._states.clear()
        self._states.append(state)
        self._frames = {}

    def holds(self, state: Any) -> bool:
        """Whether `state` is one of the kept states (a valid base for the current one)."""
        return any(s is state for s in self._states)

    def frame(self, base: QuantizedState | None) -> bytes:
        """The current state's frame: a delta against `base` if it is kept and in the same
        keyframe period, else a keyframe."""
        state = self.current
        assert state is not None, "push a state first"
        if base is not None and (
            not self.holds(base) or base.tick // KEYFRAME_TICKS != state.tick // KEYFRAME_TICKS
        ):
            base = None
        key = None if base is None else id(base)
        cached = self._frames.get(key)
        if cached is None:
            cached = encode(state, base)
            self._frames[key] = cached
            self.encodings += 1
        return cached


class CompactStreams:
    """A server's compact streams, one per choice its compact subscribers share (`key`)."""

    def __init__(self) -> None:
        self._streams: dict[Hashable, CompactStream] = {}

    def __len__(self) -> int:
        return len(self._streams)

    def stream(self, key: Hashable) -> CompactStream | None:
        """The stream of `key`, if one is kept."""
        return self._streams.get(key)

    def keep_only(self, keys: Iterable[Hashable]) -> None:
        """Forgets the streams no subscription shares any more (bounds their memory)."""
        wanted = set(keys)
        self._streams = {k: v for k, v in self._streams.items() if k in wanted}

    def frame(
        self,
        key: Hashable,
        tick: int,
        state: Callable[[], QuantizedState],
        owner: object,
        taken: Any,
    ) -> tuple[bytes, tuple[object, QuantizedState]]:
        """The frame of `tick` for a subscription `owner` of the stream `key`, and the tag to
        offer it with. `state()` quantizes the tick (called once per stream and tick); `taken`
        is the tag of the frame the subscriber's Outbox took to send last: a delta is based on
        it if it was `owner`'s, else the frame is a keyframe."""
        stream = self._streams.setdefault(key, CompactStream())
        current = stream.current
        if current is None or current.tick != tick:
            stream.push(state())
        base = taken[1] if isinstance(taken, tuple) and taken[0] is owner else None
        frame = stream.frame(base)
        assert stream.current is not None
        return frame, (owner, stream.current)
