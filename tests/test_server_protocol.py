"""Client message validation, error wording, the published schema, and VH Toolkit lines."""

from __future__ import annotations

import json

import pytest
from lxml import etree

from server import protocol, protocol_doc, vhmsg


def _error(text: str) -> protocol.ProtocolError:
    with pytest.raises(protocol.ProtocolError) as info:
        protocol.parse_message(text)
    return info.value


def test_every_message_type_validates_with_its_defaults() -> None:
    minimal = {
        "hello": {},
        "auth": {"token": "t"},
        "character.create": {"name": "Brad"},
        "character.remove": {"name": "Brad"},
        "character.move": {"name": "Brad", "position": [1, 0, 0]},
        "pawn.set": {"name": "bluebox", "position": [0, 1, 2]},
        "pawn.remove": {"name": "bluebox"},
        "pose.set": {"character": "Brad", "joints": {"spine1": [0, 0, 0, 1]}},
        "bml": {"bml": "<bml id='b'/>"},
        "nvbg": {"xml": "<gaze/>", "character": "Brad"},
        "subscribe": {},
        "unsubscribe": {},
        "skeleton": {"character": "Brad"},
        "scene": {},
    }
    assert set(minimal) == set(protocol.MESSAGE_TYPES)
    for kind, fields in minimal.items():
        msg = protocol.parse_message(json.dumps({"type": kind, "id": 9, **fields}))
        assert msg.type == kind and msg.id == 9
    sub = protocol.parse_message('{"type":"subscribe"}')
    assert (sub.characters, sub.frames, sub.feedback, sub.coords) == ("*", "json", True, "gltf")


def test_bad_json_says_where() -> None:
    err = _error('{"type": "bml", ')
    assert err.code == "bad_json" and "line 1" in err.message


def test_not_an_object() -> None:
    err = _error("[1, 2]")
    assert err.code == "bad_json" and "expected a JSON object, got list" in err.message


def test_unknown_type_lists_the_known_ones_and_keeps_the_id() -> None:
    err = _error('{"type": "gaze", "id": "r1"}')
    assert err.code == "unknown_type" and err.request_id == "r1"
    assert "'gaze'" in err.message and "character.create" in err.message


def test_missing_type_and_missing_field() -> None:
    assert _error('{"id": 1}').code == "missing_field"
    err = _error('{"type": "pawn.set", "id": 4, "name": "box"}')
    assert err.code == "missing_field" and err.request_id == 4
    assert "missing field 'position'" in err.message


def test_wrong_values_are_named() -> None:
    err = _error('{"type":"subscribe","frames":"xml","coords":"maya","extra":1}')
    assert err.code == "invalid_message"
    assert "frames" in err.message and "coords" in err.message
    assert "unexpected field 'extra'" in err.message
    err = _error('{"type":"character.create","name":"B","position":[1,2]}')
    assert "position" in err.message
    err = _error('{"type":"subscribe","characters":["Brad","Brad"]}')
    assert "lists a name twice" in err.message


def test_non_finite_numbers_are_refused() -> None:
    err = _error('{"type":"pawn.set","name":"b","position":[0, NaN, 1]}')
    assert err.code == "invalid_message" and "finite" in err.message


def test_protocol_doc_schema_is_up_to_date() -> None:
    text = protocol_doc.DOC.read_text("utf-8")
    assert protocol_doc.updated(text) == text, "run: python -m server.protocol_doc"
    for kind in protocol.MESSAGE_TYPES:
        assert f'"{kind}"' in text


def _vh_request(line: str) -> tuple[str, str, str]:
    """(agent, msgId, BML text) of a VH line, read as the server reads it."""
    head = vhmsg.parse_header(line)
    return head.agent, head.msg_id, vhmsg.extract_bml(head.xml, head.msg_id)


def test_vrspeak_line_keeps_the_act_around_the_bml_and_gives_it_the_msg_id() -> None:
    line = (
        "vrSpeak Brad user sp1 <?xml version='1.0'?><act><participant id='Brad' role='actor'/>"
        '<bml><gaze target="bluebox"/></bml></act>'
    )
    agent, msg_id, bml = _vh_request(line)
    assert (agent, msg_id) == ("Brad", "sp1")
    act = etree.fromstring(bml)
    assert act.tag == "act" and act.find("participant").get("id") == "Brad"
    assert act.find("bml").get("id") == "sp1" and act.find("bml/gaze").get("target") == "bluebox"


def test_a_bare_vh_bml_is_put_in_an_act_unless_it_is_bml_1_0() -> None:
    # What these lines carry is SmartBody's; a BML 1.0 block stays in the standard.
    bare = _vh_request('vrAgentBML Brad m1 request <bml><gaze target="x"/></bml>')[2]
    assert etree.fromstring(bare).tag == "act"
    ns = "http://www.bml-initiative.org/bml/bml-1.0"
    line = f'vrAgentBML Brad m2 request <bml xmlns="{ns}"><gaze id="g" target="x"/></bml>'
    assert etree.fromstring(_vh_request(line)[2]).tag == f"{{{ns}}}bml"


def test_vragentbml_request_keeps_an_existing_id() -> None:
    line = 'vrAgentBML Rachel all m7 request <bml id="b2"><gaze target="Brad"/></bml>'
    agent, msg_id, bml = _vh_request(line)
    assert (agent, msg_id) == ("Rachel", "m7") and 'id="b2"' in bml
    quoted = "vrSpeak Brad all m8 cache-overwrite \"<bml><gaze target='x'/></bml>\""
    assert 'id="m8"' in _vh_request(quoted)[2]


def test_vh_bml_may_use_the_sbm_prefix_undeclared() -> None:
    line = (
        "vrSpeak Brad all m9 <act><bml><gaze target='x' sbm:joint-range='HEAD EYES'/></bml></act>"
    )
    bml = _vh_request(line)[2]
    gaze = etree.fromstring(bml).find("bml/gaze")
    assert gaze is not None and gaze.get("{http://ict.usc.edu}joint-range") == "HEAD EYES"


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("vrSpeak Brad", "vrSpeak <agent> <addressee> <msgId> <xml>"),
        ("vrAgentBML Brad m1 <bml/>", "request <xml>"),
        ("vrSpeak Brad all m1 <bml>", "not well-formed"),
        ("vrSpeak Brad all m1 <act><fml/></act>", "no <bml> element"),
    ],
)
def test_bad_vh_lines_say_what_was_expected(line: str, expected: str) -> None:
    with pytest.raises(vhmsg.VHMessageError, match=expected):
        _vh_request(line)


def test_vh_replies() -> None:
    assert vhmsg.started("Brad", "m1") == "vrAgentBML Brad m1 start"
    assert vhmsg.ended("Brad", "m1", "complete") == "vrAgentBML Brad m1 end complete"
    assert vhmsg.ended("Brad", "m1", "error", "no\nsuch  target") == (
        "vrAgentBML Brad m1 end error no such target"
    )
