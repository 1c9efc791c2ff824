"""The JSON frame of a snapshot, shared by the server's stream and the offline renderer.

`frame_dict` builds a frame as Python objects. `frame_json` writes the same text as
`json.dumps(frame_dict(...), separators=(",", ":"))` several times faster for crowds (the figures
are in docs/protocol.md): the names and punctuation of a frame change only when characters or
skeletons do, so they are kept as a template per character subset, and a tick's numbers are all
written at once by numpy into the gaps of the template. Formatting one Python float at a time
was most of the cost of json.dumps.
"""

from __future__ import annotations

import json
from collections.abc import Set
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .snapshot import Snapshot

# Six decimals keep rotations to about 1e-4 degrees and frames a third of full precision's size.
DECIMALS = 6
_SCALE = 10**DECIMALS
# A float64 rounded to six decimals is the double nearest k / 10**6 for an integer k; below 1e9
# k has at most 15 digits, so no shorter decimal maps to that double and repr writes exactly
# the digits of k (without trailing zeros): the digits written here.
_LIMIT = 1e9
# Row d, column i: digit d (ASCII) of i from 0 to 999 written with three digits.
_DIGITS3 = np.array([list(f"{i:03d}".encode()) for i in range(1000)], dtype=np.uint8).T.copy()
# Decimals left of a six-digit fraction once its trailing zeros go (at least one): the larger
# of these two tables' entries for its two halves, e.g. 500000 -> 1, 000250 -> 5, 0 -> 1.
_KEPT = [len(f"{i:03d}".rstrip("0")) for i in range(1000)]
_KEPT_LOW = np.array([3 + k if k else 0 for k in _KEPT], dtype=np.intp)
_KEPT_HIGH = np.array([max(k, 1) for k in _KEPT], dtype=np.intp)
# repr switches to exponent notation below 1e-4 ("5e-05"): the few such values of six decimals
# (k from 1 to 99) are copied from this table, positive ones then negative ones.
_SMALL = 100
_SMALL_TEXT = [repr(k / _SCALE) for k in range(_SMALL)] + [repr(-k / _SCALE) for k in range(_SMALL)]
_SMALL_WIDTH = max(map(len, _SMALL_TEXT))
_SMALL_BYTES = np.array([list(t.encode().ljust(_SMALL_WIDTH)) for t in _SMALL_TEXT], np.uint8)
_SMALL_LEN = np.array([len(t) for t in _SMALL_TEXT], dtype=np.intp)
_COLUMNS = np.arange(_SMALL_WIDTH, dtype=np.intp)
_MINUS, _POINT, _COMMA = ord("-"), ord("."), ord(",")
# Bytes past the end of a number that _Numbers.write may touch: its unused decimals.
_SPILL = DECIMALS - 1
_ROTATION = '],"rotation":['


def frame_dict(snapshot: Snapshot, characters: Set[str] | None = None) -> dict:
    """`{"type":"frame","tick":n,"time":t,"characters":{name:{"position":[x,y,z],
    "rotation":[x,y,z,w],"joints":{joint:[x,y,z,w],...},"channels":{channel:w,...}}}}` in our
    own conventions (glTF: +Y up, +Z forward, meters), every joint's local rotation and every
    face channel's weight (realizer.face); only `characters` when given."""
    out: dict[str, dict] = {}
    names, starts = snapshot.characters, snapshot.starts
    if characters is None:
        rows: list[int] = list(range(len(names)))
        joints, local_starts = snapshot.stacked, starts
    else:  # only the characters asked for are rounded and converted
        rows = [i for i, name in enumerate(names) if name in characters]
        spans = [np.arange(starts[i], starts[i + 1]) for i in rows]
        joints = snapshot.stacked[np.concatenate(spans) if spans else np.zeros(0, np.intp)]
        local_starts = np.concatenate(([0], np.cumsum(np.diff(starts)[rows], dtype=np.intp)))
    # One rounding and one conversion for all their joints: far cheaper than one per character.
    positions = np.round(snapshot.positions[rows], DECIMALS).tolist()
    rotations = np.round(snapshot.rotations[rows], DECIMALS).tolist()
    joint_list = np.round(joints, DECIMALS).tolist()
    channel_list = np.round(snapshot.channels[rows], DECIMALS).tolist()
    bounds = np.asarray(local_starts).tolist()
    for k, i in enumerate(rows):
        out[names[i]] = {
            "position": positions[k],
            "rotation": rotations[k],
            "joints": dict(
                zip(snapshot.joint_names[i], joint_list[bounds[k] : bounds[k + 1]], strict=True)
            ),
            "channels": dict(zip(snapshot.channel_names, channel_list[k], strict=True)),
        }
    return {
        "type": "frame",
        "tick": snapshot.tick,
        "time": round(snapshot.time, DECIMALS),
        "characters": out,
    }


def frame_json(snapshot: Snapshot, characters: frozenset[str] | None = None) -> str:
    """The text `json.dumps(frame_dict(snapshot, characters), separators=(",", ":"))`, byte for
    byte, written from a cached template and numbers formatted in bulk. Frames holding NaN,
    infinities or numbers of 1e9 or more are that json.dumps (none comes from a World)."""
    arrays = (snapshot.positions, snapshot.rotations, snapshot.stacked, snapshot.channels)
    # The world's arrays are float64. Others (float32 ones, whose digits are not those of six
    # decimals; integers, written without ".0") take the reference path.
    if all(a.dtype == np.float64 for a in arrays):
        template = _TEMPLATES.get(snapshot, characters)
        body = template.fill(arrays)
        if body is not None:
            head = (
                f'{{"type":"frame","tick":{json.dumps(snapshot.tick)},'
                f'"time":{json.dumps(round(snapshot.time, DECIMALS))},"characters":{{'
            )
            return head + body + template.tail
    return json.dumps(frame_dict(snapshot, characters), separators=(",", ":"))


@dataclass(frozen=True)
class _Template:
    """The text of the characters of a frame for one subset, around its M numbers: each
    character's position, rotation, joints and face channels, in frame order."""

    names: tuple[str, ...]  # the snapshot's characters, joint and channel names it was built for
    joint_names: tuple[tuple[str, ...], ...]
    channel_names: tuple[str, ...]
    count: int  # M
    takes: tuple[np.ndarray, ...]  # per source array (positions, rotations, stacked,
    # channels), flattened
    slots: tuple[np.ndarray, ...]  # where those values go among the M
    before: np.ndarray  # (M,) bytes of the separators up to the one before number i, inclusive
    separators: np.ndarray  # uint8: those that are not a lone comma, one after the other
    owners: np.ndarray  # (len(separators),) the number each of their bytes precedes
    offsets: np.ndarray  # (len(separators),) where each byte goes (in fill's buf, one byte
    # before the text) if the numbers took none
    tail: str  # after the last number

    def describes(self, snapshot: Snapshot) -> bool:
        """True if built for the names of `snapshot` (fast: a world keeps its name tuples while
        nobody comes or goes, and their items compare by identity first)."""
        return (
            self.names == snapshot.characters
            and self.joint_names == snapshot.joint_names
            and self.channel_names == snapshot.channel_names
        )

    def fill(self, arrays: tuple[np.ndarray, ...]) -> str | None:
        """The text with the numbers of `arrays` written in; None if some cannot be."""
        if not self.count:
            return ""
        values = np.empty(self.count)
        for array, take, at in zip(arrays, self.takes, self.slots, strict=True):
            values[at] = array.reshape(-1).take(take)
        numbers = _Numbers.of(values)
        if numbers is None:
            return None
        lengths = numbers.lengths()
        shift = np.cumsum(lengths)
        total = int(self.before[-1] + shift[-1])
        shift -= lengths  # number bytes before each number
        # The text goes to buf[1 : total + 1]: the byte before a number is at an index >= 0,
        # and past the end there is room for what write() spills and a byte it discards.
        buf = np.empty(total + _SPILL + 2, dtype=np.uint8)
        before = self.before + shift  # in buf: the byte before each number
        numbers.write(buf, before, len(buf) - 1)
        # Then the separators, over the bytes write() left between the numbers; most are a
        # single comma, written by position alone.
        buf[before] = _COMMA
        at = shift.take(self.owners)
        at += self.offsets
        buf[at] = self.separators
        return buf[1 : total + 1].tobytes().decode("ascii")


@dataclass(frozen=True)
class _Numbers:
    """Float64 values as repr writes them, written one byte position at a time for all values:
    numpy is fast along long rows of values, slow along the few bytes of one.

    Value i is an optional minus sign, its integer digits from digit lead[i] of `width`, the
    point and decimals[i] decimals; or, for the `small` ones, their own text in exponent
    notation, as long."""

    width: int
    whole: np.ndarray  # (M,) integer parts
    high: np.ndarray  # (M,) decimals 1 to 3 as a number, 0 to 999
    low: np.ndarray  # (M,) decimals 4 to 6
    negative: np.ndarray  # (M,) bool
    lead: np.ndarray | int  # (M,) first of the `width` integer digits written (0 if width is 1)
    decimals: np.ndarray  # (M,) 1 to 6
    small: np.ndarray  # indices of the values in exponent notation
    small_entry: np.ndarray  # their rows of _SMALL_BYTES

    @classmethod
    def of(cls, values: np.ndarray) -> _Numbers | None:
        """Values as `round(v, 6)` writes them; None if one is not finite or not below 1e9."""
        # k = rint(v 1e6) is the scaled integer of round(v, 6) (numpy rounds so), and its
        # sign that of v: a value rounding to 0 from below is written "-0.0" either way.
        scaled = np.rint(values * _SCALE)
        magnitude = np.abs(scaled)
        top = magnitude.max()
        if not top < _LIMIT * _SCALE:  # also False for NaN
            return None
        negative = np.signbit(values)  # -0.0 is written "-0.0"
        scaled_int = magnitude.astype(np.intp)
        whole = scaled_int // _SCALE
        fraction = scaled_int - whole * _SCALE
        high = fraction // 1000
        low = fraction - high * 1000
        width = len(str(int(top) // _SCALE))
        lead: np.ndarray | int = 0
        if width > 1:
            lead = np.full(len(values), width - 1, dtype=np.intp)
            for power in range(1, width):
                lead -= whole >= 10**power
        decimals = np.maximum(_KEPT_LOW.take(low), _KEPT_HIGH.take(high))
        small = np.flatnonzero((scaled_int - 1).view(np.uintp) < _SMALL - 1)  # 1 <= k < 100
        entry = scaled_int[small] + _SMALL * negative[small]
        if len(small):
            # Laid out as a number written the usual way, of their text's length, then
            # overwritten with that text.
            size = _SMALL_LEN[entry]
            negative[small] = False
            first = np.maximum(0, width + 2 - size)
            if width > 1:
                lead[small] = first  # type: ignore[index]
            decimals[small] = size - (width - first) - 1
        return cls(width, whole, high, low, negative, lead, decimals, small, entry)

    def lengths(self) -> np.ndarray:
        """Bytes of each number."""
        return self.negative + (self.width + 1 - self.lead) + self.decimals

    def write(self, out: np.ndarray, before: np.ndarray, trash: int) -> None:
        """Writes number i at out[before[i] + 1 : before[i] + 1 + lengths()[i]].

        Between the numbers it leaves other bytes: at before[i], and up to `_SPILL` bytes past
        the end of each number (the decimals a number does not use are written too, then
        overwritten by the later writes below). The caller writes the separators afterwards,
        over them: each is at least one byte and each number at least three (0.0), so these
        bytes reach no further than the next separator's first byte. Bytes written to
        out[trash] are for no one."""
        sign = before + self.negative  # the byte before the first digit
        digit = sign - self.lead  # + 1 + c: integer digit c of `width`
        # An unused decimal j of a number lands past its end: on the next separator, on the
        # next number's sign, digits or point (all written after the decimals) or on its
        # decimal j' < j. Writing the decimals from the last one down lets each number's own
        # come last.
        for j in range(DECIMALS - 1, -1, -1):
            half = self.low if j >= 3 else self.high
            out[self.width + 2 + j :][digit] = _DIGITS3[j % 3].take(half)
        out[self.width + 1 :][digit] = _POINT
        out[sign] = _MINUS  # a separator's byte when the number is not negative
        groups = -(-self.width // 3)
        for c in range(self.width):
            g, d = divmod(3 * groups - self.width + c, 3)
            group = self.whole // 1000 ** (groups - 1 - g)
            if g:
                group = group - group // 1000 * 1000
            at = digit
            if c < self.width - 1:  # leading zeros are not written
                at = _or_trash(digit.copy(), self.lead <= c, trash - 1 - c)
            out[1 + c :][at] = _DIGITS3[d].take(group)
        if len(self.small):
            size = _SMALL_LEN[self.small_entry]
            at = before[self.small] + 1 + _COLUMNS[:, None]
            _or_trash(at, size > _COLUMNS[:, None], trash)
            out[at] = _SMALL_BYTES[self.small_entry].T


def _or_trash(at: np.ndarray, keep: np.ndarray, trash: int) -> np.ndarray:
    """`at` where `keep`, else `trash`, in place (arithmetic: faster than np.where here)."""
    at -= trash
    at *= keep
    at += trash
    return at


class _TemplateCache:
    """Templates by character subset, each for the names (characters, joints) it was built for.

    A world keeps its name tuples while nobody comes or goes, so the check is cheap. Templates
    of other names are dropped when one is rebuilt: they describe a world that has changed."""

    MAX_SUBSETS = 512  # distinct subscriptions of one world; past this, start over

    def __init__(self) -> None:
        self._by_subset: dict[frozenset[str] | None, _Template] = {}

    def get(self, snapshot: Snapshot, characters: frozenset[str] | None) -> _Template:
        template = self._by_subset.get(characters)
        if template is not None and template.describes(snapshot):
            return template
        if template is not None or len(self._by_subset) >= self.MAX_SUBSETS:
            self._by_subset.clear()
        template = self._by_subset[characters] = _build(snapshot, characters)
        return template


_TEMPLATES = _TemplateCache()


@lru_cache(maxsize=64)
def _joint_separators(joint_names: tuple[str, ...]) -> tuple[str, np.ndarray]:
    """The separators before the first number of each joint of a skeleton, joined, and their
    lengths (the other numbers of a joint follow a lone comma)."""
    pieces = [
        ("]," if j else '],"joints":{') + json.dumps(name) + ":["
        for j, name in enumerate(joint_names)
    ]
    return "".join(pieces), np.array([len(p) for p in pieces], dtype=np.intp)


@lru_cache(maxsize=8)
def _channel_separators(channel_names: tuple[str, ...], joints: bool) -> tuple[str, np.ndarray]:
    """The separators before each channel's number, after a character's joints (`joints`:
    it has some, so its joints object is open), joined, and their lengths."""
    opening = ']},"channels":{' if joints else '],"joints":{},"channels":{'
    pieces = [
        (opening if c == 0 else ",") + json.dumps(name) + ":"
        for c, name in enumerate(channel_names)
    ]
    return "".join(pieces), np.array([len(p) for p in pieces], dtype=np.intp)


def _closing(joints: bool, channels: bool) -> str:
    """What follows a character's last number, and the comma after it."""
    if channels:
        return "}},"
    return (']},"channels":{}},') if joints else '],"joints":{},"channels":{}},'


def _build(snapshot: Snapshot, characters: frozenset[str] | None) -> _Template:
    names, starts = snapshot.characters, np.asarray(snapshot.starts, dtype=np.intp)
    rows = np.array(
        [i for i, name in enumerate(names) if characters is None or name in characters],
        dtype=np.intp,
    )
    counts = np.diff(starts)[rows]  # joints per character
    n_channels = len(snapshot.channel_names)
    sizes = 7 + 4 * counts + n_channels  # numbers: position, rotation, joints, channels
    base = np.cumsum(sizes) - sizes
    joints = 4 * counts
    within = np.arange(int(joints.sum())) - np.repeat(np.cumsum(joints) - joints, joints)
    # Every number follows a lone comma but a character's first, its rotation's first and
    # each joint's first.
    joint_firsts = np.repeat(base + 7, counts) + 4 * (
        np.arange(int(counts.sum())) - np.repeat(np.cumsum(counts) - counts, counts)
    )
    # Every channel's number follows its name.
    channel_slots = (base + 7 + 4 * counts)[:, None] + np.arange(n_channels)
    texts: list[str] = []
    firsts: list[int] = []
    joint_lengths: list[np.ndarray] = []
    channel_lengths: list[np.ndarray] = []
    closing = ""
    for i in rows.tolist():
        opening = f'{closing}{json.dumps(names[i])}:{{"position":['
        joint_text, lengths_of_joints = _joint_separators(snapshot.joint_names[i])
        has_joints = bool(snapshot.joint_names[i])
        channel_text, lengths_of_channels = _channel_separators(snapshot.channel_names, has_joints)
        texts += [opening, _ROTATION, joint_text, channel_text]
        firsts.append(len(opening))
        joint_lengths.append(lengths_of_joints)
        channel_lengths.append(lengths_of_channels)
        closing = _closing(has_joints, n_channels > 0)
    lengths = np.ones(int(sizes.sum()), dtype=np.intp)
    lengths[base] = firsts
    lengths[base + 3] = len(_ROTATION)
    lengths[joint_firsts] = np.concatenate(joint_lengths) if joint_lengths else []
    lengths[channel_slots.reshape(-1)] = np.concatenate(channel_lengths) if channel_lengths else []
    before = np.cumsum(lengths)
    # Commas are written by fill() from the numbers' positions; the other separators byte by
    # byte, in the order of `texts`.
    kept = np.sort(np.concatenate((base, base + 3, joint_firsts, channel_slots.reshape(-1))))
    kept_lengths = lengths[kept]
    starts_of_kept = np.repeat(before[kept] - kept_lengths, kept_lengths)
    text = "".join(texts).encode("ascii")
    offsets = np.arange(len(text)) - np.repeat(np.cumsum(kept_lengths) - kept_lengths, kept_lengths)
    offsets += starts_of_kept + 1
    return _Template(
        names=snapshot.characters,
        joint_names=snapshot.joint_names,
        channel_names=snapshot.channel_names,
        count=len(lengths),
        takes=(
            (3 * rows[:, None] + np.arange(3)).reshape(-1),
            (4 * rows[:, None] + np.arange(4)).reshape(-1),
            np.repeat(4 * starts[rows], joints) + within,
            (n_channels * rows[:, None] + np.arange(n_channels)).reshape(-1),
        ),
        slots=(
            (base[:, None] + np.arange(3)).reshape(-1),
            (base[:, None] + 3 + np.arange(4)).reshape(-1),
            np.repeat(base + 7, joints) + within,
            channel_slots.reshape(-1),
        ),
        separators=np.frombuffer(text, dtype=np.uint8),
        owners=np.repeat(kept, kept_lengths),
        offsets=offsets,
        before=before,
        tail=closing[:-1] + "}}",
    )
