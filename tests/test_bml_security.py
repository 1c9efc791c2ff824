"""Hostile and broken documents: each gives a clear BMLError, never another exception."""

from __future__ import annotations

import pytest

from bml.errors import PARSING_FAILURE, BMLError
from bml.parser import parse_block

NS = 'xmlns="http://www.bml-initiative.org/bml/bml-1.0"'


def error(text, **kw) -> BMLError:
    with pytest.raises(BMLError) as info:
        parse_block(text, **kw)
    assert info.value.type == PARSING_FAILURE
    return info.value


def test_garbage_bytes() -> None:
    err = error(bytes(range(256)) * 4)
    assert "utf-8" in err.message.lower() or "xml" in err.message.lower()


def test_plain_text() -> None:
    err = error("hello, realizer")
    assert "not well-formed XML" in err.message
    assert (err.line, err.column) == (1, 1)


def test_truncated_document_has_line_and_column() -> None:
    err = error(f'<bml {NS} id="b1">\n  <gaze id="g1" target="bluebox"')
    assert "not well-formed XML" in err.message
    assert err.line == 2
    assert err.column is not None
    assert "line 2" in str(err)


def test_billion_laughs_is_refused_before_expansion() -> None:
    lol = '<!ENTITY lol0 "lol">' + "".join(
        f'<!ENTITY lol{i} "{f"&lol{i - 1};" * 10}">' for i in range(1, 10)
    )
    err = error(f'<?xml version="1.0"?><!DOCTYPE bml [{lol}]><bml id="b">&lol9;</bml>')
    assert "DOCTYPE" in err.message


def test_external_entity_is_refused(tmp_path) -> None:
    secret = tmp_path / "secret.txt"
    secret.write_text("TOPSECRET")
    doc = (
        f'<!DOCTYPE bml [<!ENTITY x SYSTEM "file://{secret}">]>'
        f'<bml {NS} id="b"><speech id="s"><text>&x;</text></speech></bml>'
    )
    err = error(doc)
    assert "TOPSECRET" not in str(err)
    assert "DOCTYPE" in err.message


def test_doctype_after_a_comment_is_refused() -> None:
    assert "DOCTYPE" in error('<!-- hi --><!DOCTYPE bml><bml id="b"/>').message


def test_undefined_entity_reference() -> None:
    assert "not well-formed" in error(f'<bml {NS} id="b">&nope;</bml>').message


def test_ten_megabyte_document_is_refused_by_size() -> None:
    doc = f'<bml {NS} id="b"><speech id="s"><text>' + "word " * 2_000_000 + "</text></speech></bml>"
    err = error(doc)
    assert "limit is 1000000 bytes" in err.message


def test_size_cap_counts_bytes_not_characters() -> None:
    doc = f'<bml {NS} id="b"><speech id="s"><text>' + "é" * 600 + "</text></speech></bml>"
    assert parse_block(doc, max_bytes=2000).id == "b"
    assert "limit" in error(doc, max_bytes=1000).message


def test_deep_nesting_is_an_error_not_a_crash() -> None:
    doc = f'<bml {NS} id="b">' + "<x>" * 100_000 + "</x>" * 100_000 + "</bml>"
    err = error(doc, max_bytes=10_000_000)
    assert err.message


def test_two_roots() -> None:
    # Side by side, behaviours are SmartBody's execBML fragments; blocks are not.
    assert "one block per message" in error('<bml id="a"/><bml id="b"/>').message


def test_undeclared_foreign_prefix() -> None:
    err = error('<bml id="b"><bmla:x id="1"/></bml>')
    assert "bmla" in err.message


def test_bad_encoding_declaration() -> None:
    assert "encoding" in error(b'<?xml version="1.0" encoding="klingon"?><bml id="b"/>').message


def test_declared_latin1_bytes_decode() -> None:
    doc = '<?xml version="1.0" encoding="ISO-8859-1"?><bml id="b" characterId="José"/>'
    assert parse_block(doc.encode("latin-1")).character == "José"


def test_str_with_encoding_declaration_parses() -> None:
    assert parse_block('<?xml version="1.0" encoding="UTF-8"?>\n<bml id="b"/>').id == "b"


@pytest.mark.parametrize(
    "doc",
    [
        '<bml id="b">\n<gaze id="g" target="blue\ud800box"/></bml>',
        # UTF-7 decodes "+2AA-" to U+D800: a surrogate can come out of bytes too
        b'<?xml version="1.0" encoding="utf-7"?><bml id="b"><gaze target="blue+2AA-"/></bml>',
    ],
)
def test_a_lone_surrogate_is_refused_saying_where_it_is(doc: str | bytes) -> None:
    err = error(doc)
    text = doc if isinstance(doc, str) else doc.decode("utf-7")
    assert f"character {text.index(chr(0xD800)) + 1} is a lone surrogate U+D800" in err.message
    assert "high-low pair" in err.message


def test_a_surrogate_pair_given_as_two_code_points_is_refused_at_the_first() -> None:
    doc = '<bml id="b"><speech id="s"><text>\ud83d\ude00</text></speech></bml>'
    assert (
        f"character {doc.index(chr(0xD83D)) + 1} is a lone surrogate U+D83D" in error(doc).message
    )


def test_empty_and_whitespace() -> None:
    assert "empty" in error("").message
    assert "empty" in error("   \n ").message


def test_wrong_type() -> None:
    assert "text or bytes" in error(42).message  # type: ignore[arg-type]


def test_bad_block_ids() -> None:
    assert "not usable" in error('<bml id="a:b"/>').message
    ns = 'xmlns="http://www.bml-initiative.org/bml/bml-1.0"'
    assert "not usable" in error(f'<bml {ns} id="  "/>').message


def test_bad_speech_rate_is_a_value_error() -> None:
    with pytest.raises(ValueError, match="speech_rate_wpm"):
        parse_block('<bml id="b"/>', speech_rate_wpm=0)
    with pytest.raises(ValueError, match="speech_rate_wpm"):
        parse_block('<bml id="b"/>', speech_rate_wpm=float("nan"))


def test_huge_values_are_quoted_short_in_warnings() -> None:
    junk = "x" * 100_000
    block = parse_block(
        f'<bml {NS} id="b"><gaze id="g" target="T" influence="{junk}" {junk[:5000]}="1"/>'
        f'<head id="h" lexeme="NOD" start="{junk}:end"/></bml>'
    )
    assert len(block.warnings) == 3
    assert all(len(w.text) < 400 for w in block.warnings)
    assert all("…" in w.text for w in block.warnings)


def test_overlong_ids_are_refused() -> None:
    assert "at most 200" in error(f'<bml id="{"b" * 201}"/>').message
    block = parse_block(f'<bml id="b"><head id="{"h" * 201}" lexeme="NOD"/></bml>')
    assert block.behaviours == [] and "at most 200" in block.warnings[0].text


def test_byte_order_marks() -> None:
    assert parse_block("\ufeff<bml id='a'/>").id == "a"
    assert parse_block(b"\xef\xbb\xbf<bml id='c'/>").id == "c"
    doc = '<?xml version="1.0" encoding="UTF-16"?><bml id="b" characterId="Zoë"/>'
    assert parse_block(doc.encode("utf-16")).character == "Zoë"


def test_a_billion_laughs_after_a_byte_order_mark_is_refused_before_expansion() -> None:
    lol = '<!ENTITY lol0 "lol">' + "".join(
        f'<!ENTITY lol{i} "{f"&lol{i - 1};" * 10}">' for i in range(1, 10)
    )
    with pytest.raises(BMLError) as info:
        parse_block(f'\ufeff<!DOCTYPE bml [{lol}]><bml id="b"><gaze id="g" target="&lol9;"/></bml>')
    assert info.value.type == PARSING_FAILURE
    assert "DOCTYPE and ENTITY declarations are not allowed" in info.value.message
