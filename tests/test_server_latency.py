"""`serve --latency-stats`: the stamps from a BML message's arrival to the frames that show it,
and the order in which a tick hands out frames and feedback. Ticks are driven by hand: the
assertions are on tick numbers and the order of stamps, never on durations."""

from __future__ import annotations

import json

import pytest
from test_server_outbox import register_client, settle

from server.app import Client, RealizerServer, ServerConfig

GAZE = '<bml id="{id}" {extra}><gaze id="g" target="bluebox" start="0" end="1"/></bml>'


class _Log:
    """A connection that appends (client, message) to a log shared by every client."""

    transport = None

    def __init__(self, name: str, log: list[tuple[str, str | bytes]]) -> None:
        self.name, self.log = name, log

    async def send(self, message: str | bytes) -> None:
        self.log.append((self.name, message))


def _client(server: RealizerServer, number: int, log: list[tuple[str, str | bytes]]) -> Client:
    return register_client(server, number, _Log(f"c{number}", log))


def _bml(client: Client, server: RealizerServer, block: str, extra: str = "") -> None:
    bml = GAZE.format(id=block, extra=extra)
    server.handle_text(client, json.dumps({"type": "bml", "character": "Brad", "bml": bml}))


async def test_a_block_is_stamped_until_every_subscriber_was_sent_its_first_frame() -> None:
    server = RealizerServer(ServerConfig(port=0, latency_stats=True))
    log: list[tuple[str, str | bytes]] = []
    control, subs = _client(server, 1, log), [_client(server, n, log) for n in (2, 3)]
    for sub in subs:
        server.handle_text(sub, json.dumps({"type": "subscribe", "frames": "binary"}))
    for _ in range(3):
        server.tick()
    await settle(server)
    _bml(control, server, "b1")
    assert server.health()["latency"]["samples"] == 0  # queued, not started yet
    server.tick()  # tick 4 starts it and shows the gaze
    await settle(server)
    [stamps] = server._latency.blocks()  # type: ignore[union-attr]
    assert stamps["block"] == "b1" and stamps["tick"] == 4
    order = ["arrived", "queued", "tick_started", "tick_ended", "first_sent", "last_sent"]
    assert [stamps[k] for k in order] == sorted(stamps[k] for k in order)
    summary = server.health()["latency"]
    assert summary["samples"] == 1 and summary["late_starts"] == 0
    # The summary is the stamps' own differences, in milliseconds.
    for stage, (end, since) in {
        "total_first": ("first_sent", "arrived"),
        "total_last": ("last_sent", "arrived"),
        "tick": ("tick_ended", "tick_started"),
    }.items():
        took = (stamps[end] - stamps[since]) * 1000.0
        assert summary[stage]["p50"] == pytest.approx(took, abs=1e-3)
    for sub in subs:
        await sub.outbox.close()
    await control.outbox.close()


async def test_an_append_block_that_waits_its_turn_is_a_late_start() -> None:
    server = RealizerServer(ServerConfig(port=0, latency_stats=True))
    log: list[tuple[str, str | bytes]] = []
    control, sub = _client(server, 1, log), _client(server, 2, log)
    server.handle_text(sub, json.dumps({"type": "subscribe", "frames": "binary"}))
    _bml(control, server, "first")
    _bml(control, server, "second", 'composition="APPEND"')
    for _ in range(80):  # "first" ends after 1 s, then "second" starts
        server.tick()
        await settle(server)
    blocks = {b["block"]: b["tick"] for b in server._latency.blocks()}  # type: ignore[union-attr]
    assert blocks == {"first": 1, "second": 61}
    assert server.health()["latency"]["late_starts"] == 1
    await sub.outbox.close()
    await control.outbox.close()


async def test_no_stamps_and_no_latency_section_without_the_option() -> None:
    server = RealizerServer(ServerConfig(port=0))
    log: list[tuple[str, str | bytes]] = []
    sub = _client(server, 1, log)
    assert sub.outbox.on_frame_sent is None
    server.tick()
    assert "latency" not in server.health()
    assert server.health()["world_ms"]["samples"] == server.health()["stream_ms"]["samples"] == 1
    await sub.outbox.close()


async def test_frames_go_out_before_feedback_to_other_clients_but_after_a_clients_own() -> None:
    server = RealizerServer(ServerConfig(port=0))
    log: list[tuple[str, str | bytes]] = []
    control, frames_only, both = (_client(server, n, log) for n in (1, 2, 3))
    subscribe = {"type": "subscribe", "frames": "binary"}
    server.handle_text(frames_only, json.dumps({**subscribe, "feedback": False}))
    server.handle_text(both, json.dumps(subscribe))
    server.tick()
    await settle(server)
    _bml(control, server, "b1")
    await settle(server)
    log.clear()
    server.tick()  # b1 starts: feedback to control and to "both", a frame to 2 and 3
    await settle(server)
    kinds = [(name, "frame" if isinstance(m, bytes) else json.loads(m)["type"]) for name, m in log]
    assert kinds.index(("c2", "frame")) < kinds.index(("c1", "feedback"))
    assert kinds.index(("c3", "feedback")) < kinds.index(("c3", "frame"))
    for client in (control, frames_only, both):
        await client.outbox.close()
