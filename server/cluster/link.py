"""A node's connection to NATS: its subjects, and publishing from code that never awaits.

The tick, the dispatcher and the router are synchronous: what they publish is queued here, in
order, and sent by one task per queue, so that a forwarded `character.create` always reaches
the owner before the `bml` sent after it (NATS keeps the order of one connection's messages).
Plain messages (commands, relays, acknowledgements, feedback, ticks) and key-value writes go
through separate queues: a JetStream write waits for its acknowledgement, and a tick's frames
must not wait behind it. Key-value writes go out many at once, each key's newest only (each
key holds one record, so only its last write matters). While NATS is away, plain messages stay
in nats-py's reconnect buffer and key-value writes are retried until they land; the tick goes
on meanwhile.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import itertools
import logging
import urllib.parse
from collections.abc import AsyncIterator, Callable

import nats
from nats.aio.client import Client as NATS
from nats.aio.msg import Msg
from nats.js.api import KeyValueConfig, StorageType
from nats.js.errors import BucketNotFoundError, KeyNotFoundError, NoKeysError
from nats.js.kv import KeyValue

from server.cluster import state

log = logging.getLogger("gaze_realizer.cluster")

# A key-value write that fails (NATS away) is tried again after this long.
RETRY_S = 0.25
MAX_ATTEMPTS = 8
# Key-value writes in flight at once.
WRITE_BATCH = 256


class Subjects:
    """The NATS subjects of one cluster (`gr.<cluster>.…`); node names are subject tokens."""

    def __init__(self, cluster: str) -> None:
        self.prefix = f"gr.{cluster}"

    def command(self, node: str) -> str:
        """Messages for the characters `node` owns, forwarded by a gateway."""
        return f"{self.prefix}.cmd.{node}"

    def relay(self, node: str) -> str:
        """Replies and feedback for the clients connected to `node`."""
        return f"{self.prefix}.to.{node}"

    def feedback(self, node: str) -> str:
        """Every feedback of the characters `node` owns, for subscribers anywhere."""
        return f"{self.prefix}.fb.{node}"

    def tick(self, node: str) -> str:
        """`node`'s tick: its characters' frame and the points others' gazes want."""
        return f"{self.prefix}.tick.{node}"

    def ack(self, node: str) -> str:
        """Acknowledgements of the messages `node` forwarded."""
        return f"{self.prefix}.ack.{node}"

    def layout(self, node: str) -> str:
        """The names that decode `node`'s ticks (server.cluster.wire)."""
        return f"{self.prefix}.layout.{node}"

    @property
    def wants(self) -> str:
        """What each node wants of the others' ticks (frames, target points)."""
        return f"{self.prefix}.want"

    @property
    def pawns(self) -> str:
        """Pawn changes, for every node."""
        return f"{self.prefix}.pawn"

    def all_of(self, kind: str) -> str:
        """Every node's subject of `kind` ("fb", "tick", "layout")."""
        return f"{self.prefix}.{kind}.*"


# A queued key-value write: bucket kind, key, and value (None: delete).
KVWrite = tuple[str, str, bytes | None]


class Link:
    """The NATS connection, the cluster's four buckets, and the two send queues."""

    def __init__(self, url: str, cluster: str, node: str) -> None:
        self.url = url
        # What the log shows of it: never the user and password a URL may carry.
        parts = urllib.parse.urlsplit(url)
        self.where = f"{parts.hostname}:{parts.port}" if parts.hostname else url
        self.cluster = cluster
        self.node = node
        self.subjects = Subjects(cluster)
        self.nc: NATS | None = None
        self.buckets: dict[str, KeyValue] = {}
        self._plain: asyncio.Queue[tuple[str, bytes, str]] = asyncio.Queue()
        self._writes: asyncio.Queue[KVWrite] = asyncio.Queue()
        self._tasks: list[asyncio.Task[None]] = []
        self.dropped = 0  # plain messages NATS's reconnect buffer had no room for
        self.on_reconnected: Callable[[], None] = lambda: None

    async def connect(self) -> None:
        """Connects (retrying for ever once connected) and opens or creates the buckets."""

        async def reconnected() -> None:
            log.info("NATS: reconnected to %s", self.where)
            self.on_reconnected()

        async def disconnected() -> None:
            log.warning("NATS: disconnected from %s", self.where)

        async def error(exc: Exception) -> None:
            log.warning("NATS: %s", exc)

        self.nc = await nats.connect(
            self.url,
            name=f"gaze-realizer {self.node}",
            max_reconnect_attempts=-1,
            reconnect_time_wait=0.25,
            connect_timeout=5,
            reconnected_cb=reconnected,
            disconnected_cb=disconnected,
            error_cb=error,
            pending_size=64 * 1024 * 1024,
        )
        js = self.nc.jetstream()
        for kind in ("characters", "pawns", "blocks", "nodes"):
            name = state.bucket(self.cluster, kind)
            ttl = state.NODE_TTL_S if kind == "nodes" else None
            try:
                self.buckets[kind] = await js.key_value(name)
            except BucketNotFoundError:
                self.buckets[kind] = await js.create_key_value(
                    KeyValueConfig(bucket=name, ttl=ttl, storage=StorageType.FILE, history=1)
                )
        self._tasks = [
            asyncio.create_task(self._send_plain(), name="nats-plain"),
            asyncio.create_task(self._send_writes(), name="nats-kv"),
        ]

    @property
    def max_payload(self) -> int:
        """The largest message the NATS server takes (bytes)."""
        assert self.nc is not None
        return self.nc.max_payload

    async def subscribe(self, subject: str, handler: Callable[[Msg], None]) -> None:
        """Calls `handler` for every message on `subject`; what it raises is logged."""
        assert self.nc is not None

        async def callback(msg: Msg) -> None:
            try:
                handler(msg)
            except Exception:
                log.exception("cluster message on %s failed", msg.subject)

        await self.nc.subscribe(subject, cb=callback)

    def publish(self, subject: str, payload: bytes, reply: str = "") -> None:
        """Queues a plain message (with a subject for its answer, `reply`); sent in order."""
        self._plain.put_nowait((subject, payload, reply))

    def put(self, kind: str, key: str, value: bytes) -> None:
        """Queues the write of `value` at `key` of bucket `kind`."""
        self._writes.put_nowait((kind, key, value))

    def delete(self, kind: str, key: str) -> None:
        """Queues the deletion of `key` from bucket `kind` (nothing if it is not there)."""
        self._writes.put_nowait((kind, key, None))

    async def keys(self, kind: str) -> list[str]:
        """The keys of bucket `kind`."""
        try:
            return await self.buckets[kind].keys()
        except NoKeysError:
            return []

    async def entries(self, kind: str) -> AsyncIterator[tuple[str, bytes, int]]:
        """(key, value, revision) of every key of bucket `kind` (one deleted meanwhile: left
        out)."""
        bucket = self.buckets[kind]
        for key in await self.keys(kind):
            try:
                entry = await bucket.get(key)
            except Exception:
                continue
            if entry.value:
                yield key, entry.value, entry.revision or 0

    async def drain(self) -> None:
        """Waits until both queues are empty (tests; a clean stop)."""
        await self._plain.join()
        await self._writes.join()
        if self.nc is not None and self.nc.is_connected:
            await self.nc.flush()

    async def close(self) -> None:
        """Sends what is queued (briefly), then closes the connection."""
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(2):
                await self.drain()
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            with contextlib.suppress(asyncio.CancelledError):
                await task
        if self.nc is not None:
            with contextlib.suppress(Exception):
                await self.nc.close()

    async def _send_plain(self) -> None:
        assert self.nc is not None
        while True:
            subject, payload, reply = await self._plain.get()
            try:
                await self.nc.publish(subject, payload, reply=reply)
            except Exception as exc:  # the reconnect buffer is full, or the link is closed
                self.dropped += 1
                if self.dropped == 1 or self.dropped % 1000 == 0:
                    log.warning("NATS: %d messages dropped (%s)", self.dropped, exc)
            finally:
                self._plain.task_done()

    async def _send_writes(self) -> None:
        """Runs the queued key-value writes, up to `WRITE_BATCH` at once, only the newest of
        each key. One at a time, each waiting for its acknowledgement, a node whose ticks
        overrun gets one written a tick, and a crowd's records would lag by minutes."""
        pending: dict[tuple[str, str], tuple[bytes | None, int]] = {}
        attempts: collections.Counter[tuple[str, str]] = collections.Counter()
        while True:
            if not pending:
                self._take_write(pending, attempts, await self._writes.get())
            while not self._writes.empty():
                self._take_write(pending, attempts, self._writes.get_nowait())
            batch = list(itertools.islice(pending.items(), WRITE_BATCH))
            results = await asyncio.gather(
                *(self._write(kind, key, value) for (kind, key), (value, _) in batch),
                return_exceptions=True,
            )
            retry = False
            for (where, (_, items)), result in zip(batch, results, strict=True):
                if isinstance(result, asyncio.CancelledError):
                    raise result
                if isinstance(result, Exception):
                    attempts[where] += 1
                    # While NATS is away a write waits for it; a write NATS refuses while
                    # connected (too large, say) is given up after a few tries.
                    connected = self.nc is not None and self.nc.is_connected
                    if not connected or attempts[where] < MAX_ATTEMPTS:
                        retry = True
                        continue
                    log.error("NATS: key-value write given up: %s", result)
                del pending[where]
                del attempts[where]
                for _ in range(items):
                    self._writes.task_done()
            if retry:
                await asyncio.sleep(RETRY_S)

    @staticmethod
    def _take_write(
        pending: dict[tuple[str, str], tuple[bytes | None, int]],
        attempts: collections.Counter[tuple[str, str]],
        write: KVWrite,
    ) -> None:
        """Adds a queued write to `pending`, in place of an older one of the same key (whose
        queue items it then also stands for)."""
        kind, key, value = write
        where = (kind, key)
        _, items = pending.pop(where, (None, 0))
        pending[where] = (value, items + 1)
        del attempts[where]

    async def _write(self, kind: str, key: str, value: bytes | None) -> None:
        bucket = self.buckets[kind]
        if value is None:
            with contextlib.suppress(KeyNotFoundError):
                await bucket.delete(key)
        else:
            await bucket.put(key, value)
