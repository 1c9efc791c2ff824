"""Garbage collected between ticks (server.collector): automatic collection off while a server
runs, the due generation collected when the idle time allows, and given back on stop."""

from __future__ import annotations

import asyncio
import gc
import weakref
from collections.abc import Iterator

import pytest

from server.app import RealizerServer, ServerConfig
from server.collector import OVERDUE_FACTOR, IdleCollector, full_collection_worthwhile


class _Node:
    other: _Node | None = None


def _garbage_cycle() -> weakref.ref[_Node]:
    a, b = _Node(), _Node()
    a.other, b.other = b, a
    return weakref.ref(a)


@pytest.fixture
def collector() -> Iterator[IdleCollector]:
    c = IdleCollector()
    c.start()
    try:
        yield c
    finally:
        c.stop()


def test_start_takes_collection_over_and_the_last_stop_gives_it_back() -> None:
    assert gc.isenabled()
    first, second = IdleCollector(), IdleCollector()
    first.start()
    second.start()
    try:
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 0  # what existed at start is kept out of collections
        first.stop()
        assert not gc.isenabled()  # the other still runs
    finally:
        second.stop()
        first.stop()  # a second stop changes nothing
    assert gc.isenabled()
    assert gc.get_freeze_count() == 0


def test_a_cycle_waits_until_its_generation_is_due_and_is_then_collected(
    collector: IdleCollector,
) -> None:
    ref = _garbage_cycle()
    assert collector.due() is None
    assert collector.collect(idle=1.0) is None
    assert ref() is not None  # not due: nothing collected, automatic collection is off
    keep = [[] for _ in range(2 * gc.get_threshold()[0])]  # allocations past the threshold
    assert collector.due() == 0
    assert collector.collect(idle=1.0) == 0
    assert ref() is None
    assert collector.collections[0] == 1
    assert collector.due() is None
    del keep


def test_a_collection_that_does_not_fit_waits_until_it_is_overdue() -> None:
    ticks = iter([0.0, 0.005, 1.0, 1.005, 2.0, 2.005])  # each collection measures 5 ms
    collector = IdleCollector(clock=lambda: next(ticks))
    threshold = gc.get_threshold()[0]
    collector.start()
    try:
        keep = [[] for _ in range(2 * threshold)]
        assert collector.collect(idle=0.0) == 0  # never measured: it runs, and takes 5 ms
        keep += [[] for _ in range(2 * threshold)]
        assert collector.due() == 0
        assert collector.collect(idle=0.001) is None  # 5 ms do not fit in 1
        assert collector.deferred == 1
        assert collector.collect(idle=0.006) == 0  # they do in 6
        keep += [[] for _ in range(OVERDUE_FACTOR * threshold + 1)]
        assert collector.collect(idle=0.0) == 0  # overdue: collected without idle time
        assert collector.collections[0] == 3 and collector.deferred == 1
        del keep
    finally:
        collector.stop()


async def test_a_running_server_collects_between_its_ticks() -> None:
    server = RealizerServer(ServerConfig(port=0, rate=240.0))
    assert server.health()["gc"] == {"between_ticks": False}
    await server.start()
    try:
        assert not gc.isenabled()
        refs, kept = [], []
        for _ in range(20):  # cycles, and allocations that make a collection due
            refs.append(_garbage_cycle())
            kept.append([[] for _ in range(2 * gc.get_threshold()[0])])
            await asyncio.sleep(0.02)
        health = server.health()["gc"]
        assert health["between_ticks"] and health["collections"][0] > 0
        assert refs[0]() is None  # collected by the tick loop
    finally:
        await server.stop()
    assert gc.isenabled()


async def test_no_idle_gc_leaves_collection_to_python() -> None:
    server = RealizerServer(ServerConfig(port=0, idle_gc=False))
    await server.start()
    try:
        assert gc.isenabled()
        assert server.health()["gc"] == {"between_ticks": False}
    finally:
        await server.stop()


def test_full_collections_follow_cpythons_quarter_rule(monkeypatch: pytest.MonkeyPatch) -> None:
    assert not full_collection_worthwhile(25, 100)
    assert full_collection_worthwhile(26, 100)
    assert full_collection_worthwhile(1, 0) and not full_collection_worthwhile(0, 0)
    collector = IdleCollector()
    collector._long_lived = 100
    walks: list[int] = []
    oldest = [object()] * 120  # 20 new to the oldest generation: not a quarter of 100

    def get_objects(generation: int | None = None) -> list[object]:
        walks.append(generation)
        return oldest

    counts = [(0, 11, 11)]
    monkeypatch.setattr(gc, "get_count", lambda: counts[0])
    monkeypatch.setattr(gc, "get_objects", get_objects)
    assert collector.due() == 1  # the full collection waits; the due young one runs
    assert collector.due() == 1
    assert walks == [2]  # the oldest generation is walked once per young collection
    oldest.extend([object()] * 10)  # 30 new now
    counts[0] = (0, 0, 12)
    assert collector.due() == 2


async def test_garbage_is_collected_after_the_ticks_frames_went_out(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A collection right after a tick would hold back the frame it encoded (and with it the
    # latency of a BML block): the senders the tick woke go first.
    from test_server_streams import register_client

    server = RealizerServer(ServerConfig(port=0, rate=120.0))
    await server.start()
    try:
        client = register_client(server, 1)
        server.handle_text(client, '{"type":"subscribe","frames":"binary","feedback":false}')
        collector = server._collector
        assert collector is not None
        waiting: list[bool] = []  # at each collection: a frame still waits to be sent
        real = collector.collect

        def collect(idle: float) -> int | None:
            waiting.append(client.outbox.frame_waiting)
            return real(idle)

        monkeypatch.setattr(collector, "collect", collect)
        await asyncio.sleep(0.2)
        assert len(waiting) > 10 and not any(waiting)
        assert sum(isinstance(m, bytes) for m in client.connection.sent) > 10
    finally:
        await server.stop()
