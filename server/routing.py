"""Feedback and frames to whoever wants them: the clients subscribed to a character, and the
one that submitted a block.

The Router keeps its followers indexed by character (kept in step with each client's
subscription), so that routing one feedback looks at that character's followers only, and the
origin of every block still running, so that its feedback reaches its submitter in the form it
asked for (JSON, or VH Toolkit lines: server.vh_lines).
"""

from __future__ import annotations

import functools
import itertools
import json
from collections.abc import Callable, Iterable, Sequence
from typing import TYPE_CHECKING, Any

from realizer.feedback import Feedback
from realizer.world import World
from server import compact_streams, encoding, interest, metrics, quantization, vh_lines
from server.latency import LatencyStats
from server.protocol import message_time
from server.session import Client, Origin, Subscription

if TYPE_CHECKING:
    from realizer.snapshot import Snapshot
    from server.cluster.node import ClusterNode


def _compact_key(sub: Subscription) -> tuple[Any, ...]:
    """What compact subscribers must share to share frames."""
    return (sub.coords, sub.characters, sub.region)


class Router:
    """Who follows which character, who submitted which running block, and the frame schema
    binary subscribers were sent."""

    def __init__(
        self, world: World, server_metrics: metrics.ServerMetrics, latency: LatencyStats | None
    ) -> None:
        self._world = world
        self._metrics = server_metrics
        self._latency = latency
        # Feedback subscribers by followed character ("*" ones apart).
        self._followers: dict[str, dict[int, Client]] = {}
        self._followers_of_all: dict[int, Client] = {}
        self._origins: dict[tuple[str, str], Origin] = {}
        self._schema = encoding.SchemaTracker()
        # The compact subscribers' shared streams, by (coords, characters, region).
        self.compact_streams = compact_streams.CompactStreams()
        # The last tick's quaternions and codes per coords, so that a tick quantizes only
        # what moved (server.quantization.QuantizeCache).
        self._quantize_caches: dict[str, quantization.QuantizeCache] = {}
        # In a cluster (server.cluster.node): the frame merges every node's characters, the
        # feedback goes to every node's subscribers and running blocks are recorded.
        self.cluster: ClusterNode | None = None
        self.snapshot: Callable[[], Snapshot] = lambda: world.snapshot()

    def stream(self, clients: Iterable[Client], feedback: Sequence[Feedback], frames: bool) -> None:
        """A tick's frame to every subscriber among `clients` (if `frames`), then its feedback.

        Frames are offered first so that the subscribers' senders wake, and send, before those
        of clients that only get feedback; a client that gets both still receives the tick's
        feedback before its frame (an Outbox sends its control messages first).
        """
        clients = list(clients)
        for client in clients:
            client.outbox.check_stuck()
        streaming = [
            (c, c.subscription)
            for c in clients
            if not c.outbox.closed
            and c.subscription is not None
            and c.subscription.frames != "none"
        ]
        # No snapshot and no encoding when nobody takes frames, or when this tick's frame would
        # be replaced unsent (a burst); the next tick that encodes brings the schema up to date.
        if streaming and frames:
            self._offer_frames(streaming)
        elif not streaming:
            self.compact_streams.keep_only(())  # no subscriber left to base a delta on their states
            self._quantize_caches.clear()
        self.route(feedback)
        if self._latency is not None:
            self._latency.tick_done(
                self._world.tick_index, [(c.number, sub.characters) for c, sub in streaming]
            )

    def _offer_frames(self, streaming: list[tuple[Client, Subscription]]) -> None:
        tick = self._world.tick_index
        due = []
        for client, sub in streaming:
            slot = interest.phase(tick, self._world.rate, sub.max_rate)
            if slot != sub.phase:
                sub.phase = slot
                due.append((client, sub))
        # A stream lives as long as some compact subscription shares it (rate-capped ones too).
        self.compact_streams.keep_only(
            _compact_key(s) for _, s in streaming if s.frames == "compact"
        )
        compact_coords = {s.coords for _, s in streaming if s.frames == "compact"}
        for coords in set(self._quantize_caches) - compact_coords:
            del self._quantize_caches[coords]
        if not due:
            return
        snapshot = self.snapshot()
        self._schema.update(snapshot)
        schema = self._schema.current
        messages: dict[bool, str] = {}
        encoder = encoding.FrameEncoder(snapshot, schema, self._quantize_caches)
        selections = interest.Selections(encoder)
        for client, sub in due:
            names = sub.characters
            if sub.region is not None:
                names = selections.names(sub.coords, sub.characters, sub.region)
                for message in interest.announcements(sub.in_region, names, snapshot.tick):
                    client.outbox.send(message)
                sub.in_region = names
            tag: Any = None
            if sub.frames in ("binary", "compact") and client.schema_sent is not schema:
                kind = sub.frames == "compact"
                if kind not in messages:
                    messages[kind] = schema.message(compact_frames=kind)
                client.outbox.send(messages[kind])
                client.schema_sent = schema
            if sub.frames == "binary":
                frame: str | bytes = encoder.binary_frame(sub.coords, names, sub.binary_version)
            elif sub.frames == "compact":
                rows = selections.rows(sub.coords, sub.characters, sub.region)
                frame, tag = self.compact_streams.frame(
                    _compact_key(sub),
                    snapshot.tick,
                    functools.partial(encoder.compact_state, sub.coords, rows),
                    sub,
                    client.outbox.taken_tag,
                )
            else:
                frame = encoder.json_frame(sub.coords, names)
            client.outbox.offer_frame(frame, snapshot.tick, tag)

    def route(self, feedback: Sequence[Feedback], submitter: Origin | None = None) -> None:
        """Sends each feedback to its subscribers and to whoever submitted its block:
        `submitter` when given (a block's immediate feedback, before or without `expect`)."""
        self._metrics.blocks_ended(fb.status for fb in feedback if fb.kind == "block_end")
        cluster = self.cluster
        published: list[tuple[str, str]] = []
        for fb in feedback:
            message = json.dumps(
                {
                    "type": "feedback",
                    "character": fb.character,
                    "kind": fb.kind,
                    "block": fb.block_id,
                    "status": fb.status,
                    "time": message_time(self._world),
                    "xml": fb.xml,
                },
                separators=(",", ":"),
            )
            key = (fb.character, fb.block_id or "")
            origin = submitter or self._origins.get(key)
            if cluster is not None:
                published.append((fb.character, message))
                if fb.kind == "block_end":
                    cluster.ownership.block_ended(*key)
            followers = self._followers.get(fb.character, {})
            for client in itertools.chain(self._followers_of_all.values(), followers.values()):
                client.outbox.send(message)
            if origin is None:
                continue
            number = origin.client.number
            if origin.style == "json" and not (
                number in self._followers_of_all or number in followers
            ):
                origin.client.outbox.send(message)
            elif origin.style == "vh":
                vh_lines.tell(origin, fb)
            if fb.kind == "block_end":
                self._origins.pop(key, None)
        if published and cluster is not None:
            cluster.feedback_out(published)

    def deliver(self, character: str, message: str) -> None:
        """Another node's feedback `message` about its `character`, to our subscribers."""
        followers = self._followers.get(character, {})
        for client in itertools.chain(self._followers_of_all.values(), followers.values()):
            client.outbox.send(message)

    def follows(self, client: Client, character: str) -> bool:
        """Whether `client` gets the feedback of `character` as a subscriber."""
        number = client.number
        return number in self._followers_of_all or number in self._followers.get(character, {})

    def expect(self, character: str, block_id: str, origin: Origin) -> None:
        """Registers `origin` as the submitter of an accepted block: its later feedback is
        routed to it until the block ends."""
        self._origins[(character, block_id)] = origin
        if self.cluster is not None:
            self.cluster.ownership.block_accepted(character, block_id, origin)

    def set_subscription(self, client: Client, subscription: Subscription | None) -> None:
        """Replaces `client`'s subscription (None: none), and its place among the followers."""
        old = client.subscription
        if old is not None and old.feedback:
            self._followers_of_all.pop(client.number, None)
            for name in old.characters or ():
                followers = self._followers.get(name, {})
                followers.pop(client.number, None)
                if not followers:
                    self._followers.pop(name, None)
        client.subscription = subscription
        if subscription is not None and subscription.feedback:
            if subscription.characters is None:
                self._followers_of_all[client.number] = client
            for name in subscription.characters or ():
                self._followers.setdefault(name, {})[client.number] = client

    def forget(self, client: Client) -> None:
        """A client gone: no longer a follower, nor the origin of any block."""
        self.set_subscription(client, None)
        for key in [k for k, o in self._origins.items() if o.client is client]:
            del self._origins[key]
        if self.cluster is not None and client.number >= 0:  # a client of ours, not a proxy
            self.cluster.forwarding.client_gone(client)

    @staticmethod
    def tell_named(clients: Iterable[Client], name: str, change: dict[str, Any]) -> None:
        """Sends `change` (`character.created` or `character.removed`) to the clients whose
        subscription names the character `name`.

        Otherwise a subscriber taking feedback only could not tell a removed character from an
        idle one, nor any subscriber know that its subscription waits for the name to come back,
        or that it came. A `"*"` subscription names no character and follows whichever exist:
        it is not told.
        """
        message = json.dumps(change, separators=(",", ":"))
        for client in clients:
            sub = client.subscription
            if sub is not None and sub.characters is not None and name in sub.characters:
                # A frame waiting to go out still shows a removed character: after the
                # notice it would bring it back.
                if change["type"] == "character.removed":
                    client.outbox.withdraw_frame()
                client.outbox.send(message)
