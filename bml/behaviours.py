"""Behaviour elements as Drafts: what each kind is, its sync points and default timing."""

from __future__ import annotations

import itertools
import math
import re
import typing
from collections.abc import Callable
from dataclasses import dataclass

from lxml import etree

from bml.attrs import Attrs, Warn
from bml.errors import (
    BEHAVIOR_TYPE_NOT_SUPPORTED,
    CANNOT_CREATE_BEHAVIOR,
    CUSTOM_BEHAVIOUR_NOT_SUPPORTED,
    PARSING_FAILURE,
)
from bml.gazespec import read_gaze
from bml.names import (
    CORE_EXTENSIONS_NS,
    CORE_NAMESPACES,
    SBM_NS_PREFIX,
    element_namespace,
    local_name,
    usable_id,
)
from bml.plan import FaceAction, FaceSpec, GazeSpec, HeadSpec, SaccadeSpec, SpeechSpec
from bml.quote import quote
from bml.schedule import Draft, sync_named
from bml.syncref import SyncRef, SyncRefError, parse_number, parse_syncref
from bml.timing import (
    BLINK_SEGMENTS_S,
    FACE_ATTACK_S,
    FACE_DECAY_S,
    FACE_HOLD_S,
    GAZE_HOLD_S,
    HEAD_CYCLE_S,
    OTHER_DURATION_S,
    SACCADE_MODE_S,
    SACCADE_S,
    Segment,
    fraction_segments,
    head_segments,
    head_syncs,
    predicted_shift_s,
    seconds_per_word,
)

# Default sync points of the behaviours we only schedule (BMLRealizerTester DefaultSyncPoints).
_STROKED = ("start", "ready", "strokeStart", "stroke", "strokeEnd", "relax", "end")
_FACE_SYNCS = ("start", "attackPeak", "relax", "end")
_OTHER_SYNCS = {
    "gesture": _STROKED,
    "pointing": _STROKED,
    "posture": ("start", "ready", "relax", "end"),
}
# FACS action units performed, as face actions (bml.plan.FaceAction).
_FACS = {
    1: "AU1",
    2: "AU2",
    4: "LOWER_BROWS",
    5: "WIDEN_EYES",
    7: "AU7",
    43: "CLOSE_EYES",
    45: "BLINK",
}
# faceLexeme lexemes performed: BML 1.0's core eye-region ones, and BLINK (the face actions
# that are no bare FACS unit).
_LEXEMES = tuple(a for a in typing.get_args(FaceAction) if not a.startswith("AU"))
_GAZE_SYNCS = ("start", "ready", "relax", "end")
_MAX_REPETITION = 100
_WORD = re.compile(r"\w[\w'’-]*")


def read_behaviour(
    element: etree._Element,
    beh_id: str,
    *,
    words_per_minute: float,
    warn: Warn,
    standard: bool = True,
) -> Draft | None:
    """A Draft for one behaviour element, or None when it cannot be scheduled at all (after a
    warning). Unsupported behaviours give a warning and a Draft with supported=False.

    `standard` is False for a document outside the BML 1.0 namespace (Greta, SmartBody): a
    negative time then means the block start, with a warning, instead of dropping the
    behaviour.

    What depends on the block's constraints is left to `settle`, once they are read.
    """
    tag = local_name(element.tag)
    ns = element_namespace(element.tag)
    performed = tag in _READERS and (
        ns in CORE_NAMESPACES or (ns == CORE_EXTENSIONS_NS and tag == "faceFacs")
    )
    if not performed:
        return _unsupported(element, beh_id, ns, tag, warn, standard)
    attrs = Attrs(element, f"<{tag} id={quote(beh_id)}>", warn)
    # NVBG writes a priority on every behaviour; SmartBody reads it nowhere, nor do we.
    attrs.ignore("id", "priority")
    draft = _READERS[tag](element, beh_id, attrs, _Context(words_per_minute, warn))
    if draft is None:
        return None
    refs = _sync_refs(attrs, draft.syncs, standard)
    if refs is None:
        return None
    draft.refs = refs
    attrs.finish()
    return draft


def settle(draft: Draft, *, pinned: set[str], bounded: set[str], smartbody: bool) -> None:
    """Complete `draft` from the sync points the block names, by attribute or by constraint.

    `pinned` are the sync points given a time (an attribute or a <synchronize>), `bounded` those
    a <before>/<after> names. A SmartBody-dialect gaze whose relax and end are named nowhere
    persists, as SmartBody gazes do until replaced. A speech pinned at start and end is
    stretched to that span: without audio its text timing is only an estimate.
    """
    if draft.kind == "gaze":
        assert isinstance(draft.spec, GazeSpec)
        if smartbody and not {"relax", "end"} & (pinned | bounded):
            draft.spec = draft.spec.model_copy(update={"permanent": True})
        draft.segments = _gaze_segments(draft.spec)
    elif draft.kind == "speech" and {"start", "end"} <= pinned:
        offsets = [0.0] + [draft.rigid[s] for s in draft.syncs[1:]]
        draft.segments = [Segment(max(b - a, 0.0)) for a, b in itertools.pairwise(offsets)]
        draft.rigid = {}


def _unsupported(
    element: etree._Element, beh_id: str, ns: str, tag: str, warn: Warn, standard: bool
) -> Draft | None:
    """A Draft that only lets references to the behaviour resolve, after one warning: the
    element is not performed, so its attributes are not warned about one by one, and a bad sync
    reference only adds to that warning why the element is dropped."""
    what = f"<{_shown_name(ns, tag)} id={quote(beh_id)}>"
    problems: list[str] = []
    attrs = Attrs(element, what, lambda _type, text: problems.append(text))
    syncs = _OTHER_SYNCS.get(tag, ("start", "end"))
    refs = _sync_refs(attrs, syncs, standard)
    custom = ns not in CORE_NAMESPACES
    text = f"{what}: this realizer does not perform these behaviours; the rest of the block runs"
    warn(
        CUSTOM_BEHAVIOUR_NOT_SUPPORTED if custom else BEHAVIOR_TYPE_NOT_SUPPORTED,
        "; ".join([text, *problems]),
    )
    if refs is None:
        return None
    draft = Draft(beh_id, "other", syncs, fraction_segments(syncs, OTHER_DURATION_S), refs=refs)
    draft.supported = False
    return draft


def _shown_name(ns: str, tag: str) -> str:
    if ns in CORE_NAMESPACES:
        return tag
    if ns.startswith(SBM_NS_PREFIX):
        return f"sbm:{tag}"
    return quote(f"{{{ns}}}{tag}", 120)[1:-1]


@dataclass(frozen=True)
class _Context:
    words_per_minute: float
    warn: Warn


def _sync_refs(
    attrs: Attrs, syncs: tuple[str, ...], standard: bool = True
) -> dict[str, SyncRef] | None:
    """The sync references among the attributes, by the sync point each spells (`sync_named`);
    None, after a warning, when one breaks the grammar. An attribute the behaviour's reader
    consumed (a speech's sound `ref`) is not a sync point, whatever its name. Outside BML 1.0
    (`standard` False) a negative time is the block start: Greta computes times that fall
    before it, and plays them from the start."""
    spellings: dict[str, list[str]] = {}
    for name in attrs.values:
        sync = None if name in attrs.used else sync_named(syncs, name)
        if sync is not None:
            spellings.setdefault(sync, []).append(name)
    refs: dict[str, SyncRef] = {}
    for sync, names in spellings.items():
        attrs.ignore(*names)
        # BML 1.0's own spelling wins over a dialect's; otherwise the first one given.
        name = sync if sync in names else names[0]
        for other in names:
            if other != name:
                attrs.warn(
                    PARSING_FAILURE,
                    f"{attrs.what}: {other} and {name} both give sync point {sync}; "
                    f"{other} is ignored",
                )
        try:
            ref = parse_syncref(attrs.values[name], negative=not standard)
        except SyncRefError as exc:
            attrs.warn(PARSING_FAILURE, f"{attrs.what}: {name}: {exc}; the behaviour is dropped")
            return None
        if ref.behaviour is None and ref.offset < 0:
            attrs.warn(
                PARSING_FAILURE,
                f"{attrs.what}: {name}={quote(attrs.values[name])} is before the block start; "
                "read as 0 (the block start), as outside the BML 1.0 namespace times are "
                "clamped there",
            )
            ref = SyncRef(None, None, 0.0, ref.block)
        refs[sync] = ref
    return refs


def _gaze(element: etree._Element, beh_id: str, attrs: Attrs, ctx: _Context) -> Draft | None:
    # Temporary until `settle` knows whether the block names its relax or end anywhere; the
    # segments depend on that, so `settle` builds them.
    spec = read_gaze(element, attrs, permanent=False, warn=ctx.warn)
    if spec is None:
        return None
    return Draft(beh_id, "gaze", _GAZE_SYNCS, [], output=_GAZE_SYNCS, spec=spec)


def _gaze_segments(spec: GazeSpec) -> list[Segment]:
    """A permanent gaze has nothing to hold or return from: its relax and end are its ready."""
    shift = _shift_time(spec)
    hold, back = (0.0, 0.0) if spec.permanent else (GAZE_HOLD_S, shift)
    return [Segment(shift, elastic=False), Segment(hold), Segment(back, elastic=False)]


def _gaze_shift(element: etree._Element, beh_id: str, attrs: Attrs, ctx: _Context) -> Draft | None:
    spec = read_gaze(element, attrs, permanent=True, warn=ctx.warn)
    if spec is None:
        return None
    syncs = ("start", "end")
    segments = [Segment(_shift_time(spec), elastic=False)]
    return Draft(beh_id, "gazeShift", syncs, segments, output=syncs, spec=spec)


def _shift_time(spec: GazeSpec) -> float:
    return predicted_shift_s(
        eyes_only=spec.low == "EYES",
        head_speed=spec.head_speed,
        eye_speed=spec.eye_speed,
        time_hint=spec.time_hint,
    )


def _head(element: etree._Element, beh_id: str, attrs: Attrs, ctx: _Context) -> Draft | None:
    raw = attrs.text("lexeme")
    if raw is None:
        raw = attrs.text("type")
    else:
        attrs.ignore("type")
    lexeme = (raw or "").strip().upper()
    if lexeme not in ("NOD", "SHAKE", "TILT"):
        ctx.warn(
            CANNOT_CREATE_BEHAVIOR,
            f"{attrs.what}: lexeme={quote(raw)} is not supported; expected NOD, SHAKE or TILT; "
            "the behaviour is dropped",
        )
        return None
    repetition, cycle = 1, None
    if attrs.has("repetition"):
        rep = attrs.number("repetition", minimum=1, maximum=_MAX_REPETITION)
        if rep is not None and rep != int(rep):
            attrs.bad(
                "repetition", attrs.values["repetition"], "a whole number of repetitions", "1"
            )
        elif rep is not None:
            repetition = int(rep)
        attrs.ignore("repeats")
    else:
        repetition, cycle = _smartbody_repeats(lexeme, attrs)
    attrs.ignore("repeats", "repetition", "velocity")
    amount = attrs.number("amount", minimum=0.0, maximum=1.0)
    spec = HeadSpec(lexeme=lexeme, repetition=repetition, amount=0.5 if amount is None else amount)
    syncs = head_syncs(repetition)
    output = tuple(s for s in syncs if not s.startswith("stroke:"))
    segments = head_segments(lexeme, repetition, cycle)
    return Draft(beh_id, "head", syncs, segments, output=output, spec=spec)


def _smartbody_repeats(lexeme: str, attrs: Attrs) -> tuple[int, float | None]:
    """(repetitions, cycle s or None for the lexeme's) from SmartBody's `repeats` and
    `velocity`: SmartBody's nod lasts repeats / velocity seconds (bml_head.cpp: velocity is
    cycles per second) and NVBG writes half nods (`repeats="0.5"`). The realizer's movements
    are whole cycles, so a fraction becomes the next whole number of cycles in the same span:
    a half nod is one quick nod."""
    repeats = attrs.number("repeats", positive=True, maximum=_MAX_REPETITION)
    velocity = attrs.number("velocity", positive=True, maximum=100.0)
    if repeats is None and velocity is None:
        return 1, None
    count = 1.0 if repeats is None else repeats
    repetition = max(1, math.ceil(count - 1e-9))
    cycle = HEAD_CYCLE_S[lexeme] if velocity is None else 1.0 / velocity
    if velocity is None and count == repetition:
        return repetition, None
    return repetition, cycle * count / repetition


def _speech(element: etree._Element, beh_id: str, attrs: Attrs, ctx: _Context) -> Draft | None:
    # SmartBody's speech carries a sound reference and a MIME type; timing comes from the text.
    attrs.ignore("ref", "type")
    text_el = next(
        (c for c in element if isinstance(c.tag, str) and local_name(c.tag) == "text"), element
    )
    clock = _SpeechClock(seconds_per_word(ctx.words_per_minute), attrs.what, ctx.warn)
    clock.walk(text_el)
    end = max(clock.t, clock.per_word if not clock.word_count else 0.0)
    syncs = ("start", *clock.marks, "end")
    spec = SpeechSpec(text=" ".join("".join(clock.pieces).split()), marks=clock.marks)
    segments = [Segment(0.0) for _ in syncs[1:]]
    rigid = {**clock.marks, "end": end}
    return Draft(beh_id, "speech", syncs, segments, rigid=rigid, output=syncs, spec=spec)


class _SpeechClock:
    """Walks speech text: each word takes `per_word` seconds; marks get the time they sit at."""

    def __init__(self, per_word: float, what: str, warn: Warn) -> None:
        self.per_word = per_word
        self.what = what
        self.warn = warn
        self.t = 0.0
        self.word_count = 0
        self.pieces: list[str] = []  # the text as written, punctuation included
        self.marks: dict[str, float] = {}

    def walk(self, el: etree._Element) -> None:
        self._words(el.text)
        for child in el:
            if isinstance(child.tag, str):
                name = local_name(child.tag)
                # BML 1.0's <sync id>, SSML's <mark name> (SmartBody), Greta's <tm id>.
                if name in ("sync", "mark", "tm"):
                    self._mark(child, name)
                elif name == "break":
                    self._pause(child)
                elif name == "description":
                    pass  # Greta's and SmartBody's alternative forms (a phoneme file), not words
                else:
                    self.walk(child)
            self._words(child.tail)

    def _words(self, text: str | None) -> None:
        self.pieces.append(text or "")
        count = len(_WORD.findall(text or ""))
        self.word_count += count
        self.t += count * self.per_word

    def _pause(self, el: etree._Element) -> None:
        # SSML <break time="500ms"/> (or "0.5s"); a break with only a strength adds nothing.
        raw = el.get("time")
        if raw is None:
            return
        text = raw.strip().lower()
        scale, number = (0.001, text[:-2]) if text.endswith("ms") else (1.0, text.rstrip("s"))
        try:
            value = parse_number(number, "time") * scale
        except ValueError:
            value = -1.0
        if not 0.0 <= value <= 60.0:
            self.warn(
                PARSING_FAILURE,
                f"{self.what}: <break time={quote(raw)}> is not valid; expected e.g. '500ms' or "
                "'0.5s' (at most 60 s); no pause",
            )
            return
        self.t += value

    def _mark(self, el: etree._Element, name: str) -> None:
        mark_id = (el.get("name") if name == "mark" else el.get("id")) or el.get("id")
        if not usable_id(mark_id or "") or mark_id in ("start", "end") or mark_id in self.marks:
            self.warn(
                PARSING_FAILURE,
                f"{self.what}: <{name}> needs a unique id other than start/end, without ':' or "
                f"spaces, got {quote(mark_id)}; ignored",
            )
            return
        raw_time = el.get("time")
        if raw_time is not None:
            try:
                given = parse_number(raw_time, "time")
            except ValueError:
                given = -1.0
            if given < 0:
                self.warn(
                    PARSING_FAILURE,
                    f"{self.what}: <{name} id={quote(mark_id)}> time={quote(raw_time)} is not "
                    "valid; expected seconds >= 0 from the speech start; using the time from the "
                    "text",
                )
            else:
                self.t = given
        self.marks[mark_id] = self.t


def _wait(element: etree._Element, beh_id: str, attrs: Attrs, ctx: _Context) -> Draft | None:
    duration = attrs.number("duration", minimum=0.0)
    syncs = ("start", "end")
    rigid = {} if duration is None else {"end": duration}
    return Draft(beh_id, "wait", syncs, [Segment(0.0)], rigid=rigid, output=syncs, spec=None)


def _saccade(element: etree._Element, beh_id: str, attrs: Attrs, ctx: _Context) -> Draft | None:
    raw = attrs.text("mode")
    mode = None
    if raw is not None:
        mode = raw.strip().upper()
        if mode not in ("TALK", "LISTEN", "THINK"):
            attrs.bad("mode", raw, "TALK, LISTEN or THINK", "the realizer's default")
            mode = None
    syncs = ("start", "end")
    length = SACCADE_MODE_S if mode is not None else SACCADE_S
    spec = SaccadeSpec(mode=mode)
    return Draft(beh_id, "saccade", syncs, [Segment(length)], output=syncs, spec=spec)


def _face_lexeme(element: etree._Element, beh_id: str, attrs: Attrs, ctx: _Context) -> Draft | None:
    raw = attrs.text("lexeme")
    lexeme = (raw or "").strip().upper()
    if lexeme not in _LEXEMES:
        ctx.warn(
            CANNOT_CREATE_BEHAVIOR,
            f"{attrs.what}: lexeme={quote(raw)} is not supported; expected one of "
            f"{', '.join(_LEXEMES)}; the behaviour is dropped",
        )
        return None
    # BML 1.0's amount defaults to 0.5; a blink closes the lids unless told otherwise.
    return _face_draft(beh_id, lexeme, attrs, default_amount=1.0 if lexeme == "BLINK" else 0.5)


def _face(element: etree._Element, beh_id: str, attrs: Attrs, ctx: _Context) -> Draft | None:
    """SmartBody's and BML's draft `<face type="facs" au=".."/>`; `<face lexeme=".."/>` (any
    other type) is a faceLexeme."""
    kind = (attrs.text("type") or "").strip().lower()
    if kind == "facs":
        return _face_facs(element, beh_id, attrs, ctx)
    return _face_lexeme(element, beh_id, attrs, ctx)


def _face_facs(element: etree._Element, beh_id: str, attrs: Attrs, ctx: _Context) -> Draft | None:
    raw = attrs.text("au")
    try:
        au = parse_number(raw or "", "au")
    except ValueError:
        au = -1.0
    if au not in _FACS:
        known = ", ".join(str(k) for k in _FACS)
        ctx.warn(
            CANNOT_CREATE_BEHAVIOR,
            f"{attrs.what}: au={quote(raw)} is not supported; expected one of {known}; "
            "the behaviour is dropped",
        )
        return None
    return _face_draft(beh_id, _FACS[int(au)], attrs, default_amount=1.0)


def _blink(element: etree._Element, beh_id: str, attrs: Attrs, ctx: _Context) -> Draft | None:
    """`<blink/>`, the forced blink of the SignON realizer."""
    return _face_draft(beh_id, "BLINK", attrs, default_amount=1.0)


def _face_draft(beh_id: str, action: str, attrs: Attrs, *, default_amount: float) -> Draft:
    """A face action's draft: its amount and side, the four face sync points (SmartBody's
    `ready` read as `attackPeak`) and their default timing: a blink's kinematics for BLINK."""
    if attrs.has("ready") and not attrs.has("attackPeak"):
        attrs.values["attackPeak"] = attrs.values.pop("ready")
    amount = attrs.number("amount", minimum=0.0, maximum=1.0)
    side = "BOTH"
    raw = attrs.text("side")
    if raw is not None:
        side = raw.strip().upper()
        if side not in ("BOTH", "LEFT", "RIGHT"):
            attrs.bad("side", raw, "BOTH, LEFT or RIGHT", "BOTH")
            side = "BOTH"
    spec = FaceSpec(action=action, amount=default_amount if amount is None else amount, side=side)
    lengths = BLINK_SEGMENTS_S if action == "BLINK" else (FACE_ATTACK_S, FACE_HOLD_S, FACE_DECAY_S)
    segments = [
        Segment(lengths[0], elastic=False),
        Segment(lengths[1]),
        Segment(lengths[2], elastic=False),
    ]
    return Draft(beh_id, "face", _FACE_SYNCS, segments, output=_FACE_SYNCS, spec=spec)


_READERS: dict[str, Callable[[etree._Element, str, Attrs, _Context], Draft | None]] = {
    "gaze": _gaze,
    "gazeShift": _gaze_shift,
    "head": _head,
    "speech": _speech,
    "wait": _wait,
    "saccade": _saccade,
    "faceLexeme": _face_lexeme,
    "face": _face,
    "faceFacs": _face_facs,
    "blink": _blink,
}

# Elements that are behaviours, performed or not: what a document may hold on its own (a bare
# behaviour or SmartBody's execBML fragments). BML 1.0's core behaviours, SmartBody's
# saccade, the SignON blink.
BEHAVIOUR_TAGS = frozenset(
    {
        *_READERS,
        *_OTHER_SYNCS,
        "postureShift",
        "locomotion",
        "headDirectionShift",
        "faceShift",
    }
)
