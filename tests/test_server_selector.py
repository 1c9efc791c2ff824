"""The event loop of `gaze-realizer serve` (server.selector): waits rounded down to whole
milliseconds and finished by a precise sleep, never returning early and never sitting on a
ready socket."""

from __future__ import annotations

import asyncio
import math
import selectors
import socket
import time

import pytest

from server import selector
from server.app import RealizerServer, ServerConfig

pytestmark = pytest.mark.skipif(
    not hasattr(selectors, "EpollSelector"), reason="the precise selector is epoll's"
)


@pytest.fixture
def pair() -> tuple[socket.socket, socket.socket]:
    a, b = socket.socketpair()
    yield a, b
    a.close()
    b.close()


def test_whole_milliseconds_are_what_epoll_waits_rounded_down() -> None:
    # epoll (and EpollSelector before it) round a wait up to whole milliseconds.
    for timeout in [k * 1e-4 for k in range(0, 200_000, 7)] + [0.009, 0.013, 0.0509999]:
        whole = selector.whole_milliseconds(timeout)
        waited_ms = math.ceil(whole * 1e3) if whole > 0 else 0
        assert waited_ms == math.floor(timeout * 1e3), timeout


@pytest.mark.parametrize("timeout", [0.0004, 0.0025, 0.0101])
def test_a_wait_without_events_lasts_at_least_its_timeout(
    pair: tuple[socket.socket, socket.socket], timeout: float
) -> None:
    sel = selector.PreciseEpollSelector()
    sel.register(pair[0], selectors.EVENT_READ)
    try:
        for _ in range(5):
            started = time.monotonic()
            ready = sel.select(timeout)
            elapsed = time.monotonic() - started
            if ready:  # the whole milliseconds ended early: asyncio asks again for the rest
                pytest.fail(f"no socket was ready, got {ready}")
            whole = math.floor(timeout * 1e3) * 1e-3
            assert elapsed >= (whole if whole > 0 else timeout)
    finally:
        sel.close()


@pytest.mark.parametrize("timeout", [0.0004, 5.0])
def test_a_ready_socket_ends_the_wait(
    pair: tuple[socket.socket, socket.socket], timeout: float
) -> None:
    sel = selector.PreciseEpollSelector()
    key = sel.register(pair[0], selectors.EVENT_READ)
    pair[1].send(b"x")
    try:
        started = time.monotonic()
        ready = sel.select(timeout)
        assert time.monotonic() - started < 1.0  # not the 5 s
        assert [k.fileobj for k, _ in ready] == [key.fileobj]
    finally:
        sel.close()


def test_run_runs_the_coroutine_on_the_precise_loop() -> None:
    async def main() -> str:
        await asyncio.sleep(0.0017)  # a wait of whole and part milliseconds
        return type(asyncio.get_running_loop()._selector).__name__  # type: ignore[attr-defined]

    assert selector.run(main()) == "PreciseEpollSelector"


async def test_the_server_reports_how_late_its_ticks_woke() -> None:
    server = RealizerServer(ServerConfig(port=0, rate=240.0))
    assert server.health()["late_ms"]["samples"] == 0
    await server.start()
    try:
        await asyncio.sleep(0.1)
        late = server.health()["late_ms"]
        assert late["samples"] > 5
    finally:
        await server.stop()
