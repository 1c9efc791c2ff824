"""BML blocks into the World on behalf of clients: raw BML frames, `bml` messages, VH lines
and `nvbg` requests that run end here.

A block is measured, parsed and queued; a document that cannot run is answered with its
warningFeedback and a `bad_bml` error, an accepted one with `ok` (JSON submitters), and its
origin is registered with the Router so that its feedback finds the submitter.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, NoReturn

from bml.errors import BMLError
from realizer.errors import WorldError
from realizer.world import World
from server import metrics, protocol
from server.latency import LatencyStats
from server.routing import Router
from server.session import Client, Origin
from server.vh_lines import warning_text

if TYPE_CHECKING:
    from server.cluster.node import ClusterNode


def only_character(world: World) -> str | None:
    """The character a request naming none is for: the world's one, if it has only one."""
    names = world.characters
    return names[0] if len(names) == 1 else None


class Submission:
    """Queues clients' blocks on the World and routes their immediate feedback."""

    def __init__(
        self,
        world: World,
        router: Router,
        server_metrics: metrics.ServerMetrics,
        latency: LatencyStats | None,
        max_bml_bytes: int,
        stopped: Callable[[], bool],
    ) -> None:
        self._world = world
        self._router = router
        self._metrics = server_metrics
        self._latency = latency
        self._max_bml_bytes = max_bml_bytes
        # Whether the server has stopped ticking (server.app's stop has begun).
        self._stopped = stopped
        # In a cluster: blocks for other nodes' characters go there (server.cluster.node).
        self.cluster: ClusterNode | None = None

    def only_character(self) -> str | None:
        """The character a request naming none is for: the only one there is (in a cluster,
        on any node)."""
        if self.cluster is None:
            return only_character(self._world)
        return self.cluster.directory.only_character()

    def _forwarded(self, client: Client, text: str, name: str | None, origin: Origin) -> bool:
        """Whether the block is for another node's character, and so was sent there."""
        owner = None if self.cluster is None else self.cluster.directory.remote_owner(name)
        if owner is None or name is None:
            return False
        assert self.cluster is not None
        self.cluster.forwarding.forward_submit(client, text, name, origin, owner)
        return True

    def submit(
        self, client: Client, text: str, character: str | None, origin: Origin, arrived: float
    ) -> None:
        """Queues a BML block (received at `arrived`) and replies; its feedback goes to
        `origin` and to subscribers."""
        # A lone surrogate (a JSON "\ud800" escape) is counted here and refused by parse_bml.
        size = len(text.encode("utf-8", errors="surrogatepass"))
        if size > self._max_bml_bytes:
            raise protocol.ProtocolError(
                "too_large",
                f"the BML is {size} bytes; this server accepts at most "
                f"{self._max_bml_bytes} bytes of BML per message",
                origin.request_id,
            )
        if character is not None and self._forwarded(client, text, character, origin):
            return  # its owner parses it (and answers what is wrong with it)
        world = self._world
        parse_started = time.perf_counter()
        try:
            block = world.parse_bml(text, max_bytes=self._max_bml_bytes)
        except BMLError as err:
            self._metrics.parsed(time.perf_counter() - parse_started)
            target = character or self.only_character()
            if self._forwarded(client, text, target, origin):
                return  # its owner reports what is wrong with it, as for any block of its own
            self._metrics.block_refused()
            self._reject(err, target, origin)
        self._metrics.parsed(time.perf_counter() - parse_started)
        name = character or block.character or self.only_character()
        if self._forwarded(client, text, name, origin):
            return
        if name is None:
            raise protocol.ProtocolError(
                "unknown_character",
                "which character? give 'character', a characterId attribute, or run a single "
                "character",
                origin.request_id,
            )
        try:
            immediate = world.submit_block(block, name)
        except WorldError as exc:
            raise protocol.ProtocolError(exc.code, exc.message, origin.request_id) from None
        rejected = [f for f in immediate if f.kind == "warning" and f.status == "rejected"]
        if rejected:
            # A block of this id already runs: its origin stays the one that submitted it.
            self._router.route(immediate, origin)
            raise protocol.ProtocolError(
                "bad_bml", warning_text(rejected[0].xml), origin.request_id
            )
        # Registered only once accepted; the block's later feedback is routed by this key.
        self._router.expect(name, block.id, origin)
        self._metrics.block_accepted()
        if self._latency is not None:
            self._latency.queued(name, block.id, arrived, world.tick_index + 1)
        if origin.style == "json":
            client.send_json(protocol.ok(origin.request_id, character=name, block=block.id))
        self._router.route(immediate, origin)
        if self._stopped():
            # No tick will ever start this block: end it (interrupted) like those running when
            # the shutdown began, rather than leave its submitter waiting for an end.
            self._router.route(world.shutdown())

    def _reject(self, err: BMLError, character: str | None, origin: Origin) -> NoReturn:
        """A document that cannot run: its warningFeedback to `character`, then an error."""
        try:
            rejected = self._world.reject(err, character)
        except WorldError as exc:
            raise protocol.ProtocolError(exc.code, exc.message, origin.request_id) from None
        self._router.route(rejected, origin)
        raise protocol.ProtocolError("bad_bml", warning_text(rejected[0].xml), origin.request_id)
