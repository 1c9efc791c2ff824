"""One NATS crossing between two processes that idle between messages, as `bench --cluster`
measures it: a nats-py publish in this process to a nats-py subscription's callback in a child
process (`python -m server.bench_hop URL SUBJECT`), a message a tick.

A BML block for a character of another node crosses NATS twice before its client sees it move
(to the owner, then back in the owner's tick), so twice this is the least a cluster adds to one
server's BML-to-frame latency on the same machine.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import sys
import time

import nats
from nats.aio.msg import Msg

END = b"end"


async def measure_crossings(url: str, count: int = 300, rate: float = 60.0) -> list[float]:
    """`count` one-way times (ms), a message every 1 / `rate` s, each stamped with
    time.monotonic() (the clock every process of the host shares) just before its publish."""
    subject = f"gr_bench_hop.{time.monotonic_ns()}"
    child = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "server.bench_hop", url, subject, stdout=asyncio.subprocess.PIPE
    )
    assert child.stdout is not None
    nc = await nats.connect(url)
    try:
        async with asyncio.timeout(30 + count / rate):
            if await child.stdout.readline() != b"ready\n":
                raise RuntimeError("the crossing benchmark's subscriber did not start")
            for _ in range(count):
                await asyncio.sleep(1.0 / rate)
                await nc.publish(subject, repr(time.monotonic()).encode())
            await nc.publish(subject, END)
            await nc.flush()
            samples = json.loads(await child.stdout.read())
    finally:
        await nc.close()
        with contextlib.suppress(ProcessLookupError):
            child.kill()
        await child.wait()
    if len(samples) != count:
        raise RuntimeError(f"the subscriber got {len(samples)} of {count} messages")
    return [float(s) for s in samples]


async def _receive(url: str, subject: str) -> list[float]:
    nc = await nats.connect(url)
    samples: list[float] = []
    done = asyncio.Event()

    async def received(msg: Msg) -> None:
        arrived = time.monotonic()
        if msg.data == END:
            done.set()
        else:
            samples.append((arrived - float(msg.data)) * 1000.0)

    await nc.subscribe(subject, cb=received)
    await nc.flush()  # subscribed at the server before the publisher starts
    print("ready", flush=True)
    await done.wait()
    await nc.close()
    return samples


if __name__ == "__main__":
    print(json.dumps(asyncio.run(_receive(sys.argv[1], sys.argv[2]))), flush=True)
