"""`gaze-realizer bench --cluster N`: a cluster of N node processes over a NATS server of its
own on loopback, against one server process, in the same run.

- throughput: every character gazing at a pawn, no subscriber. One server ticks C characters;
  the cluster ticks N x C, C pinned to each node. Each process's World.tick median comes from
  its GET /healthz. The figure is the cluster's characters per millisecond of its slowest
  node's tick over the single server's: how many times the characters one server ticks in the
  same tick time the cluster ticks (goal on a 2-core machine, N = 2: at least 1.6).
- latency: the `bench --server` latency scenario with its clients on node n0 and its
  characters pinned to n1, so that every BML is forwarded over NATS and every frame comes
  back over it; against one server (goal: p99 within 2 ms of the single server's, on the
  client-observed figure, the one both setups measure alike). With it, one NATS crossing
  between two processes (server/bench_hop.py): the block and its frame cross twice, the least
  the cluster adds.
Rounds alternate the single server and the cluster. Throughput quotes the medians of its
rounds; latency pools the samples of its rounds (100 each) so that its p99 rests on more than
one or two of them. Figures are wall-clock, depend on the machine, and are never asserted by
tests.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import statistics
import sys
from collections.abc import AsyncIterator

import numpy as np

from server import bench_hop, bench_server
from server.bench_requests import pipelined, session
from server.bench_server import _gaze, _get, _populate, serve_process
from server.cluster import broker

SETTLE_S = 4.0  # after the last gaze starts, before the tick figures are read
_runs = itertools.count()  # each run's cluster name


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The --cluster options of `gaze-realizer bench`."""
    group = parser.add_argument_group("cluster benchmark (with --cluster N)")
    group.add_argument(
        "--cluster",
        type=int,
        default=None,
        metavar="N",
        help="measure a cluster of N nodes over NATS against one server (starts its own)",
    )
    group.add_argument(
        "--cluster-characters",
        type=int,
        nargs="+",
        default=[1000, 5000],
        help="characters per node for the throughput figure (1000 5000)",
    )
    group.add_argument(
        "--cluster-rounds", type=int, default=2, help="alternating throughput rounds (2)"
    )
    group.add_argument(
        "--cluster-latency-rounds",
        type=int,
        default=6,
        help="alternating latency rounds of 100 samples each (6: p99 is the 6th longest)",
    )


@contextlib.asynccontextmanager
async def _nodes(url: str, count: int, per_node: int) -> AsyncIterator[list[int]]:
    """`count` node processes n0.. of one cluster at `url`; their ports, once all see all."""
    options = (
        "--nats",
        url,
        "--cluster",
        f"bench{next(_runs)}",  # a cluster of its own: no records of an earlier run
        "--max-characters",
        str(per_node * count + 10),
        "--log-level",
        "WARNING",
        "--latency-stats",
    )
    async with contextlib.AsyncExitStack() as stack:
        ports = []
        for k in range(count):
            port, _ = await stack.enter_async_context(serve_process(*options, "--node", f"n{k}"))
            ports.append(port)
        async with asyncio.timeout(30):
            for port in ports:
                while len((await _get(port, "/healthz"))["cluster"]["nodes"]) < count:  # noqa: ASYNC110 - polls other processes
                    await asyncio.sleep(0.2)
        yield ports


async def _gazing(port: int, total: int, nodes: list[str] | None) -> None:
    ws = await session(port)
    names = await _populate(ws, total, nodes)
    gazes = [
        {"type": "bml", "character": name, "bml": _gaze(f"t{k}", 3600)}
        for k, name in enumerate(names)
    ]
    await pipelined(ws, gazes)
    await asyncio.sleep(SETTLE_S)
    await ws.close()


async def _single_tick_ms(characters: int) -> float:
    async with bench_server.server_process(60.0, characters + 10) as port:
        await _gazing(port, characters, None)
        return (await _get(port, "/healthz"))["world_ms"]["p50"]


async def _cluster_tick_ms(url: str, count: int, per_node: int) -> list[float]:
    async with _nodes(url, count, per_node) as ports:
        await _gazing(ports[0], per_node * count, [f"n{k}" for k in range(count)])
        return [(await _get(p, "/healthz"))["world_ms"]["p50"] for p in ports]


async def _single_latency() -> list[float]:
    async with bench_server.server_process(60.0, 110) as port:
        return (await bench_server.measure_latency(port, 100, 10)).samples_ms


async def _cluster_latency(url: str, count: int) -> tuple[list[float], dict]:
    async with _nodes(url, count, 110) as ports:
        result = await bench_server.measure_latency(ports[0], 100, 10, ["n1"])
        return result.samples_ms, result.health


def _p(values: list[float]) -> str:
    a = np.asarray(values)
    return f"p50={np.percentile(a, 50):.2f} p99={np.percentile(a, 99):.2f}"


async def _run(args: argparse.Namespace) -> int:
    count = args.cluster
    rounds = args.cluster_rounds
    with broker.Broker() as nats:
        print(
            f"cluster of {count} nodes over NATS ({nats.url}) against one server; "
            f"{rounds} alternating throughput rounds, medians; "
            f"{args.cluster_latency_rounds} alternating latency rounds, samples pooled",
            flush=True,
        )
        for per_node in args.cluster_characters:
            singles, clusters, ratios = [], [], []
            for r in range(rounds):
                order = ("single", "cluster") if r % 2 == 0 else ("cluster", "single")
                for which in order:
                    if which == "single":
                        singles.append(await _single_tick_ms(per_node))
                    else:
                        clusters.append(max(await _cluster_tick_ms(nats.url, count, per_node)))
                ratios.append(count * singles[-1] / clusters[-1])
            single, cluster = statistics.median(singles), statistics.median(clusters)
            ratio = statistics.median(ratios)
            verdict = "meets" if count != 2 or ratio >= 1.6 else "misses"
            print(
                f"throughput: one server {per_node} characters, World.tick p50 {single:.2f} ms; "
                f"{count} nodes {count * per_node} characters, slowest node's World.tick p50 "
                f"{cluster:.2f} ms: {ratio:.2f}x the characters at equal tick time"
                f"{f' ({verdict} the goal 1.6x)' if count == 2 else ''}",
                flush=True,
            )
        single_ms: list[float] = []
        cluster_ms: list[float] = []
        health: dict = {}
        for r in range(args.cluster_latency_rounds):
            order = ("single", "cluster") if r % 2 == 0 else ("cluster", "single")
            for which in order:
                if which == "single":
                    single_ms += await _single_latency()
                else:
                    samples, health = await _cluster_latency(nats.url, count)
                    cluster_ms += samples
        gap = float(np.percentile(cluster_ms, 99) - np.percentile(single_ms, 99))
        verdict = "meets" if gap <= 2.0 else "misses"
        crossings = await bench_hop.measure_crossings(nats.url)
        least = 2.0 * float(np.percentile(crossings, 50))
        print(
            f"latency, client-observed (BML sent -> first moving frame decoded), 100 characters, "
            f"10 subscribers: one server {_p(single_ms)} ms; through node n0 for characters on "
            f"n1 {_p(cluster_ms)} ms: p99 {gap:+.2f} ms ({verdict} the goal <= +2 ms)",
            f"  gateway tick {bench_server._p(health['tick_ms'])} ms (World.tick "
            f"{bench_server._p(health['world_ms'])}, streaming "
            f"{bench_server._p(health['stream_ms'])})",
            f"  one NATS crossing between two processes idle between messages (nats-py publish "
            f"-> subscription callback, {len(crossings)} at 60 Hz): {_p(crossings)} ms; a BML "
            f"block crosses twice, so the cluster adds at least {least:.2f} ms (2 x p50)",
            sep="\n",
            flush=True,
        )
    return 0


def run(args: argparse.Namespace) -> int:
    """Entry point of `gaze-realizer bench --cluster N`."""
    counts = (args.cluster, args.cluster_rounds, args.cluster_latency_rounds)
    if min(counts) < 1 or min(args.cluster_characters) < 1:
        print(
            "--cluster, --cluster-rounds, --cluster-latency-rounds and --cluster-characters "
            "must be at least 1",
            file=sys.stderr,
        )
        return 2
    if args.cluster < 2:
        print(
            "--cluster needs at least 2 nodes (the latency runs through n0 to n1)", file=sys.stderr
        )
        return 2
    try:
        return asyncio.run(_run(args))
    except broker.BrokerError as exc:
        print(f"cluster benchmark: {exc}", file=sys.stderr)
        return 1
    except (OSError, RuntimeError, TimeoutError) as exc:
        print(f"cluster benchmark failed: {exc}", file=sys.stderr)
        return 1
