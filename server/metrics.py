"""`GET /metrics`: the server's counters in the Prometheus text format (prometheus-client).

Each server has a registry of its own (several servers run in one test process). Events are
counted as they happen (`ServerMetrics.tick`, `block_accepted`, ...); what the server already
keeps (characters, clients, the tick schedule, each client's frame counters) is read when
scraped, by `_ServerState`. The registry also holds prometheus-client's process collector
(`process_resident_memory_bytes`, `process_open_fds`, CPU seconds; Linux) and its collectors
of Python's garbage collections and platform.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from http import HTTPStatus

from prometheus_client import (
    CollectorRegistry,
    Counter,
    Histogram,
    generate_latest,
)
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.exposition import CONTENT_TYPE_PLAIN_0_0_4
from prometheus_client.gc_collector import GCCollector
from prometheus_client.platform_collector import PlatformCollector
from prometheus_client.process_collector import ProcessCollector
from prometheus_client.registry import Collector
from websockets.asyncio.server import ServerConnection
from websockets.http11 import Response

PREFIX = "gaze_realizer"

# Seconds; a 60 Hz tick has 16.7 ms, half of which is the fan-out goal.
TICK_BUCKETS = (0.0005, 0.001, 0.002, 0.004, 0.006, 0.008, 0.0167, 0.033, 0.1, 0.5)
PARSE_BUCKETS = (0.0001, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.05, 0.25, 1.0)
GC_BUCKETS = (0.0001, 0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1)

# The labels of gaze_realizer_disconnects_total: how a connection ended.
DISCONNECT_REASONS = ("closed", "lost", "not_reading", "backlog", "other")


def drop_reason(reason: str) -> str:
    """The label of a client the server dropped, from the Outbox's sentence saying why."""
    if reason.startswith("not reading"):
        return "not_reading"
    if "waiting to be sent" in reason:
        return "backlog"
    return "other"


def close_reason(close_code: int | None) -> str:
    """The label of a connection that ended without being dropped, by its close code."""
    if close_code in (1000, 1001):
        return "closed"  # a close handshake: the client left, or the server shut down
    return "lost"  # no handshake (1006): the connection broke or was aborted


@dataclass
class Snapshot:
    """What the server holds, read at each scrape."""

    characters: int
    pawns: int
    clients: int
    subscribers: int
    ticks: int
    overruns: int
    skipped_ticks: int
    frames_sent: int
    frames_dropped: int
    degraded: bool
    # In a cluster (serve --nats): the live nodes, every node's characters, the characters this
    # node adopted from nodes that died, and the NATS messages it could not send.
    cluster_nodes: int | None = None
    cluster_characters: int = 0
    cluster_adopted: int = 0
    cluster_dropped: int = 0


class _ServerState(Collector):
    def __init__(self, read: Callable[[], Snapshot]) -> None:
        self._read = read

    def collect(self) -> Iterator[Metric]:
        s = self._read()
        gauges = (
            ("characters", "characters in the world", s.characters),
            ("pawns", "pawns in the world", s.pawns),
            ("clients", "connected websocket clients", s.clients),
            ("subscribers", "clients with a subscription (frames or feedback)", s.subscribers),
            ("degraded", "1 while GET /healthz says degraded, else 0", int(s.degraded)),
        )
        for name, doc, value in gauges:
            yield GaugeMetricFamily(f"{PREFIX}_{name}", doc, value=value)
        counters = (
            ("ticks", "ticks run or skipped since start", s.ticks),
            ("tick_overruns", "times the tick loop woke after a later tick was due", s.overruns),
            ("ticks_skipped", "due ticks not run (a stall is not replayed)", s.skipped_ticks),
            ("frames_sent", "frames sent to subscribers", s.frames_sent),
            ("frames_dropped", "frames replaced unsent by a newer one", s.frames_dropped),
        )
        for name, doc, value in counters:
            yield CounterMetricFamily(f"{PREFIX}_{name}", doc, value=value)
        if s.cluster_nodes is not None:
            yield GaugeMetricFamily(
                f"{PREFIX}_cluster_nodes", "live nodes of the cluster", value=s.cluster_nodes
            )
            yield GaugeMetricFamily(
                f"{PREFIX}_cluster_characters",
                "characters on every node of the cluster",
                value=s.cluster_characters,
            )
            yield CounterMetricFamily(
                f"{PREFIX}_cluster_adopted",
                "characters taken over from nodes that died",
                value=s.cluster_adopted,
            )
            yield CounterMetricFamily(
                f"{PREFIX}_cluster_messages_dropped",
                "NATS messages not sent (the reconnect buffer was full)",
                value=s.cluster_dropped,
            )


class ServerMetrics:
    """The registry of one server and the counters it moves."""

    def __init__(
        self,
        read: Callable[[], Snapshot],
        gc_pauses: Callable[[], Iterable[tuple[int, float]]] = tuple,
    ) -> None:
        self._gc_pauses = gc_pauses
        self.registry = CollectorRegistry()
        r = self.registry
        self._tick = Histogram(
            f"{PREFIX}_tick_seconds", "duration of one tick", buckets=TICK_BUCKETS, registry=r
        )
        self._parse = Histogram(
            f"{PREFIX}_bml_parse_seconds",
            "time to parse one BML text (refused ones too)",
            buckets=PARSE_BUCKETS,
            registry=r,
        )
        self._accepted = Counter(
            f"{PREFIX}_blocks_accepted", "BML blocks accepted and queued", registry=r
        )
        self._refused = Counter(
            f"{PREFIX}_blocks_refused", "BML texts the parser refused (an error reply)", registry=r
        )
        self._ended = Counter(
            f"{PREFIX}_blocks_ended", "BML blocks ended, by status", ["status"], registry=r
        )
        self._disconnects = Counter(
            f"{PREFIX}_disconnects", "connections ended, by reason", ["reason"], registry=r
        )
        for reason in DISCONNECT_REASONS:
            self._disconnects.labels(reason)
        for status in ("complete", "interrupted"):
            self._ended.labels(status)
        self._gc_pause = Histogram(
            f"{PREFIX}_gc_pause_seconds",
            "duration of one garbage collection, by generation",
            ["generation"],
            buckets=GC_BUCKETS,
            registry=r,
        )
        for generation in ("0", "1", "2"):
            self._gc_pause.labels(generation)
        r.register(_ServerState(read))
        ProcessCollector(registry=r)
        GCCollector(registry=r)
        PlatformCollector(registry=r)

    def tick(self, seconds: float) -> None:
        self._tick.observe(seconds)

    def parsed(self, seconds: float) -> None:
        self._parse.observe(seconds)

    def block_accepted(self) -> None:
        self._accepted.inc()

    def block_refused(self) -> None:
        self._refused.inc()

    def blocks_ended(self, statuses: Iterable[str | None]) -> None:
        for status in statuses:
            self._ended.labels(status or "complete").inc()

    def disconnected(self, reason: str) -> None:
        self._disconnects.labels(reason).inc()

    def take_gc_pauses(self) -> None:
        """Observes the garbage collections since the last call (never from inside one)."""
        for generation, seconds in self._gc_pauses():
            self._gc_pause.labels(str(generation)).observe(seconds)

    def text(self) -> tuple[bytes, str]:
        """The exposition and its content type."""
        self.take_gc_pauses()
        return generate_latest(self.registry), CONTENT_TYPE_PLAIN_0_0_4


def http_response(connection: ServerConnection, server_metrics: ServerMetrics) -> Response:
    """The 200 answer to GET /metrics."""
    body, content_type = server_metrics.text()
    response = connection.respond(HTTPStatus.OK, body.decode("utf-8"))
    del response.headers["Content-Type"]  # respond's text/plain without the format's version
    response.headers["Content-Type"] = content_type
    return response
