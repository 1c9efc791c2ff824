"""`gaze-realizer bench --server`: the service measured on loopback, against a real server process.

Two scenarios, each bounded in time:
- latency: N characters (100) and S binary subscribers (10) at 60 Hz; a BML gaze is sent to a
  character at rest and the time until the first streamed frame in which its joints moved is
  taken, once per character. Goal: p99 <= one tick + 5 ms.
- fan-out: M characters (1000), all gazing, to S binary subscribers at 60 Hz; the server's own
  tick time (GET /healthz, the last 600 ticks) against half the tick period, and the frame rate
  each subscriber received.
Figures are wall-clock and depend on the machine; they are never asserted by tests.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import random
import socket
import subprocess
import sys
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass

import numpy as np
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed

from server.streams import decode_binary

BOX = (0.0, 1.5, 3.0)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The --server-* options of `gaze-realizer bench`."""
    group = parser.add_argument_group("server benchmark (with --server)")
    group.add_argument("--server-rate", type=float, default=60.0, help="tick rate (60)")
    group.add_argument("--server-subscribers", type=int, default=10, help="binary subscribers")
    group.add_argument(
        "--server-latency-characters", type=int, default=100, help="characters (100)"
    )
    group.add_argument(
        "--server-fanout-characters", type=int, default=1000, help="characters (1000)"
    )
    group.add_argument(
        "--server-fanout-seconds", type=float, default=10.0, help="fan-out run length (10 s)"
    )


@dataclass
class LatencyResult:
    samples_ms: list[float]
    tick_p50_ms: float
    tick_p99_ms: float

    def line(self, rate: float) -> str:
        a = np.asarray(self.samples_ms)
        goal = 1000.0 / rate + 5.0
        p50, p99 = np.percentile(a, 50), np.percentile(a, 99)
        verdict = "meets" if p99 <= goal else "misses"
        return (
            f"latency BML->first moving frame: n={len(a)} p50={p50:.2f} ms p99={p99:.2f} ms "
            f"max={a.max():.2f} ms ({verdict} the goal p99 <= {goal:.2f} ms); server tick "
            f"p50={self.tick_p50_ms:.2f} ms p99={self.tick_p99_ms:.2f} ms"
        )


@dataclass
class FanoutResult:
    characters: int
    frame_bytes: int
    tick_p50_ms: float
    tick_p99_ms: float
    tick_max_ms: float
    overruns: int
    frames_per_second: list[float]

    def line(self, rate: float) -> str:
        half = 500.0 / rate
        verdict = "under" if self.tick_p99_ms <= half else "over"
        fps = ", ".join(f"{f:.1f}" for f in self.frames_per_second)
        return (
            f"fan-out {self.characters} characters, {len(self.frames_per_second)} binary "
            f"subscribers, {self.frame_bytes} B/frame: tick p50={self.tick_p50_ms:.2f} ms "
            f"p99={self.tick_p99_ms:.2f} ms max={self.tick_max_ms:.2f} ms ({verdict} half the "
            f"period, {half:.2f} ms); overruns={self.overruns}; frames/s per subscriber: {fps}"
        )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.asynccontextmanager
async def server_process(rate: float, max_characters: int) -> AsyncIterator[int]:
    """A `gaze-realizer serve --no-demo` child process on a free loopback port."""
    port = _free_port()
    proc = subprocess.Popen(  # noqa: ASYNC220 - started once, waited for below
        [
            sys.executable,
            "-m",
            "server.cli",
            "serve",
            "--port",
            str(port),
            "--rate",
            str(rate),
            "--no-demo",
            "--max-characters",
            str(max_characters),
            "--log-level",
            "WARNING",
        ],
    )
    try:
        async with asyncio.timeout(30):
            while True:
                try:
                    await _health(port)
                    break
                except OSError:
                    if proc.poll() is not None:
                        raise RuntimeError("the server process exited at start") from None
                    await asyncio.sleep(0.1)
        yield port
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


async def _health(port: int) -> dict:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        writer.write(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n")
        await writer.drain()
        head = await reader.readuntil(b"\r\n\r\n")
        length = next(
            int(line.split(b":")[1])
            for line in head.split(b"\r\n")
            if line.lower().startswith(b"content-length")
        )
        return json.loads(await reader.readexactly(length))
    finally:
        writer.close()


async def _session(port: int) -> ClientConnection:
    ws = await connect(f"ws://127.0.0.1:{port}/", compression=None, max_size=2**26)
    await ws.recv()  # hello
    return ws


async def _request(ws: ClientConnection, message: dict) -> dict:
    await ws.send(json.dumps({**message, "id": "q"}))
    while True:
        reply = json.loads(await ws.recv())
        if reply.get("id") == "q":
            if reply["type"] == "error":
                raise RuntimeError(f"server refused {message['type']}: {reply['message']}")
            return reply


async def _populate(ws: ClientConnection, count: int) -> list[str]:
    names = [f"c{k}" for k in range(count)]
    await _request(ws, {"type": "pawn.set", "name": "box", "position": list(BOX)})
    for k, name in enumerate(names):
        position = [2.0 * (k % 40), 0.0, -2.0 * (k // 40)]
        await _request(ws, {"type": "character.create", "name": name, "position": position})
    return names


async def _drain(ws: ClientConnection, counter: list[int]) -> None:
    with contextlib.suppress(ConnectionClosed):
        async for message in ws:
            if isinstance(message, bytes):
                counter[0] += 1


def _hang_up(tasks: list[asyncio.Task[None]], sockets: list[ClientConnection]) -> None:
    """Stops at once: a polite close would queue behind the frames still in flight."""
    for task in tasks:
        task.cancel()
    for ws in sockets:
        ws.transport.abort()


def _gaze(block: str, seconds: float) -> str:
    return (
        f'<bml id="{block}"><gaze id="g" target="box" influence="NECK" start="0" '
        f'end="{seconds}"/></bml>'
    )


async def measure_latency(port: int, characters: int, subscribers: int) -> LatencyResult:
    """One sample per character: BML sent at rest -> first frame in which it moved."""
    control = await _session(port)
    names = await _populate(control, characters)
    loads = [await _session(port) for _ in range(subscribers - 1)]
    counters = [[0] for _ in loads]
    for ws in loads:
        await _request(ws, {"type": "subscribe", "frames": "binary", "feedback": False})
    tasks = [asyncio.create_task(_drain(ws, c)) for ws, c in zip(loads, counters, strict=True)]
    probe = await _session(port)
    await _request(probe, {"type": "subscribe", "frames": "binary", "feedback": False})
    index: dict[str, int] = {}
    while not set(names) <= set(index):  # a schema naming every character created above
        message = await probe.recv()
        if isinstance(message, str) and json.loads(message).get("type") == "schema":
            index = {c["name"]: i for i, c in enumerate(json.loads(message)["characters"])}
    samples: list[float] = []
    rng = random.Random(1)
    for k, name in enumerate(names):
        row = index[name]
        baseline = None
        while baseline is None:
            message = await probe.recv()
            if isinstance(message, bytes):
                baseline = decode_binary(message).joints[row].copy()
        await asyncio.sleep(rng.uniform(0.0, 0.02))  # de-correlate from the tick phase
        sent = time.perf_counter()
        await control.send(json.dumps({"type": "bml", "character": name, "bml": _gaze(f"b{k}", 2)}))
        while True:
            message = await probe.recv()
            if isinstance(message, bytes):
                joints = decode_binary(message).joints[row]
                if np.max(np.abs(joints - baseline)) > 1e-6:
                    samples.append((time.perf_counter() - sent) * 1000.0)
                    break
    ticks = (await _health(port))["tick_ms"]
    _hang_up(tasks, [control, probe, *loads])
    return LatencyResult(samples, ticks["p50"], ticks["p99"])


async def measure_fanout(
    port: int, characters: int, subscribers: int, seconds: float
) -> FanoutResult:
    """Every character gazing, frames to every subscriber; tick statistics from the server."""
    control = await _session(port)
    names = await _populate(control, characters)
    for k, name in enumerate(names):
        await _request(
            control,
            {"type": "bml", "character": name, "bml": _gaze(f"f{k}", 3 * seconds + 60)},
        )
    subs = [await _session(port) for _ in range(subscribers)]
    counters = [[0] for _ in subs]
    for ws in subs:
        await _request(ws, {"type": "subscribe", "frames": "binary", "feedback": False})
    sizes: list[int] = []

    async def sample_size() -> None:
        probe = await _session(port)
        await _request(probe, {"type": "subscribe", "frames": "binary", "feedback": False})
        while not sizes:
            message = await probe.recv()
            if isinstance(message, bytes):
                sizes.append(len(message))
        await probe.close()

    await sample_size()
    tasks = [asyncio.create_task(_drain(ws, c)) for ws, c in zip(subs, counters, strict=True)]
    await asyncio.sleep(1.0)  # let the gazes and the readers settle
    before = [c[0] for c in counters]
    started = time.perf_counter()
    await asyncio.sleep(seconds)
    elapsed = time.perf_counter() - started
    fps = [(c[0] - b) / elapsed for c, b in zip(counters, before, strict=True)]
    health = await _health(port)
    _hang_up(tasks, [control, *subs])
    ticks = health["tick_ms"]
    return FanoutResult(
        characters,
        sizes[0],
        ticks["p50"],
        ticks["p99"],
        ticks["max"],
        health["overruns"],
        fps,
    )


async def _run(args: argparse.Namespace) -> int:
    rate = args.server_rate
    async with server_process(rate, args.server_latency_characters + 10) as port:
        latency = await measure_latency(
            port, args.server_latency_characters, args.server_subscribers
        )
    print(latency.line(rate), flush=True)
    async with server_process(rate, args.server_fanout_characters + 10) as port:
        fanout = await measure_fanout(
            port, args.server_fanout_characters, args.server_subscribers, args.server_fanout_seconds
        )
    print(fanout.line(rate), flush=True)
    return 0


def run(args: argparse.Namespace) -> int:
    """Entry point of `gaze-realizer bench --server`."""
    for name in ("server_subscribers", "server_latency_characters", "server_fanout_characters"):
        if getattr(args, name) < 1:
            print(f"--{name.replace('_', '-')} must be at least 1", file=sys.stderr)
            return 2
    if not args.server_rate > 0 or not args.server_fanout_seconds > 0:
        print("--server-rate and --server-fanout-seconds must be positive", file=sys.stderr)
        return 2
    try:
        return asyncio.run(_run(args))
    except (OSError, RuntimeError, TimeoutError) as exc:
        print(f"server benchmark failed: {exc}", file=sys.stderr)
        return 1
