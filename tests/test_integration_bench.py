"""The server benchmark's measuring logic, run small against an in-process server (figures are
printed by `gaze-realizer bench --server`, never asserted)."""

from __future__ import annotations

import argparse

from test_integration_harness import running_server

from server import bench_server


async def test_latency_takes_one_sample_per_character() -> None:
    async with running_server() as srv:
        assert srv.port is not None
        result = await bench_server.measure_latency(srv.port, characters=3, subscribers=2)
    assert len(result.samples_ms) == 3
    assert all(s > 0 for s in result.samples_ms)
    line = result.line(60.0)
    assert line.startswith("latency BML->first moving frame: n=3 ") and "goal p99 <= 21.67" in line
    assert result.tick_p99_ms >= result.tick_p50_ms > 0


async def test_fanout_reports_ticks_and_every_subscribers_rate() -> None:
    async with running_server() as srv:
        assert srv.port is not None
        result = await bench_server.measure_fanout(
            srv.port, characters=4, subscribers=2, seconds=0.5
        )
    assert result.characters == 4 and len(result.frames_per_second) == 2
    # header + (4 new + 2 demo) smartbody characters of 10 joints
    assert result.frame_bytes == 24 + 6 * (32 + 16 * 10)
    assert all(f > 0 for f in result.frames_per_second)
    assert result.tick_p99_ms >= result.tick_p50_ms > 0
    assert "half the period, 8.33 ms" in result.line(60.0)


def test_bench_options_are_checked() -> None:
    parser = argparse.ArgumentParser()
    bench_server.add_arguments(parser)
    args = parser.parse_args(["--server-subscribers", "0"])
    assert bench_server.run(args) == 2
