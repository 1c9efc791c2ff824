"""Random and hostile client messages: every one gets an ok or a clear error, never an internal
failure, and the world keeps ticking without NaN."""

from __future__ import annotations

import asyncio
import collections
import json
import logging
import os
import random
from typing import Any
from xml.sax.saxutils import escape

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from test_server_outbox import Sink

from server.app import Client, RealizerServer, ServerConfig
from server.outbox import Outbox
from server.protocol import MESSAGE_TYPES

FIELDS = (
    "name",
    "character",
    "characters",
    "position",
    "rotation",
    "skeleton",
    "joints",
    "bml",
    "xml",
    "frames",
    "feedback",
    "coords",
    "token",
    "protocol",
    "run",
    "id",
)
VALUES: tuple[Any, ...] = (
    "Brad",
    "Rachel",
    "bluebox",
    "nobody",
    "",
    "a:b",
    "*",
    "json",
    "binary",
    "unity",
    0,
    -1,
    1e308,
    3.5,
    True,
    None,
    [],
    [0, 0],
    [1, 2, 3],
    [0, 0, 0, 0],
    [0, 0, 0, 1],
    [1e308, 1e308, 1e308],
    ["x", 1, None],
    {},
    {"joints": []},
    {"joints": [{"name": "a"}], "keys": {"EYES": ["a"]}},
    {"spine1": [0, 0, 0, 1]},
    {"spine1": [0, 0, 0, 0]},
    "<bml id='f'><gaze target='bluebox'/></bml>",
    "<bml id='g'><gaze target='nowhere' start='-1'/></bml>",
    "<bml><gaze/></bml>",
    "<bml id='h' composition='REPLACE'/>",
    "<bml id='i'><head lexeme='NOD' start='0' end='1e9'/></bml>",
    "<bml id='j'><gaze target='Rachel' sbm:joint-range='EYES NECK'/></bml>",
    '<gaze style="GWT_EyeHead_head_bowed" target="Rachel"/>',
    "<<<",
    "\x00\ufffd",
)
RAW_LINES = (
    "vrSpeak Brad all m1 <bml><gaze target='bluebox'/></bml>",
    "vrSpeak Brad",
    "vrAgentBML Rachel m2 request <bml id='x'><gaze target='Brad'/></bml>",
    "vrAgentBML Nobody m3 request <bml/>",
    "vrExpress Brad all m4 <act><bml><gaze target='Rachel'/></bml></act>",
    "vrExpress nonsense",
    "<bml id='raw' characterId='Brad'/>",
    "<bml",
    "hello there",
    "",
    "{}",
    "[]",
    "null",
    '{"type": null}',
    '{"type": 5}',
)


# A valid message of each type, to be mutated: reaches past validation into the world.
BASES: dict[str, dict[str, Any]] = {
    "hello": {},
    "auth": {"token": "t"},
    "character.create": {"name": "Fuzz", "position": [0, 0, 2]},
    "character.remove": {"name": "Fuzz"},
    "character.move": {"name": "Fuzz", "position": [1, 0, 2], "rotation": [0, 1, 0, 0]},
    "pawn.set": {"name": "cup", "position": [0, 1, 1]},
    "pawn.remove": {"name": "cup"},
    "pose.set": {"character": "Brad", "joints": {"spine1": [0, 0.1, 0, 1]}},
    "bml": {"character": "Brad", "bml": "<bml id='b'><gaze target='cup'/></bml>"},
    "nvbg": {"character": "Rachel", "xml": "<gaze target='Brad'/>"},
    "subscribe": {"characters": ["Brad"], "frames": "binary", "coords": "unreal"},
    "unsubscribe": {},
    "skeleton": {"character": "Rachel", "coords": "godot"},
    "scene": {},
}


def _message(rng: random.Random) -> str:
    if rng.random() < 0.15:
        return rng.choice(RAW_LINES)
    kind = rng.choice((*MESSAGE_TYPES, "dance", ""))
    body: dict[str, Any] = {"type": kind}
    if kind in BASES and rng.random() < 0.6:
        body.update(BASES[kind])
        mutations = rng.randint(0, 2)
    else:
        mutations = rng.randint(0, 5)
    for name in rng.sample(FIELDS, mutations):
        body[name] = rng.choice(VALUES)
    return json.dumps(body)


async def test_no_message_causes_an_internal_error_or_breaks_the_world() -> None:
    server = RealizerServer(ServerConfig(port=0, max_characters=30))
    sink = Sink()
    client = Client(1, sink, Outbox(sink), authenticated=True)  # type: ignore[arg-type]
    server.clients[1] = client
    rng = random.Random(20261213)
    for k in range(1500):
        server.handle_text(client, _message(rng))
        if k % 10 == 0:
            server.tick()
        await asyncio.sleep(0)
    await client.outbox.flush()
    replies = [json.loads(m) for m in sink.sent if isinstance(m, str) and m.startswith("{")]
    internal = [r for r in replies if r.get("code") == "internal"]
    assert internal == []
    errors = [r for r in replies if r["type"] == "error"]
    assert len(errors) > 300  # the fuzz does reach the error paths
    assert all(r["message"] and r["code"] for r in errors)
    for _ in range(30):
        server.tick()
    snapshot = server.world.snapshot()
    assert all(np.all(np.isfinite(j)) for j in snapshot.joints)
    assert np.all(np.isfinite(snapshot.positions))
    await client.outbox.close()


# ----- property-based fuzzing (hypothesis) --------------------------------------------------
# make test runs FUZZ_EXAMPLES examples per kind of input (a few seconds); make fuzz many more.

FUZZ_EXAMPLES = int(os.environ.get("GAZE_REALIZER_FUZZ_EXAMPLES", "150"))
FUZZ_SETTINGS = settings(
    max_examples=FUZZ_EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

NASTY_TEXT = st.text(
    alphabet=st.one_of(
        st.characters(codec="utf-8"),
        st.sampled_from("\x00\x01\x07\x1b\x7f\ud800\ufffe\u2028 \t\n<>&'\":"),
    ),
    max_size=12,
)
NAMES = st.one_of(st.sampled_from(["Brad", "Rachel", "bluebox", "Fuzz", "cup", "*"]), NASTY_TEXT)
NUMBERS = st.one_of(
    st.integers(min_value=-(10**30), max_value=10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, 1, -1, 1e308, 5e-324]),
)
JSON_VALUES = st.recursive(
    st.one_of(st.none(), st.booleans(), NUMBERS, NAMES),
    lambda inner: st.one_of(st.lists(inner, max_size=5), st.dictionaries(NAMES, inner, max_size=5)),
    max_leaves=20,
)

SYNC_REFS = st.one_of(
    st.sampled_from(["0", "1.5", "-1", "1e309", "nan", "g:start", "g:end+0.5", "b:g:ready", ""]),
    st.builds(
        "{}:{}{}".format,
        st.sampled_from(["g", "h", "w", "x", "bml"]),
        st.sampled_from(["start", "ready", "stroke", "relax", "end", "nope"]),
        st.sampled_from(["", "+1", "-0.2", " + 2", "+1e400"]),
    ),
)
ATTRIBUTES = st.one_of(
    st.tuples(st.sampled_from(["start", "end", "ready", "relax", "stroke", "duration"]), SYNC_REFS),
    st.tuples(
        st.sampled_from(
            [
                "id",
                "target",
                "influence",
                "composition",
                "characterId",
                "lexeme",
                "direction",
                "offset",
                "sbm:joint-range",
                "sbm:handle",
                "sbm:fade-in",
                "sbm:joint-speed",
                "amount",
                "repetition",
                "mode",
            ]
        ),
        st.one_of(
            st.sampled_from(
                [
                    "g",
                    "h",
                    "Rachel",
                    "bluebox",
                    "Brad:eyeball_left",
                    "EYES",
                    "NECK",
                    "BACK",
                    "REPLACE",
                    "APPEND",
                    "NOD",
                    "LEFT",
                    "1 2 3",
                    "EYES NECK",
                    "-3",
                    "1e9",
                ]
            ),
            NASTY_TEXT,
        ),
    ),
)
TAGS = st.sampled_from(
    [
        "gaze",
        "gazeShift",
        "head",
        "wait",
        "speech",
        "saccade",
        "faceLexeme",
        "blink",
        "constraint",
        "synchronize",
        "required",
        "text",
        "sync",
        "sbm:event",
        "dance",
    ]
)


def _element(tag: str, attrs: list[tuple[str, str]], children: list[str]) -> str:
    quoted = "".join(f' {k}="{escape(v, {chr(34): "&quot;"})}"' for k, v in attrs)
    inner = "".join(children)
    return f"<{tag}{quoted}>{inner}</{tag}>" if inner else f"<{tag}{quoted}/>"


ELEMENTS = st.recursive(
    st.builds(_element, TAGS, st.lists(ATTRIBUTES, max_size=5), st.just([])),
    lambda inner: st.builds(
        _element, TAGS, st.lists(ATTRIBUTES, max_size=4), st.lists(inner, max_size=4)
    ),
    max_leaves=12,
)


@st.composite
def bml_documents(draw: st.DrawFn) -> str:
    """A BML block of fuzzed behaviours, sometimes cut short or spliced with junk."""
    attrs = draw(
        st.lists(
            st.sampled_from(
                [
                    ("id", "fz"),
                    ("characterId", "Brad"),
                    ("composition", "APPEND"),
                    ("composition", "REPLACE"),
                    ("xmlns", "http://www.bml-initiative.org/bml/bml-1.0"),
                    ("xmlns:sbm", "http://ict.usc.edu"),
                    ("id", ""),
                ]
            ),
            max_size=3,
            unique_by=lambda a: a[0],
        )
    )
    body = draw(st.lists(ELEMENTS, max_size=6))
    document = _element("bml", attrs, body)
    if draw(st.booleans()):
        document = f"<act>{document}</act>"
    cut = draw(st.integers(min_value=0, max_value=len(document)))
    return draw(st.sampled_from([document, document[:cut], document[:cut] + draw(NASTY_TEXT)]))


JSON_MESSAGES = st.one_of(
    st.builds(
        lambda kind, extra: json.dumps({**BASES[kind], **extra, "type": kind}),
        st.sampled_from(sorted(BASES)),
        st.dictionaries(st.sampled_from(FIELDS), JSON_VALUES, max_size=1),
    ),
    st.builds(
        lambda kind, base, extra: json.dumps({**base, **extra, "type": kind}),
        st.sampled_from([*MESSAGE_TYPES, "dance", ""]),
        st.sampled_from([{}, *BASES.values()]),
        st.dictionaries(st.sampled_from(FIELDS), JSON_VALUES, max_size=3),
    ),
    st.builds(
        lambda kind, bml, character: json.dumps(
            {"type": kind, "character": character, "bml": bml, "xml": bml}
        ),
        st.sampled_from(["bml", "nvbg"]),
        bml_documents(),
        NAMES,
    ),
    st.builds(json.dumps, JSON_VALUES),
    st.builds(lambda d: "[" * d + "]" * d, st.integers(0, 3000)),
    st.builds(lambda d: '{"type":"hello","protocol":' + "7" * d + "}", st.integers(1, 6000)),
    NASTY_TEXT,
)
VH_LINES = st.builds(
    lambda prefix, words, xml: prefix + " ".join(words) + " " + xml,
    st.sampled_from(["vrSpeak ", "vrAgentBML ", "vrExpress "]),
    st.lists(st.one_of(NAMES, st.just("request")), min_size=0, max_size=5),
    st.one_of(bml_documents(), st.just("<act><bml><gaze target='Rachel'/></bml></act>")),
)


class _Errors(logging.Handler):
    """Every record of level ERROR and above logged while fuzzing: tracebacks of internal
    errors and failed ticks."""

    def __init__(self) -> None:
        super().__init__(logging.ERROR)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


def _fuzz(strategy: st.SearchStrategy[str], label: str) -> None:
    loop = asyncio.new_event_loop()
    errors = _Errors()
    logger = logging.getLogger("gaze_realizer")
    logger.addHandler(errors)
    counts: collections.Counter[str] = collections.Counter()
    try:

        async def start() -> tuple[RealizerServer, Client, Sink]:
            # No message-rate limit here: the fuzz sends far faster than any client would.
            config = ServerConfig(port=0, max_characters=30, max_messages_per_second=10**9)
            server = RealizerServer(config)
            sink = Sink()
            client = Client(1, sink, Outbox(sink), authenticated=True)  # type: ignore[arg-type]
            server.clients[1] = client
            return server, client, sink

        server, client, sink = loop.run_until_complete(start())

        @FUZZ_SETTINGS
        @given(message=strategy)
        def one(message: str) -> None:
            del sink.sent[:]
            server.handle_text(client, message)
            if counts.total() % 7 == 0:
                server.tick()
            loop.run_until_complete(client.outbox.flush())
            for raw in sink.sent:
                if isinstance(raw, str) and raw.startswith("{"):
                    reply = json.loads(raw)
                    if reply["type"] == "error":
                        assert reply["code"] != "internal", (message, reply)
                        assert reply["message"], reply
                        counts[reply["code"]] += 1
                    else:
                        counts[reply["type"]] += 1
                elif isinstance(raw, str):
                    counts["vh " + " ".join(raw.split()[3:5])] += 1
            assert not errors.records, (message, errors.records[0].getMessage())

        one()
        for _ in range(10):
            server.tick()
        snapshot = server.world.snapshot()
        assert np.all(np.isfinite(snapshot.joints)) and np.all(np.isfinite(snapshot.positions))
        # Still answering.
        del sink.sent[:]
        server.handle_text(client, '{"type":"hello","id":"still"}')
        loop.run_until_complete(client.outbox.flush())
        replies = [json.loads(m) for m in sink.sent if isinstance(m, str)]
        assert {"type": "ok", "id": "still", "protocol": 1} in replies
        loop.run_until_complete(client.outbox.close())
        print(
            f"\nfuzz {label}: {counts.total()} replies to {FUZZ_EXAMPLES} examples: "
            f"{dict(counts.most_common())}"
        )
    finally:
        logger.removeHandler(errors)
        loop.close()


def test_fuzzed_json_messages_get_typed_errors() -> None:
    _fuzz(JSON_MESSAGES, "json")


def test_fuzzed_bml_documents_get_typed_errors() -> None:
    as_json = st.builds(
        lambda bml: json.dumps({"type": "bml", "character": "Brad", "bml": bml}), bml_documents()
    )
    _fuzz(st.one_of(bml_documents(), as_json), "bml")


def test_fuzzed_vh_lines_get_typed_errors() -> None:
    _fuzz(VH_LINES, "vh")
