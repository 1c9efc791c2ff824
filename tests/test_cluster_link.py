"""The key-value write queue of a node's NATS link (server.cluster.link), against a fake
bucket: writes go out many at once, only each key's newest, retried until they land."""

from __future__ import annotations

import asyncio

from nats.js.errors import KeyNotFoundError

from server.cluster import link as link_module
from server.cluster.link import Link


class FakeBucket:
    """A key-value bucket whose writes wait for `release`; it counts those in flight."""

    def __init__(self, failures: int = 0) -> None:
        self.values: dict[str, bytes] = {}
        self.calls: list[tuple[str, bytes | None]] = []
        self.in_flight = 0
        self.most_in_flight = 0
        self.release = asyncio.Event()
        self.failures = failures

    async def _write(self, key: str, value: bytes | None) -> None:
        self.calls.append((key, value))
        self.in_flight += 1
        self.most_in_flight = max(self.most_in_flight, self.in_flight)
        try:
            await self.release.wait()
            if self.failures:
                self.failures -= 1
                raise ConnectionError("NATS is away")
        finally:
            self.in_flight -= 1
        if value is None:
            if key not in self.values:
                raise KeyNotFoundError
            del self.values[key]
        else:
            self.values[key] = value

    async def put(self, key: str, value: bytes) -> None:
        await self._write(key, value)

    async def delete(self, key: str) -> None:
        await self._write(key, None)


async def _running(bucket: FakeBucket) -> tuple[Link, asyncio.Task[None]]:
    link = Link("nats://127.0.0.1:1", "test", "n0")
    link.buckets["characters"] = bucket  # type: ignore[assignment]
    return link, asyncio.create_task(link._send_writes())


async def _stop(task: asyncio.Task[None]) -> None:
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)


async def test_writes_of_different_keys_are_in_flight_together() -> None:
    bucket = FakeBucket()
    link, task = await _running(bucket)
    for k in range(300):
        link.put("characters", f"c{k}", b"x")
    async with asyncio.timeout(5):
        while bucket.in_flight < link_module.WRITE_BATCH:  # noqa: ASYNC110 - fake bucket
            await asyncio.sleep(0)
    bucket.release.set()
    async with asyncio.timeout(5):
        await link._writes.join()
    assert bucket.most_in_flight == link_module.WRITE_BATCH
    assert len(bucket.values) == 300 and len(bucket.calls) == 300
    await _stop(task)


async def test_only_the_newest_write_of_a_key_runs_and_the_queue_drains() -> None:
    bucket = FakeBucket()
    bucket.release.set()
    link, task = await _running(bucket)
    link.put("characters", "a", b"1")
    link.put("characters", "a", b"2")
    link.delete("characters", "a")
    link.put("characters", "b", b"1")
    link.put("characters", "a", b"3")
    async with asyncio.timeout(5):
        await link._writes.join()
    assert sorted(bucket.calls) == [("a", b"3"), ("b", b"1")]
    link.delete("characters", "a")
    link.delete("characters", "missing")  # nothing there: no error, nothing retried
    async with asyncio.timeout(5):
        await link._writes.join()
    assert bucket.values == {"b": b"1"}
    await _stop(task)


async def test_a_failed_write_is_retried_unless_a_newer_one_of_its_key_came() -> None:
    bucket = FakeBucket(failures=2)
    link, task = await _running(bucket)
    link.put("characters", "a", b"old")
    link.put("characters", "b", b"1")
    await asyncio.sleep(0.01)
    link.put("characters", "a", b"new")  # queued while the first write of a is in flight
    bucket.release.set()
    async with asyncio.timeout(5):
        await link._writes.join()
    assert bucket.values == {"a": b"new", "b": b"1"}
    assert [v for k, v in bucket.calls if k == "a"][-1] == b"new"
    assert b"old" not in [v for k, v in bucket.calls[2:] if k == "a"]  # never run again
    await _stop(task)
