"""Documents as other systems write them (Greta, SmartBody, NVBG, AsapRealizer, draft 1.0),
parsed: each form of issue 17 is read the way its system's users expect, or refused saying
what to write instead. The documents are written here in each system's style."""

from __future__ import annotations

import pytest

from bml.errors import (
    CANNOT_CREATE_BEHAVIOR,
    IMPOSSIBLE_TO_SCHEDULE,
    PARSING_FAILURE,
    BMLError,
)
from bml.parser import parse_block
from bml.plan import Block
from server import vhmsg

NS = 'xmlns="http://www.bml-initiative.org/bml/bml-1.0"'


def by_id(block: Block) -> dict:
    return {b.id: b for b in block.behaviours}


# ------------------------------------------------------------------ targetless gaze (Greta)

GRETA_AVERSION = """<?xml version="1.0" encoding="UTF-8"?>
<bml character="Camille" id="bml_aversion_07">
  <gaze id="gaze-1" influence="HEAD" offsetDirection="DOWNLEFT" offsetAngle="12"
        start="0.12" ready="0.47" relax="1.86" end="2.2"/>
  <gaze id="gaze-2" influence="EYES" offsetDirection="UP" offsetAngle="8"
        start="2.4" ready="2.55" relax="3.1" end="3.3"/>
</bml>"""


def test_a_greta_gaze_without_a_target_looks_away_from_straight_ahead() -> None:
    block = parse_block(GRETA_AVERSION)
    assert block.warnings == []
    assert block.character == "Camille"
    first, second = (by_id(block)[i] for i in ("gaze-1", "gaze-2"))
    assert first.gaze.target.ahead and first.gaze.target.name is None
    assert (first.gaze.offset_direction, first.gaze.offset_angle) == (225.0, 12.0)
    assert (first.gaze.low, first.gaze.high) == ("NECK", "EYES")
    assert first.sync == {"start": 0.12, "ready": 0.47, "relax": 1.86, "end": 2.2}
    assert (second.gaze.offset_direction, second.gaze.low) == (0.0, "EYES")
    assert not first.gaze.permanent  # a Greta gaze returns; only gazeShift stays


def test_a_targetless_gaze_shift_with_offset_none_looks_straight_ahead() -> None:
    block = parse_block(
        '<bml id="b1"><gazeShift id="front" influence="HEAD" offsetDirection="NONE" start="0"/>'
        "</bml>"
    )
    [shift] = block.behaviours
    assert shift.gaze.target.ahead and shift.gaze.offset_angle == 0.0 and shift.gaze.permanent


def test_a_gaze_without_target_or_offset_says_what_to_write() -> None:
    block = parse_block(f'<bml {NS} id="b1"><gaze id="g1" influence="HEAD" start="0"/></bml>')
    assert block.behaviours == []
    [w] = block.warnings
    assert w.type == CANNOT_CREATE_BEHAVIOR and w.id == "b1:g1"
    assert "offsetDirection" in w.text and 'target="name"' in w.text


# ------------------------------------------------------------------ speech as a timing carrier

GRETA_SPEECH = """<bml id="bml_greeting" character="Camille">
  <speech id="s1" start="0.0" language="english" voice="marytts" type="SAPI4" text="">
    <description level="1" type="gretabml"><reference>tmp/from-fml-apml.pho</reference>
    </description>
    <tm id="tm1"/>Hello, <tm id="tm2"/>my name is <tm id="tm3"/>Camille.<tm id="tm4"/>
  </speech>
  <gaze id="g1" influence="HEAD" offsetDirection="RIGHT" offsetAngle="10"
        start="s1:tm2" end="s1:tm4"/>
  <head id="h1" lexeme="NOD" start="s1:tm3" end="s1:tm3+0.6"/>
</bml>"""


def test_greta_tm_markers_are_speech_sync_points_at_their_words() -> None:
    block = parse_block(GRETA_SPEECH, speech_rate_wpm=150)
    beh = by_id(block)
    speech = beh["s1"]
    # 0.4 s a word: tm2 after "Hello", tm3 after "my name is", tm4 after "Camille".
    assert speech.sync == {"start": 0.0, "tm1": 0.0, "tm2": 0.4, "tm3": 1.6, "tm4": 2.0, "end": 2.0}
    assert speech.speech.marks == {"tm1": 0.0, "tm2": 0.4, "tm3": 1.6, "tm4": 2.0}
    assert beh["g1"].sync["start"] == 0.4 and beh["g1"].sync["end"] == 2.0
    assert beh["h1"].sync["start"] == 1.6
    assert not [w for w in block.warnings if w.type == IMPOSSIBLE_TO_SCHEDULE]


def test_a_tm_with_a_time_pins_the_mark_and_later_words_follow_it() -> None:
    block = parse_block(
        '<bml id="b"><speech id="s1"><text>Look <tm id="a" time="1.5"/>over there</text>'
        '</speech><gaze id="g" target="door" start="s1:a"/></bml>',
        speech_rate_wpm=150,
    )
    beh = by_id(block)
    assert beh["s1"].sync == {"start": 0.0, "a": 1.5, "end": 2.3}
    assert beh["g"].sync["start"] == 1.5


# ------------------------------------------------------------------ the <bml> block (Greta)


def test_greta_character_attribute_names_the_character() -> None:
    assert parse_block('<bml id="b" character="Camille"/>').character == "Camille"
    both = parse_block('<bml id="b" characterId="Brad" character="Camille"/>')
    assert both.character == "Brad"
    assert [w.type for w in both.warnings] == [PARSING_FAILURE]
    assert "characterId" in both.warnings[0].text


def test_a_greta_block_without_an_id_runs_and_a_bml_1_0_one_is_refused() -> None:
    block = parse_block('<bml character="Camille"><gaze id="g" target="user"/></bml>')
    assert block.id.startswith("bml-auto-") and [b.id for b in block.behaviours] == ["g"]
    assert [w.type for w in block.warnings] == [PARSING_FAILURE]
    with pytest.raises(BMLError, match="no id"):
        parse_block(f'<bml {NS}><gaze id="g" target="user"/></bml>')


def test_a_duplicate_id_in_a_greta_block_is_renamed_and_references_name_the_first() -> None:
    block = parse_block(
        '<bml id="b" character="Camille">'
        '<gaze id="gaze" influence="EYES" offsetDirection="LEFT" offsetAngle="10" start="0" '
        'end="1"/><gaze id="gaze" influence="EYES" offsetDirection="RIGHT" offsetAngle="10" '
        'start="1.5" end="2.5"/><head id="h" lexeme="NOD" start="gaze:end"/></bml>'
    )
    beh = by_id(block)
    assert list(beh) == ["gaze", "gaze.2", "h"]
    assert beh["gaze.2"].gaze.offset_direction == 90.0
    assert beh["h"].sync["start"] == 1.0
    [w] = block.warnings
    assert w.type == PARSING_FAILURE and w.id == "b:gaze.2"


def test_a_negative_time_outside_bml_1_0_is_the_block_start() -> None:
    doc = (
        '<bml id="b"{ns}><gaze id="g" influence="HEAD" offsetDirection="DOWN" offsetAngle="10" '
        'start="-0.25" ready="0.3" relax="1" end="1.4"/></bml>'
    )
    greta = parse_block(doc.format(ns=""))
    assert greta.behaviours[0].sync["start"] == 0.0
    assert [w.type for w in greta.warnings] == [PARSING_FAILURE]
    standard = parse_block(doc.format(ns=" " + NS))
    assert standard.behaviours == []  # BML 1.0: no time before the block start
    assert "before the block start" in standard.warnings[0].text


# ------------------------------------------------------------------ draft 1.0


def test_draft_1_modality_is_the_influence() -> None:
    block = parse_block(
        '<bml id="bml1"><gaze id="gaze1" type="AT" modality="NECK" target="bluebox" start="1" '
        'end="10"/></bml>'
    )
    assert block.warnings == []
    spec = block.behaviours[0].gaze
    assert (spec.low, spec.high) == ("NECK", "EYES")
    eyes = parse_block('<bml id="b"><gaze id="g" modality="EYES" target="x" end="2"/></bml>')
    assert eyes.behaviours[0].gaze.low == "EYES"


# ------------------------------------------------------------------ SmartBody and NVBG


def test_smartbody_execbml_fragments_are_one_block_in_the_smartbody_dialect() -> None:
    block = parse_block(
        '<gaze target="ChrRachel:l_wrist" sbm:joint-range="EYES NECK" sbm:joint-speed="800"/>'
        '<head type="NOD" repeats="2" amount="0.4"/>'
    )
    assert block.id.startswith("bml-auto-") and block.warnings == []
    gaze, head = block.behaviours
    assert gaze.gaze.permanent  # a SmartBody gaze persists
    assert gaze.gaze.target.joint == "l_wrist" and head.head.repetition == 2


def test_over_vrspeak_a_smartbody_gaze_keeps_its_dialect() -> None:
    line = (
        'vrSpeak Brad User brad_utt_12 <?xml version="1.0" encoding="UTF-8"?>'
        '<act><participant id="Brad" role="actor"/><bml>'
        '<gaze target="User" influence="NECK"/>'
        '<head type="NOD" amount="0.3" start="0.2"/></bml></act>'
    )
    header = vhmsg.parse_header(line)
    block = parse_block(vhmsg.extract_bml(header.xml, header.msg_id))
    assert block.id == "brad_utt_12" and block.character == "Brad"
    assert block.warnings == []  # no "has no id" warning: SmartBody needs no behaviour ids
    gaze = block.behaviours[0]
    assert gaze.gaze.permanent and gaze.sync["end"] == gaze.sync["ready"]


NVBG_BML = """<act><participant id="Brad" role="actor"/><bml>
  <speech id="sp1" ref="brad_utt_3" type="application/ssml+xml">
    <mark name="T0"/>Well<mark name="T1"/> <mark name="T2"/>I<mark name="T3"/>
  </speech>
  <face id="nvbg_face_1" type="facs" au="1" amount="0.6" start="sp1:T0" ready="sp1:T1"/>
  <head id="nvbg_nod_1" type="NOD" repeats="0.5" amount="0.2" velocity="1.5" start="sp1:T2"
        priority="5"/>
  <gaze id="nvbg_gaze_1" target="User" direction="DOWNLEFT" angle="10"
        sbm:joint-range="NECK EYES" start="nvbg_face_1:ready"/>
  <gaze id="nvbg_gaze_2" target="User" start="nvbg_nod_1:end" priority="5"/>
</bml></act>"""


def test_nvbg_face_ready_and_smartbody_head_repeats_and_velocity_keep_the_chains() -> None:
    block = parse_block(NVBG_BML)
    beh = by_id(block)
    assert set(beh) == {"sp1", "nvbg_face_1", "nvbg_nod_1", "nvbg_gaze_1", "nvbg_gaze_2"}
    assert not [w for w in block.warnings if w.type == IMPOSSIBLE_TO_SCHEDULE], block.warnings
    # The face's ready is its attackPeak.
    assert beh["nvbg_gaze_1"].sync["start"] == beh["nvbg_face_1"].sync["attackPeak"]
    # SmartBody: a nod of `repeats` cycles at `velocity` cycles per second lasts
    # repeats / velocity; a half nod is one movement in that span.
    nod = beh["nvbg_nod_1"]
    assert nod.head.repetition == 1
    assert nod.sync["strokeEnd"] - nod.sync["strokeStart"] == pytest.approx(0.5 / 1.5)
    assert beh["nvbg_gaze_2"].sync["start"] == nod.sync["end"]


def test_smartbody_head_velocity_sets_the_cycle() -> None:
    block = parse_block('<head type="SHAKE" repeats="2" velocity="2"/>')
    [head] = block.behaviours
    assert head.head.repetition == 2 and block.warnings == []
    assert head.sync["strokeEnd"] - head.sync["strokeStart"] == pytest.approx(1.0)


# ------------------------------------------------------------------ AsapRealizer


def test_an_asap_gaze_with_bmla_priority_and_dynamic_target_still_runs() -> None:
    block = parse_block(
        f'<bml {NS} id="bml1" xmlns:bmla="http://www.asap-project.org/bmla" '
        'xmlns:bmlt="http://hmi.ewi.utwente.nl/bmlt">'
        '<gaze id="gaze1" target="camera" influence="SHOULDER" start="0" end="4" '
        'bmla:priority="2" bmlt:dynamic="true"/></bml>'
    )
    [gaze] = block.behaviours
    assert (gaze.gaze.low, gaze.gaze.target.name) == ("CHEST", "camera")


# ------------------------------------------------------------------ roots


@pytest.mark.parametrize(
    ("doc", "extra"),
    [
        (
            '<fml-apml><bml><speech id="s1"><text>Hi</text></speech></bml><fml>'
            '<performative id="p1" type="greet" start="s1:tm1" end="s1:tm2"/></fml></fml-apml>',
            "FML",
        ),
        ("<html><body><p>not BML</p></body></html>", "<act>"),
        ("<behaviour id='x'/>", "<gaze>"),
    ],
    ids=["greta-fml-apml", "html", "made-up"],
)
def test_an_unknown_root_element_is_refused_naming_the_accepted_roots(doc: str, extra: str) -> None:
    with pytest.raises(BMLError) as info:
        parse_block(doc)
    err = info.value
    assert err.type == PARSING_FAILURE
    assert "<bml>" in err.message and "<act>" in err.message and extra in err.message
