"""The compact encoding and interest management measured (`gaze-realizer bench --server`).

- encodings, in-process: a crowd of N characters (1000, 10000) all tracking a target that
  circles them; each tick's frame encoded as JSON, binary v1 and v2, and compact (a delta
  against the tick before, a keyframe every `KEYFRAME_TICKS`), as the server does. Bytes per
  frame and per character on average over the ticks (keyframes included), and encode time per
  tick (median, p99).
- compact fan-out, against a server process: M characters (10000) tracking a moving target, S
  compact subscribers (10) at 60 Hz: frames/s per subscriber and the server's tick against
  half the period. Plus one subscriber over a link simulated on loopback: its reader takes at
  most `link` bytes a second (sleeping as a token bucket empties, its websocket's queue one
  message deep so that the server sees the back-pressure), and asks for the characters of a
  region. It checks every frame's chain (a keyframe, or a delta on the frame before it: the
  pose it decodes is then exact) and that the frame holds every character of the region.
Figures are wall-clock and depend on the machine; they are never asserted by tests.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import statistics
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from websockets.asyncio.client import ClientConnection
from websockets.exceptions import ConnectionClosed

from server import compact, compact_streams, quantization
from server.bench_requests import pipelined, request, session

GAZE = '<bml id="{id}"><gaze id="g" target="box" influence="NECK" start="0" end="{end}"/></bml>'
ENCODINGS = ("json", "binary v1", "binary v2", "compact")


def _crowd_position(k: int) -> tuple[float, float, float]:
    """Where character k stands: rows of 40, 2 m apart (as the other server benchmarks)."""
    return (2.0 * (k % 40), 0.0, -2.0 * (k // 40))


def _box_at(t: float) -> tuple[float, float, float]:
    """The target at time t (s): circling the crowd's first rows at a quarter turn a second."""
    angle = 0.5 * math.pi * t
    return (40.0 + 30.0 * math.cos(angle), 1.5, 3.0 + 30.0 * math.sin(angle))


@dataclass
class EncodingResult:
    characters: int
    ticks: int
    bytes_per_frame: dict[str, float]
    encode_ms: dict[str, list[float]]

    def lines(self) -> list[str]:
        out = [
            f"encodings, {self.characters} characters tracking a moving target, {self.ticks} "
            "ticks (compact: keyframes included):"
        ]
        for name in ENCODINGS:
            ms = np.asarray(self.encode_ms[name])
            per = self.bytes_per_frame[name] / self.characters
            out.append(
                f"  {name:<9} {self.bytes_per_frame[name]:>12.0f} B/frame {per:>8.1f} "
                f"B/character; encode per tick p50={np.median(ms):.2f} "
                f"p99={np.percentile(ms, 99):.2f} ms"
            )
        return out


def measure_encodings(characters: int, ticks: int) -> EncodingResult:
    """Each encoding of `ticks` successive ticks of a tracking crowd (see the module doc)."""
    from realizer.world import World
    from server.encoding import FrameEncoder, SchemaTracker

    world = World(max_characters=characters)
    world.set_pawn("box", _box_at(0.0))
    for k in range(characters):
        world.add_character(f"c{k}", position=_crowd_position(k))
        world.submit_bml(GAZE.format(id="b", end=999), f"c{k}")
    for _ in range(30):  # the gaze shifts under way
        world.tick()
    tracker = SchemaTracker()
    stream = compact_streams.CompactStream()
    caches: dict[str, quantization.QuantizeCache] = {}  # kept from tick to tick, as the server does
    sizes: dict[str, list[int]] = {name: [] for name in ENCODINGS}
    ms: dict[str, list[float]] = {name: [] for name in ENCODINGS}
    rows = np.arange(characters)
    for _ in range(ticks):
        world.set_pawn("box", _box_at(world.time))
        world.tick()
        snapshot = world.snapshot()
        tracker.update(snapshot)
        encoder = FrameEncoder(snapshot, tracker.current, caches)
        for name in ENCODINGS:
            started = time.perf_counter()
            if name == "json":
                frame: str | bytes = encoder.json_frame("gltf", None)
            elif name == "compact":
                base = stream.current
                stream.push(encoder.compact_state("gltf", rows))
                frame = stream.frame(base)
            else:
                frame = encoder.binary_frame("gltf", None, int(name[-1]))
            ms[name].append((time.perf_counter() - started) * 1000.0)
            sizes[name].append(len(frame))
    return EncodingResult(characters, ticks, {k: statistics.fmean(v) for k, v in sizes.items()}, ms)


@dataclass
class CompactFanoutResult:
    characters: int
    health: dict
    frames_per_second: list[float]
    bytes_per_frame: float
    link_bytes_per_second: float
    link_characters: int
    link_frames_per_second: float
    link_complete: int  # frames whose chain held and that held every character asked for
    link_frames: int
    link_skipped: int  # frames the server told the link reader it skipped

    def lines(self, rate: float) -> list[str]:
        half = 500.0 / rate
        ticks = self.health["tick_ms"]
        verdict = "under" if ticks["p99"] <= half else "over"
        fps = ", ".join(f"{f:.1f}" for f in self.frames_per_second)
        return [
            f"compact fan-out {self.characters} characters tracking a moving target, "
            f"{len(self.frames_per_second)} compact subscribers, {self.bytes_per_frame:.0f} "
            f"B/frame: tick p50={ticks['p50']:.2f} p99={ticks['p99']:.2f} "
            f"max={ticks['max']:.2f} ms ({verdict} half the period, {half:.2f} ms, judged on "
            f"p99); overruns={self.health['overruns']}",
            f"  frames/s per subscriber: {fps}",
            f"  over a link of {self.link_bytes_per_second / 1e6:.1f} MB/s, a region of "
            f"{self.link_characters} characters: {self.link_frames_per_second:.1f} frames/s, "
            f"{self.link_complete} of {self.link_frames} frames whole (chain held, every "
            f"character of the region), {self.link_skipped} skipped by the server",
        ]


async def _count(ws: ClientConnection, counter: list[int], sizes: list[int]) -> None:
    with contextlib.suppress(ConnectionClosed):
        async for message in ws:
            if isinstance(message, bytes):
                counter[0] += 1
                if len(sizes) < 600:
                    sizes.append(len(message))


class _LinkReader:
    """A compact subscriber reading at most `rate` bytes a second; checks each frame's chain
    and that it holds every character its region was announced to hold."""

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.announced: set[str] = set()
        self.frames = self.complete = self.skipped = 0
        self._held: set[int] = set()
        self._tick: int | None = None

    async def run(self, ws: ClientConnection) -> None:
        loop = asyncio.get_running_loop()
        ready = loop.time()
        with contextlib.suppress(ConnectionClosed):
            async for message in ws:
                ready = max(ready, loop.time()) + len(message) / self.rate
                await asyncio.sleep(ready - loop.time())
                if isinstance(message, str):
                    self._message(json.loads(message))
                    continue
                self._frame(message)

    def _message(self, message: dict[str, Any]) -> None:
        kind = message.get("type")
        if kind == "frames.skipped":
            self.skipped += message["skipped"]
        elif kind == "region.enter":
            self.announced.update(message["characters"])
        elif kind == "region.leave":
            self.announced.difference_update(message["characters"])

    def _frame(self, data: bytes) -> None:
        summary = compact.scan(data)
        self.frames += 1
        if summary.keyframe:
            self._held = set(summary.present)
        elif self._tick is not None and summary.base == self._tick:
            self._held.difference_update(summary.gone)
            self._held.update(summary.present)
        else:
            self._held = set()  # a broken chain: nothing held is sure until a keyframe
        self._tick = summary.tick
        if self.announced and len(self._held) == len(self.announced):
            self.complete += 1


async def measure_compact_fanout(
    port: int,
    characters: int,
    subscribers: int,
    seconds: float,
    health: Callable[[], Awaitable[dict]],
    link_bytes_per_second: float = 10e6,
    link_characters: int = 2000,
) -> CompactFanoutResult:
    """The compact fan-out and the rate-limited link (module doc) on the server at `port`,
    whose tick statistics `health()` reads (GET /healthz)."""
    control = await session(port)
    await request(control, {"type": "pawn.set", "name": "box", "position": list(_box_at(0))})
    await pipelined(
        control,
        [
            {"type": "character.create", "name": f"c{k}", "position": list(_crowd_position(k))}
            for k in range(characters)
        ],
    )
    await pipelined(
        control,
        [
            {"type": "bml", "character": f"c{k}", "bml": GAZE.format(id=f"b{k}", end=999)}
            for k in range(characters)
        ],
    )
    subs = [await session(port) for _ in range(subscribers)]
    counters = [[0] for _ in subs]
    sizes: list[int] = []
    for ws in subs:
        await request(ws, {"type": "subscribe", "frames": "compact", "feedback": False})
    # The link reader's region: the first rows of the crowd, about `link_characters`.
    rows = math.ceil(min(link_characters, characters) / 40)
    region = {"min": [-1.0, -1.0, -2.0 * (rows - 1) - 1.0], "max": [80.0, 1.0, 1.0]}
    link_ws = await session(port, max_queue=1)
    await request(
        link_ws,
        {"type": "subscribe", "frames": "compact", "feedback": False, "region": region},
    )
    reader = _LinkReader(link_bytes_per_second)

    async def move_box() -> None:
        started = time.perf_counter()
        while True:
            position = list(_box_at(time.perf_counter() - started))
            await request(control, {"type": "pawn.set", "name": "box", "position": position})
            await asyncio.sleep(1 / 60)

    tasks = [
        asyncio.create_task(_count(ws, c, sizes if i == 0 else []))
        for i, (ws, c) in enumerate(zip(subs, counters, strict=True))
    ]
    tasks.append(asyncio.create_task(reader.run(link_ws)))
    tasks.append(asyncio.create_task(move_box()))
    await asyncio.sleep(2.0)  # the gazes, the readers and the link settle
    before = [c[0] for c in counters]
    link_before = (reader.frames, reader.complete, reader.skipped)
    started = time.perf_counter()
    await asyncio.sleep(seconds)
    elapsed = time.perf_counter() - started
    fps = [(c[0] - b) / elapsed for c, b in zip(counters, before, strict=True)]
    link = (
        reader.frames - link_before[0],
        reader.complete - link_before[1],
        reader.skipped - link_before[2],
    )
    stats = await health()
    # Stops at once: a polite close would queue behind the frames still in flight.
    for task in tasks:
        task.cancel()
    for ws in (control, link_ws, *subs):
        ws.transport.abort()
    return CompactFanoutResult(
        characters,
        stats,
        fps,
        statistics.fmean(sizes) if sizes else 0.0,
        link_bytes_per_second,
        len(reader.announced),
        link[0] / elapsed,
        link[1],
        link[0],
        link[2],
    )
