"""Every BML 1.0 core case of shared/bml-conformance/bml-1/core/, through the real server, judged
as its README says the BMLRealizerTester judges a realizer."""

from __future__ import annotations

from collections.abc import AsyncIterator
from pathlib import Path

import pytest
from test_integration_harness import FeedbackItem, Peer, running_server, url_of

from server.app import RealizerServer

TOLERANCE = 0.1  # s, the tester's
DEFAULT_ORDER = {
    "gaze": ("start", "ready", "relax", "end"),
    "gazeShift": ("start", "end"),
    "head": ("start", "ready", "strokeStart", "stroke", "strokeEnd", "relax", "end"),
}
_names = iter(range(10_000))


@pytest.fixture(scope="module")
async def server() -> AsyncIterator[RealizerServer]:
    async with running_server() as srv:
        yield srv


class Case:
    """One character, its own subscription, the feedback it got and the tester's checks."""

    def __init__(self, peer: Peer, character: str) -> None:
        self.peer = peer
        self.character = character

    @classmethod
    async def open(cls, server: RealizerServer) -> Case:
        peer = await Peer.connect(url_of(server))
        name = f"tester{next(_names)}"
        await peer.ok(type="character.create", name=name, position=[0.0, 0.0, -3.0])
        await peer.ok(type="subscribe", characters=[name], frames="none", feedback=True)
        return cls(peer, name)

    async def send(self, path: Path) -> dict:
        return await self.peer.request(type="bml", character=self.character, bml=_text(path))

    async def ended(self, block: str) -> FeedbackItem:
        return await self.peer.block_ended(self.character, block)

    def items(self) -> list[FeedbackItem]:
        return self.peer.feedback(self.character)

    def warnings(self) -> list[FeedbackItem]:
        return [f for f in self.items() if f.tag == "warningFeedback"]

    def block_time(self, block: str, phase: str) -> float:
        hits = [f for f in self.items() if f.tag == "blockProgress" and f.id == f"{block}:{phase}"]
        assert len(hits) == 1, f"{block}:{phase} reported {len(hits)} times"
        assert hits[0].global_time is not None
        return hits[0].global_time

    def syncs(self, block: str, behaviour: str) -> list[tuple[str, float]]:
        prefix = f"{block}:{behaviour}:"
        return [
            (f.id[len(prefix) :], f.time)  # type: ignore[misc]
            for f in self.items()
            if f.tag == "syncPointProgress" and f.id.startswith(prefix)
        ]

    def sync(self, block: str, behaviour: str, name: str) -> float:
        times = [t for n, t in self.syncs(block, behaviour) if n == name]
        assert len(times) == 1, f"{block}:{behaviour}:{name} reported {len(times)} times"
        return times[0]

    def check_general(self) -> None:
        """No duplicate feedback, every started block ends, no negative local time."""
        seen = [(f.tag, f.id) for f in self.items() if f.tag != "warningFeedback"]
        assert len(seen) == len(set(seen)), f"feedback sent twice: {seen}"
        starts = {
            f.id[: -len(":start")]
            for f in self.items()
            if f.id.endswith(":start") and f.tag == "blockProgress"
        }
        ends = {
            f.id[: -len(":end")]
            for f in self.items()
            if f.id.endswith(":end") and f.tag == "blockProgress"
        }
        assert starts <= ends, f"blocks started but never ended: {starts - ends}"
        for f in self.items():
            if f.time is not None:
                assert f.time >= -1e-9, f"negative local time in {f.message['xml']}"

    def check_order(self, block: str, behaviour: str, kind: str) -> None:
        got = self.syncs(block, behaviour)
        assert [n for n, _ in got] == list(DEFAULT_ORDER[kind]), got
        times = [t for _, t in got]
        assert times == sorted(times), f"sync times out of order: {got}"

    async def close(self) -> None:
        await self.peer.ok(type="character.remove", name=self.character)
        await self.peer.close()


@pytest.fixture
async def case(server: RealizerServer) -> AsyncIterator[Case]:
    c = await Case.open(server)
    yield c
    c.check_general()
    await c.close()


def _text(path: Path) -> str:
    return path.read_text("utf-8")


def near(value: float, expected: float) -> bool:
    return abs(value - expected) <= TOLERANCE


async def test_empty(case: Case, conformance_dir: Path) -> None:
    await case.send(conformance_dir / "core/empty.xml")
    await case.ended("bml1")
    assert case.warnings() == []


async def test_bmlnoid(case: Case, conformance_dir: Path) -> None:
    reply = await case.send(conformance_dir / "core/bmlnoid.xml")
    await case.peer.wait(lambda m: isinstance(m, dict) and m.get("kind") == "warning")
    await case.peer.ok(type="scene")  # anything queued behind the warning has arrived
    assert len(case.warnings()) == 1
    assert not [f for f in case.items() if f.tag == "blockProgress"]
    assert reply["type"] in ("ok", "error")


async def test_gaze(case: Case, conformance_dir: Path) -> None:
    await case.send(conformance_dir / "core/testgaze.xml")
    await case.ended("bml1")
    case.check_order("bml1", "gaze1", "gaze")
    assert near(case.sync("bml1", "gaze1", "start"), 1.0)
    assert near(case.sync("bml1", "gaze1", "end"), 10.0)
    assert case.warnings() == []


async def test_gazeoverlap(case: Case, conformance_dir: Path) -> None:
    await case.send(conformance_dir / "core/testgazeoverlap.xml")
    await case.ended("bml1")
    warnings = case.warnings()
    assert len(warnings) == 1
    dropped = warnings[0].id.split(":")[-1]
    assert dropped in ("gaze1", "gaze2")
    kept = "gaze2" if dropped == "gaze1" else "gaze1"
    case.check_order("bml1", kept, "gaze")
    assert near(case.sync("bml1", kept, "start"), 1.0)
    assert near(case.sync("bml1", kept, "end"), 10.0)
    assert case.syncs("bml1", dropped) == []


async def test_gazeshift(case: Case, conformance_dir: Path) -> None:
    await case.send(conformance_dir / "core/testgazeshift.xml")
    await case.ended("bml1")
    case.check_order("bml1", "gaze1", "gazeShift")
    assert case.warnings() == []


async def test_gazewaist(case: Case, conformance_dir: Path) -> None:
    await case.send(conformance_dir / "core/testgazewaist.xml")
    await case.ended("bml1")
    case.check_order("bml1", "gaze1", "gaze")
    assert near(case.sync("bml1", "gaze1", "start"), 1.0)
    assert case.warnings() == []


async def test_speech(case: Case, conformance_dir: Path) -> None:
    await case.send(conformance_dir / "core/testspeech.xml")
    await case.ended("bml1")
    names = [n for n, _ in case.syncs("bml1", "speech1")]
    assert names[0] == "start" and names[-1] == "end"
    assert near(case.sync("bml1", "speech1", "start"), 0.0)
    assert case.warnings() == []


async def test_speech2(case: Case, conformance_dir: Path) -> None:
    await case.send(conformance_dir / "core/testspeech2.xml")
    await case.ended("bml1")
    assert [n for n, _ in case.syncs("bml1", "speech1")] == ["start", "syncstart1", "end"]
    assert near(case.sync("bml1", "speech1", "start"), 6.0)
    assert case.warnings() == []


@pytest.mark.parametrize(
    "name", ["testspeech_nodtimedtosync.xml", "testspeech_nodtimedtosyncinverseorder.xml"]
)
async def test_nod_timed_to_speech_sync(case: Case, conformance_dir: Path, name: str) -> None:
    await case.send(conformance_dir / "core" / name)
    await case.ended("bml1")
    assert near(case.sync("bml1", "speech1", "start"), 6.0)
    assert near(case.sync("bml1", "nod1", "start"), case.sync("bml1", "speech1", "syncstart1"))
    assert near(case.sync("bml1", "nod1", "end"), 9.0)
    case.check_order("bml1", "nod1", "head")
    assert case.warnings() == []


async def test_speech_and_nod_sync_timed(case: Case, conformance_dir: Path) -> None:
    await case.send(conformance_dir / "core/testspeechandnod_synctimed.xml")
    await case.ended("bml1")
    assert near(case.sync("bml1", "speech1", "s1"), 10.0)
    assert near(case.sync("bml1", "nod1", "start"), case.sync("bml1", "speech1", "start"))
    assert case.sync("bml1", "speech1", "start") < 10.0 < case.sync("bml1", "speech1", "end")
    assert case.warnings() == []


async def test_nodlong(case: Case, conformance_dir: Path) -> None:
    await case.send(conformance_dir / "core/testnodlong.xml")
    await case.ended("bml1")
    case.check_order("bml1", "nod1", "head")
    assert near(case.sync("bml1", "nod1", "start"), 0.0)
    assert near(case.sync("bml1", "nod1", "end"), 5.0)
    assert case.warnings() == []


async def test_shortbeh(case: Case, conformance_dir: Path) -> None:
    await case.send(conformance_dir / "core/testshortbeh.xml")
    await case.ended("bml1")  # a warning is allowed; the end is not optional


async def test_speech_append(case: Case, conformance_dir: Path) -> None:
    await case.send(conformance_dir / "core/testspeech.xml")
    await case.send(conformance_dir / "core/testspeechappend.xml")
    await case.ended("bml1")
    await case.ended("bml2")
    assert near(case.block_time("bml2", "start"), case.block_time("bml1", "end"))
    for block in ("bml1", "bml2"):
        assert case.block_time(block, "end") > case.block_time(block, "start")
    assert case.warnings() == []


async def test_append_then_replace(case: Case, conformance_dir: Path) -> None:
    folder = conformance_dir / "core/appendandreplace"
    await case.send(folder / "testspeech1.xml")
    await case.send(folder / "testspeech2.xml")
    await _sleep_sim(case, 3.0)
    await case.send(folder / "replace.xml")
    for block in ("bml1", "bml2", "bml3"):
        await case.ended(block)
        assert case.block_time(block, "end") >= case.block_time(block, "start")


async def test_append_without_replace(case: Case, conformance_dir: Path) -> None:
    folder = conformance_dir / "core/appendandreplace"
    await case.send(folder / "testspeech1.xml")
    await case.send(folder / "testspeech2.xml")
    await case.ended("bml1")
    await case.ended("bml2")
    assert near(case.block_time("bml2", "start"), case.block_time("bml1", "end"))
    assert case.warnings() == []


async def test_replace_interrupts(case: Case, conformance_dir: Path) -> None:
    folder = conformance_dir / "core/replace"
    await case.send(folder / "testlongspeechandnod.xml")
    await case.peer.wait(lambda m: isinstance(m, dict) and m.get("kind") == "block_start")
    started = case.block_time("bml1", "start")
    await _sleep_sim(case, 0.7)
    await case.send(folder / "replace.xml")
    end = await case.ended("bml1")
    assert end.message["status"] == "interrupted"
    await case.ended("bml3")
    assert case.block_time("bml1", "end") - started < 10.0  # ended early: the nod alone lasts 10
    assert case.block_time("bml3", "start") >= case.block_time("bml1", "end") - TOLERANCE


UNSUPPORTED = {
    "testface.xml": {"face1"},
    "testpose.xml": {"pose1"},
    "testpoint.xml": {"point1"},
    "testbeatgesture.xml": {"g1"},
    "testspeechgestures.xml": {"g1", "relaxleft", "transleft"},
    "testspeechgesturesync2x.xml": {"beat5", "beatstop"},
}


@pytest.mark.parametrize("name", sorted(UNSUPPORTED))
async def test_unsupported_behaviours_warn_and_the_rest_runs(
    case: Case, conformance_dir: Path, name: str
) -> None:
    path = conformance_dir / "core" / name
    await case.send(path)
    await case.ended("bml1")
    warnings = case.warnings()
    assert {w.type for w in warnings} == {"BEHAVIOR_TYPE_NOT_SUPPORTED"}, warnings
    named = [w.id.split(":")[-1] for w in warnings]
    assert sorted(named) == sorted(UNSUPPORTED[name])
    text = _text(path)
    for speech in ("welkom", "speech1", "speech2"):
        if f'id="{speech}"' in text or f'id = "{speech}"' in text:
            got = [n for n, _ in case.syncs("bml1", speech)]
            assert got[0] == "start" and got[-1] == "end", (speech, got)


async def _sleep_sim(case: Case, seconds: float) -> None:
    """Waits until `seconds` of simulation time have passed, read from the server's frames."""
    sub = await Peer.connect(_url(case))
    await sub.ok(type="subscribe", characters=[case.character], frames="json", feedback=False)
    first = await sub.wait_frame(lambda f: True)
    await sub.wait_frame(lambda f: f["time"] >= first["time"] + seconds)
    await sub.close()


def _url(case: Case) -> str:
    host, port = case.peer.ws.remote_address[:2]
    return f"ws://{host}:{port}/"
