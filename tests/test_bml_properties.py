"""Property tests: random and mutated BML give a Block or a BMLError, never anything else; a
Block's times are finite, non-negative and in each behaviour's default order. Timed documents
(valid behaviours timed by numbers, chained references with offsets and constraints) also
hold every time given to a behaviour that is kept, and every constraint not warned about."""

from __future__ import annotations

import itertools
import math
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from lxml import etree

from bml.errors import WARNING_TYPES, BMLError
from bml.feedback import prediction_feedback, warning_feedback
from bml.parser import parse_block
from bml.plan import Block
from bml.syncref import parse_syncref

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


# --- timed documents: every case of the scheduler ---------------------------------------------

BLOCK_ID = "bml1"
TIMED_IDS = ("a", "b", "c", "d", "e")
# Each kind with the sync points a reference may name (a speech's mark s1 among them).
TIMED_KINDS = {
    "gaze": ("start", "ready", "relax", "end"),
    "gazeShift": ("start", "end"),
    "head": ("start", "ready", "strokeStart", "stroke", "strokeEnd", "relax", "end"),
    "speech": ("start", "s1", "end"),
    "wait": ("start", "end"),
    "saccade": ("start", "end"),
    "gesture": ("start", "end"),  # unsupported: scheduled only so that references resolve
}
TIMED_BODY = {
    "gaze": ' target="X"',
    "gazeShift": ' target="X"',
    "head": ' lexeme="NOD"',
    "speech": "",
    "wait": ' duration="1.5"',
    "saccade": ' mode="TALK"',
    "gesture": "",
}
seconds = st.integers(0, 60).map(lambda n: f"{n / 10:g}")  # 0 .. 6 s, most of them after 0
offsets = st.one_of(
    st.just(""),
    st.builds(lambda sign, n: f" {sign} {n / 10:g}", st.sampled_from("+-"), st.integers(1, 30)),
)


@st.composite
def timed_refs(draw, kinds: dict[str, str], absolute: int = 3, own: str = "") -> str:
    """An absolute time (one time in `absolute`), or a reference to a sync point of another
    behaviour of the block than `own` (any other, so references chain, forward or back),
    with or without an offset."""
    others = sorted(set(kinds) - {own})
    if not others or draw(st.integers(1, absolute)) == 1:
        return draw(seconds)
    other = draw(st.sampled_from(others))
    sync = draw(st.sampled_from(TIMED_KINDS[kinds[other]]))
    return f"{other}:{sync}{draw(offsets)}"


@st.composite
def timed_documents(draw) -> str:
    n = draw(st.integers(1, len(TIMED_IDS)))
    kinds = {bid: draw(st.sampled_from(sorted(TIMED_KINDS))) for bid in TIMED_IDS[:n]}
    items = []
    for bid, kind in kinds.items():
        own = [s for s in TIMED_KINDS[kind] if s != "s1"]
        names = draw(st.lists(st.sampled_from(own), max_size=2, unique=True))
        attrs = "".join(f' {s}="{draw(timed_refs(kinds, own=bid))}"' for s in names)
        text = '<text>one <sync id="s1"/> two three</text>' if kind == "speech" else ""
        items.append(f'<{kind} id="{bid}"{TIMED_BODY[kind]}{attrs}>{text}</{kind}>')
    for k in range(draw(st.integers(0, 3))):
        kind = draw(st.sampled_from(["synchronize", "synchronize", "before", "after"]))
        ref = f' ref="{draw(timed_refs(kinds))}"' if kind != "synchronize" else ""
        member = timed_refs(kinds, absolute=8)
        members = draw(st.lists(member, min_size=1 if ref else 2, max_size=3))
        syncs = "".join(f'<sync ref="{m}"/>' for m in members)
        items.append(f'<constraint id="c{k}"><{kind}{ref}>{syncs}</{kind}></constraint>')
    order = draw(st.permutations(items))
    ns = 'xmlns="http://www.bml-initiative.org/bml/bml-1.0"'
    return f'<bml {ns} id="{BLOCK_ID}">{"".join(order)}</bml>'


def _time_of(block: Block, ref: str) -> float | None:
    """The block-local time a reference names, when what it names was kept and is reported."""
    syncref = parse_syncref(ref)
    if syncref.behaviour is None:
        return syncref.offset
    kept = {b.id: b.sync for b in block.behaviours}
    at = kept.get(syncref.behaviour, {}).get(syncref.sync)
    return None if at is None else at + syncref.offset


def _warned_constraint(block: Block, cid: str) -> bool:
    # A constraint that does not hold is told on the block, in a text that names it.
    return any(w.text.startswith(f"constraint {cid}") for w in block.warnings)


def check_timed(doc: str) -> Counter[str]:
    """Checks the invariants of a timed document; the scheduler cases it reached, once each."""
    check(lambda: parse_block(doc))
    reached: Counter[str] = Counter({"documents": 1})
    try:
        block = parse_block(doc)
    except BMLError:
        reached["rejected"] += 1
        return reached
    root = etree.fromstring(doc)
    by_id = {b.id: b for b in block.behaviours}
    warned = {w.id.split(":", 1)[1] for w in block.warnings if ":" in w.id}
    refs = {}
    for el in root:
        if etree.QName(el).localname == "constraint":
            continue
        for name, value in el.attrib.items():
            if name in TIMED_KINDS[etree.QName(el).localname]:
                refs[(el.get("id"), name)] = value
    for (bid, name), value in refs.items():
        if bid not in by_id:
            continue
        given, at = _time_of(block, value), by_id[bid].sync.get(name)
        if given is not None and at is not None:
            # A kept behaviour holds every time it was given, absolute or referenced.
            assert at == pytest.approx(given, abs=1e-6), (bid, name, value, by_id[bid].sync)
        syncref = parse_syncref(value)
        if syncref.behaviour is not None:
            reached["reference"] += 1
            reached["offset"] += syncref.offset != 0.0
            reached["chained"] += any(k[0] == syncref.behaviour for k in refs)
    for el in root.iter("{*}constraint"):
        cid = el.get("id")
        for child in el:
            kind = etree.QName(child).localname
            times = [_time_of(block, s.get("ref")) for s in child]
            absolute = sum(parse_syncref(s.get("ref")).behaviour is None for s in child)
            if (
                cid in warned
                or _warned_constraint(block, cid)
                or None in times
                or (kind == "synchronize" and absolute > 1)
            ):
                continue  # warned about, a member dropped, or two absolute times: ignored
            reached[kind] += 1
            if kind == "synchronize":
                assert max(times) - min(times) <= 1e-6, (cid, times)
            else:
                at = _time_of(block, child.get("ref"))
                if at is None:
                    continue
                # before: each sync at or before ref; after: at or after it.
                sign = 1.0 if kind == "before" else -1.0
                assert all(sign * (t - at) <= 1e-6 for t in times), (cid, kind, at, times)
    if any(b.sync["start"] > 0.0 for b in block.behaviours):
        reached["starts after 0"] += 1
    reached["kept"] += bool(block.behaviours)
    return Counter({case: 1 for case, n in reached.items() if n})  # the cases it reached


def test_timed_documents_hold_their_times_and_reach_every_scheduler_case() -> None:
    reached: Counter[str] = Counter()

    @SETTINGS
    @given(timed_documents())
    def each(doc: str) -> None:
        reached.update(check_timed(doc))

    each()
    # Hypothesis also shrinks and replays: count per document run, not per example drawn.
    runs = reached["documents"]
    assert runs >= 150
    for case in ("starts after 0", "chained", "offset", "synchronize", "before", "after"):
        assert reached[case] >= runs // 30, (case, reached)
