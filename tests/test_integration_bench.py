"""The server benchmark's measuring logic, run small against an in-process server (figures are
printed by `gaze-realizer bench --server`, never asserted)."""

from __future__ import annotations

import argparse

import pytest
from test_integration_harness import running_server

from server import bench_compact, bench_server


async def test_latency_takes_one_sample_per_character() -> None:
    async with running_server(latency_stats=True) as srv:
        assert srv.port is not None
        result = await bench_server.measure_latency(srv.port, characters=3, subscribers=2)
    # The server stamped each of the three blocks, every send after the probe's own send, and
    # the probe saw each frame only after the server had sent it to the first subscriber.
    assert sorted(b["block"] for b in result.blocks) == ["b0", "b1", "b2"]
    assert all(b["last_sent"] >= b["first_sent"] > result.sent[b["block"]] for b in result.blocks)
    for b in result.blocks:
        k = int(b["block"][1:])
        assert result.samples_ms[k] >= (b["first_sent"] - result.sent[b["block"]]) * 1000.0
    assert result.health["latency"]["samples"] == 3
    assert result.health["latency"]["late_starts"] == 0
    lines = result.lines(60.0, 2)
    assert lines[0].startswith("latency, the goal's definition (BML message reaching the server")
    assert "n=3 " in lines[0] and "goal p99 <= 21.67 ms, judged on this figure" in lines[0]
    assert any(line.startswith("latency, client-observed") for line in lines)
    assert result.health["tick_ms"]["samples"] > 0 and result.health["tick_ms"]["p50"] > 0
    assert result.health["late_ms"]["samples"] > 0
    assert lines[-1].startswith("  server tick") and "ms after it was due" in lines[-1]


async def test_latency_needs_a_server_that_stamps() -> None:
    async with running_server() as srv:
        assert srv.port is not None
        with pytest.raises(RuntimeError, match="--latency-stats"):
            await bench_server.measure_latency(srv.port, characters=1, subscribers=1)


async def test_a_character_that_never_moves_fails_the_latency_run_saying_which(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(bench_server, "SAMPLE_TIMEOUT_S", 0.5)
    monkeypatch.setattr(  # a gaze at a pawn nobody made: refused, so nothing moves
        bench_server, "_gaze", lambda block, s: f'<bml id="{block}"><gaze target="nowhere"/></bml>'
    )
    async with running_server(latency_stats=True) as srv:
        assert srv.port is not None
        with pytest.raises(RuntimeError, match=r"c0 did not move within 0.5 s .*\(block b0\)"):
            await bench_server.measure_latency(srv.port, characters=2, subscribers=1)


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
    ticks = result.health["tick_ms"]
    assert ticks["samples"] > 0 and ticks["p50"] > 0
    assert result.health["world_ms"]["samples"] == result.health["stream_ms"]["samples"] > 0
    assert "half the period, 8.33 ms" in "\n".join(result.lines(60.0))


def test_bench_options_are_checked() -> None:
    parser = argparse.ArgumentParser()
    bench_server.add_arguments(parser)
    args = parser.parse_args(["--server-subscribers", "0"])
    assert bench_server.run(args) == 2


def test_encodings_compare_every_format_on_the_same_ticks() -> None:
    result = bench_compact.measure_encodings(characters=6, ticks=4)
    sizes = result.bytes_per_frame
    assert set(sizes) == set(bench_compact.ENCODINGS)
    assert all(len(ms) == 4 for ms in result.encode_ms.values())
    # Binary frames are exactly their layout; the compact ones much smaller (a keyframe first).
    assert sizes["binary v1"] == 24 + 6 * (32 + 16 * 10)
    assert sizes["compact"] < sizes["binary v1"] / 2 < sizes["json"]
    lines = result.lines()
    assert lines[0].startswith("encodings, 6 characters tracking a moving target, 4 ticks")
    assert len(lines) == 1 + len(bench_compact.ENCODINGS)


async def test_compact_fanout_reports_rates_and_the_slow_links_whole_frames() -> None:
    async with running_server() as srv:
        assert srv.port is not None
        port = srv.port
        result = await bench_compact.measure_compact_fanout(
            srv.port,
            characters=4,
            subscribers=2,
            seconds=0.5,
            health=lambda: bench_server._get(port, "/healthz"),
            link_characters=2,
        )
    assert len(result.frames_per_second) == 2 and all(f > 0 for f in result.frames_per_second)
    # The region holds the first row: the four (c0 to c3) and Brad, at the origin.
    assert result.link_characters == 5
    assert result.link_frames > 0 and result.link_complete == result.link_frames
    assert 0 < result.bytes_per_frame < 28 + 6 * 74
    lines = result.lines(60.0)
    assert "half the period, 8.33 ms" in lines[0] and "10.0 MB/s" in lines[-1]


@pytest.mark.parametrize(
    "option",
    [
        ["--server-link-mbps", "0"],
        ["--server-encoding-characters", "0"],
        ["--server-encoding-ticks", "0"],
    ],
)
def test_compact_bench_options_are_checked(option: list[str]) -> None:
    parser = argparse.ArgumentParser()
    bench_server.add_arguments(parser)
    assert bench_server.run(parser.parse_args(option)) == 2
