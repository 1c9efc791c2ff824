"""Property tests: random and mutated BML give a Block or a BMLError, never anything else; a
Block's times are finite, non-negative and in each behaviour's default order."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bml.errors import WARNING_TYPES, BMLError
from bml.feedback import prediction_feedback, warning_feedback
from bml.parser import parse_block
from bml.plan import Block

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

ids = st.sampled_from(["g1", "g2", "n1", "s1", "w1", "bml1", "x", ""])
syncs = st.sampled_from(["start", "ready", "relax", "end", "stroke", "s1", "T0", "stroke:2", "zz"])
numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-5, 20).map(str),
    st.sampled_from(["", " ", "1e400", "nan", "-0", "1_0", "٣"]),
)
refs = st.one_of(
    numbers,
    st.builds(lambda b, s: f"{b}:{s}", ids, syncs),
    st.builds(
        lambda b, s, sign, n: f"{b}:{s}{sign}{n}", ids, syncs, st.sampled_from("+- "), numbers
    ),
    st.text(max_size=12),
)
attr_names = st.sampled_from(
    [
        "start", "ready", "relax", "end", "target", "influence", "offsetAngle", "offsetDirection",
        "sbm:joint-range", "sbm:joint-speed", "sbm:speed-smoothing", "sbm:joint-smooth",
        "sbm:priority-joint", "sbm:time-hint", "sbm:fade-in", "sbm:fade-out", "sbm:handle",
        "sbm:target-pos", "direction", "angle", "sbm:roll", "lexeme", "repetition", "amount",
        "duration", "mode", "type", "repeats", "colour", "strokeStart",
    ]
)  # fmt: skip
attr_values = st.one_of(
    refs,
    st.sampled_from(
        ["NECK", "EYES CHEST", "POLAR 45", "downleft", "NOD", "SHAKE", "800 1500", "0.2 0.3 0.4",
         "1 2 3", "X:joint", "talk", "-3", "0"]
    ),
)  # fmt: skip
tags = st.sampled_from(
    ["gaze", "gazeShift", "head", "speech", "wait", "saccade", "gesture", "pointing", "foo"]
)


def _escape(value: str) -> str:
    value = "".join(c for c in value if c in "\t\n" or 0x20 <= ord(c) < 0xD800)
    return value.replace("&", "&amp;").replace("<", "&lt;").replace('"', "&quot;")


@st.composite
def behaviours(draw) -> str:
    tag = draw(tags)
    attrs = {"target": "X"} if tag in ("gaze", "gazeShift") else {}
    attrs |= {"lexeme": "NOD"} if tag == "head" else {}
    attrs |= draw(st.dictionaries(attr_names, attr_values, max_size=6))
    beh_id = draw(ids)
    parts = [f'id="{beh_id}"'] if beh_id else []
    parts += [f'{k}="{_escape(v)}"' for k, v in attrs.items()]
    body = ""
    if tag == "speech":
        words = draw(st.lists(st.sampled_from(["hi", "there", '<sync id="s1"/>',
                                               '<mark name="T0" time="0.5"/>', "<sync/>"]),
                              max_size=6))  # fmt: skip
        body = "<text>" + " ".join(words) + "</text>"
    elif tag == "gaze" and draw(st.booleans()):
        body = '<sbm:neck pitch="5" blend="0.5"/>'
    return f"<{tag} {' '.join(parts)}>{body}</{tag}>"


@st.composite
def documents(draw) -> str:
    items = draw(st.lists(behaviours(), max_size=6))
    if draw(st.booleans()):
        a, b = draw(refs), draw(refs)
        kind = draw(st.sampled_from(["synchronize", "before", "after"]))
        ref = f' ref="{_escape(a)}"' if kind != "synchronize" else ""
        items.append(f'<constraint><{kind}{ref}><sync ref="{_escape(b)}"/>'
                     f'<sync ref="{_escape(a)}"/></{kind}></constraint>')  # fmt: skip
    if draw(st.booleans()):
        items = [f"<required>{''.join(items)}</required>"]
    envelope = draw(st.sampled_from(["bml", "act", "bare"]))
    inner = "".join(items)
    if envelope == "bare" and items:
        return items[0]
    ns = draw(st.sampled_from(['xmlns="http://www.bml-initiative.org/bml/bml-1.0"', ""]))
    bml = f'<bml {ns} id="bml1">{inner}</bml>'
    return f"<act>{bml}</act>" if envelope == "act" else bml


def check(result_of) -> None:
    try:
        block = result_of()
    except BMLError as exc:
        assert exc.type in WARNING_TYPES
        assert exc.message
        return
    assert isinstance(block, Block)
    for b in block.behaviours:
        times = list(b.sync.values())
        assert all(math.isfinite(t) and t >= 0 for t in times), b.sync
        assert all(x <= y + 1e-6 for x, y in itertools.pairwise(times)), b.sync
        assert b.sync["end"] <= block.end + 1e-9
    for w in block.warnings:
        assert w.type in WARNING_TYPES and w.text and w.id.split(":")[0] == block.id
        warning_feedback(w.type, w.id, w.text)
    prediction_feedback(block, 0.0)


@SETTINGS
@given(documents())
def test_generated_documents(doc: str) -> None:
    check(lambda: parse_block(doc))


@SETTINGS
@given(st.text(max_size=300))
def test_random_text(text: str) -> None:
    check(lambda: parse_block(text))


@SETTINGS
@given(st.binary(max_size=300))
def test_random_bytes(data: bytes) -> None:
    check(lambda: parse_block(data))


@SETTINGS
@given(st.data())
def test_mutated_conformance_documents(conformance_dir: Path, data) -> None:
    corpus = sorted(p.read_text() for p in conformance_dir.rglob("*.xml"))
    doc = data.draw(st.sampled_from(corpus))
    for _ in range(data.draw(st.integers(1, 4))):
        if not doc:
            break
        i = data.draw(st.integers(0, len(doc) - 1))
        op = data.draw(st.sampled_from(["delete", "insert", "replace", "truncate"]))
        piece = data.draw(st.sampled_from(['"', "<", ">", ":", "-", "1", "&", "/", ' x="1"', "a"]))
        if op == "delete":
            doc = doc[:i] + doc[i + 1 :]
        elif op == "insert":
            doc = doc[:i] + piece + doc[i:]
        elif op == "replace":
            doc = doc[:i] + piece + doc[i + 1 :]
        else:
            doc = doc[:i]
    check(lambda: parse_block(doc))
