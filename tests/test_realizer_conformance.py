"""Every BML 1.0 core conformance case (shared/bml-conformance/bml-1/core) through World, with
the BMLRealizerTester's expectations: sync points in order and within 0.1 s of the plan, exactly
the expected warnings, nothing twice, every started block ends, APPEND and REPLACE."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from test_realizer_support import BLUEBOX, Parsed, eye_errors, parse

from bml.parser import parse_block
from realizer.world import World

TOLERANCE = 0.1
DEFAULT_ORDER = {
    "gaze": ("start", "ready", "relax", "end"),
    "gazeShift": ("start", "end"),
    "head": ("start", "ready", "strokeStart", "stroke", "strokeEnd", "relax", "end"),
}


class Session:
    """One character (Brad) fed conformance files, collecting feedback and plans."""

    def __init__(self, core: Path) -> None:
        self.core = core
        self.world = World()
        self.world.add_character("Brad")
        self.world.set_pawn("bluebox", BLUEBOX)
        self.feedback: list[Parsed] = []
        self.plans: dict[str, object] = {}

    def send(self, name: str) -> None:
        text = (self.core / name).read_text(encoding="utf-8")
        try:
            plan = parse_block(text)
            self.plans[plan.id] = plan
        except Exception:  # the realizer reports it; the plan is only for comparing times
            pass
        self.feedback.extend(parse(self.world.submit_bml(text, "Brad"), self.world.tick_index))

    def wait(self, seconds: float) -> None:
        for _ in range(round(seconds * self.world.rate)):
            self.feedback.extend(parse(self.world.tick(), self.world.tick_index))

    def finish(self, limit: float = 60.0) -> None:
        """Tick until every block that started has ended (at most `limit` s)."""
        for _ in range(round(limit * self.world.rate)):
            self.feedback.extend(parse(self.world.tick(), self.world.tick_index))
            if not self.open_blocks():
                return
        raise AssertionError(f"blocks never ended: {self.open_blocks()}")

    def open_blocks(self) -> set[str]:
        started = Counter(
            p.id[:-6] for p in self.feedback if p.tag == "blockProgress" and p.id.endswith(":start")
        )
        ended = Counter(
            p.id[:-4] for p in self.feedback if p.tag == "blockProgress" and p.id.endswith(":end")
        )
        return {b for b in started if started[b] > ended[b]}

    def warnings(self) -> list[Parsed]:
        return [p for p in self.feedback if p.tag == "warningFeedback"]

    def syncs(self, behaviour: str) -> dict[str, float]:
        prefix = behaviour + ":"
        return {
            p.id[len(prefix) :]: p.time
            for p in self.feedback
            if p.tag == "syncPointProgress" and p.id.startswith(prefix)
        }

    def block_time(self, block_id: str, phase: str) -> float:
        return next(p.global_time for p in self.feedback if p.id == f"{block_id}:{phase}")

    def check_common(self, since: int = 0) -> None:
        """What the tester checks of every case, on the feedback from index `since` on."""
        feedback = self.feedback[since:]
        counted = Counter((p.tag, p.id, p.tick) for p in feedback if p.tag != "predictionFeedback")
        assert max(counted.values(), default=1) == 1, "feedback sent twice"
        once = Counter((p.tag, p.id) for p in feedback if p.tag == "syncPointProgress")
        assert max(once.values(), default=1) == 1, "a sync point reported twice"
        assert not self.open_blocks(), "a block started but never ended"
        for p in feedback:
            if p.time is not None:
                assert p.time >= 0.0
        for plan in self.plans.values():
            for beh in plan.behaviours:
                got = self.syncs(f"{plan.id}:{beh.id}")
                if not got:
                    continue
                order = DEFAULT_ORDER.get(beh.kind, tuple(beh.sync))
                arrived = list(got)
                assert arrived == [s for s in order if s in got], f"{beh.id} out of order"
                assert arrived[0] == "start"
                for name, local in got.items():
                    if beh.kind == "gaze" and name == "ready":
                        assert got["start"] <= local <= got["relax"]
                        continue
                    assert abs(local - beh.sync[name]) <= TOLERANCE, (beh.id, name)


@pytest.fixture
def core(conformance_dir: Path) -> Path:
    return conformance_dir / "core"


def _run(core: Path, name: str) -> Session:
    session = Session(core)
    session.send(name)
    session.finish()
    session.check_common()
    return session


def test_empty(core):
    s = _run(core, "empty.xml")
    assert [p.id for p in s.feedback if p.tag == "blockProgress"] == ["bml1:start", "bml1:end"]
    assert s.warnings() == []


def test_bml_without_id(core):
    s = _run(core, "bmlnoid.xml")
    assert len(s.warnings()) == 1
    assert [p for p in s.feedback if p.tag != "warningFeedback"] == []


def test_gaze(core):
    s = _run(core, "testgaze.xml")
    got = s.syncs("bml1:gaze1")
    assert list(got) == ["start", "ready", "relax", "end"]
    assert got["start"] == pytest.approx(1.0, abs=TOLERANCE)
    assert got["end"] == pytest.approx(10.0, abs=TOLERANCE)
    assert s.warnings() == []


def test_gaze_overlap(core):
    s = _run(core, "testgazeoverlap.xml")
    warnings = s.warnings()
    assert len(warnings) == 1
    assert warnings[0].id in ("bml1:gaze1", "bml1:gaze2")
    survivor = "bml1:gaze2" if warnings[0].id == "bml1:gaze1" else "bml1:gaze1"
    got = s.syncs(survivor)
    assert got["start"] == pytest.approx(1.0, abs=TOLERANCE)
    assert got["end"] == pytest.approx(10.0, abs=TOLERANCE)
    assert s.syncs(warnings[0].id) == {}


def test_gaze_shift(core):
    s = _run(core, "testgazeshift.xml")
    assert list(s.syncs("bml1:gaze1")) == ["start", "end"]
    assert s.warnings() == []
    s.wait(2.0)
    assert np.all(eye_errors(s.world, "Brad", BLUEBOX) < 1.0)  # keeps looking at bluebox


def test_gaze_waist_without_end_still_ends(core):
    s = _run(core, "testgazewaist.xml")
    assert list(s.syncs("bml1:gaze1")) == ["start", "ready", "relax", "end"]
    assert s.syncs("bml1:gaze1")["start"] == pytest.approx(1.0, abs=TOLERANCE)
    assert s.warnings() == []


def test_speech(core):
    s = _run(core, "testspeech.xml")
    got = s.syncs("bml1:speech1")
    assert got["start"] == pytest.approx(0.0, abs=TOLERANCE)
    assert list(got)[-1] == "end" and got["end"] > 0.5
    assert s.warnings() == []


def test_speech_with_a_sync_mark(core):
    s = _run(core, "testspeech2.xml")
    got = s.syncs("bml1:speech1")
    assert list(got) == ["start", "syncstart1", "end"]
    assert got["start"] == pytest.approx(6.0, abs=TOLERANCE)
    assert s.warnings() == []


@pytest.mark.parametrize(
    "name", ["testspeech_nodtimedtosync.xml", "testspeech_nodtimedtosyncinverseorder.xml"]
)
def test_nod_timed_to_speech(core, name):
    s = _run(core, name)
    speech, head = s.syncs("bml1:speech1"), s.syncs("bml1:nod1")
    assert speech["start"] == pytest.approx(6.0, abs=TOLERANCE)
    assert head["start"] == pytest.approx(speech["syncstart1"], abs=TOLERANCE)
    assert head["end"] == pytest.approx(9.0, abs=TOLERANCE)
    assert list(head) == list(DEFAULT_ORDER["head"])
    assert s.warnings() == []


def test_speech_and_nod_synchronized_to_an_absolute_time(core):
    s = _run(core, "testspeechandnod_synctimed.xml")
    speech, head = s.syncs("bml1:speech1"), s.syncs("bml1:nod1")
    assert speech["s1"] == pytest.approx(10.0, abs=TOLERANCE)
    assert head["start"] == pytest.approx(speech["start"], abs=TOLERANCE)
    assert speech["start"] < 10.0 < speech["end"]
    assert s.warnings() == []


def test_long_nod(core):
    s = _run(core, "testnodlong.xml")
    head = s.syncs("bml1:nod1")
    assert list(head) == list(DEFAULT_ORDER["head"])
    assert head["start"] == pytest.approx(0.0, abs=TOLERANCE)
    assert head["end"] == pytest.approx(5.0, abs=TOLERANCE)
    assert s.warnings() == []


def test_a_very_short_behaviour_still_ends_its_block(core):
    s = _run(core, "testshortbeh.xml")
    assert "bml1:end" in [p.id for p in s.feedback]


def test_append_after_speech(core):
    s = Session(core)
    s.send("testspeech.xml")
    s.send("testspeechappend.xml")
    s.finish()
    s.check_common()
    assert s.block_time("bml2", "start") == pytest.approx(
        s.block_time("bml1", "end"), abs=TOLERANCE
    )
    for b in ("bml1", "bml2"):
        assert s.block_time(b, "end") > s.block_time(b, "start")
    assert s.warnings() == []


def test_append_and_replace(core):
    s = Session(core)
    s.send("appendandreplace/testspeech1.xml")
    s.send("appendandreplace/testspeech2.xml")
    s.wait(3.0)
    s.send("appendandreplace/replace.xml")
    s.finish()
    s.check_common()
    for b in ("bml1", "bml2", "bml3"):
        assert f"{b}:start" in [p.id for p in s.feedback]
        assert f"{b}:end" in [p.id for p in s.feedback]
    # Sent again without the replace: both end, no warning.
    again = len(s.feedback)
    s.send("appendandreplace/testspeech1.xml")
    s.send("appendandreplace/testspeech2.xml")
    s.finish()
    s.check_common(since=again)
    later = s.feedback[again:]
    assert [p.id for p in later if p.tag == "blockProgress"] == [
        "bml1:start",
        "bml1:end",
        "bml2:start",
        "bml2:end",
    ]
    assert s.warnings() == []


def test_replace_ends_the_running_block_early(core):
    s = Session(core)
    s.send("replace/testlongspeechandnod.xml")
    s.wait(0.7)
    s.send("replace/replace.xml")
    s.finish()
    s.check_common()
    planned_end = s.plans["bml1"].end
    assert s.block_time("bml1", "end") < planned_end
    ends = [(p.id, p.status) for p in s.feedback if p.tag == "blockProgress"]
    assert ("bml1:end", "interrupted") in ends
    assert ends[-2:] == [("bml3:start", None), ("bml3:end", "complete")]


def test_testface_raises_the_brow_and_reports_the_face_sync_points(core):
    s = _run(core, "testface.xml")
    assert s.warnings() == []
    syncs = s.syncs("bml1:face1")
    assert list(syncs) == ["start", "attackPeak", "relax", "end"]
    assert syncs["attackPeak"] == pytest.approx(0.3, abs=0.1)
    assert syncs["end"] == pytest.approx(1.6, abs=0.1)


@pytest.mark.parametrize(
    ("name", "dropped"),
    [
        ("testpose.xml", {"bml1:pose1"}),
        ("testpoint.xml", {"bml1:point1"}),
        ("testbeatgesture.xml", {"bml1:g1"}),
        ("testspeechgestures.xml", {"bml1:g1", "bml1:relaxleft", "bml1:transleft"}),
        ("testspeechgesturesync2x.xml", {"bml1:beat5", "bml1:beatstop"}),
    ],
)
def test_unsupported_behaviours_are_warned_about_and_the_rest_runs(core, name, dropped):
    s = _run(core, name)
    warnings = s.warnings()
    assert {p.type for p in warnings} == {"BEHAVIOR_TYPE_NOT_SUPPORTED"}
    assert {p.id for p in warnings} == dropped
    assert "bml1:end" in [p.id for p in s.feedback]
    for speech in ("welkom", "speech1", "speech2"):
        if any(p.id.startswith(f"bml1:{speech}:") for p in s.feedback):
            assert "end" in s.syncs(f"bml1:{speech}")
