"""`gaze-realizer bench --server`: the service measured on loopback, against a real server process.

Two scenarios, each bounded in time:
- latency: N characters (100) and S binary subscribers (10) at 60 Hz; a BML gaze is sent to a
  character at rest, once per character. Goal: p99 <= one tick + 5 ms from the BML message
  arriving at the server to the first streamed frame showing the motion. Two figures:
  server-side (the server runs with --latency-stats and stamps, on its monotonic clock, each
  message's arrival and the send of the frame of the tick that started the block to each
  subscriber; the verdict uses the send to the last of the S subscribers), and client-observed
  (a probe subscriber's send of the message to its decoding the first frame in which the
  character's joints moved: adds the loopback both ways and the Python client's decoding).
- fan-out: M characters (1000), all gazing, to S binary subscribers at 60 Hz; the server's own
  tick time (GET /healthz, the last 600 ticks; split into World.tick and the streaming after
  it) against half the tick period, and the frame rate each subscriber received.
- the compact encoding and interest management (server.bench_compact): bytes and encode time
  of each encoding at 1000 and 10000 characters, compact fan-out to S subscribers at 10000,
  and a subscriber over a link capped at 10 MB/s.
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
from websockets.asyncio.client import ClientConnection
from websockets.exceptions import ConnectionClosed

from server import bench_compact
from server.bench_requests import pipelined, request, session
from server.encoding import decode_binary
from server.latency import percentiles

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
    group.add_argument(
        "--server-encoding-characters",
        type=int,
        nargs="+",
        default=[1000, 10000],
        help="crowd sizes whose encodings are compared (1000 10000)",
    )
    group.add_argument(
        "--server-encoding-ticks", type=int, default=240, help="ticks per comparison (240)"
    )
    group.add_argument(
        "--server-compact-characters",
        type=int,
        default=10000,
        help="characters of the compact fan-out (10000)",
    )
    group.add_argument(
        "--server-link-mbps", type=float, default=10.0, help="the slow link, MB/s (10)"
    )
    group.add_argument(
        "--server-link-characters",
        type=int,
        default=2000,
        help="characters in the slow link's region (2000)",
    )


def _p(stats: dict) -> str:
    return f"p50={stats['p50']:.2f} p99={stats['p99']:.2f}"


def _pct(values: np.ndarray) -> str:
    return _p(percentiles(values))


@dataclass
class LatencyResult:
    samples_ms: list[float]  # client-observed, one per block
    sent: dict[str, float]  # block id -> the probe's time.monotonic() just before sending it
    blocks: list[dict]  # GET /latency: the server's stamps of each block
    health: dict

    def lines(self, rate: float, subscribers: int) -> list[str]:
        goal = 1000.0 / rate + 5.0
        stamps = [b for b in self.blocks if b["block"] in self.sent]
        at = np.array([self.sent[b["block"]] for b in stamps])

        def ms(key: str, since: np.ndarray) -> np.ndarray:
            return (np.array([b[key] for b in stamps]) - since) * 1000.0

        last, first = ms("last_sent", at), ms("first_sent", at)
        read = ms("arrived", at)
        verdict = "meets" if np.percentile(last, 99) <= goal else "misses"
        server = self.health["latency"]
        stages = ", ".join(
            f"{name} {_p(server[name])}" for name in ("parse", "wait", "tick", "send_first")
        )
        return [
            f"latency, the goal's definition (BML message reaching the server's socket -> "
            f"frame showing it sent to the last of {subscribers} subscribers): n={len(last)} "
            f"{_pct(last)} max={last.max():.2f} ms ({verdict} the goal p99 <= {goal:.2f} ms, "
            f"judged on this figure); to the first subscriber {_pct(first)} ms",
            "  (reaching the socket = the probe's monotonic stamp as it sends, on this host; "
            "sent = the server's stamp as the websocket send returns)",
            f"  stages (ms): in the socket until the server's loop reads it {_pct(read)}, "
            f"{stages}, send_last {_p(server['send_last'])}; started a tick late: "
            f"{server['late_starts']}, incomplete: {server['incomplete']}",
            f"latency, server stamps only (from the loop reading the message; misses the time "
            f"it waited in the socket during a tick): {_p(server['total_last'])} "
            f"max={server['total_last']['max']:.2f} ms",
            f"latency, client-observed (probe sends BML -> decodes the first moving frame; adds "
            f"the way back and the client's decoding): {_pct(np.asarray(self.samples_ms))} "
            f"max={max(self.samples_ms):.2f} ms",
            f"  server tick {_p(self.health['tick_ms'])} ms (World.tick "
            f"{_p(self.health['world_ms'])}, streaming {_p(self.health['stream_ms'])}); "
            f"the loop woke for it {_p(self.health['late_ms'])} ms after it was due",
        ]


@dataclass
class FanoutResult:
    characters: int
    frame_bytes: int
    health: dict
    frames_per_second: list[float]

    def lines(self, rate: float) -> list[str]:
        half = 500.0 / rate
        ticks = self.health["tick_ms"]
        verdict = "under" if ticks["p99"] <= half else "over"
        fps = ", ".join(f"{f:.1f}" for f in self.frames_per_second)
        return [
            f"fan-out {self.characters} characters, {len(self.frames_per_second)} binary "
            f"subscribers, {self.frame_bytes} B/frame: tick {_p(ticks)} ms "
            f"max={ticks['max']:.2f} ms ({verdict} half the period, {half:.2f} ms, judged on "
            f"p99); overruns={self.health['overruns']}",
            f"  tick parts (ms): World.tick {_p(self.health['world_ms'])}, streaming "
            f"{_p(self.health['stream_ms'])}; frames/s per subscriber: {fps}",
        ]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.asynccontextmanager
async def serve_process(*options: str) -> AsyncIterator[tuple[int, int]]:
    """A `gaze-realizer serve --no-demo OPTIONS` child process on a free loopback port, once
    its /healthz answers: (its port, its pid). Terminated (killed after 10 s) on exit."""
    port = _free_port()
    proc = subprocess.Popen(  # noqa: ASYNC220 - started once, waited for below
        [sys.executable, "-m", "server.cli", "serve", "--no-demo", "--port", str(port), *options]
    )
    try:
        async with asyncio.timeout(30):
            while True:
                try:
                    await _get(port, "/healthz")
                    break
                except OSError:
                    if proc.poll() is not None:
                        raise RuntimeError("the server process exited at start") from None
                    await asyncio.sleep(0.1)
        yield port, proc.pid
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()


@contextlib.asynccontextmanager
async def server_process(rate: float, max_characters: int) -> AsyncIterator[int]:
    """The benchmarks' server: `serve_process` at `rate` with room for `max_characters`,
    stamping latencies."""
    options = ("--rate", str(rate), "--max-characters", str(max_characters))
    async with serve_process(*options, "--log-level", "WARNING", "--latency-stats") as (port, _):
        yield port


async def _get(port: int, path: str) -> dict:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    try:
        writer.write(f"GET {path} HTTP/1.1\r\nHost: localhost\r\n\r\n".encode())
        await writer.drain()
        head = await reader.readuntil(b"\r\n\r\n")
        if not head.startswith(b"HTTP/1.1 200"):
            status = head.split(b"\r\n")[0].decode(errors="replace")
            raise RuntimeError(f"GET {path}: {status} (is the server run with --latency-stats?)")
        length = next(
            int(line.split(b":")[1])
            for line in head.split(b"\r\n")
            if line.lower().startswith(b"content-length")
        )
        return json.loads(await reader.readexactly(length))
    finally:
        writer.close()


async def _populate(ws: ClientConnection, count: int, nodes: list[str] | None = None) -> list[str]:
    """`count` characters and the pawn they gaze at; in a cluster, dealt out to `nodes` in
    turn (pinned), when given."""
    names = [f"c{k}" for k in range(count)]
    await request(ws, {"type": "pawn.set", "name": "box", "position": list(BOX)})
    creates = []
    for k, name in enumerate(names):
        position = [2.0 * (k % 40), 0.0, -2.0 * (k // 40)]
        create = {"type": "character.create", "name": name, "position": position}
        if nodes:
            create["node"] = nodes[k % len(nodes)]
        creates.append(create)
    await pipelined(ws, creates)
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


# A latency sample whose character has not moved this long after its BML is a failure (a block
# lost on the way), not a wait for ever.
SAMPLE_TIMEOUT_S = 5.0


async def measure_latency(
    port: int, characters: int, subscribers: int, nodes: list[str] | None = None
) -> LatencyResult:
    """One sample per character: BML sent at rest -> first frame in which it moved (in a
    cluster: the characters pinned to `nodes`, the clients all on the node at `port`)."""
    control = await session(port)
    names = await _populate(control, characters, nodes)
    loads = [await session(port) for _ in range(subscribers - 1)]
    counters = [[0] for _ in loads]
    for ws in loads:
        await request(ws, {"type": "subscribe", "frames": "binary", "feedback": False})
    tasks = [asyncio.create_task(_drain(ws, c)) for ws, c in zip(loads, counters, strict=True)]
    probe = await session(port)
    await request(probe, {"type": "subscribe", "frames": "binary", "feedback": False})
    # The first schema with every character (in a cluster, another node's come a tick or so
    # after the subscription); a later one renumbers the rows.
    index: dict[str, int] = {}

    async def pose_of(name: str) -> np.ndarray:
        """The character's joints in the next frame that has it."""
        nonlocal index
        while True:
            message = await probe.recv()
            if isinstance(message, str):
                if json.loads(message).get("type") == "schema":
                    characters = json.loads(message)["characters"]
                    index = {c["name"]: i for i, c in enumerate(characters)}
            elif name in index:
                joints = decode_binary(message).joints
                if index[name] in joints:
                    return joints[index[name]]

    while not set(names) <= set(index):
        await pose_of(names[0])
    samples: list[float] = []
    sent_at: dict[str, float] = {}
    rng = random.Random(1)
    period = 1.0 / (await _get(port, "/healthz"))["rate"]
    for k, name in enumerate(names):
        baseline = (await pose_of(name)).copy()
        # Sent at a phase of the tick uniform over one period: a frame just came, and a delay
        # drawn from any other span would favour some phases over others.
        await asyncio.sleep(rng.uniform(0.0, period))
        sent = sent_at[f"b{k}"] = time.monotonic()
        await control.send(json.dumps({"type": "bml", "character": name, "bml": _gaze(f"b{k}", 2)}))
        try:
            async with asyncio.timeout(SAMPLE_TIMEOUT_S):
                while np.max(np.abs(await pose_of(name) - baseline)) <= 1e-6:
                    pass
        except TimeoutError:
            _hang_up(tasks, [control, probe, *loads])
            raise RuntimeError(
                f"{name} did not move within {SAMPLE_TIMEOUT_S:g} s of its BML (block b{k})"
            ) from None
        samples.append((time.monotonic() - sent) * 1000.0)
    health = await _get(port, "/healthz")
    blocks = [] if nodes else (await _get(port, "/latency"))["blocks"]
    _hang_up(tasks, [control, probe, *loads])
    return LatencyResult(samples, sent_at, blocks, health)


async def measure_fanout(
    port: int, characters: int, subscribers: int, seconds: float
) -> FanoutResult:
    """Every character gazing, frames to every subscriber; tick statistics from the server."""
    control = await session(port)
    names = await _populate(control, characters)
    gazes = [
        {"type": "bml", "character": name, "bml": _gaze(f"f{k}", 3 * seconds + 60)}
        for k, name in enumerate(names)
    ]
    await pipelined(control, gazes)
    subs = [await session(port) for _ in range(subscribers)]
    counters = [[0] for _ in subs]
    for ws in subs:
        await request(ws, {"type": "subscribe", "frames": "binary", "feedback": False})
    sizes: list[int] = []

    async def sample_size() -> None:
        probe = await session(port)
        await request(probe, {"type": "subscribe", "frames": "binary", "feedback": False})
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
    health = await _get(port, "/healthz")
    _hang_up(tasks, [control, *subs])
    return FanoutResult(characters, sizes[0], health, fps)


async def _run(args: argparse.Namespace) -> int:
    rate = args.server_rate
    async with server_process(rate, args.server_latency_characters + 10) as port:
        latency = await measure_latency(
            port, args.server_latency_characters, args.server_subscribers
        )
    print("\n".join(latency.lines(rate, args.server_subscribers)), flush=True)
    async with server_process(rate, args.server_fanout_characters + 10) as port:
        fanout = await measure_fanout(
            port, args.server_fanout_characters, args.server_subscribers, args.server_fanout_seconds
        )
    print("\n".join(fanout.lines(rate)), flush=True)
    for n in args.server_encoding_characters:
        encodings = bench_compact.measure_encodings(n, args.server_encoding_ticks)
        print("\n".join(encodings.lines()), flush=True)
    async with server_process(rate, args.server_compact_characters + 10) as port:
        compact_fanout = await bench_compact.measure_compact_fanout(
            port,
            args.server_compact_characters,
            args.server_subscribers,
            args.server_fanout_seconds,
            lambda: _get(port, "/healthz"),
            args.server_link_mbps * 1e6,
            args.server_link_characters,
        )
    print("\n".join(compact_fanout.lines(rate)), flush=True)
    return 0


def run(args: argparse.Namespace) -> int:
    """Entry point of `gaze-realizer bench --server`."""
    for name in (
        "server_subscribers",
        "server_latency_characters",
        "server_fanout_characters",
        "server_encoding_ticks",
        "server_compact_characters",
        "server_link_characters",
    ):
        if getattr(args, name) < 1:
            print(f"--{name.replace('_', '-')} must be at least 1", file=sys.stderr)
            return 2
    if not args.server_rate > 0 or not args.server_fanout_seconds > 0:
        print("--server-rate and --server-fanout-seconds must be positive", file=sys.stderr)
        return 2
    if min(args.server_encoding_characters) < 1 or not args.server_link_mbps > 0:
        print(
            "--server-encoding-characters must be at least 1, --server-link-mbps positive",
            file=sys.stderr,
        )
        return 2
    try:
        return asyncio.run(_run(args))
    except (OSError, RuntimeError, TimeoutError) as exc:
        print(f"server benchmark failed: {exc}", file=sys.stderr)
        return 1
