"""Feedback documents parse back with lxml, in the BML 1.0 namespace, with the right attributes."""

from __future__ import annotations

import pytest
from lxml import etree

from bml.feedback import (
    BML_NS,
    block_progress,
    format_time,
    prediction_feedback,
    sync_point_progress,
    warning_feedback,
)
from bml.parser import parse_block


def parse(xml: str) -> etree._Element:
    return etree.fromstring(xml)


def test_block_progress() -> None:
    el = parse(block_progress("bml1", "start", 10.0, "doctor"))
    assert el.tag == f"{{{BML_NS}}}blockProgress"
    assert dict(el.attrib) == {"id": "bml1:start", "globalTime": "10", "characterId": "doctor"}
    el = parse(block_progress("bml1", "end", 0.1 + 0.2))
    assert dict(el.attrib) == {"id": "bml1:end", "globalTime": "0.3"}


def test_sync_point_progress() -> None:
    el = parse(sync_point_progress("bml1", "gaze1", "ready", 1.23456, 111.5, "Brad"))
    assert el.tag == f"{{{BML_NS}}}syncPointProgress"
    assert el.get("id") == "bml1:gaze1:ready"
    assert (el.get("time"), el.get("globalTime"), el.get("characterId")) == (
        "1.2346",
        "111.5",
        "Brad",
    )


def test_warning_feedback_escapes_text() -> None:
    text = 'bad <gaze> & "quotes" \x00 and \u00e9'
    el = parse(warning_feedback("PARSING_FAILURE", "bml1:gaze2", text, "Rachel"))
    assert el.tag == f"{{{BML_NS}}}warningFeedback"
    assert (el.get("type"), el.get("id"), el.get("characterId")) == (
        "PARSING_FAILURE",
        "bml1:gaze2",
        "Rachel",
    )
    assert el.text == 'bad <gaze> & "quotes" \ufffd and \u00e9'


def test_prediction_feedback_keeps_the_speech_text_as_written() -> None:
    block = parse_block(
        '<bml id="b"><speech id="s"><text>Ladies &amp; <sync id="m"/>gentlemen!\n  Hi.</text>'
        "</speech></bml>"
    )
    [_, speech] = list(parse(prediction_feedback(block, 0.0)))
    [text] = list(speech)
    assert text.text == "Ladies & gentlemen! Hi."


def test_prediction_feedback_echoes_a_joint_target_whole() -> None:
    block = parse_block('<bml id="b"><gaze id="g" target="Rachel:eyeball_left" start="0"/></bml>')
    [_, gaze] = list(parse(prediction_feedback(block, 0.0)))
    assert gaze.get("target") == "Rachel:eyeball_left"


def test_prediction_feedback_block_global_behaviours_local() -> None:
    block = parse_block(
        '<bml id="bml1"><gaze id="g" target="bluebox" start="1" end="10"/>'
        '<head id="n" lexeme="NOD" start="0" end="2"/>'
        '<speech id="s" start="3"><text>hi <sync id="m1"/>there</text></speech></bml>'
    )
    el = parse(prediction_feedback(block, 100.0, "Brad"))
    assert el.tag == f"{{{BML_NS}}}predictionFeedback" and el.get("characterId") == "Brad"
    bml, gaze, head, speech = list(el)
    assert bml.tag == f"{{{BML_NS}}}bml"
    assert (bml.get("id"), bml.get("globalStart"), bml.get("globalEnd")) == ("bml1", "100", "110")
    assert gaze.tag == f"{{{BML_NS}}}gaze" and gaze.get("id") == "bml1:g"
    assert (gaze.get("start"), gaze.get("end"), gaze.get("target")) == ("1", "10", "bluebox")
    assert 1 < float(gaze.get("ready")) < float(gaze.get("relax")) < 10
    # A 0.6 s nod in the middle of its 2 s span: the head leaves its rest at 0.7 s.
    assert (head.get("lexeme"), head.get("strokeStart"), head.get("strokeEnd")) == (
        "NOD",
        "0.7",
        "1.3",
    )
    assert (speech.get("start"), speech.get("end"), speech.get("m1")) == ("3", "3.8", None)
    [text] = list(speech)
    assert text.text == "hi there"
    [mark] = list(text)
    assert (mark.tag, mark.get("id"), mark.get("ref")) == (f"{{{BML_NS}}}sync", "m1", "3.4")


def test_format_time() -> None:
    assert [format_time(t) for t in (0, -0.0, 1.0, 2.5, 1 / 3, 1e-6)] == [
        "0",
        "0",
        "1",
        "2.5",
        "0.3333",
        "0",
    ]
    with pytest.raises(ValueError, match="global_time"):
        block_progress("b", "start", float("nan"))


def test_bad_phase() -> None:
    with pytest.raises(ValueError, match="phase"):
        block_progress("b", "middle", 0.0)  # type: ignore[arg-type]
