"""The BML 1.0 sync-reference grammar (OpenBMLParser SyncRef.java):

    [bmlId:]offset
    [bmlId:]behaviour:sync [ws* (+|-) ws* offset]
    [bmlId:]behaviour:stroke:N [ws* (+|-) ws* offset]

A bare number is block-local seconds; "" means the block start.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from bml.quote import quote

_NUMBER = r"(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?"
_NUMBER_RE = re.compile(rf"^[+-]?{_NUMBER}$")
_OFFSET_RE = re.compile(rf"^(?P<ref>.*?)\s*(?P<sign>[+-])\s*(?P<offset>{_NUMBER})$", re.DOTALL)
_INT_RE = re.compile(r"^\d+$")
_BLOCK_TIME_RE = re.compile(rf"^(?P<block>[^:\s]+):\s*(?P<time>[+-]?{_NUMBER})$")
_GRAMMAR = "a time in seconds or 'behaviour:sync' with an optional '+ seconds' or '- seconds'"


class SyncRefError(ValueError):
    """A sync reference that does not follow the grammar; the message quotes it."""


@dataclass(frozen=True)
class SyncRef:
    """A parsed sync reference.

    `behaviour` is None for an absolute time, which is then `offset` seconds after the block
    start. `block` is the block id when the reference named one. `stroke` is the stroke
    repetition N of `behaviour:stroke:N` (None otherwise).
    """

    behaviour: str | None
    sync: str | None
    offset: float = 0.0
    block: str | None = None
    stroke: int | None = None


def parse_number(text: str, what: str) -> float:
    """A finite decimal number (no 'nan', 'inf', '1_000'); ValueError naming `what`."""
    stripped = text.strip()
    if not _NUMBER_RE.match(stripped):
        raise ValueError(f"{what} must be a number, got {quote(text)}")
    value = float(stripped)
    if not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number, got {quote(text)}")
    return value


def parse_syncref(text: str, *, negative: bool = False) -> SyncRef:
    """Parse one sync reference; SyncRefError saying what is wrong and what was expected.

    `negative` lets a bare negative number through (as a negative offset from the block start)
    for the caller to deal with; otherwise it is an error."""
    stripped = text.strip()
    if stripped == "":
        return SyncRef(None, None, 0.0)
    if negative and _NUMBER_RE.match(stripped) and stripped.startswith("-"):
        value = float(stripped)
        if math.isfinite(value):
            return SyncRef(None, None, value)
    if _NUMBER_RE.match(stripped):
        return SyncRef(None, None, _absolute(stripped, text))
    block_time = _BLOCK_TIME_RE.match(stripped)
    if block_time:
        return SyncRef(
            None, None, _absolute(block_time.group("time"), text), block_time.group("block")
        )
    ref, offset = stripped, 0.0
    match = _OFFSET_RE.match(stripped)
    if match and match.group("ref").strip():
        ref = match.group("ref").strip()
        offset = float(match.group("offset")) * (-1.0 if match.group("sign") == "-" else 1.0)
        if not math.isfinite(offset):
            raise SyncRefError(f"sync reference {quote(text)} has an offset that is not finite")
    # Whitespace around ':' is dropped, as OpenBMLParser trims each part; ids and sync names
    # hold none, so whitespace left inside a part is a missing ':' or '+'/'-'.
    parts = [p.strip() for p in ref.split(":")]
    if any(not p for p in parts):
        raise SyncRefError(f"sync reference {quote(text)} has an empty part; expected {_GRAMMAR}")
    if any(len(p.split()) > 1 for p in parts):
        raise SyncRefError(
            f"sync reference {quote(text)} has whitespace inside a name; expected {_GRAMMAR}"
        )
    if len(parts) > 4:
        raise SyncRefError(
            f"sync reference {quote(text)} has more than 4 ':' parts; expected {_GRAMMAR}"
        )
    if len(parts) == 1:
        raise SyncRefError(f"sync reference {quote(text)} names no sync point; expected {_GRAMMAR}")
    if len(parts) == 2:
        if _NUMBER_RE.match(parts[1]):
            if offset:
                raise SyncRefError(
                    f"sync reference {quote(text)}: an absolute time takes no offset"
                )
            return SyncRef(None, None, _absolute(parts[1], text), block=parts[0])
        return SyncRef(parts[0], parts[1], offset)
    if len(parts) == 3:
        if _INT_RE.match(parts[2]):
            return SyncRef(parts[0], parts[1], offset, stroke=_stroke(parts[1], parts[2], text))
        return SyncRef(parts[1], parts[2], offset, block=parts[0])
    if not _INT_RE.match(parts[3]):
        raise SyncRefError(
            f"sync reference {quote(text)}: a fourth part must be a stroke number "
            "(bml1:beat1:stroke:2)"
        )
    return SyncRef(
        parts[1], parts[2], offset, block=parts[0], stroke=_stroke(parts[2], parts[3], text)
    )


def _absolute(number: str, text: str) -> float:
    value = float(number)
    if not math.isfinite(value):
        raise SyncRefError(f"sync reference {quote(text)} is not a finite time")
    if value < 0:
        raise SyncRefError(
            f"sync reference {quote(text)} is before the block start; times are >= 0"
        )
    return value


def _stroke(sync: str, number: str, text: str) -> int:
    if sync != "stroke":
        raise SyncRefError(
            f"sync reference {quote(text)}: only 'stroke' takes a repetition number "
            "(beat1:stroke:2)"
        )
    value = int(number)
    if value < 1:
        raise SyncRefError(f"sync reference {quote(text)}: stroke repetitions count from 1")
    return value
