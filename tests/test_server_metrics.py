"""GET /metrics (server.metrics) moves when things happen, read with prometheus-client's own
parser; /healthz says "degraded", with its reasons, when ticks overrun or memory grows
(server.health)."""

from __future__ import annotations

import asyncio
import gc
import json
import sys

import pytest
from prometheus_client.parser import text_string_to_metric_families
from test_server_app import _Blocked
from websockets.asyncio.client import connect

from server import health, outbox
from server.app import Client, RealizerServer, ServerConfig

GAZE = '<bml id="{id}"><gaze id="g" target="bluebox" start="0" end="0.1"/></bml>'


async def _get(port: int, path: str) -> tuple[int, dict[str, str], str]:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        writer.write(f"GET {path} HTTP/1.1\r\nHost: localhost\r\n\r\n".encode())
        await writer.drain()
        head = (await reader.readuntil(b"\r\n\r\n")).decode()
        lines = head.split("\r\n")
        headers = {}
        for line in lines[1:]:
            if ":" in line:
                name, value = line.split(":", 1)
                headers[name.strip().lower()] = value.strip()
        body = await reader.readexactly(int(headers["content-length"]))
        return int(lines[0].split()[1]), headers, body.decode()
    finally:
        writer.close()


def _samples(text: str) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    """Every sample of an exposition by (name, sorted labels)."""
    out = {}
    for family in text_string_to_metric_families(text):
        for s in family.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def _value(samples: dict, name: str, **labels: str) -> float:
    return samples[(name, tuple(sorted(labels.items())))]


async def _scrape(port: int, query: str = "") -> dict:
    status, headers, body = await _get(port, "/metrics" + query)
    assert status == 200
    assert headers["content-type"].startswith("text/plain; version=0.0.4")
    return _samples(body)


async def test_a_bml_round_trip_moves_the_block_and_frame_counters() -> None:
    server = RealizerServer(ServerConfig(port=0, rate=120.0))
    await server.start()
    try:
        before = await _scrape(server.port)
        assert _value(before, "gaze_realizer_blocks_accepted_total") == 0
        async with connect(f"ws://127.0.0.1:{server.port}/") as ws:
            await ws.recv()  # hello
            await ws.send(json.dumps({"type": "subscribe", "frames": "binary", "feedback": False}))
            bml = GAZE.format(id="b1")
            await ws.send(json.dumps({"type": "bml", "character": "Brad", "bml": bml}))
            frames = 0
            async with asyncio.timeout(10):
                while True:
                    message = await ws.recv()
                    if isinstance(message, bytes):
                        frames += 1
                    elif json.loads(message).get("kind") == "block_end":
                        break
            during = await _scrape(server.port)
        assert _value(during, "gaze_realizer_blocks_accepted_total") == 1
        assert _value(during, "gaze_realizer_blocks_ended_total", status="complete") == 1
        assert _value(during, "gaze_realizer_blocks_ended_total", status="interrupted") == 0
        assert _value(during, "gaze_realizer_bml_parse_seconds_count") == 1
        assert _value(during, "gaze_realizer_bml_parse_seconds_sum") > 0
        assert _value(during, "gaze_realizer_frames_sent_total") >= frames > 0
        assert _value(during, "gaze_realizer_characters") == 2  # the demo scene
        assert _value(during, "gaze_realizer_clients") == 1
        assert _value(during, "gaze_realizer_subscribers") == 1
        ticks = _value(during, "gaze_realizer_tick_seconds_count")
        assert ticks > _value(before, "gaze_realizer_tick_seconds_count")
        assert _value(during, "gaze_realizer_tick_seconds_bucket", le="+Inf") == ticks
        if sys.platform == "linux":  # prometheus-client's process collector reads /proc
            assert _value(during, "process_resident_memory_bytes") > 10e6
            assert _value(during, "process_open_fds") >= 3
        # The subscriber is gone: the frames it was sent still count.
        async with asyncio.timeout(5):
            while server.clients:  # noqa: ASYNC110 - polls the server, not an event
                await asyncio.sleep(0.01)
        after = await _scrape(server.port)
        assert _value(after, "gaze_realizer_frames_sent_total") >= frames
        assert _value(after, "gaze_realizer_clients") == 0
        assert _value(after, "gaze_realizer_disconnects_total", reason="closed") == 1
    finally:
        await server.stop()


async def test_a_refused_block_counts_as_refused_not_accepted() -> None:
    server = RealizerServer(ServerConfig(port=0))
    conn = _Blocked()
    client = Client(1, conn, outbox.Outbox(conn), authenticated=True)  # type: ignore[arg-type]
    server.register(client)
    server.handle_text(client, json.dumps({"type": "bml", "character": "Brad", "bml": "<bml"}))
    samples = _samples(server.metrics.text()[0].decode())
    assert _value(samples, "gaze_realizer_blocks_refused_total") == 1
    assert _value(samples, "gaze_realizer_blocks_accepted_total") == 0
    assert _value(samples, "gaze_realizer_bml_parse_seconds_count") == 1
    await client.outbox.close()


@pytest.mark.parametrize("reason", ["not_reading", "backlog"])
async def test_a_dropped_client_counts_under_its_reason(reason: str) -> None:
    server = RealizerServer(ServerConfig(port=0))
    now = [0.0]
    conn = _Blocked()
    box = outbox.Outbox(conn, stuck_seconds=1.0, max_pending=3, clock=lambda: now[0])
    client = Client(7, conn, box, authenticated=True)  # type: ignore[arg-type]
    server.register(client)
    if reason == "backlog":
        for _ in range(5):
            server.handle_text(client, '{"type":"scene"}')
    else:
        server.handle_text(client, '{"type":"scene"}')
        await asyncio.sleep(0)  # its sender is now blocked in send
        for _ in range(30):  # 1.5 s of ticks: each check counts the time since the last
            now[0] += 0.05
            server.tick()
    assert box.closed
    samples = _samples(server.metrics.text()[0].decode())
    for label in ("closed", "lost", "not_reading", "backlog", "other"):
        expected = 1 if label == reason else 0
        assert _value(samples, "gaze_realizer_disconnects_total", reason=label) == expected
    await box.close()


async def test_a_connection_that_breaks_counts_as_lost() -> None:
    server = RealizerServer(ServerConfig(port=0))
    await server.start()
    try:
        ws = await connect(f"ws://127.0.0.1:{server.port}/")
        await ws.recv()
        ws.transport.abort()  # no close handshake
        async with asyncio.timeout(5):
            while server.clients:  # noqa: ASYNC110 - polls the server, not an event
                await asyncio.sleep(0.01)
        samples = await _scrape(server.port)
        assert _value(samples, "gaze_realizer_disconnects_total", reason="lost") == 1
        assert _value(samples, "gaze_realizer_disconnects_total", reason="closed") == 0
    finally:
        await server.stop()


async def test_with_a_token_metrics_need_it_and_healthz_does_not() -> None:
    server = RealizerServer(ServerConfig(port=0, token="s3cret"))
    await server.start()
    try:
        assert (await _get(server.port, "/metrics"))[0] == 401
        assert (await _get(server.port, "/metrics?token=wrong"))[0] == 401
        samples = await _scrape(server.port, "?token=s3cret")
        assert _value(samples, "gaze_realizer_characters") == 2
        assert (await _get(server.port, "/healthz"))[0] == 200
    finally:
        await server.stop()


# ---------------------------------------------------------------- health


def _window(
    rss_per_minute: float, overruns_per_minute: float, minutes: float = 10
) -> health.HealthWindow:
    """A window fed every 5 s for `minutes` at 60 Hz, from t = 0."""
    window = health.HealthWindow(0.0)
    t = 0.0
    while t <= minutes * 60:
        window.sample(
            t,
            int(60 * t),
            int(overruns_per_minute * t / 60),
            int(80e6 + rss_per_minute * 1e6 * t / 60),
        )
        t += health.SAMPLE_SECONDS
    return window


def test_a_steady_server_is_ok() -> None:
    window = _window(rss_per_minute=0.0, overruns_per_minute=30)  # 30 of 3600 ticks: under 1 %
    assert window.status() == {"status": "ok"}


def test_ticks_overrunning_in_the_last_minute_degrade() -> None:
    window = _window(rss_per_minute=0.0, overruns_per_minute=50)  # 50 of 3600 ticks
    status = window.status()
    assert status["status"] == "degraded"
    [reason] = status["reasons"]
    assert reason.startswith(
        "ticks overrun: the tick loop fell behind 50 times in 3600 ticks over the last 60 s"
    )


def test_memory_growing_over_minutes_degrades_but_not_in_the_grace_or_too_soon() -> None:
    status = _window(rss_per_minute=2.0, overruns_per_minute=0).status()
    assert status["status"] == "degraded"
    [reason] = status["reasons"]
    assert reason.startswith("memory grows: resident set 2.00 MB/min")
    # Four minutes: only two of them after the start-up grace, too few to judge a slope.
    assert _window(rss_per_minute=2.0, overruns_per_minute=0, minutes=4).status()["status"] == "ok"
    assert _window(rss_per_minute=0.9, overruns_per_minute=0).status()["status"] == "ok"


def test_growth_during_the_grace_only_is_ok() -> None:
    window = health.HealthWindow(0.0)
    for k in range(200):  # 1000 s: 50 MB during the first 120 s, flat after
        t = k * health.SAMPLE_SECONDS
        window.sample(t, int(60 * t), 0, int(80e6 + 50e6 * min(t, 120) / 120))
    assert window.status() == {"status": "ok"}


async def test_healthz_and_the_degraded_gauge_follow_the_window() -> None:
    server = RealizerServer(ServerConfig(port=0))
    server._health = _window(rss_per_minute=0.0, overruns_per_minute=0)
    assert server.health()["status"] == "ok" and "reasons" not in server.health()
    samples = _samples(server.metrics.text()[0].decode())
    assert _value(samples, "gaze_realizer_degraded") == 0
    server._health = _window(rss_per_minute=3.0, overruns_per_minute=120)
    body = server.health()
    assert body["status"] == "degraded" and len(body["reasons"]) == 2
    samples = _samples(server.metrics.text()[0].decode())
    assert _value(samples, "gaze_realizer_degraded") == 1


async def test_a_server_whose_ticks_all_overrun_says_degraded(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(health, "SAMPLE_SECONDS", 0.02)
    server = RealizerServer(ServerConfig(port=0, rate=5000.0))  # no tick can be on time
    await server.start()
    try:
        await asyncio.sleep(0.3)
        status, _, body = await _get(server.port, "/healthz")
        answer = json.loads(body)
        assert status == 200 and answer["status"] == "degraded"
        assert any(r.startswith("ticks overrun") for r in answer["reasons"])
    finally:
        await server.stop()


async def test_garbage_collections_reach_the_pause_histogram() -> None:
    server = RealizerServer(ServerConfig(port=0))
    await server.start()
    try:
        before = await _scrape(server.port)
        gc.collect()
        after = await _scrape(server.port)
        name = "gaze_realizer_gc_pause_seconds_count"
        assert _value(after, name, generation="2") == _value(before, name, generation="2") + 1
        assert _value(after, "gaze_realizer_gc_pause_seconds_sum", generation="2") > 0
    finally:
        await server.stop()


async def test_the_server_reports_how_late_its_ticks_woke() -> None:
    server = RealizerServer(ServerConfig(port=0, rate=240.0))
    assert server.health()["late_ms"]["samples"] == 0
    await server.start()
    try:
        await asyncio.sleep(0.1)
        late = server.health()["late_ms"]
        assert late["samples"] > 5
        assert 0.0 <= late["p50"] <= late["p99"] <= late["max"]
    finally:
        await server.stop()
