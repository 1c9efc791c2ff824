"""The integration harness (a real server on a free port, real websocket clients), and the tests
of connecting: health, token, origins, bad input, limits, VH Toolkit lines, shutdown.

Other tests/test_integration_*.py import `running_server`, `Peer` and `parse_feedback` from
here. Simulation runs faster than the wall clock (`FAST`); no test asserts a wall-clock time.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Any

import pytest
from lxml import etree
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidStatus

from server import compact
from server.app import RealizerServer, ServerConfig
from server.encoding import DecodedFrame, decode_binary, decode_compact

FAST = 50.0  # simulated seconds per wall second asked of the tick loop (it runs flat out)
PATIENCE = 60.0  # wall seconds before a wait is declared hung
BML_NS = "http://www.bml-initiative.org/bml/bml-1.0"


@contextlib.asynccontextmanager
async def running_server(**options: Any) -> AsyncIterator[RealizerServer]:
    """A RealizerServer on 127.0.0.1, port 0 (real time unless `time_scale` says), then stopped."""
    config = ServerConfig(port=0, **options)
    server = RealizerServer(config)
    await server.start()
    try:
        yield server
    finally:
        await server.stop()


def url_of(server: RealizerServer, query: str = "") -> str:
    return f"ws://127.0.0.1:{server.port}/{query}"


@dataclass(frozen=True)
class FeedbackItem:
    tag: str  # blockProgress, syncPointProgress, warningFeedback, predictionFeedback
    id: str
    time: float | None  # block-local, syncPointProgress only
    global_time: float | None
    type: str | None  # warningFeedback only
    message: dict[str, Any]


def parse_feedback(message: dict[str, Any]) -> FeedbackItem:
    root = etree.fromstring(message["xml"].encode("utf-8"))
    qname = etree.QName(root)
    assert qname.namespace == BML_NS, f"feedback outside the BML 1.0 namespace: {message['xml']}"

    def number(name: str) -> float | None:
        value = root.get(name)
        return None if value is None else float(value)

    ident = root.get("id", "")
    if qname.localname == "predictionFeedback":  # the block's id is on its <bml> child
        block = root.find(f"{{{BML_NS}}}bml")
        ident = "" if block is None else block.get("id", "")
    return FeedbackItem(
        qname.localname,
        ident,
        number("time"),
        number("globalTime"),
        root.get("type"),
        message,
    )


class Peer:
    """A websocket client that files every message as it arrives."""

    _ids = itertools.count(1)

    def __init__(self, ws: ClientConnection) -> None:
        self.ws = ws
        self.messages: list[Any] = []  # everything but frames, in arrival order
        self.frame: dict[str, Any] | DecodedFrame | None = None
        self.frames_seen = 0
        self.compact = compact.CompactDecoder()  # the pose compact frames add up to
        self.closed = asyncio.Event()
        self._changed = asyncio.Event()
        self._reader = asyncio.create_task(self._read())

    @classmethod
    async def connect(cls, url: str, **options: Any) -> Peer:
        ws = await connect(url, compression=None, max_size=2**24, **options)
        peer = cls(ws)
        await peer.wait(lambda m: isinstance(m, dict) and m.get("type") == "hello")
        return peer

    async def _read(self) -> None:
        try:
            async for raw in self.ws:
                if isinstance(raw, bytes) and raw.startswith(compact.MAGIC):
                    self.frame = decode_compact(raw, self.compact)
                    self.frames_seen += 1
                elif isinstance(raw, bytes):
                    self.frame = decode_binary(raw)
                    self.frames_seen += 1
                elif raw.startswith("{"):
                    msg = json.loads(raw)
                    if msg.get("type") == "frame":
                        self.frame = msg
                        self.frames_seen += 1
                    else:
                        self.messages.append(msg)
                else:
                    self.messages.append(raw)
                self._changed.set()
        except ConnectionClosed:
            pass
        finally:
            self.closed.set()
            self._changed.set()

    async def wait(self, predicate: Callable[[Any], bool], start: int = 0) -> Any:
        """The first message from index `start` on that satisfies `predicate`."""
        try:
            async with asyncio.timeout(PATIENCE):
                while True:
                    for msg in self.messages[start:]:
                        if predicate(msg):
                            return msg
                    if self.closed.is_set():
                        raise AssertionError(f"connection closed while waiting: {self.messages}")
                    self._changed.clear()
                    await self._changed.wait()
        except TimeoutError:
            raise AssertionError(f"nothing came; the last messages: {self.messages[-8:]}") from None

    async def wait_frame(self, predicate: Callable[[Any], bool]) -> Any:
        async with asyncio.timeout(PATIENCE):
            while self.frame is None or not predicate(self.frame):
                if self.closed.is_set():
                    raise AssertionError("connection closed while waiting for a frame")
                self._changed.clear()
                await self._changed.wait()
            return self.frame

    async def request(self, **message: Any) -> dict[str, Any]:
        """Sends a JSON message with a fresh id; its reply (ok, error or an answer)."""
        rid = f"r{next(self._ids)}"
        start = len(self.messages)
        await self.ws.send(json.dumps({**message, "id": rid}))
        return await self.wait(lambda m: isinstance(m, dict) and m.get("id") == rid, start)

    async def ok(self, **message: Any) -> dict[str, Any]:
        reply = await self.request(**message)
        assert reply["type"] != "error", reply
        return reply

    def feedback(self, character: str | None = None) -> list[FeedbackItem]:
        return [
            parse_feedback(m)
            for m in self.messages
            if isinstance(m, dict)
            and m.get("type") == "feedback"
            and (character is None or m["character"] == character)
        ]

    async def block_ended(self, character: str, block: str) -> FeedbackItem:
        msg = await self.wait(
            lambda m: (
                isinstance(m, dict)
                and m.get("type") == "feedback"
                and m["character"] == character
                and m["kind"] == "block_end"
                and m["block"] == block
            )
        )
        return parse_feedback(msg)

    async def close(self) -> None:
        await self.ws.close()
        await self._reader


@pytest.fixture(scope="module")
async def server() -> AsyncIterator[RealizerServer]:
    async with running_server(max_characters=20, max_bml_bytes=4096) as srv:
        yield srv


async def test_hello_states_protocol_and_rate(server: RealizerServer) -> None:
    p = await Peer.connect(url_of(server))
    hello = p.messages[0]
    assert hello == {
        "type": "hello",
        "protocol": 1,
        "server": "gaze-realizer",
        "rate": 60.0,
        "auth_required": False,
        "scope": "control",
    }
    await p.close()


async def test_health_endpoint_reports_tick_and_counts(server: RealizerServer) -> None:
    p = await Peer.connect(url_of(server))
    reader, writer = await asyncio.open_connection("127.0.0.1", server.port)
    writer.write(b"GET /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n")
    await writer.drain()
    head = await reader.readuntil(b"\r\n\r\n")
    length = int(
        next(h for h in head.split(b"\r\n") if h.lower().startswith(b"content-length")).split(b":")[
            1
        ]
    )
    body = json.loads(await reader.readexactly(length))
    writer.close()
    assert head.startswith(b"HTTP/1.1 200")
    assert b"application/json" in head
    assert body["status"] == "ok" and body["characters"] == 2 and body["pawns"] == 1
    assert body["clients"] >= 1 and body["tick"] > 0 and body["overruns"] >= 0
    assert body["tick_ms"]["p99"] >= body["tick_ms"]["p50"] >= 0
    await p.close()


async def test_demo_scene_is_brad_rachel_and_bluebox(peer: Peer) -> None:
    scene = await peer.ok(type="scene")
    names = [c["name"] for c in scene["characters"]]
    assert names[:2] == ["Brad", "Rachel"]
    brad, rachel = scene["characters"][:2]
    gap = sum((a - b) ** 2 for a, b in zip(brad["position"], rachel["position"], strict=True))
    assert abs(gap**0.5 - 1.5) < 1e-9
    assert [p["name"] for p in scene["pawns"]] == ["bluebox"]


BAD_INPUT = [
    ("{not json", "bad_json", "not valid JSON"),
    ('{"type": "hello", "id": 4, "protocol": 2}', "bad_protocol", "speaks protocol 1"),
    ('{"type": "dance", "id": 5}', "unknown_type", "unknown message type 'dance'"),
    ('{"type": "pawn.set", "id": 6, "name": "x"}', "missing_field", "missing field 'position'"),
    (
        '{"type": "bml", "id": 7, "character": "Nobody", "bml": "<bml id=\\"b\\"/>"}',
        "unknown_character",
        "Nobody",
    ),
    (
        '{"type": "character.create", "id": 8, "name": "Brad"}',
        "duplicate_character",
        "already exists",
    ),
    (
        '{"type": "character.create", "id": 9, "name": "Z", "skeleton": {"joints": []}}',
        "bad_skeleton",
        "joints",
    ),
    ('{"type": "pawn.remove", "id": 10, "name": "ghost"}', "unknown_pawn", "ghost"),
    ('{"type": "skeleton", "id": 11, "character": "Nobody"}', "unknown_character", "Nobody"),
    (
        '{"type": "subscribe", "id": 12, "characters": ["Brad", "Nobody"]}',
        "unknown_character",
        "Nobody",
    ),
]


@pytest.mark.parametrize(("text", "code", "words"), BAD_INPUT)
async def test_bad_input_gets_a_clear_error_and_the_connection_stays(
    server: RealizerServer, text: str, code: str, words: str
) -> None:
    p = await Peer.connect(url_of(server))
    other = await Peer.connect(url_of(server))
    await other.ok(type="subscribe", characters=["Brad"], frames="json", feedback=False)
    seen = other.frames_seen
    start = len(p.messages)
    await p.ws.send(text)
    reply = await p.wait(lambda m: isinstance(m, dict) and m.get("type") == "error", start)
    assert reply["code"] == code and words in reply["message"], reply
    expected_id = json.loads(text).get("id") if code != "bad_json" else None
    assert reply["id"] == expected_id
    assert (await p.ok(type="scene"))["type"] == "scene"  # still connected
    await other.wait_frame(lambda f: other.frames_seen > seen + 2)  # the other client carries on
    await p.close()
    await other.close()


async def test_binary_client_frames_are_refused_clearly(peer: Peer) -> None:
    await peer.ws.send(b"\x00\x01")
    reply = await peer.wait(lambda m: isinstance(m, dict) and m.get("type") == "error")
    assert reply["code"] == "bad_frame" and "text frames" in reply["message"]


async def test_too_big_bml_is_refused_but_not_the_connection(peer: Peer) -> None:
    filler = "x" * 5000
    reply = await peer.request(
        type="bml", character="Brad", bml=f'<bml id="big"><!-- {filler} --></bml>'
    )
    assert reply["code"] == "too_large" and "at most 4096 bytes" in reply["message"]
    assert (await peer.ok(type="scene"))["type"] == "scene"


async def test_max_bml_bytes_is_the_limit_the_parser_applies_too() -> None:
    # Above the BML parser's own default cap (1 000 000 bytes) but within the server's option.
    filler = "x" * 1_200_000
    async with running_server(time_scale=FAST, max_bml_bytes=2_000_000) as srv:
        p = await Peer.connect(url_of(srv))
        bml = f'<bml id="large"><!-- {filler} --><gaze target="bluebox" end="0.2"/></bml>'
        reply = await p.ok(type="bml", character="Brad", bml=bml)
        assert reply["block"] == "large"
        assert (await p.block_ended("Brad", "large")).id == "large:end"
        await p.close()


async def test_a_message_over_max_size_closes_only_that_connection() -> None:
    async with running_server(max_message_bytes=10_000) as srv:
        p = await Peer.connect(url_of(srv))
        other = await Peer.connect(url_of(srv))
        await p.ws.send("{" + " " * 20_000 + "}")
        await asyncio.wait_for(p.closed.wait(), PATIENCE)
        assert p.ws.close_code == 1009
        assert (await other.ok(type="scene"))["type"] == "scene"
        await other.close()


async def test_character_limit_is_a_clear_error(peer: Peer) -> None:
    made = []
    reply: dict[str, Any] = {}
    for k in range(30):
        reply = await peer.request(type="character.create", name=f"lim{k}", position=[k, 0, 5])
        if reply["type"] == "error":
            break
        made.append(f"lim{k}")
    assert reply["code"] == "limit" and "max_characters=20" in reply["message"]
    assert len(made) == 18  # Brad and Rachel are two of the twenty
    for name in made:
        await peer.ok(type="character.remove", name=name)


BARRIER_BML = "<bml id='barrier'><gaze target='bluebox' start='0' end='0.1'/></bml>"


async def test_invalid_bml_is_reported_to_its_sender_only(server: RealizerServer) -> None:
    sender = await Peer.connect(url_of(server))
    bystander = await Peer.connect(url_of(server))
    reply = await sender.request(type="bml", character="Brad", bml="<bml id='b'><gaze</bml>")
    assert reply["type"] == "error" and reply["code"] == "bad_bml", reply
    assert "not well-formed" in reply["message"], reply
    warning = await sender.wait(
        lambda m: isinstance(m, dict) and m.get("type") == "feedback" and m["kind"] == "warning"
    )
    assert "PARSING_FAILURE" in warning["xml"]
    # The barrier: the bystander's own block runs over several ticks and its end reaches it
    # after anything the server sent it before, on this tick or a later one.
    await bystander.ok(type="bml", character="Rachel", bml=BARRIER_BML)
    await bystander.block_ended("Rachel", "barrier")
    others = [
        m
        for m in bystander.messages
        if isinstance(m, dict) and m["type"] == "feedback" and m.get("block") != "barrier"
    ]
    assert not others, others
    await sender.close()
    await bystander.close()


async def test_raw_bml_text_frame_needs_a_character_it_can_find(peer: Peer) -> None:
    start = len(peer.messages)
    await peer.ws.send('<bml xmlns="http://www.bml-initiative.org/bml/bml-1.0" id="raw1"/>')
    reply = await peer.wait(lambda m: isinstance(m, dict) and m["type"] == "error", start)
    assert reply["code"] == "unknown_character" and "characterId" in reply["message"]
    await peer.ws.send(
        '<bml xmlns="http://www.bml-initiative.org/bml/bml-1.0" id="raw2" characterId="Rachel"/>'
    )
    end = await peer.block_ended("Rachel", "raw2")
    assert end.id == "raw2:end"


async def test_vrspeak_and_vragentbml_lines_get_vh_replies(peer: Peer) -> None:
    start = len(peer.messages)
    await peer.ws.send(
        "vrSpeak Brad user sp1 <?xml version='1.0'?><act><participant id='Brad' role='actor'/>"
        "<bml><gaze id='g' target='bluebox' start='0' end='0.5'/></bml></act>"
    )
    assert await peer.wait(lambda m: m == "vrAgentBML Brad sp1 start", start)
    assert await peer.wait(lambda m: m == "vrAgentBML Brad sp1 end complete", start)
    start = len(peer.messages)
    await peer.ws.send("vrAgentBML Rachel m2 request <bml id='x'><gaze></bml>")
    line = await peer.wait(lambda m: isinstance(m, str) and " m2 " in m, start)
    assert line.startswith("vrAgentBML Rachel m2 end error ")
    await peer.ws.send("vrAgentBML Nobody m3 request <bml id='y'/>")
    line = await peer.wait(lambda m: isinstance(m, str) and " m3 " in m, start)
    assert line.startswith("vrAgentBML Nobody m3 end error ") and "Nobody" in line


async def test_smartbody_dialect_blocks_report_back_to_their_sender(peer: Peer) -> None:
    # The undeclared sbm: prefix, the <act> envelope (its actor names the character) and a bare
    # element (a generated block id): the sender hears each block's end without subscribing.
    reply = await peer.ok(
        type="bml",
        character="Brad",
        bml="<bml id='sb1'><gaze target='bluebox' sbm:joint-range='HEAD EYES' end='0.3'/></bml>",
    )
    assert reply["block"] == "sb1"
    assert (await peer.block_ended("Brad", "sb1")).id == "sb1:end"
    reply = await peer.ok(
        type="bml",
        bml="<act><participant id='Rachel' role='actor'/><bml id='sb2'>"
        "<gaze target='Brad' end='0.3'/></bml></act>",
    )
    assert reply["character"] == "Rachel" and reply["block"] == "sb2"
    assert (await peer.block_ended("Rachel", "sb2")).id == "sb2:end"
    reply = await peer.ok(type="bml", character="Brad", bml="<gaze target='Rachel' end='0.3'/>")
    generated = reply["block"]
    assert isinstance(generated, str) and generated
    assert (await peer.block_ended("Brad", generated)).id == f"{generated}:end"


async def test_vrspeak_reads_the_undeclared_sbm_prefix(peer: Peer) -> None:
    start = len(peer.messages)
    await peer.ws.send(
        "vrSpeak Brad user sp2 <act><bml><gaze target='bluebox' sbm:joint-range='HEAD EYES' "
        "end='0.3'/></bml></act>"
    )
    assert await peer.wait(lambda m: m == "vrAgentBML Brad sp2 start", start)
    assert await peer.wait(lambda m: m == "vrAgentBML Brad sp2 end complete", start)


async def test_a_duplicate_block_id_keeps_the_first_senders_feedback(
    server: RealizerServer,
) -> None:
    first = await Peer.connect(url_of(server))
    second = await Peer.connect(url_of(server))
    gaze = "<bml id='dup1'><gaze target='bluebox' start='0' end='1'/></bml>"
    await first.ok(type="bml", character="Rachel", bml=gaze)
    reply = await second.request(type="bml", character="Rachel", bml=gaze)
    assert reply["type"] == "error" and reply["code"] == "bad_bml", reply
    assert (await first.block_ended("Rachel", "dup1")).id == "dup1:end"
    await first.close()
    await second.close()


async def test_token_in_query_or_first_message() -> None:
    async with running_server(token="s3cret") as srv:
        good = await Peer.connect(url_of(srv, "?token=s3cret"))
        assert good.messages[0]["auth_required"] is False
        assert (await good.ok(type="scene"))["type"] == "scene"
        await good.close()
        with pytest.raises(InvalidStatus) as info:
            await connect(url_of(srv, "?token=wrong"))
        assert info.value.response.status_code == 401
        for repeated in ("?token=s3cret&token=wrong", "?token=wrong&token=s3cret"):
            # Refused whichever comes first, not let in yet told to authenticate.
            with pytest.raises(InvalidStatus) as info:
                await connect(url_of(srv, repeated))
            assert info.value.response.status_code == 401
        later = await Peer.connect(url_of(srv))
        assert later.messages[0]["auth_required"] is True
        refused = await later.request(type="scene")
        assert refused["code"] == "unauthorized" and "token" in refused["message"]
        wrong = await later.request(type="auth", token="nope")
        assert wrong["code"] == "unauthorized"
        await later.ok(type="auth", token="s3cret")
        assert (await later.ok(type="scene"))["type"] == "scene"
        await later.close()


async def _http_get(server: RealizerServer, path: str) -> tuple[int, bytes]:
    """The status code and body of a plain HTTP GET of `path` on the server's port."""
    reader, writer = await asyncio.open_connection("127.0.0.1", server.port)
    writer.write(f"GET {path} HTTP/1.1\r\nHost: localhost\r\n\r\n".encode())
    await writer.drain()
    head = await reader.readuntil(b"\r\n\r\n")
    lines = head.split(b"\r\n")
    length = next(int(h.split(b":")[1]) for h in lines if h.lower().startswith(b"content-length"))
    body = await reader.readexactly(length)
    writer.close()
    return int(lines[0].split()[1]), body


async def test_latency_stamps_need_the_token_when_the_server_has_one() -> None:
    # They name blocks and characters: with a token, only whoever holds it may read them.
    async with running_server(token="s3cret", latency_stats=True) as srv:
        assert (await _http_get(srv, "/latency"))[0] == 401
        assert (await _http_get(srv, "/latency?token=wrong"))[0] == 401
        status, body = await _http_get(srv, "/latency?token=s3cret")
        assert status == 200 and json.loads(body) == {"blocks": []}
        assert (await _http_get(srv, "/healthz"))[0] == 200  # health stays open
    async with running_server(latency_stats=True) as srv:  # no token: open to all
        assert (await _http_get(srv, "/latency"))[0] == 200


async def test_origin_allow_list() -> None:
    async with running_server(origins=["https://ok.example"]) as srv:
        with pytest.raises(InvalidStatus) as info:
            await connect(url_of(srv), origin="https://evil.example")
        assert info.value.response.status_code == 403
        allowed = await Peer.connect(url_of(srv), origin="https://ok.example")
        engine = await Peer.connect(url_of(srv))  # no Origin header: an engine, not a browser
        assert allowed.messages[0]["type"] == engine.messages[0]["type"] == "hello"
        await allowed.close()
        await engine.close()


async def test_shutdown_ends_running_blocks_as_interrupted() -> None:
    async with running_server() as srv:
        p = await Peer.connect(url_of(srv))
        await p.ok(
            type="bml",
            character="Brad",
            bml='<bml id="long"><gaze id="g" target="bluebox" start="0" end="600"/></bml>',
        )
        await p.wait(lambda m: isinstance(m, dict) and m.get("kind") == "block_start")
        await srv.stop()
        end = await p.block_ended("Brad", "long")
        assert end.message["status"] == "interrupted"
        await asyncio.wait_for(p.closed.wait(), PATIENCE)
        assert p.ws.close_code == 1001


async def test_nvbg_expands_a_style_and_runs_it(peer: Peer) -> None:
    start = len(peer.messages)
    await peer.ws.send(
        json.dumps(
            {
                "type": "nvbg",
                "id": "n1",
                "character": "Brad",
                "xml": '<gaze style="GWT_EyeHead_head_bowed" target="Rachel"/>',
            }
        )
    )
    answer = await peer.wait(lambda m: isinstance(m, dict) and m.get("type") == "nvbg", start)
    assert answer["id"] == "n1" and answer["character"] == "Brad"
    block = etree.fromstring(answer["bml"].encode())
    assert etree.QName(block).localname == "bml"
    gaze = next(e for e in block.iter() if etree.QName(e).localname == "gaze")
    assert gaze.get("target") == "Rachel" and gaze.get("style") is None  # made concrete
    ran = await peer.wait(lambda m: isinstance(m, dict) and m.get("type") == "ok", start)
    assert ran["id"] == "n1" and ran["block"] == block.get("id")
    await peer.block_ended("Brad", block.get("id"))


async def test_nvbg_unknown_style_lists_the_styles(peer: Peer) -> None:
    reply = await peer.request(
        type="nvbg", character="Brad", xml='<gaze style="GWT_Nope" target="Rachel"/>', run=False
    )
    assert reply["code"] == "bad_nvbg" and "EyeHead" in reply["message"]


async def test_vrexpress_line_runs_through_nvbg(peer: Peer) -> None:
    start = len(peer.messages)
    await peer.ws.send(
        "vrExpress Rachel Brad ex1 <act><participant id='Rachel' role='actor'/>"
        "<bml><gaze target='Brad' start='0' end='0.5'/></bml></act>"
    )
    assert await peer.wait(lambda m: m == "vrAgentBML Rachel ex1 start", start)
    assert await peer.wait(lambda m: m == "vrAgentBML Rachel ex1 end complete", start)


async def test_a_bad_vrexpress_line_gets_a_vh_error_reply(peer: Peer) -> None:
    start = len(peer.messages)
    await peer.ws.send("vrExpress Rachel Brad ex2 <act><fml>")  # the header reads, the xml not
    assert await peer.wait(
        lambda m: isinstance(m, str) and m.startswith("vrAgentBML Rachel ex2 end error "), start
    )
    # No header to answer in VH form: a JSON error saying what was expected.
    start = len(peer.messages)
    await peer.ws.send("vrExpress Rachel")
    reply = await peer.wait(lambda m: isinstance(m, dict) and m.get("type") == "error", start)
    assert reply["code"] == "bad_message" and "vrExpress <agent>" in reply["message"]


async def test_permessage_deflate_is_refused_even_when_offered(server: RealizerServer) -> None:
    async with connect(url_of(server)) as ws:  # the client offers deflate by default
        assert ws.response is not None
        assert "Sec-WebSocket-Extensions" not in ws.response.headers
        assert ws.protocol.extensions == []


async def test_pawns_come_move_and_go(peer: Peer) -> None:
    assert (await peer.ok(type="pawn.set", name="cup", position=[1, 1, 1]))["pawn"] == "cup"
    await peer.ok(type="pawn.set", name="cup", position=[100, 0, 0], coords="unreal")
    pawns = {p["name"]: p for p in (await peer.ok(type="scene"))["pawns"]}
    assert pawns["cup"]["position"] == [0.0, 0.0, 1.0]  # unreal +X (cm) is our +Z (m)
    await peer.ok(type="pawn.remove", name="cup")
    assert "cup" not in [p["name"] for p in (await peer.ok(type="scene"))["pawns"]]
