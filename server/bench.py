"""`gaze-realizer bench`: median milliseconds per tick of the gaze engine for growing crowds.

Each character runs the full controller (all keys, default parameters) on a target that
circles in front of it, so every joint keeps moving, in each motion profile (gaze.profiles).
Times are medians over repeated ticks after a warm-up; the profiles are measured in turn,
alternating, and compared as the median of their ratios round by round. `--frames` measures
the encoding of the frames streamed to subscribers instead
(JSON and binary, each sample a new tick's snapshot of a gazing crowd); `--server` the
service, on a server process it starts on loopback for the run (server.bench_server), never
one already running.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import statistics
import time
from collections.abc import Iterator

import numpy as np

# The profiles measured (gaze.profiles), the default one first: its figure ends the table.
PROFILES = ("human", "smartbody-2009")
DEFAULT_PROFILE = "human"
FRAME_MS = 1000.0 / 60.0
SIZES = [1, 100, 1000, 10000]
FRAME_SIZES = [100, 1000]
# Every key turns towards one target, so that every joint of a gaze has digits to write.
FRAME_GAZE = '<bml id="b"><gaze id="g" target="target" influence="BACK" start="0" end="600"/></bml>'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The bench options (and the service bench's, when that module is installed)."""
    parser.add_argument(
        "--sizes",
        type=int,
        nargs="+",
        default=None,
        help="numbers of characters to measure (default: 1 100 1000 10000; --frames: 100 1000)",
    )
    parser.add_argument("--skeleton", default="smartbody", help="skeleton preset")
    parser.add_argument("--warmup", type=int, default=10, help="ticks before timing")
    parser.add_argument(
        "--seconds", type=float, default=2.0, help="timing budget per size (at least 15 ticks)"
    )
    parser.add_argument(
        "--profile",
        choices=("both", *PROFILES),
        default="both",
        help="motion profile to measure (default: both, alternating, with their ratio)",
    )
    parser.add_argument(
        "--rounds", type=int, default=3, help="alternating rounds per size with both profiles"
    )
    parser.add_argument(
        "--frames",
        action="store_true",
        help="measure the encoding of streamed frames instead: ms per JSON and per binary frame",
    )
    parser.add_argument(
        "--avatar",
        type=int,
        nargs="?",
        const=60,
        default=None,
        metavar="BONES",
        help="measure avatar characters (BONES bones, default 60) against --skeleton instead: "
        "ms of a tick and its snapshot, their ratio, the retarget alone (default size 1000)",
    )
    if importlib.util.find_spec("server.bench_server") is not None:
        from server import bench_server

        parser.add_argument(
            "--server",
            action="store_true",
            help="measure the service instead: starts a server process of its own on loopback",
        )
        bench_server.add_arguments(parser)
        from server import bench_cluster

        bench_cluster.add_arguments(parser)


def _ticks(warmup: int, seconds: float) -> Iterator[int]:
    """The tick numbers a measurement runs: `warmup` ticks, then at least 15 timed ones, and
    more while `seconds` have not passed since the first, at most 2000 timed ones."""
    tick = 0
    start = time.perf_counter()
    while tick < warmup + 15 or (time.perf_counter() - start < seconds and tick < warmup + 2000):
        yield tick
        tick += 1


def measure(
    n: int,
    skeleton: str = "smartbody",
    warmup: int = 10,
    seconds: float = 2.0,
    profile: str = DEFAULT_PROFILE,
) -> tuple[float, float]:
    """Median (wall, CPU) ms per tick of a `gaze.engine.GazeRig` with `n` characters gazing
    at moving targets in motion `profile`.

    The CPU time is reported beside the wall clock because on a shared machine other
    processes stretch the wall clock but not the work done.
    """
    from gaze import quat
    from gaze.engine import GazeRig
    from gaze.params import ControllerParams
    from gaze.skeleton import preset

    sk = preset(skeleton)
    rig = GazeRig(sk, layers=2, capacity=n)
    params = ControllerParams(profile=profile)
    for _ in range(n):
        rig.add_character()
    for row in range(n):
        rig.start(row, 0, params, order=0)
    c, j = rig.capacity, len(sk.names)
    root_pos = np.zeros((c, 3))
    root_rot = quat.identity(c)
    base = np.asfortranarray(quat.identity((c, j)))  # as the realizer keeps it (rigs.py)
    targets = np.zeros((c, rig.layers, 3))
    is_dir = np.zeros((c, rig.layers), dtype=bool)
    phase = np.linspace(0.0, 2.0 * math.pi, c, endpoint=False)
    dt = 1.0 / 60.0
    wall: list[float] = []
    cpu: list[float] = []

    def move_targets(k: int) -> None:
        # An ellipse 1 to 2 m in front of the character, 3 m wide, once every 4 s: up to 75
        # degrees either side and 90 deg/s, all the time in front of the eyes.
        a = phase + 2.0 * math.pi * 0.25 * k * dt
        targets[:, 0, 0] = 1.5 * np.sin(a)
        targets[:, 0, 1] = 1.6 + 0.3 * np.sin(2.0 * a)
        targets[:, 0, 2] = 1.5 + 0.5 * np.cos(a)

    for t in _ticks(warmup, seconds):
        move_targets(t)
        t0, c0 = time.perf_counter(), time.process_time()
        rig.step(dt, root_pos, root_rot, base, targets, is_dir)
        if t >= warmup:
            wall.append((time.perf_counter() - t0) * 1000.0)
            cpu.append((time.process_time() - c0) * 1000.0)
    return statistics.median(wall), statistics.median(cpu)


def measure_frames(
    n: int, skeleton: str = "smartbody", warmup: int = 10, seconds: float = 2.0
) -> tuple[float, float, int, int]:
    """Median ms to encode one JSON frame and one binary frame (glTF coords, every character)
    of `n` characters gazing at one target, and the two frames' sizes in bytes.

    Each sample encodes a new tick's snapshot with a new encoder, as the server does: the
    JSON templates of the frame's names are kept from tick to tick, the texts are not."""
    from realizer.world import World
    from server.encoding import FrameEncoder, SchemaTracker

    world = World(max_characters=n)
    world.set_pawn("target", (0.0, 1.5, 3.0))
    for k in range(n):
        world.add_character(f"c{k}", skeleton, position=(2.0 * (k % 40), 0.0, -2.0 * (k // 40)))
        world.submit_bml(FRAME_GAZE, f"c{k}")
    tracker = SchemaTracker()
    json_ms: list[float] = []
    binary_ms: list[float] = []
    text, data = "", b""
    for tick in _ticks(warmup, seconds):
        world.tick()
        snapshot = world.snapshot()
        tracker.update(snapshot)
        encoder = FrameEncoder(snapshot, tracker.current)
        t0 = time.perf_counter()
        text = encoder.json_frame("gltf", None)
        t1 = time.perf_counter()
        data = encoder.binary_frame("gltf", None)
        t2 = time.perf_counter()
        if tick >= warmup:
            json_ms.append((t1 - t0) * 1000.0)
            binary_ms.append((t2 - t1) * 1000.0)
    return statistics.median(json_ms), statistics.median(binary_ms), len(text), len(data)


def run(args: argparse.Namespace) -> int:
    """Print the table and the final `1000 characters: X ms/tick` line (with --frames, the
    frame table only)."""
    if getattr(args, "cluster", None) is not None:
        from server import bench_cluster

        return bench_cluster.run(args)
    if getattr(args, "server", False):
        if args.frames:
            print("error: --frames and --server measure different things: choose one")
            return 2
        from server import bench_server

        return bench_server.run(args)
    from gaze.skeleton import SkeletonError, preset

    sizes = list(args.sizes or (FRAME_SIZES if args.frames else SIZES))
    if any(n < 1 for n in sizes):
        print("error: --sizes must all be >= 1")
        return 2
    if args.rounds < 1:
        print("error: --rounds must be >= 1")
        return 2
    try:
        preset(args.skeleton)
    except SkeletonError as exc:
        print(f"error: --skeleton: {exc}")
        return 2
    if args.frames:
        return _run_frames(sizes, args)
    if args.avatar is not None:
        from server import bench_avatar

        if args.avatar < 8:
            print("error: --avatar needs at least 8 bones (the humanoid gaze chain)")
            return 2
        return bench_avatar.run(list(args.sizes or [1000]), args.skeleton, args.avatar, args.rounds)
    both = args.profile == "both"
    names = tuple(PROFILES) if both else (args.profile,)
    rounds = args.rounds if both else 1
    print(f"gaze engine, skeleton {args.skeleton}, all keys, moving target; median of ticks")
    head = f"{'characters':>10}  {'ms/tick':>9}  {'cpu ms':>8}  {'us/char':>8}  {'60 Hz frame':>11}"
    print(f"{head}  profile")
    main = DEFAULT_PROFILE if DEFAULT_PROFILE in names else names[0]
    results: dict[int, float] = {}
    ratios: dict[int, float] = {}
    for n in sizes:
        runs: dict[str, list[tuple[float, float]]] = {p: [] for p in names}
        for r in range(rounds):
            # Alternate which profile goes first, so that neither always meets a warmer machine.
            for profile in names if r % 2 == 0 else names[::-1]:
                runs[profile].append(measure(n, args.skeleton, args.warmup, args.seconds, profile))
        for profile in names:
            ms = statistics.median(m[0] for m in runs[profile])
            cpu = statistics.median(m[1] for m in runs[profile])
            share = 100.0 * ms / FRAME_MS
            row = f"{n:>10}  {ms:>9.3f}  {cpu:>8.3f}  {1000.0 * ms / n:>8.2f}  {share:>10.1f}%"
            print(f"{row}  {profile}")
            if profile == main:
                results[n] = ms
        if both:
            human, paper = runs[PROFILES[0]], runs[PROFILES[1]]
            ratios[n] = statistics.median(h[0] / s[0] for h, s in zip(human, paper, strict=True))
    for n, ratio in ratios.items():
        print(f"{PROFILES[0]} / {PROFILES[1]} at {n} characters: {ratio:.2f} (median of {rounds})")
    if 1000 not in results:
        results[1000] = measure(1000, args.skeleton, args.warmup, args.seconds, main)[0]
    print(f"1000 characters: {results[1000]:.3f} ms/tick")
    return 0


def _run_frames(sizes: list[int], args: argparse.Namespace) -> int:
    print(
        f"frame encoding (glTF coords, every character), skeleton {args.skeleton}, "
        "all gazing; median of ticks"
    )
    print(f"{'characters':>10}  {'json ms':>9}  {'binary ms':>9}  {'json B':>9}  {'binary B':>9}")
    for n in sizes:
        json_ms, binary_ms, json_bytes, binary_bytes = measure_frames(
            n, args.skeleton, args.warmup, args.seconds
        )
        print(f"{n:>10}  {json_ms:>9.3f}  {binary_ms:>9.3f}  {json_bytes:>9}  {binary_bytes:>9}")
    return 0
