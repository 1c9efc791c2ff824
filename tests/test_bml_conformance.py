"""Every BMLRealizerTester BML 1.0 core case parses, schedules as its expectation says, and warns
exactly as described (shared/bml-conformance/README.md)."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from bml.errors import (
    BEHAVIOR_TYPE_NOT_SUPPORTED,
    IMPOSSIBLE_TO_SCHEDULE,
    PARSING_FAILURE,
    BMLError,
)
from bml.parser import parse_block
from bml.plan import Block

EPS = 0.1  # the tester's SYNC_EPSILON
DEFAULT_ORDER = {
    "gaze": ["start", "ready", "relax", "end"],
    "gazeShift": ["start", "end"],
    "head": ["start", "ready", "strokeStart", "stroke", "strokeEnd", "relax", "end"],
}


def load(conformance_dir: Path, name: str) -> Block:
    return parse_block((conformance_dir / "core" / name).read_bytes())


def beh(block: Block, beh_id: str):
    return next(b for b in block.behaviours if b.id == beh_id)


def assert_in_order(block: Block) -> None:
    for b in block.behaviours:
        names = list(b.sync)
        if b.kind in DEFAULT_ORDER:
            assert names == DEFAULT_ORDER[b.kind]
        else:
            assert names[0] == "start" and names[-1] == "end"
        times = list(b.sync.values())
        assert all(t >= 0 for t in times)
        assert all(a <= b + 1e-9 for a, b in itertools.pairwise(times)), b.sync


def test_every_core_file_parses_or_is_the_no_id_case(conformance_dir: Path) -> None:
    files = sorted((conformance_dir / "core").rglob("*.xml"))
    assert len(files) == 25
    for path in files:
        if path.name == "bmlnoid.xml":
            continue
        block = parse_block(path.read_bytes())
        assert_in_order(block)
        assert block.end >= 0


def test_empty_block(conformance_dir: Path) -> None:
    block = load(conformance_dir, "empty.xml")
    assert (block.id, block.behaviours, block.warnings, block.end) == ("bml1", [], [], 0.0)


def test_block_without_id_is_one_error(conformance_dir: Path) -> None:
    with pytest.raises(BMLError) as info:
        load(conformance_dir, "bmlnoid.xml")
    assert info.value.type == PARSING_FAILURE
    assert "id" in info.value.message


def test_gaze(conformance_dir: Path) -> None:
    block = load(conformance_dir, "testgaze.xml")
    assert block.warnings == []
    gaze = beh(block, "gaze1")
    assert gaze.sync["start"] == pytest.approx(1, abs=EPS)
    assert gaze.sync["end"] == pytest.approx(10, abs=EPS)
    assert 1 < gaze.sync["ready"] < gaze.sync["relax"] < 10
    assert (gaze.gaze.low, gaze.gaze.high) == ("NECK", "EYES")
    assert gaze.gaze.target.name == "bluebox"
    assert_in_order(block)


def test_gaze_overlap_one_warning_one_survivor(conformance_dir: Path) -> None:
    block = load(conformance_dir, "testgazeoverlap.xml")
    assert len(block.warnings) == 1
    warning = block.warnings[0]
    assert warning.id in ("bml1:gaze1", "bml1:gaze2")
    assert warning.type == IMPOSSIBLE_TO_SCHEDULE
    [survivor] = block.behaviours
    assert f"bml1:{survivor.id}" != warning.id
    assert survivor.sync["start"] == pytest.approx(1, abs=EPS)
    assert survivor.sync["end"] == pytest.approx(10, abs=EPS)
    assert block.end == pytest.approx(10, abs=EPS)


def test_gaze_shift(conformance_dir: Path) -> None:
    block = load(conformance_dir, "testgazeshift.xml")
    assert block.warnings == []
    shift = beh(block, "gaze1")
    assert shift.kind == "gazeShift" and shift.gaze.permanent
    assert list(shift.sync) == ["start", "end"]
    assert 0 < block.end < 5


def test_gaze_waist_without_end_still_ends(conformance_dir: Path) -> None:
    block = load(conformance_dir, "testgazewaist.xml")
    assert block.warnings == []
    gaze = beh(block, "gaze1")
    assert gaze.sync["start"] == pytest.approx(1, abs=EPS)
    assert gaze.sync["end"] > gaze.sync["relax"] > gaze.sync["ready"] > 1
    assert not gaze.gaze.permanent
    assert (gaze.gaze.low, gaze.gaze.high) == ("BACK", "EYES")
    assert block.end == pytest.approx(gaze.sync["end"])


@pytest.mark.parametrize("name", ["testspeech.xml", "appendandreplace/testspeech1.xml"])
def test_speech_starts_at_zero(conformance_dir: Path, name: str) -> None:
    block = load(conformance_dir, name)
    assert block.warnings == []
    speech = beh(block, "speech1")
    assert speech.sync["start"] == pytest.approx(0, abs=EPS)
    assert speech.sync["end"] > 0


def test_speech2_sync_in_order(conformance_dir: Path) -> None:
    block = load(conformance_dir, "testspeech2.xml")
    speech = beh(block, "speech1")
    assert list(speech.sync) == ["start", "syncstart1", "end"]
    assert speech.sync["start"] == pytest.approx(6, abs=EPS)
    assert 6 < speech.sync["syncstart1"] < speech.sync["end"]
    assert speech.speech.marks == {"syncstart1": speech.sync["syncstart1"]}


@pytest.mark.parametrize(
    "name", ["testspeech_nodtimedtosync.xml", "testspeech_nodtimedtosyncinverseorder.xml"]
)
def test_nod_timed_to_speech_sync(conformance_dir: Path, name: str) -> None:
    block = load(conformance_dir, name)
    assert block.warnings == []
    speech, nod = beh(block, "speech1"), beh(block, "nod1")
    assert speech.sync["start"] == pytest.approx(6, abs=EPS)
    assert nod.sync["start"] == pytest.approx(speech.sync["syncstart1"], abs=EPS)
    assert nod.sync["end"] == pytest.approx(9, abs=EPS)
    assert nod.head.lexeme == "NOD"


def test_speech_and_nod_constraint(conformance_dir: Path) -> None:
    block = load(conformance_dir, "testspeechandnod_synctimed.xml")
    assert block.warnings == []
    speech, nod = beh(block, "speech1"), beh(block, "nod1")
    assert speech.sync["s1"] == pytest.approx(10, abs=EPS)
    assert nod.sync["start"] == pytest.approx(speech.sync["start"], abs=EPS)
    assert speech.sync["start"] < 10 < speech.sync["end"]


def test_nod_long(conformance_dir: Path) -> None:
    block = load(conformance_dir, "testnodlong.xml")
    nod = beh(block, "nod1")
    assert nod.sync["start"] == pytest.approx(0, abs=EPS)
    assert nod.sync["end"] == pytest.approx(5, abs=EPS)
    assert_in_order(block)


def test_very_short_behaviour_ends(conformance_dir: Path) -> None:
    block = load(conformance_dir, "testshortbeh.xml")
    assert block.end == pytest.approx(0.00001, abs=1e-9)


def test_append_and_replace_compositions(conformance_dir: Path) -> None:
    assert load(conformance_dir, "testspeechappend.xml").composition == "APPEND"
    assert load(conformance_dir, "appendandreplace/testspeech2.xml").composition == "APPEND"
    for name in ("replace/replace.xml", "appendandreplace/replace.xml"):
        block = load(conformance_dir, name)
        assert (block.composition, block.behaviours, block.end) == ("REPLACE", [], 0.0)


def test_long_speech_and_nod(conformance_dir: Path) -> None:
    block = load(conformance_dir, "replace/testlongspeechandnod.xml")
    nod = beh(block, "nod1")
    assert (nod.sync["start"], nod.sync["end"]) == (pytest.approx(0), pytest.approx(10))
    assert beh(block, "speech1").sync["start"] == pytest.approx(1)


def test_testface_raises_the_left_brow_with_the_face_sync_points(conformance_dir: Path) -> None:
    block = load(conformance_dir, "testface.xml")
    [face] = block.behaviours
    assert block.warnings == [] and face.kind == "face"
    assert (face.face.action, face.face.amount, face.face.side) == ("RAISE_LEFT_BROW", 1.0, "BOTH")
    assert face.sync == {"start": 0.0, "attackPeak": 0.3, "relax": 1.3, "end": 1.6}


@pytest.mark.parametrize(
    ("name", "dropped"),
    [
        ("testpose.xml", ["pose1"]),
        ("testpoint.xml", ["point1"]),
        ("testbeatgesture.xml", ["g1"]),
        ("testspeechgestures.xml", ["g1", "relaxleft", "transleft"]),
        ("testspeechgesturesync2x.xml", ["beat5", "beatstop"]),
    ],
)
def test_unsupported_behaviours_warn_and_the_rest_runs(
    conformance_dir: Path, name: str, dropped: list[str]
) -> None:
    block = load(conformance_dir, name)
    assert [w.type for w in block.warnings] == [BEHAVIOR_TYPE_NOT_SUPPORTED] * len(dropped)
    assert [w.id for w in block.warnings] == [f"bml1:{d}" for d in dropped]
    assert all(b.kind == "speech" for b in block.behaviours)
    assert_in_order(block)


def test_speech_timed_to_unsupported_gestures_still_resolves(conformance_dir: Path) -> None:
    block = load(conformance_dir, "testspeechgesturesync2x.xml")
    s1, s2 = beh(block, "speech1"), beh(block, "speech2")
    # speech1 starts at beat5's stroke, speech2 at beatstop's end, beatstop 3 s after beat5's end.
    assert 0 < s1.sync["start"] < 1
    assert s2.sync["start"] > s1.sync["start"] + 3


def test_speech_gestures_shifted_so_nothing_is_negative(conformance_dir: Path) -> None:
    # transleft starts 2 s before g1, which is at the very start of the speech: the floating
    # group is placed so that transleft starts at 0, and the speech at 2.
    block = load(conformance_dir, "testspeechgestures.xml")
    speech = beh(block, "welkom")
    assert speech.sync["start"] == pytest.approx(2, abs=EPS)
    assert speech.sync["deicticheart1"] == pytest.approx(2, abs=EPS)


@pytest.mark.parametrize("folder", ["asap", "bmlt", "bmlis", "murml"])
def test_extension_cases_parse_with_only_support_warnings(
    conformance_dir: Path, folder: str
) -> None:
    # AsapRealizer's extensions (BMLA, BMLT, BMLIS, MURML) are not performed: each use is a
    # "not supported" warning, and whatever core behaviour the document holds still runs.
    support = {
        "CUSTOM_ATTRIBUTE_NOT_SUPPORTED",
        "CUSTOM_BEHAVIOUR_NOT_SUPPORTED",
        BEHAVIOR_TYPE_NOT_SUPPORTED,
    }
    files = sorted((conformance_dir / folder).rglob("*.xml"))
    assert files
    for path in files:
        block = parse_block(path.read_bytes())
        assert {w.type for w in block.warnings} <= support, (path.name, block.warnings)
        assert_in_order(block)


def test_bmlis_speech_retime(conformance_dir: Path) -> None:
    block = parse_block((conformance_dir / "bmlis" / "speech_retime.xml").read_bytes())
    speech = beh(block, "speech1")
    assert speech.sync == {"start": 0.5, "s1": 1.0, "end": 2.0}
