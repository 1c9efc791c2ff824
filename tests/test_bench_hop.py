"""server.bench_hop: one NATS crossing between two processes, measured for `bench --cluster`
(the figures are printed, never asserted)."""

from __future__ import annotations

from server import bench_hop


async def test_every_message_crosses_once_and_is_timed_on_the_shared_clock(nats_url: str) -> None:
    samples = await bench_hop.measure_crossings(nats_url, count=20, rate=200.0)
    assert len(samples) == 20
    # A publish stamped after the child subscribed arrives after it was stamped, and on
    # loopback well within the bench's own timeout.
    assert all(0.0 < s < 1000.0 for s in samples)
