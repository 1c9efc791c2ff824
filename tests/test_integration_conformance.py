"""Every BML 1.0 core case of shared/bml-conformance/bml-1/core/, through the real server, judged
as its README says the BMLRealizerTester judges a realizer.

Every case runs on a character of its own, all at once on one server (they share its ticks);
each test then judges the feedback of its case.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator
from pathlib import Path

import numpy as np
import pytest
from cluster_harness import RoundRobin, running_cluster
from test_integration_harness import FAST, FeedbackItem, Peer, running_server, url_of
from test_integration_stream import angle_to_deg, eye_rays

from server.app import RealizerServer

TOLERANCE = 0.1  # s, the tester's
# A cluster's nodes share this process's one core: simulated time runs 10 times the wall clock.
CLUSTER_SCALE = 10.0
DEFAULT_ORDER = {
    "gaze": ("start", "ready", "relax", "end"),
    "gazeShift": ("start", "end"),
    "head": ("start", "ready", "strokeStart", "stroke", "strokeEnd", "relax", "end"),
}
UNSUPPORTED = {
    "testpose.xml": {"pose1"},
    "testpoint.xml": {"point1"},
    "testbeatgesture.xml": {"g1"},
    "testspeechgestures.xml": {"g1", "relaxleft", "transleft"},
    "testspeechgesturesync2x.xml": {"beat5", "beatstop"},
}
# case -> ([(file under core/, simulated seconds to wait before sending it)], blocks that end)
SCENARIOS: dict[str, tuple[list[tuple[str, float]], list[str]]] = {
    "empty": ([("empty.xml", 0)], ["bml1"]),
    "bmlnoid": ([("bmlnoid.xml", 0)], []),
    "gaze": ([("testgaze.xml", 0)], ["bml1"]),
    "gazeoverlap": ([("testgazeoverlap.xml", 0)], ["bml1"]),
    "gazeshift": ([("testgazeshift.xml", 0)], ["bml1"]),
    "gazewaist": ([("testgazewaist.xml", 0)], ["bml1"]),
    "speech": ([("testspeech.xml", 0)], ["bml1"]),
    "speech2": ([("testspeech2.xml", 0)], ["bml1"]),
    "nodtimedtosync": ([("testspeech_nodtimedtosync.xml", 0)], ["bml1"]),
    "nodtimedtosyncinverse": ([("testspeech_nodtimedtosyncinverseorder.xml", 0)], ["bml1"]),
    "synctimed": ([("testspeechandnod_synctimed.xml", 0)], ["bml1"]),
    "nodlong": ([("testnodlong.xml", 0)], ["bml1"]),
    "shortbeh": ([("testshortbeh.xml", 0)], ["bml1"]),
    "speechappend": ([("testspeech.xml", 0), ("testspeechappend.xml", 0)], ["bml1", "bml2"]),
    "append_then_replace": (
        [
            ("appendandreplace/testspeech1.xml", 0),
            ("appendandreplace/testspeech2.xml", 0),
            ("appendandreplace/replace.xml", 3.0),
        ],
        ["bml1", "bml2", "bml3"],
    ),
    "append_without_replace": (
        [("appendandreplace/testspeech1.xml", 0), ("appendandreplace/testspeech2.xml", 0)],
        ["bml1", "bml2"],
    ),
    "replace": (
        [("replace/testlongspeechandnod.xml", 0), ("replace/replace.xml", 0.7)],
        ["bml1", "bml3"],
    ),
    "face": ([("testface.xml", 0)], ["bml1"]),
    **{name: ([(name, 0)], ["bml1"]) for name in UNSUPPORTED},
}
_names = iter(range(10_000))


@pytest.fixture(scope="module", params=["one server", "three nodes"])
async def server(request: pytest.FixtureRequest) -> AsyncIterator[RealizerServer | RoundRobin]:
    """One server, or a cluster of three whose nodes take the cases' connections in turn: a
    case's character then lives on whichever node its name places it, usually not the one
    its client talks to."""
    if request.param == "one server":
        async with running_server(time_scale=FAST) as srv:
            yield srv
        return
    url = request.getfixturevalue("nats_url")
    async with running_cluster(url, 3, time_scale=CLUSTER_SCALE, demo=True) as nodes:
        yield RoundRobin(nodes)


class Case:
    """One character, its own subscription, the feedback it got and the tester's checks."""

    def __init__(self, peer: Peer, character: str) -> None:
        self.peer = peer
        self.character = character
        self.replies: list[dict] = []

    @classmethod
    async def open(cls, server: RealizerServer | RoundRobin) -> Case:
        peer = await Peer.connect(url_of(server))
        name = f"tester{next(_names)}"
        await peer.ok(type="character.create", name=name, position=[0.0, 0.0, -3.0])
        await peer.ok(type="subscribe", characters=[name], frames="binary", feedback=True)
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

    async def sleep_sim(self, seconds: float) -> None:
        """Waits until `seconds` of simulation time have passed, read from the streamed frames."""
        first = await self.peer.wait_frame(lambda f: True)
        await self.peer.wait_frame(lambda f: f.time >= first.time + seconds - 1e-9)

    async def close(self) -> None:
        await self.peer.ok(type="character.remove", name=self.character)
        await self.peer.close()


async def _play(server: RealizerServer | RoundRobin, folder: Path, name: str) -> Case:
    steps, blocks = SCENARIOS[name]
    case = await Case.open(server)
    for file, delay in steps:
        if delay:
            await case.sleep_sim(delay)
        case.replies.append(await case.send(folder / file))
    for block in blocks:
        await case.ended(block)
    if not blocks:  # nothing runs: wait for the warning, then for anything queued behind it
        await case.peer.wait(lambda m: isinstance(m, dict) and m.get("kind") == "warning")
        await case.peer.ok(type="scene")
    return case


@pytest.fixture(scope="module")
async def played(
    server: RealizerServer | RoundRobin, conformance_dir: Path
) -> AsyncIterator[dict[str, asyncio.Task[Case]]]:
    folder = conformance_dir / "core"
    tasks = {name: asyncio.create_task(_play(server, folder, name)) for name in SCENARIOS}
    yield tasks
    for task in tasks.values():
        task.cancel()


async def judged(played: dict[str, asyncio.Task[Case]], name: str) -> Case:
    """The finished case, after the checks every case must pass."""
    case = await played[name]
    case.check_general()
    await case.close()
    return case


def _text(path: Path) -> str:
    return path.read_text("utf-8")


def near(value: float, expected: float) -> bool:
    return abs(value - expected) <= TOLERANCE


def test_every_core_file_has_a_case(conformance_dir: Path) -> None:
    used = {file.split("/")[-1] for steps, _ in SCENARIOS.values() for file, _ in steps}
    on_disk = {p.name for p in (conformance_dir / "core").rglob("*.xml")}
    assert on_disk <= used, f"core cases without a test: {on_disk - used}"


async def test_empty(played: dict) -> None:
    case = await judged(played, "empty")
    assert case.warnings() == []


async def test_bmlnoid(played: dict) -> None:
    case = await judged(played, "bmlnoid")
    assert len(case.warnings()) == 1
    assert not [f for f in case.items() if f.tag == "blockProgress"]
    assert case.replies[0]["type"] == "error" and case.replies[0]["code"] == "bad_bml"


async def test_gaze(played: dict) -> None:
    case = await judged(played, "gaze")
    case.check_order("bml1", "gaze1", "gaze")
    assert near(case.sync("bml1", "gaze1", "start"), 1.0)
    assert near(case.sync("bml1", "gaze1", "end"), 10.0)
    assert case.warnings() == []


async def test_gazeoverlap(played: dict) -> None:
    case = await judged(played, "gazeoverlap")
    warnings = case.warnings()
    assert len(warnings) == 1
    dropped = warnings[0].id.split(":")[-1]
    assert dropped in ("gaze1", "gaze2")
    kept = "gaze2" if dropped == "gaze1" else "gaze1"
    case.check_order("bml1", kept, "gaze")
    assert near(case.sync("bml1", kept, "start"), 1.0)
    assert near(case.sync("bml1", kept, "end"), 10.0)
    assert case.syncs("bml1", dropped) == []


async def test_gazeshift(played: dict) -> None:
    case = await played["gazeshift"]
    # afterwards the character keeps looking at bluebox
    skeleton = await case.peer.ok(type="skeleton", character=case.character)
    scene = await case.peer.ok(type="scene")
    box = next(p["position"] for p in scene["pawns"] if p["name"] == "bluebox")
    await case.peer.ok(type="subscribe", characters=[case.character], frames="json")
    end_time = case.block_time("bml1", "end")
    frame = await case.peer.wait_frame(lambda f: isinstance(f, dict) and f["time"] > end_time + 1.0)
    state = frame["characters"][case.character]
    for origin, direction in eye_rays(
        skeleton, state["position"], state["rotation"], state["joints"], (0, 0, 1)
    ):
        assert angle_to_deg(origin, direction, np.asarray(box)) < 1.0
    case.check_general()
    await case.close()
    case.check_order("bml1", "gaze1", "gazeShift")
    assert case.warnings() == []


async def test_gazewaist(played: dict) -> None:
    case = await judged(played, "gazewaist")
    case.check_order("bml1", "gaze1", "gaze")
    assert near(case.sync("bml1", "gaze1", "start"), 1.0)
    assert case.warnings() == []


async def test_speech(played: dict) -> None:
    case = await judged(played, "speech")
    names = [n for n, _ in case.syncs("bml1", "speech1")]
    assert names[0] == "start" and names[-1] == "end"
    assert near(case.sync("bml1", "speech1", "start"), 0.0)
    assert case.warnings() == []


async def test_speech2(played: dict) -> None:
    case = await judged(played, "speech2")
    assert [n for n, _ in case.syncs("bml1", "speech1")] == ["start", "syncstart1", "end"]
    assert near(case.sync("bml1", "speech1", "start"), 6.0)
    assert case.warnings() == []


@pytest.mark.parametrize("name", ["nodtimedtosync", "nodtimedtosyncinverse"])
async def test_nod_timed_to_speech_sync(played: dict, name: str) -> None:
    case = await judged(played, name)
    assert near(case.sync("bml1", "speech1", "start"), 6.0)
    assert near(case.sync("bml1", "nod1", "start"), case.sync("bml1", "speech1", "syncstart1"))
    assert near(case.sync("bml1", "nod1", "end"), 9.0)
    case.check_order("bml1", "nod1", "head")
    assert case.warnings() == []


async def test_speech_and_nod_sync_timed(played: dict) -> None:
    case = await judged(played, "synctimed")
    assert near(case.sync("bml1", "speech1", "s1"), 10.0)
    assert near(case.sync("bml1", "nod1", "start"), case.sync("bml1", "speech1", "start"))
    assert case.sync("bml1", "speech1", "start") < 10.0 < case.sync("bml1", "speech1", "end")
    assert case.warnings() == []


async def test_nodlong(played: dict) -> None:
    case = await judged(played, "nodlong")
    case.check_order("bml1", "nod1", "head")
    assert near(case.sync("bml1", "nod1", "start"), 0.0)
    assert near(case.sync("bml1", "nod1", "end"), 5.0)
    assert case.warnings() == []


async def test_shortbeh(played: dict) -> None:
    case = await judged(played, "shortbeh")  # a warning is allowed; the end is not optional
    assert case.block_time("bml1", "end") >= case.block_time("bml1", "start")


async def test_speech_append(played: dict) -> None:
    case = await judged(played, "speechappend")
    assert near(case.block_time("bml2", "start"), case.block_time("bml1", "end"))
    for block in ("bml1", "bml2"):
        assert case.block_time(block, "end") > case.block_time(block, "start")
    assert case.warnings() == []


async def test_append_then_replace(played: dict) -> None:
    case = await judged(played, "append_then_replace")
    for block in ("bml1", "bml2", "bml3"):
        assert case.block_time(block, "end") >= case.block_time(block, "start")


async def test_append_without_replace(played: dict) -> None:
    case = await judged(played, "append_without_replace")
    assert near(case.block_time("bml2", "start"), case.block_time("bml1", "end"))
    assert case.warnings() == []


async def test_replace_interrupts(played: dict) -> None:
    case = await judged(played, "replace")
    ends = [f for f in case.items() if f.id == "bml1:end"]
    assert ends[0].message["status"] == "interrupted"
    started = case.block_time("bml1", "start")
    assert case.block_time("bml1", "end") - started < 10.0  # ended early: the nod alone lasts 10
    assert case.block_time("bml3", "start") >= case.block_time("bml1", "end") - TOLERANCE


@pytest.mark.parametrize("name", sorted(UNSUPPORTED))
async def test_unsupported_behaviours_warn_and_the_rest_runs(
    played: dict, conformance_dir: Path, name: str
) -> None:
    case = await judged(played, name)
    warnings = case.warnings()
    assert {w.type for w in warnings} == {"BEHAVIOR_TYPE_NOT_SUPPORTED"}, warnings
    named = [w.id.split(":")[-1] for w in warnings]
    assert sorted(named) == sorted(UNSUPPORTED[name])
    text = _text(conformance_dir / "core" / name)
    for speech in ("welkom", "speech1", "speech2"):
        if f'id="{speech}"' in text or f'id = "{speech}"' in text:
            got = [n for n, _ in case.syncs("bml1", speech)]
            assert got[0] == "start" and got[-1] == "end", (speech, got)
