"""Which nodes are up: a heartbeat each node writes to the nodes bucket, which expires.

A node is live while its key is in the bucket (written every `state.NODE_HEARTBEAT_S`, gone
`state.NODE_TTL_S` after the last write). Every node reads the keys twice a second and so sees
the same membership within about a second. A node leaves once its key has been missing from
the reads for `MISSING_S`, not at the first read without it: a read of the keys while a
heartbeat replaces its key now and then comes back without it, or empty (nats-py's `keys()`
raises NoKeysError), and a node that took that as a departure would adopt every character of
a node that is up. Right after a node (re)connects to NATS, the keys may be missing for nodes
that are up (NATS expired them while it was away), so a node acts on a departure only once it
has been connected for `GRACE_S`: it never adopts the characters of a node that is merely slow
to write its next heartbeat after a NATS restart.
"""

from __future__ import annotations

import time
from collections.abc import Iterable

from server.cluster import state

POLL_S = 0.5
GRACE_S = state.NODE_TTL_S + 1.0
MISSING_S = 2 * POLL_S  # at least two reads in a row without the node's key


class Membership:
    """The live nodes as this node last read them."""

    def __init__(self, me: str, now: float) -> None:
        self.me = me
        self.live: frozenset[str] = frozenset({me})
        self.connected_since = now
        self._missing: dict[str, float] = {}  # live node -> when a read first lacked it
        self.started = time.time()

    def reconnected(self, now: float) -> None:
        """NATS is back: departures are not trusted for `GRACE_S`."""
        self.connected_since = now

    def settled(self, now: float) -> bool:
        """Whether membership has been read long enough since (re)connecting to act on it."""
        return now - self.connected_since >= GRACE_S

    def update(self, nodes: Iterable[str], now: float) -> tuple[frozenset[str], frozenset[str]]:
        """The nodes read from the bucket (this one always counts): (joined, left).

        A live node missing from the read is kept until it has been missing for `MISSING_S`,
        and before this node has settled: it may only be waiting to write its heartbeat again."""
        read = frozenset(nodes) | {self.me}
        for node in read:
            self._missing.pop(node, None)
        for node in self.live - read:
            since = self._missing.setdefault(node, now)
            if now - since < MISSING_S or not self.settled(now):
                read |= {node}
        joined, left = read - self.live, self.live - read
        for node in left:
            del self._missing[node]
        self.live = read
        return joined, left

    def record(self) -> bytes:
        """This node's heartbeat record."""
        return state.NodeRecord(node=self.me, started=self.started).dump()
