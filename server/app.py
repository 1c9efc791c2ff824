"""`gaze-realizer serve`: the websockets service around a realizer World.

One endpoint.  Text frames are JSON messages (server.protocol), raw BML (a frame starting with
`<`) or VH Toolkit lines (server.vhmsg), answered by server.dispatch.  A fixed-rate tick steps
the World, routes its feedback and hands each subscriber the newest frame (server.routing); it
never awaits a client (server.outbox).  `GET /healthz` answers JSON with the tick, counts and
tick-time statistics (server.endpoints).  Who may connect and what each connection may send is
judged by server.auth, applied by server.connections (docs/security.md).  This module composes
those parts, runs the tick loop, and starts and stops the service.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import signal
import time
from collections import deque
from typing import Any

from websockets.asyncio.server import Server, ServerConnection, serve

from bml.nvbg import NVBGError
from realizer.clock import TickSchedule
from realizer.scene import DEMO_SCENE, populate
from realizer.world import World
from server import health, metrics, protocol
from server.avatars import AvatarFiles
from server.cluster.link import Link
from server.cluster.node import ClusterNode
from server.collector import Collector
from server.config import ServerConfig, add_arguments, config_from_args
from server.connections import Connections
from server.dispatch import Dispatcher
from server.endpoints import HttpEndpoints
from server.latency import LatencyStats, percentiles
from server.nvbg_requests import NVBGRequests
from server.protocol import message_time
from server.routing import Router
from server.session import Client
from server.submission import Submission
from server.viewer import Viewer
from server.vmc import vmc_sender

__all__ = ["RealizerServer", "ServerConfig", "add_arguments", "config_from_args", "run"]

log = logging.getLogger("gaze_realizer.server")

# In a cluster, how long after its own tick (as a share of the tick period) a node's frame
# waits for the other nodes' ticks of the same slot before it goes out with the latest it has.
# On a loaded machine a peer's tick often comes 5 ms or more after the slot: waiting 0.4 of a
# period, many frames went out a tick behind, and the BML-to-frame latency through the cluster
# was one tick longer than one server's at p99 (bench --cluster).
PEER_WAIT = 0.75


class RealizerServer:
    """The service: a World, its tick, and the connected clients."""

    def __init__(self, config: ServerConfig) -> None:
        self.config = config
        self.world = World(
            rate=config.rate,
            max_characters=config.max_characters,
            max_controllers=config.max_controllers,
            speech_rate_wpm=config.speech_rate_wpm,
            profile=config.profile,
            limits=config.world_limits(),
        )
        self.clients: dict[int, Client] = {}
        # Extra rules are compiled at start-up so a bad directory is reported there.
        nvbg = NVBGRequests(config.nvbg_rules)
        self._server: Server | None = None
        self._tick_task: asyncio.Task[None] | None = None
        self._schedule: TickSchedule | None = None
        self._tick_ms: deque[float] = deque(maxlen=600)
        # The tick's two parts: World.tick (the gaze engine, mostly) and the streaming after it.
        self._world_ms: deque[float] = deque(maxlen=600)
        self._stream_ms: deque[float] = deque(maxlen=600)
        self._late_ms: deque[float] = deque(maxlen=600)
        self._latency = LatencyStats() if config.latency_stats else None
        self._collector = Collector()
        self.metrics = metrics.ServerMetrics(self._metrics_snapshot, self._collector.take_pauses)
        self._health: health.HealthWindow | None = None
        self._viewer = Viewer.of(config) if config.viewer else None
        self.port: int | None = None
        self._stopped = False
        self._vmc = vmc_sender(config)
        self.router = Router(self.world, self.metrics, self._latency)
        endpoints = HttpEndpoints(self._viewer, self.health, self.metrics, self._latency)
        self.connections = Connections(
            config, self.clients, self.router, endpoints, self.metrics, self._latency
        )
        self.submission = submission = Submission(
            self.world,
            self.router,
            self.metrics,
            self._latency,
            config.max_bml_bytes,
            lambda: self._stopped,
        )
        self.dispatcher = Dispatcher(
            config,
            self.world,
            self.clients,
            self.connections,
            self.router,
            submission,
            nvbg,
            AvatarFiles(config.avatars),
        )
        self.cluster: ClusterNode | None = None
        if config.nats is not None:
            self.cluster = self._join(config.nats)
        elif config.demo:
            populate(self.world, DEMO_SCENE)

    def _join(self, url: str) -> ClusterNode:
        """This server as a node of the cluster at `url`: its parts routed through the node."""
        config = self.config
        link = Link(url, config.cluster, config.node)
        node = ClusterNode(
            link,
            self.world,
            self.clients,
            config.rate * config.time_scale,
            self.router,
            self.dispatcher.handle_text,
            self.submission.submit,
        )
        self.router.cluster = node
        self.router.snapshot = lambda: node.snapshot(self.world.snapshot())
        self.dispatcher.cluster = node
        self.submission.cluster = node
        return node

    @property
    def dropped_clients(self) -> int:
        """Clients dropped by their sender (stuck, or too far behind on frames)."""
        return self.connections.dropped

    # ---------------------------------------------------------------- lifecycle

    async def start(self) -> None:
        """Binds the socket (port 0 picks a free one, see `port`) and starts the tick."""
        if self.cluster is not None:
            await self.cluster.start()
            if self.config.demo:
                self.cluster.populate(DEMO_SCENE)
        self._server = await serve(
            self._serve_connection,
            self.config.host,
            self.config.port,
            compression=None,
            process_request=self.connections.process_request,
            max_size=self.config.max_message_bytes,
            max_queue=64,
            write_limit=2**16,
            ping_interval=10,
            ping_timeout=10,
            close_timeout=2,
            logger=logging.getLogger("gaze_realizer.websockets"),
        )
        self.port = self._server.sockets[0].getsockname()[1]
        loop = asyncio.get_running_loop()
        frequency = self.config.rate * self.config.time_scale
        t0 = loop.time()
        if self.cluster is not None:
            # Every node ticks at the same wall-clock instants, the slots of ClusterNode.slot.
            t0 += -time.time() % (1.0 / frequency)
        self._schedule = TickSchedule(frequency, t0)
        self._collector.start()
        self._health = health.HealthWindow(loop.time())
        self._tick_task = asyncio.create_task(self._tick_loop(), name="tick")
        log.info(
            "serving on ws://%s:%s at %g Hz (%d characters)",
            self.config.host,
            self.port,
            self.config.rate,
            len(self.world.characters),
        )
        if self._viewer is not None:
            if self._viewer.installed:
                log.info("viewer on http://%s:%s/", self.config.host, self.port)
            else:
                log.warning(
                    "no viewer: %s is missing (install Node.js and npm, then `make serve`)",
                    self._viewer.modules,
                )

    async def stop(self) -> None:
        """Ends what runs (interrupted end feedback), flushes every client, closes."""
        if self._stopped:
            return
        self._stopped = True
        if self._tick_task is not None:
            self._tick_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._tick_task
            self._tick_task = None
        self._collector.stop()
        if self.cluster is not None:
            await self.cluster.leave()
        self.router.route(self.world.shutdown())
        if self.cluster is not None:
            await self.cluster.stop()
        clients = list(self.clients.values())
        if clients:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self.config.shutdown_grace):
                    await asyncio.gather(*(c.outbox.flush() for c in clients))
        if self._server is not None:
            self._server.close()
            await self._server.wait_closed()
            self._server = None
        for client in clients:
            await client.outbox.close()
        log.info("stopped")

    # ---------------------------------------------------------------- tick

    async def _tick_loop(self) -> None:
        loop = asyncio.get_running_loop()
        schedule = self._schedule
        assert schedule is not None
        while True:
            # Sleeping even for 0 s lets clients' messages in when ticks run late.
            await asyncio.sleep(schedule.wait(loop.time()))
            now = loop.time()
            late = now - schedule.due_time(schedule.next_index)
            if late >= 0.0:  # how late the loop woke for the tick
                self._late_ms.append(late * 1000.0)
            count = schedule.take(now)
            if self.cluster is None:
                self.run_ticks(count)
            elif count:
                self.cluster.set_slot(now - schedule.due_time(schedule.next_index - 1))
                await self._cluster_ticks(count, self.cluster, 1.0 / schedule.rate)
            if self._health is not None and self._health.due(now):
                self._health.sample(
                    now, self.world.tick_index, schedule.overruns, health.own_rss_bytes()
                )
                self.metrics.take_gc_pauses()  # so that they never pile up unscraped

    async def _cluster_ticks(self, count: int, cluster: ClusterNode, period: float) -> None:
        """A node's due ticks, then its frame once the other nodes' ticks of the same slot are
        in (or `PEER_WAIT` of a period has passed)."""
        self.run_ticks(count, frames=False)
        if not self._frames_wanted():
            return
        await cluster.wait_peers(cluster.slot, PEER_WAIT * period)
        started = time.perf_counter()
        try:
            self.router.stream(self.clients.values(), (), True)
        except Exception:
            log.exception("frames of tick %d failed", self.world.tick_index)
        self._stream_ms.append((time.perf_counter() - started) * 1000.0)

    def _frames_wanted(self) -> bool:
        return any(
            c.subscription is not None and c.subscription.frames != "none"
            for c in self.clients.values()
        )

    def run_ticks(self, count: int, frames: bool = True) -> None:
        """Runs `count` due ticks back to back (more than one: catching up after a stall).

        Every tick routes its feedback, but only the last one encodes a frame (if `frames`):
        nothing is sent between the ticks of a burst, so each sender would replace the earlier
        frames unsent.
        """
        for k in range(count):
            started = time.perf_counter()
            try:
                self.tick(frames=frames and k == count - 1)
            except Exception:
                log.exception("tick %d failed", self.world.tick_index)
            seconds = time.perf_counter() - started
            self._tick_ms.append(seconds * 1000.0)
            self.metrics.tick(seconds)

    def tick(self, *, frames: bool = True) -> None:
        """One step of the world: feedback to whoever wants it and, with `frames`, the newest
        frame to every subscriber."""
        latency = self._latency
        tick_started = time.monotonic()
        started = time.perf_counter()
        if self.cluster is not None:
            self.cluster.before_tick()
        feedback = self.world.tick()
        world_done = time.perf_counter()
        self._world_ms.append((world_done - started) * 1000.0)
        if latency is not None:
            for fb in feedback:
                if fb.kind == "block_start" and fb.block_id is not None:
                    latency.started(fb.character, fb.block_id, self.world.tick_index, tick_started)
        if self._vmc is not None:
            self._vmc.send(self.world)
        self.router.stream(self.clients.values(), feedback, frames)
        if self.cluster is not None:
            # Last, so that the tick goes out to the other nodes as soon as the loop yields
            # (its feedback is on its way to them just before it).
            self.cluster.after_tick(self._frames_wanted())
        self._stream_ms.append((time.perf_counter() - world_done) * 1000.0)

    # ---------------------------------------------------------------- clients

    async def _serve_connection(self, connection: ServerConnection) -> None:
        # handle_text is looked up for each connection: whatever answers the server's text
        # frames at the time answers this connection's.
        await self.connections.serve(connection, self.handle_text)

    def handle_text(self, client: Client, text: str, arrived: float | None = None) -> None:
        """Answers one text frame (received at `arrived`, time.monotonic(), default now); every
        failure is an error reply to this client only (server.dispatch)."""
        self.dispatcher.handle_text(client, text, arrived)

    def register(self, client: Client) -> None:
        """Counts `client` among the connected ones (its frames stamped with --latency-stats)."""
        self.connections.register(client)

    # ---------------------------------------------------------------- status

    def health(self) -> dict[str, Any]:
        """The body of GET /healthz."""
        body = {
            **(self._health.status() if self._health else {"status": "ok"}),
            "protocol": protocol.PROTOCOL_VERSION,
            "tick": self.world.tick_index,
            "time": message_time(self.world),
            "rate": self.config.rate,
            "characters": len(self.world.characters),
            "pawns": len(self.world.pawns),
            "clients": len(self.clients),
            "authenticating": self.connections.gate.waiting.total,
            "overruns": self._schedule.overruns if self._schedule else 0,
            "skipped_ticks": self._schedule.skipped if self._schedule else 0,
            "dropped_clients": self.dropped_clients,
            "gc": self._collector.health(),
            "tick_ms": _percentiles(self._tick_ms),
            "world_ms": _percentiles(self._world_ms),
            "stream_ms": _percentiles(self._stream_ms),
            "late_ms": _percentiles(self._late_ms),
        }
        if self._latency is not None:
            body["latency"] = self._latency.summary()
        if self.cluster is not None:
            body["cluster"] = self.cluster.health()
        return body

    def _metrics_snapshot(self) -> metrics.Snapshot:
        live = list(self.clients.values())
        schedule = self._schedule
        frames_sent, frames_dropped = self.connections.frames()
        cluster = self.cluster
        extra = {}
        if cluster is not None:
            extra = {
                "cluster_nodes": len(cluster.membership.live),
                "cluster_characters": len(cluster.directory.known()),
                "cluster_adopted": cluster.ownership.adopted,
                "cluster_dropped": cluster.link.dropped,
            }
        return metrics.Snapshot(
            characters=len(self.world.characters),
            pawns=len(self.world.pawns),
            clients=len(live),
            subscribers=sum(c.subscription is not None for c in live),
            ticks=schedule.next_index if schedule else 0,
            overruns=schedule.overruns if schedule else 0,
            skipped_ticks=schedule.skipped if schedule else 0,
            frames_sent=frames_sent,
            frames_dropped=frames_dropped,
            degraded=bool(self._health and self._health.reasons()),
            **extra,
        )


def _percentiles(values: deque[float]) -> dict[str, float | int]:
    """p50 / p99 / max (ms) of a deque of millisecond figures, and their count."""
    return {**percentiles(values), "samples": len(values)}


async def serve_forever(config: ServerConfig) -> None:
    """Runs the server until SIGINT or SIGTERM, then shuts down cleanly."""
    server = RealizerServer(config)
    await server.start()
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError):
            loop.add_signal_handler(sig, stop.set)
    try:
        await stop.wait()
    finally:
        log.info("shutting down")
        await server.stop()


def run(args: argparse.Namespace) -> int:
    """Entry point of `gaze-realizer serve`."""
    logging.basicConfig(
        level=getattr(logging, str(args.log_level).upper(), logging.INFO),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        config = config_from_args(args)
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    try:
        asyncio.run(serve_forever(config))
    except NVBGError as exc:
        log.error("cannot load --nvbg-rules: %s", exc)
        return 2
    except OSError as exc:
        log.error("cannot serve on %s:%s: %s", config.host, config.port, exc)
        return 1
    return 0
