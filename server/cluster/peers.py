"""What a node knows of the others' ticks: their latest frames and target points, decoded when
a frame is built, and what each of them wants of this node's ticks.

A node publishes its tick only with what someone wants: its characters' frame while some
other node has frame subscribers, and the world points of the targets other nodes' gazes name
(server.cluster.wire). Wants are repeated every `WANT_REFRESH_S` and forgotten after
`WANT_TTL_S`, so that a node that dies stops costing the others anything.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field

import numpy as np

from realizer.snapshot import Snapshot
from server.cluster import wire

WANT_REFRESH_S = 1.0
WANT_TTL_S = 3.0


@dataclass
class Wants:
    """What the other nodes want of this node's ticks, each until its expiry (s, monotonic)."""

    frames: dict[str, float] = field(default_factory=dict)
    points: dict[str, tuple[frozenset[str], float]] = field(default_factory=dict)

    def take(self, payload: bytes, me: str, now: float) -> None:
        """One node's want message: `{"node", "frames": bool, "points": {owner: [key, ...]}}`."""
        message = json.loads(payload)
        node = str(message["node"])
        if node == me:
            return
        if message.get("frames"):
            self.frames[node] = now + WANT_TTL_S
        else:
            self.frames.pop(node, None)
        keys = message.get("points", {}).get(me, [])
        if keys:
            self.points[node] = (frozenset(str(k) for k in keys), now + WANT_TTL_S)
        else:
            self.points.pop(node, None)

    def expire(self, now: float) -> None:
        """Forgets the wants that were not repeated in time."""
        for node in [n for n, until in self.frames.items() if until < now]:
            del self.frames[node]
        for node in [n for n, (_, until) in self.points.items() if until < now]:
            del self.points[node]

    def forget(self, node: str) -> None:
        """A node that is gone wants nothing."""
        self.frames.pop(node, None)
        self.points.pop(node, None)

    def point_keys(self) -> list[str]:
        """Every point some node wants, sorted (the order of a tick's points)."""
        keys: set[str] = set()
        for wanted, _ in self.points.values():
            keys |= wanted
        return sorted(keys)


def want_message(node: str, frames: bool, points: dict[str, list[str]]) -> bytes:
    """This node's want message (see `Wants.take`)."""
    return json.dumps({"node": node, "frames": frames, "points": points}).encode()


class PeerTicks:
    """The latest complete tick of every other node, and the layouts that decode them."""

    def __init__(self) -> None:
        self._assemblers: dict[str, wire.TickAssembler] = {}
        self.latest: dict[str, wire.NodeTick] = {}
        self.layouts: dict[str, wire.Layout] = {}
        self._decoded: dict[str, tuple[wire.NodeTick, Snapshot]] = {}
        self.errors = 0

    def take_chunk(self, node: str, chunk: bytes) -> wire.NodeTick | None:
        """A chunk of `node`'s tick; the tick once complete (a malformed chunk is counted and
        dropped)."""
        assembler = self._assemblers.setdefault(node, wire.TickAssembler())
        try:
            done = assembler.add(chunk)
        except wire.WireError:
            self.errors += 1
            return None
        if done is not None:
            self.latest[node] = done
        return done

    def take_layout(self, node: str, payload: bytes) -> None:
        """`node`'s layout message."""
        try:
            self.layouts[node] = wire.decode_layout(payload)
        except wire.WireError:
            self.errors += 1

    def forget(self, node: str) -> None:
        """A node that is gone: its frame and points no longer count."""
        for table in (self._assemblers, self.latest, self.layouts, self._decoded):
            table.pop(node, None)  # type: ignore[attr-defined]

    def snapshots(self) -> list[Snapshot]:
        """The latest frame of every node that sent one its layout decodes, decoded once."""
        out = []
        for node, tick in self.latest.items():
            cached = self._decoded.get(node)
            if cached is not None and cached[0] is tick:
                out.append(cached[1])
                continue
            layout = self.layouts.get(node)
            if layout is None or tick.counts is None:
                continue
            try:
                snapshot = tick.snapshot(layout)
            except wire.WireError:
                continue  # a layout change on its way: this node's next tick will do
            self._decoded[node] = (tick, snapshot)
            out.append(snapshot)
        return out

    def points(self) -> tuple[list[str], np.ndarray]:
        """The target points of every node's latest tick: keys and positions `(K, 3)`."""
        ticks = [t for t in self.latest.values() if t.keys]
        if not ticks:
            return [], np.zeros((0, 3))
        keys = [k for t in ticks for k in t.keys]
        return keys, np.concatenate([t.point_positions for t in ticks])

    def owners(self) -> set[str]:
        """The nodes whose latest frame holds characters: those a merged frame waits for (a
        node's first characters count from its first frame that has them)."""
        return {n for n, t in self.latest.items() if t.counts is not None and len(t.counts)}

    def slot(self, node: str) -> int | None:
        """The slot of `node`'s latest complete tick."""
        tick = self.latest.get(node)
        return None if tick is None else tick.slot
