"""Dialects: BML 1.0, no namespace, mindmakers, SmartBody sbm:, <act> envelope, bare elements,
NVBG output; and the mapping of gaze attributes onto keys and controller settings."""

from __future__ import annotations

import pytest

from bml.errors import (
    CUSTOM_ATTRIBUTE_NOT_SUPPORTED,
    CUSTOM_BEHAVIOUR_NOT_SUPPORTED,
    IMPOSSIBLE_TO_SCHEDULE,
    PARSING_FAILURE,
    BMLError,
)
from bml.parser import parse_block
from bml.plan import Block, GazeSpec

NS = 'xmlns="http://www.bml-initiative.org/bml/bml-1.0"'
SBM = 'xmlns:sbm="http://ict.usc.edu"'


def gaze_of(text: str) -> tuple[GazeSpec, Block]:
    block = parse_block(text)
    gazes = [b for b in block.behaviours if b.kind in ("gaze", "gazeShift")]
    assert len(gazes) == 1, block
    return gazes[0].gaze, block


def one_gaze(attrs: str, children: str = "", ns: str = f"{NS} {SBM}") -> tuple[GazeSpec, Block]:
    return gaze_of(f'<bml {ns} id="b"><gaze id="g" target="X" {attrs}>{children}</gaze></bml>')


SBM_GAZE = (
    '<gaze id="g1" target="Rachel:eyeball_left" sbm:joint-range="NECK EYES" '
    'sbm:joint-speed="800 1500" sbm:speed-smoothing="0.2 0.3 0.4" sbm:priority-joint="NECK"/>'
)


@pytest.mark.parametrize(
    "doc",
    [
        f'<bml id="b" {SBM}>{SBM_GAZE}</bml>',
        f'<bml id="b">{SBM_GAZE}</bml>',
        f'<bml {NS} id="b">{SBM_GAZE}</bml>',
    ],
    ids=["declared", "undeclared", "bml-namespace-undeclared-sbm"],
)
def test_smartbody_gaze_with_and_without_declared_namespace(doc: str) -> None:
    spec, block = gaze_of(doc)
    assert block.warnings == []
    assert spec.target.name == "Rachel" and spec.target.joint == "eyeball_left"
    assert (spec.low, spec.high, spec.priority) == ("NECK", "EYES", "NECK")
    assert (spec.head_speed, spec.eye_speed) == (800, 1500)
    assert spec.smoothing == {"BACK": 0.2, "CHEST": 0.2, "NECK": 0.3, "HEAD": 0.3, "EYES": 0.4}
    assert spec.permanent  # a SmartBody gaze without an end persists


def test_undeclared_prefix_error_positions_are_not_shifted_by_the_wrapper() -> None:
    with pytest.raises(BMLError) as info:
        parse_block('<bml id="b"><gaze sbm:joint-range="EYES" target="x"></bml>')
    assert info.value.line == 1
    assert info.value.column < 60


@pytest.mark.parametrize("text", ["junk<bml", "</bml>junk"], ids=["before", "after"])
def test_text_outside_the_root_is_refused_with_or_without_the_sbm_declaration(text: str) -> None:
    # The parser wraps a document with an undeclared sbm: prefix in an element of its own,
    # which would have taken in text around <bml> that a declared document is refused for.
    gaze = '<gaze id="g" target="x" sbm:joint-range="EYES"/>'
    before, after = ("junk", "") if text == "junk<bml" else ("", "junk")
    for doc in (
        f'{before}<bml id="b" {SBM}>{gaze}</bml>{after}',
        f'{before}<bml id="b">{gaze}</bml>{after}',
    ):
        with pytest.raises(BMLError) as info:
            parse_block(doc)
        assert info.value.type == "PARSING_FAILURE"
    assert "text outside the root element" in str(info.value)
    comment = parse_block(f'<bml id="b">{gaze}</bml> <!-- a comment after it is fine -->\n')
    assert comment.behaviours[0].gaze.low == "EYES"


def test_sbm_text_in_speech_without_sbm_markup() -> None:
    block = parse_block('<bml id="b"><speech id="s"><text>say sbm: twice</text></speech></bml>')
    assert block.behaviours[0].speech.text == "say sbm: twice"


def test_act_envelope() -> None:
    block = parse_block(
        '<act><participant id="Brad" role="actor"/><bml><gaze target="Rachel"/>'
        '<speech id="sp1">Hi there</speech></bml></act>'
    )
    assert block.id.startswith("bml-auto-")
    assert block.character == "Brad"
    assert block.warnings == []
    gaze = block.behaviours[0]
    assert gaze.id == "gaze1" and gaze.gaze.permanent
    assert gaze.sync["end"] == gaze.sync["ready"] == gaze.sync["relax"]


def test_act_envelope_keeps_an_explicit_block_id() -> None:
    block = parse_block(
        '<act><bml id="msg7" characterId="Rachel"><gaze target="Brad"/></bml></act>'
    )
    assert (block.id, block.character) == ("msg7", "Rachel")


def test_act_without_bml() -> None:
    with pytest.raises(BMLError, match="holds 0 <bml>"):
        parse_block('<act><participant id="Brad"/></act>')


def test_bare_behaviour_becomes_a_block_with_a_generated_id() -> None:
    first = parse_block('<gaze target="Rachel"/>')
    second = parse_block('<gaze target="Rachel" sbm:joint-range="EYES"/>')
    assert first.id != second.id
    assert first.id.startswith("bml-auto-")
    assert [b.kind for b in first.behaviours] == ["gaze"]
    assert first.behaviours[0].gaze.permanent
    assert (second.behaviours[0].gaze.low, second.behaviours[0].gaze.high) == ("EYES", "EYES")
    assert first.warnings == []


def test_nvbg_aversion() -> None:
    spec, block = gaze_of(
        '<bml id="b"><gaze id="avert_g1" target="user" sbm:joint-range="EYES" '
        'direction="POLAR 45" angle="10" priority="4"/></bml>'
    )
    assert block.warnings == []
    assert (spec.offset_direction, spec.offset_angle, spec.offset_roll) == (45, 10, 0)
    assert (spec.low, spec.high) == ("EYES", "EYES")


def test_nvbg_gaze_timed_to_speech_marks() -> None:
    block = parse_block(
        '<bml id="b"><speech id="sp1"><mark name="T0"/>Hello <mark name="T1"/><mark name="T2"/>'
        'there<mark name="T3"/></speech>'
        '<gaze id="focus_g1" target="Brad" start="sp1:T2" direction="POLAR 0" angle="0"/></bml>'
    )
    gaze = next(b for b in block.behaviours if b.id == "focus_g1")
    speech = next(b for b in block.behaviours if b.id == "sp1")
    assert gaze.sync["start"] == speech.sync["T2"] > 0


@pytest.mark.parametrize(
    ("attrs", "expected"),
    [
        ('direction="downleft"', (225, 30, 0)),
        ('direction="UPRIGHT" angle="12" sbm:roll="5"', (45, 12, 5)),
        ('direction="POLAR 400" angle="3"', (40, 3, 0)),
        ('offsetDirection="left" offsetAngle="15"', (270, 15, 0)),
        ('offsetDirection="UP_LEFT" offsetAngle="5"', (315, 5, 0)),
        ('offsetDirection="POLAR 90" offsetAngle="7"', (90, 7, 0)),
        ('offsetAngle="20"', (90, 20, 0)),
        ('offsetDirection="NONE" offsetAngle="20"', (0, 0, 0)),
    ],
)
def test_offsets_map_onto_polar_degrees(attrs: str, expected) -> None:
    spec, block = one_gaze(attrs)
    assert (spec.offset_direction, spec.offset_angle, spec.offset_roll) == expected
    assert block.warnings == []


@pytest.mark.parametrize(
    ("attrs", "given"),
    [
        ('offsetAngle="0"', True),
        ('offsetDirection="NONE"', True),
        ('offsetDirection="UP" offsetAngle="0"', True),
        ('sbm:handle="h"', False),
    ],
)
def test_an_offset_set_to_nothing_is_still_given(attrs: str, given: bool) -> None:
    spec, _ = one_gaze(attrs)
    assert spec.offset_angle == 0 and spec.offset_given is given


def test_unknown_direction_warns_naming_the_attribute() -> None:
    spec, block = one_gaze('offsetDirection="SIDEWAYS" offsetAngle="10"')
    assert spec.offset_angle == 0
    [w] = block.warnings
    assert w.type == PARSING_FAILURE and "offsetDirection" in w.text and "UPLEFT" in w.text


def test_angle_without_direction_is_reported() -> None:
    spec, block = one_gaze('angle="10"')
    assert spec.offset_angle == 0
    assert block.warnings[0].type == CUSTOM_ATTRIBUTE_NOT_SUPPORTED


@pytest.mark.parametrize(
    ("influence", "keys"),
    [
        ("EYES", ("EYES", "EYES")),
        ("eyes", ("EYES", "EYES")),
        ("HEAD", ("NECK", "EYES")),
        ("NECK", ("NECK", "EYES")),
        ("SHOULDER", ("CHEST", "EYES")),
        ("TORSO", ("CHEST", "EYES")),
        ("CHEST", ("CHEST", "EYES")),
        ("WAIST", ("BACK", "EYES")),
        ("BACK", ("BACK", "EYES")),
        ("WHOLE", ("BACK", "EYES")),
        ("LEGS", ("BACK", "EYES")),
        ("AUTO", ("BACK", "EYES")),
    ],
)
def test_influence_table(influence: str, keys) -> None:
    spec, block = one_gaze(f'influence="{influence}"')
    assert (spec.low, spec.high) == keys
    assert block.warnings == []


def test_unknown_influence_uses_the_default_with_a_warning() -> None:
    spec, block = one_gaze('influence="ELBOW"')
    assert (spec.low, spec.high) == ("BACK", "EYES")
    assert "influence" in block.warnings[0].text and "ELBOW" in block.warnings[0].text


def test_joint_range_overrides_influence_and_takes_aliases() -> None:
    spec, _ = one_gaze('influence="EYES" sbm:joint-range="lumbar cervical"')
    assert (spec.low, spec.high) == ("BACK", "NECK")
    spec, block = one_gaze('sbm:joint-range="EYES ELBOW CHEST"')
    assert (spec.low, spec.high) == ("CHEST", "EYES")
    assert "ELBOW" in block.warnings[0].text


@pytest.mark.parametrize(
    ("value", "speeds"),
    [("500", (500, None)), ("800 1500", (800, 1500)), ("100 200 300", (300, 300))],
)
def test_joint_speed_forms(value: str, speeds) -> None:
    spec, block = one_gaze(f'sbm:joint-speed="{value}"')
    assert (spec.head_speed, spec.eye_speed) == speeds
    assert block.warnings == []


@pytest.mark.parametrize("value", ["0", "-5 10", "1 2 3 4", "fast"])
def test_bad_joint_speed_warns(value: str) -> None:
    spec, block = one_gaze(f'sbm:joint-speed="{value}"')
    assert (spec.head_speed, spec.eye_speed) == (None, None)
    assert "sbm:joint-speed" in block.warnings[0].text


def test_time_hint_wins_over_speed() -> None:
    spec, block = one_gaze('sbm:joint-speed="100" sbm:time-hint="0.4"')
    assert (spec.head_speed, spec.time_hint) == (None, 0.4)
    assert "time hint" in block.warnings[0].text


def test_joint_smooth_one_value_and_bad_values() -> None:
    spec, block = one_gaze('sbm:joint-smooth="0.2"')
    assert spec.smoothing == dict.fromkeys(("BACK", "CHEST", "NECK", "HEAD", "EYES"), 0.2)
    assert block.warnings == []
    spec, block = one_gaze('sbm:speed-smoothing="0.2 1.5 0"')
    assert spec.smoothing == {}
    assert "sbm:speed-smoothing" in block.warnings[0].text and "[0, 1]" in block.warnings[0].text


def test_per_key_child_elements() -> None:
    spec, block = one_gaze(
        'sbm:joint-range="CHEST EYES"',
        '<sbm:head pitch="-20" blend="0.5"/><sbm:cervical heading="5" pitch-min="-10" '
        'pitch-max="30"/><sbm:chest roll="2"/>',
    )
    assert block.warnings == []
    assert spec.keys["HEAD"].pitch == -20 and spec.keys["HEAD"].blend == 0.5
    assert spec.keys["NECK"].heading == 5
    assert (spec.keys["NECK"].pitch_min, spec.keys["NECK"].pitch_max) == (-10, 30)
    assert spec.keys["CHEST"].roll == 2


def test_per_key_bad_values() -> None:
    spec, block = one_gaze("", '<sbm:neck blend="2" pitch="x"/><sbm:elbow pitch="1"/>')
    assert spec.keys["NECK"].blend is None and spec.keys["NECK"].pitch is None
    texts = " ".join(w.text for w in block.warnings)
    assert "blend" in texts and "pitch" in texts and "elbow" in texts


def test_description_highest_level_wins() -> None:
    spec, block = one_gaze(
        "",
        '<description type="ICT.SBM" level="1"><neck pitch="5"/></description>'
        '<description type="ICT.SBM" level="2"><neck pitch="10"/><eyes heading="3"/>'
        '</description><description type="other" level="9"><neck pitch="99"/></description>',
    )
    assert block.warnings == []
    assert spec.keys["NECK"].pitch == 10 and spec.keys["EYES"].heading == 3


GR = 'xmlns:gr="urn:gaze-realizer:bml"'


def test_a_target_offset_is_read_in_our_namespace() -> None:
    spec, block = gaze_of(
        f'<bml {NS} {GR} id="b"><gaze id="g" target="box:lid" gr:target-offset="0 0.1, -0.2"/>'
        "</bml>"
    )
    assert (spec.target.name, spec.target.joint) == ("box", "lid")
    assert spec.target.offset == (0.0, 0.1, -0.2) and block.warnings == []


@pytest.mark.parametrize(
    ("attrs", "words"),
    [
        ('gr:target-offset="0 0.1"', "three numbers"),
        ('sbm:target-pos="1 1 1" gr:target-offset="0 0.1 0"', "frame of a named target"),
    ],
)
def test_a_target_offset_that_cannot_apply_is_ignored_with_a_warning(
    attrs: str, words: str
) -> None:
    spec, block = one_gaze(attrs, ns=f"{NS} {SBM} {GR}")
    assert spec.target.offset is None
    [warning] = block.warnings
    assert warning.type == "PARSING_FAILURE" and words in warning.text


def test_target_pos_and_handle() -> None:
    spec, _ = gaze_of(f'<bml id="b" {SBM}><gaze id="g" sbm:target-pos="1 1.5 -2"/></bml>')
    assert spec.target.position == (1, 1.5, -2) and spec.target.name is None
    spec, _ = gaze_of('<bml id="b"><gaze id="g" sbm:handle="look" sbm:fade-out="0.5"/></bml>')
    assert spec.target is None and spec.handle == "look" and spec.fade_out == 0.5


def test_fade_in_and_out_together_warn() -> None:
    spec, block = one_gaze('sbm:fade-in="1" sbm:fade-out="1"')
    assert (spec.fade_in, spec.fade_out) == (None, None)
    assert "fade" in block.warnings[0].text


def test_priority_joint_is_clamped_into_the_range() -> None:
    spec, block = one_gaze('sbm:joint-range="NECK EYES" sbm:priority-joint="BACK"')
    assert spec.priority == "NECK"
    assert "outside the joint range" in block.warnings[0].text


def test_bad_target_forms() -> None:
    _, block = gaze_of('<bml id="b"><gaze id="g" target="X:" sbm:handle="h"/></bml>')
    assert "target" in block.warnings[0].text


def test_unknown_attributes_are_reported_not_failures() -> None:
    spec, block = one_gaze('colour="blue" bmla:priority="3"', ns=f'{NS} xmlns:bmla="urn:x"')
    assert spec.target.name == "X"
    assert [w.type for w in block.warnings] == [CUSTOM_ATTRIBUTE_NOT_SUPPORTED] * 2
    assert "colour" in block.warnings[0].text


@pytest.mark.parametrize(
    "ns", ["", NS, 'xmlns="http://www.mindmakers.org/projects/BML"'], ids=["none", "1.0", "old"]
)
def test_core_namespaces(ns: str) -> None:
    spec, block = gaze_of(f'<bml {ns} id="b"><gaze id="g" target="X" start="1" end="3"/></bml>')
    assert block.warnings == [] and not spec.permanent


def test_nvbg_extras_are_named_in_their_warnings() -> None:
    block = parse_block(
        '<act><bml><speech id="sp1"><mark name="T0"/>Great<mark name="T1"/></speech>'
        '<animation name="Idle01" start="sp1:T0" priority="2"/>'
        '<sbm:event message="vrSpoke Rachel Brad 1 Great!" stroke="sp1:relax"/></bml></act>'
    )
    assert [b.id for b in block.behaviours] == ["sp1"]
    assert [(w.type, w.id.split(":")[1]) for w in block.warnings] == [
        ("BEHAVIOR_TYPE_NOT_SUPPORTED", "animation1"),
        (CUSTOM_BEHAVIOUR_NOT_SUPPORTED, "event1"),
    ]
    assert "<sbm:event id='event1'>" in block.warnings[1].text


def test_bml_in_a_foreign_namespace_is_refused() -> None:
    with pytest.raises(BMLError, match="namespace 'urn:other'"):
        parse_block('<bml xmlns="urn:other" id="b"/>')


def test_foreign_namespace_behaviour_is_custom() -> None:
    block = parse_block(f'<bml {NS} id="b" xmlns:x="urn:x"><x:blink id="k"/></bml>')
    assert [(w.type, w.id) for w in block.warnings] == [(CUSTOM_BEHAVIOUR_NOT_SUPPORTED, "b:k")]


def test_composition_case_and_unknown() -> None:
    assert parse_block('<bml id="b" composition="append"/>').composition == "APPEND"
    block = parse_block('<bml id="b" composition="BLEND"/>')
    assert block.composition == "MERGE"
    assert "BLEND" in block.warnings[0].text


def test_smartbody_head_spelling() -> None:
    block = parse_block(
        '<bml id="b"><head id="h" type="shake" repeats="2" amount="0.3" priority="5"/></bml>'
    )
    head = block.behaviours[0].head
    assert (head.lexeme, head.repetition, head.amount) == ("SHAKE", 2, 0.3)
    assert block.warnings == []


def test_unsupported_head_lexeme() -> None:
    block = parse_block('<bml id="b"><head id="h" lexeme="WIGGLE"/></bml>')
    assert block.behaviours == [] and "WIGGLE" in block.warnings[0].text


def test_block_qualified_behaviour_id() -> None:
    block = parse_block(f'<bml {NS} id="bml1"><head id="bml1:nod1" lexeme="NOD"/></bml>')
    assert block.behaviours[0].id == "nod1"


def test_missing_behaviour_id() -> None:
    block = parse_block(
        f'<bml {NS} id="b"><head lexeme="NOD"/><head id="head1" lexeme="NOD"/></bml>'
    )
    assert [b.id for b in block.behaviours] == ["head2", "head1"]
    assert block.warnings[0].type == PARSING_FAILURE and "head2" in block.warnings[0].text


def test_duplicate_behaviour_id_in_bml_1_0_drops_the_second() -> None:
    block = parse_block(
        f'<bml {NS} id="b"><head id="h" lexeme="NOD"/><head id="h" lexeme="SHAKE"/></bml>'
    )
    assert [b.head.lexeme for b in block.behaviours] == ["NOD"]
    assert "twice" in block.warnings[0].text


def test_partial_overlaps_layer() -> None:
    block = parse_block(
        f'<bml {NS} id="b"><gaze id="base" target="A" start="0" end="10"/>'
        '<gaze id="glance" target="B" influence="EYES" start="2" end="3"/>'
        '<gaze id="late" target="C" start="5" end="12"/></bml>'
    )
    assert [b.id for b in block.behaviours] == ["base", "glance", "late"]
    assert block.warnings == []


def test_covered_gaze_shift_is_dropped_but_not_a_handled_gaze() -> None:
    block = parse_block(
        f'<bml {NS} id="b"><gazeShift id="s1" target="A" start="0"/>'
        '<gazeShift id="s2" target="B" start="0"/></bml>'
    )
    assert [b.id for b in block.behaviours] == ["s2"]
    assert [(w.type, w.id) for w in block.warnings] == [(IMPOSSIBLE_TO_SCHEDULE, "b:s1")]
    block = parse_block(
        f'<bml {NS} {SBM} id="b"><gaze id="g1" target="A" start="1" end="5" sbm:handle="h"/>'
        '<gaze id="g2" target="B" start="1" end="5"/></bml>'
    )
    assert len(block.behaviours) == 2
    block = parse_block(
        f'<bml {NS} {SBM} id="b"><gaze id="g1" target="A" start="1" end="5"/>'
        '<gaze id="g2" sbm:handle="h" start="0" end="6"/></bml>'
    )
    assert len(block.behaviours) == 2


def test_partial_blend_does_not_cover() -> None:
    block = parse_block(
        f'<bml {NS} {SBM} id="b"><gaze id="g1" target="A" start="1" end="5"/>'
        '<gaze id="g2" target="B" start="1" end="5"><sbm:neck blend="0.5"/></gaze></bml>'
    )
    assert len(block.behaviours) == 2


@pytest.mark.parametrize(
    ("element", "key"),
    [
        ("back", "BACK"), ("lumbar", "BACK"), ("chest", "CHEST"), ("thorax", "CHEST"),
        ("neck", "NECK"), ("cervical", "NECK"), ("head", "HEAD"), ("cranial", "HEAD"),
        ("eyes", "EYES"), ("optical", "EYES"), ("NECK", "NECK"),
    ],
)  # fmt: skip
def test_per_key_element_for_every_key_name_and_alias(element: str, key: str) -> None:
    spec, block = one_gaze("", f'<sbm:{element} heading="7"/>')
    assert block.warnings == []
    assert spec.keys == {key: spec.keys[key]} and spec.keys[key].heading == 7


@pytest.mark.parametrize("given", ["b:gaze1", " gaze1 "])
def test_a_generated_behaviour_id_never_takes_a_given_one(given: str) -> None:
    # The given id is gaze1 once normalised; the gaze without an id must not be called so too.
    block = parse_block(
        f'<bml {NS} id="b"><gaze target="A" start="0"/><gaze id="{given}" target="B" start="5"/>'
        "</bml>"
    )
    assert [(b.id, b.gaze.target.name) for b in block.behaviours] == [
        ("gaze2", "A"),
        ("gaze1", "B"),
    ]
    assert [(w.type, w.id) for w in block.warnings] == [(PARSING_FAILURE, "b:gaze2")]


@pytest.mark.parametrize(
    ("name", "end"),
    [
        ("strokeStart", "strokeEnd"),
        ("stroke_start", "stroke_end"),
        ("stroke-start", "stroke-end"),
        ("StrokeStart", "StrokeEnd"),
        ("STROKE_START", "STROKE_END"),
    ],
)
def test_sync_attribute_spellings_fold_onto_the_bml_names(name: str, end: str) -> None:
    # bml.md 1.4: strokeStart, older Elckerlyc's stroke_start; references fold the same way.
    block = parse_block(
        f'<bml {NS} id="b"><head id="h" lexeme="NOD" {name}="1" {end}="2"/>'
        '<head id="h2" lexeme="NOD" start="h:strokeEnd"/></bml>'
    )
    assert block.warnings == []
    sync = {b.id: b.sync for b in block.behaviours}
    assert (sync["h"]["strokeStart"], sync["h"]["strokeEnd"]) == (1.0, 2.0)
    assert sync["h2"]["start"] == 2.0


def test_two_spellings_of_one_sync_attribute_keep_the_bml_one() -> None:
    block = parse_block(
        f'<bml {NS} id="b"><head id="h" lexeme="NOD" stroke_start="2" strokeStart="1"/></bml>'
    )
    assert block.behaviours[0].sync["strokeStart"] == 1.0
    assert [(w.type, w.id) for w in block.warnings] == [(PARSING_FAILURE, "b:h")]
    assert "stroke_start and strokeStart both give sync point strokeStart" in block.warnings[0].text


def test_unsupported_behaviour_sync_attributes_are_read_as_supported_ones_are() -> None:
    # The gesture is only scheduled; its stroke-start spelling is still its strokeStart.
    block = parse_block(
        f'<bml {NS} id="b"><gesture id="g" lexeme="BEAT" stroke-start="3"/>'
        '<speech id="s" start="g:strokeStart"><text>hi</text></speech></bml>'
    )
    assert [w.type for w in block.warnings] == ["BEHAVIOR_TYPE_NOT_SUPPORTED"]
    assert block.behaviours[0].sync["start"] == 3.0


def test_unsupported_behaviour_with_a_bad_sync_reference_is_warned_about_once() -> None:
    block = parse_block(
        f'<bml {NS} id="b"><gesture id="g" lexeme="BEAT" start="a:b:c:d"/>'
        '<speech id="s"><text>hi</text></speech></bml>'
    )
    (warning,) = block.warnings
    assert (warning.type, warning.id) == ("BEHAVIOR_TYPE_NOT_SUPPORTED", "b:g")
    assert "start: sync reference 'a:b:c:d'" in warning.text
    assert [b.id for b in block.behaviours] == ["s"]


def test_a_speech_sound_ref_is_not_read_as_a_sync_point() -> None:
    # SmartBody's ref names the sound file, even when a mark is called ref too.
    block = parse_block(
        '<act><bml><speech id="sp1" ref="rachel_great" type="application/ssml+xml">Great! '
        '<mark name="ref"/>Let us go.</speech></bml></act>'
    )
    assert block.warnings == []
    assert block.behaviours[0].speech.marks == {"ref": pytest.approx(0.4)}


def test_an_attribute_given_twice_under_two_namespaces_is_named_and_the_first_kept() -> None:
    core = "http://www.bml-initiative.org/bml/bml-1.0"
    block = parse_block(
        f'<bml id="b" xmlns:bml="{core}"><gaze id="g" target="Rachel" bml:target="Brad"/></bml>'
    )
    assert block.behaviours[0].gaze.target.name == "Rachel"
    [warning] = block.warnings
    assert warning.type == "PARSING_FAILURE" and warning.id == "b:g"
    assert "'target' is given twice" in warning.text and f"{{{core}}}target" in warning.text
    # The spelling without a namespace wins wherever it stands, as ids are read so.
    block = parse_block(
        f'<bml id="b" xmlns:bml="{core}"><gaze bml:id="first" id="g" target="Rachel"/></bml>'
    )
    [warning] = block.warnings
    assert block.behaviours[0].id == "g" and warning.text.endswith("using 'g'")
