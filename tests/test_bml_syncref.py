"""The sync-reference grammar of BML 1.0 (shared/reference/bml.md §1.5)."""

from __future__ import annotations

import pytest

from bml.errors import PARSING_FAILURE
from bml.parser import parse_block
from bml.syncref import SyncRef, SyncRefError, parse_number, parse_syncref


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("", SyncRef(None, None, 0.0)),
        ("0", SyncRef(None, None, 0.0)),
        ("  2.5 ", SyncRef(None, None, 2.5)),
        ("1e-05", SyncRef(None, None, 1e-05)),
        ("0.00001", SyncRef(None, None, 0.00001)),
        ("bml1:3", SyncRef(None, None, 3.0, block="bml1")),
        ("g1:end", SyncRef("g1", "end", 0.0)),
        ("g1:end+0.5", SyncRef("g1", "end", 0.5)),
        ("speech1:s1-2", SyncRef("speech1", "s1", -2.0)),
        ("speech1:syncstart1 + 1", SyncRef("speech1", "syncstart1", 1.0)),
        ("speech1:syncstart1  -  1.25", SyncRef("speech1", "syncstart1", -1.25)),
        ("gaze-1:start-1", SyncRef("gaze-1", "start", -1.0)),
        ("bml1:g1:end", SyncRef("g1", "end", 0.0, block="bml1")),
        ("bml2:g1:end+1", SyncRef("g1", "end", 1.0, block="bml2")),
        ("beat1:stroke:2", SyncRef("beat1", "stroke", 0.0, stroke=2)),
        ("beat1:stroke:2+0.5", SyncRef("beat1", "stroke", 0.5, stroke=2)),
        ("bml1:beat1:stroke:3-1", SyncRef("beat1", "stroke", -1.0, block="bml1", stroke=3)),
    ],
)
def test_valid_references(text: str, expected: SyncRef) -> None:
    assert parse_syncref(text) == expected


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        (":start", "empty part"),
        ("g1:", "empty part"),
        ("g1::end", "empty part"),
        ("a:b:c:d:e", "more than 4"),
        ("nod1:relax:2", "only 'stroke'"),
        ("bml1:nod1:relax:2", "only 'stroke'"),
        ("gaze1", "names no sync point"),
        ("-2", "before the block start"),
        ("bml1:-1", "before the block start"),
        ("bml1 :1e999", "not a finite time"),
        ("g1:stroke:0", "count from 1"),
        ("a:b:c:x", "stroke number"),
        ("bml1:2+1", "no offset"),
        ("g1:ready 0.5", "whitespace inside a name"),
        # Within the grammar, but beyond a float: refused rather than read as infinity.
        ("1e999", "not a finite time"),
        ("bml1:1e999", "not a finite time"),
        ("g1:end+1e999", "offset that is not finite"),
    ],
)
def test_invalid_references_say_what_is_wrong(text: str, fragment: str) -> None:
    with pytest.raises(SyncRefError) as info:
        parse_syncref(text)
    assert fragment in str(info.value)
    assert repr(text) in str(info.value)


@pytest.mark.parametrize("text", ["nan", "inf", "1_000", "0x10", "", "1.2.3", "- 1", "1e999"])
def test_parse_number_refuses_non_decimal(text: str) -> None:
    with pytest.raises(ValueError, match="offsetAngle") as info:
        parse_number(text, "offsetAngle")
    assert repr(text) in str(info.value)


def test_parse_number_reads_signed_decimals() -> None:
    assert parse_number(" -12.5 ", "x") == -12.5
    assert parse_number("+3", "x") == 3.0
    assert parse_number("2e2", "x") == 200.0


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("g1 : ready", SyncRef("g1", "ready", 0.0)),
        ("bml1 : g1 : end + 1", SyncRef("g1", "end", 1.0, block="bml1")),
        ("beat1 : stroke : 2", SyncRef("beat1", "stroke", 0.0, stroke=2)),
        ("bml1 : 3", SyncRef(None, None, 3.0, block="bml1")),
    ],
)
def test_whitespace_around_a_colon_is_dropped(text: str, expected: SyncRef) -> None:
    assert parse_syncref(text) == expected


@pytest.mark.parametrize("ref", ["g1:ready 0.5", "g1:ready - -0.5"])
def test_whitespace_inside_a_name_breaks_the_grammar(ref: str) -> None:
    block = parse_block(
        '<bml xmlns="http://www.bml-initiative.org/bml/bml-1.0" id="b">'
        f'<gaze id="g1" target="X"/><wait id="w" start="{ref}"/></bml>'
    )
    assert [b.id for b in block.behaviours] == ["g1"]
    [warning] = block.warnings
    assert (warning.type, warning.id) == (PARSING_FAILURE, "b:w")
    assert "whitespace inside a name" in warning.text
