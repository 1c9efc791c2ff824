"""The command-line clients against a real server, every example file, and a real
`gaze-realizer serve` process stopped by SIGTERM."""

from __future__ import annotations

import asyncio
import io
import json
import os
import signal
import subprocess
import sys
from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from test_integration_harness import FAST, PATIENCE, Peer, running_server, url_of

from server.app import RealizerServer
from server.client import ClientError, send_bml
from server.watch import watch

EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.xml"))
REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
async def server() -> AsyncIterator[RealizerServer]:
    async with running_server(time_scale=FAST) as srv:
        yield srv


def _text(path: Path) -> str:
    return path.read_text("utf-8")


def test_there_are_examples() -> None:
    assert len(EXAMPLES) >= 4


async def _send_example(server: RealizerServer, path: Path, k: int) -> tuple[int, str]:
    """Runs an example on a stand-in for Brad (same place), so that all run at once."""
    peer = await Peer.connect(url_of(server))
    name = f"brad{k}"
    await peer.ok(type="character.create", name=name, position=[0.0, 0.0, 0.0])
    out = io.StringIO()
    code = await send_bml(url_of(server), _text(path), name, wait=True, out=out)
    await peer.ok(type="character.remove", name=name)
    await peer.close()
    return code, out.getvalue()


@pytest.fixture(scope="module")
async def examples_run(server: RealizerServer) -> dict[str, asyncio.Task[tuple[int, str]]]:
    return {
        p.name: asyncio.create_task(_send_example(server, p, k)) for k, p in enumerate(EXAMPLES)
    }


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
async def test_each_example_ends_complete_without_warnings(
    examples_run: dict[str, asyncio.Task[tuple[int, str]]], path: Path
) -> None:
    assert 'characterId="Brad"' in _text(path)  # works as is against the demo scene
    code, printed = await examples_run[path.name]
    assert code == 0, printed
    assert "warningFeedback" not in printed, printed
    assert "ended: complete" in printed and ":end" in printed


async def test_send_without_wait_returns_once_queued(server: RealizerServer) -> None:
    out = io.StringIO()
    bml = '<bml id="quick"><gaze id="g" target="bluebox" start="0" end="1"/></bml>'
    assert await send_bml(url_of(server), bml, "Rachel", wait=False, out=out) == 0
    assert out.getvalue().strip() == "queued block quick on Rachel"


async def test_send_exits_non_zero_on_an_error(server: RealizerServer) -> None:
    out = io.StringIO()
    bml = '<bml id="b"><gaze id="g" target="bluebox"/></bml>'
    assert await send_bml(url_of(server), bml, "Nobody", wait=True, out=out) == 1
    assert "error unknown_character" in out.getvalue()


async def test_send_reports_an_unreachable_server() -> None:
    with pytest.raises(ClientError, match="cannot connect"):
        await send_bml("ws://127.0.0.1:9/", "<bml id='b'/>", "Brad", wait=True)


async def test_watch_prints_feedback_and_joint_angles(server: RealizerServer) -> None:
    out = io.StringIO()
    watcher = asyncio.create_task(watch(url_of(server), "Brad", seconds=1.5, interval=0.1, out=out))
    async with asyncio.timeout(PATIENCE):
        while not any(  # noqa: ASYNC110 - polls the server until the watcher has subscribed
            c.subscription is not None and c.subscription.characters == {"Brad"}
            for c in server.clients.values()
        ):
            await asyncio.sleep(0.01)
    peer = await Peer.connect(url_of(server))
    await peer.ok(
        type="bml",
        character="Brad",
        bml='<bml id="watched"><gaze id="g" target="Rachel" influence="HEAD"/></bml>',
    )
    assert await watcher == 0
    await peer.close()
    lines = out.getvalue().splitlines()
    assert any("watched:start" in line for line in lines)
    angle_lines = [line for line in lines if "EYES p=" in line]
    assert len(angle_lines) >= 2 and "HEAD p=" in angle_lines[-1]


async def _watching(server: RealizerServer, name: str, out: io.StringIO) -> asyncio.Task[int]:
    """A one-second `watch` of `name` writing to `out`, once it has subscribed."""
    watcher = asyncio.create_task(watch(url_of(server), name, seconds=1.0, out=out))
    async with asyncio.timeout(PATIENCE):
        while not any(  # noqa: ASYNC110 - polls the server until the watcher has subscribed
            c.subscription is not None and c.subscription.characters == {name}
            for c in server.clients.values()
        ):
            await asyncio.sleep(0.01)
    return watcher


async def test_watch_says_when_its_character_is_removed(server: RealizerServer) -> None:
    peer = await Peer.connect(url_of(server))
    await peer.ok(type="character.create", name="Watched", position=[-3.0, 0.0, 0.0])
    out = io.StringIO()
    watcher = await _watching(server, "Watched", out)
    await peer.ok(type="character.remove", name="Watched")
    # Back with another skeleton: the angle lines must follow the new one's key joints.
    await peer.ok(type="character.create", name="Watched", skeleton="humanoid")
    assert await watcher == 0
    await peer.close()
    lines = out.getvalue().splitlines()
    [removed] = [k for k, line in enumerate(lines) if "removed" in line]
    assert lines[removed].endswith(
        "Watched was removed; watching for a character created under that name"
    )
    [created] = [k for k, line in enumerate(lines) if line.endswith("Watched was created")]
    assert removed < created
    # The old skeleton's joint names are not in the new frames: no angles without the refresh.
    assert any("EYES p=" in line and "HEAD p=" in line for line in lines[created:]), lines


async def test_watch_goes_on_when_its_character_goes_again_before_its_skeleton_came(
    server: RealizerServer,
) -> None:
    peer = await Peer.connect(url_of(server))
    await peer.ok(type="character.create", name="Flicker", position=[-3.0, 0.0, 0.0])
    out = io.StringIO()
    watcher = await _watching(server, "Flicker", out)
    # Sent back to back: the watcher's skeleton request after "created" finds no character.
    for k, kind in enumerate(("character.remove", "character.create", "character.remove")):
        await peer.ws.send(json.dumps({"type": kind, "id": 100 + k, "name": "Flicker"}))
    assert await watcher == 0, out.getvalue()
    await peer.close()
    assert sum("Flicker was removed" in line for line in out.getvalue().splitlines()) == 2


async def test_sigterm_ends_running_blocks_then_the_process_exits() -> None:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        "-m",
        "server.cli",
        "serve",
        "--port",
        "0",
        cwd=REPO,
        env=env,
        stderr=subprocess.PIPE,
    )
    assert proc.stderr is not None
    try:
        port = None
        async with asyncio.timeout(PATIENCE):
            while port is None:
                line = (await proc.stderr.readline()).decode()
                assert line, "server exited before serving"
                if "serving on ws://" in line:
                    port = int(line.split("serving on ws://")[1].split()[0].rsplit(":", 1)[1])
        peer = await Peer.connect(f"ws://127.0.0.1:{port}/")
        await peer.ok(
            type="bml",
            character="Brad",
            bml='<bml id="forever"><gaze id="g" target="bluebox" start="0" end="600"/></bml>',
        )
        await peer.wait(lambda m: isinstance(m, dict) and m.get("kind") == "block_start")
        proc.send_signal(signal.SIGTERM)
        end = await peer.block_ended("Brad", "forever")
        assert end.message["status"] == "interrupted"
        assert await asyncio.wait_for(proc.wait(), PATIENCE) == 0
        await peer.close()
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
