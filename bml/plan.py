"""The scheduled plan of one BML block, handed to the realizer (pydantic v2, frozen).

Times are block-local seconds, angles degrees, speeds deg/s. Gaze keys are named as strings
("BACK" .. "EYES", bottom to top); the realizer maps them onto gaze.keys.Key.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

KeyName = Literal["BACK", "CHEST", "NECK", "HEAD", "EYES"]
KEY_ORDER: tuple[KeyName, ...] = ("BACK", "CHEST", "NECK", "HEAD", "EYES")

BehaviourKind = Literal["gaze", "gazeShift", "head", "speech", "wait", "saccade", "face"]

# The face actions the realizer performs: the BML 1.0 core eye-region faceLexemes, a blink, and
# the FACS action units without a core lexeme (AU1 inner brow raiser, AU2 outer brow raiser,
# AU7 lid tightener).
FaceAction = Literal[
    "WIDEN_EYES",
    "CLOSE_EYES",
    "RAISE_BROWS",
    "RAISE_LEFT_BROW",
    "RAISE_RIGHT_BROW",
    "LOWER_BROWS",
    "LOWER_LEFT_BROW",
    "LOWER_RIGHT_BROW",
    "OBLIQUE_BROWS",
    "BLINK",
    "AU1",
    "AU2",
    "AU7",
]


class _Frozen(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class TargetSpec(_Frozen):
    """What to look at: a named pawn or character (`name`), one of its joints (`joint`), a
    world point in meters (`position`), or (`ahead`) straight ahead in the gazing character's
    own frame, the direction a targetless gaze's offset turns away from (Greta's gaze without a
    target). `offset` (meters) moves a named target's point in its own frame (the joint's; the
    head's for a character's eyes; the pawn's), so it turns with it."""

    name: str | None = None
    joint: str | None = None
    position: tuple[float, float, float] | None = None
    offset: tuple[float, float, float] | None = None
    ahead: bool = False

    @property
    def text(self) -> str | None:
        """The named target as BML writes it, `name` or `name:joint`; None for a point."""
        if self.name is None:
            return None
        return self.name if self.joint is None else f"{self.name}:{self.joint}"


class KeySettings(_Frozen):
    """Per-key settings from `<sbm:neck pitch=".." .../>`: bias (degrees), blend weight (0..1),
    pitch limits (degrees; pitch_min is the pitch-down limit, pitch_max the pitch-up limit)."""

    pitch: float | None = None
    heading: float | None = None
    roll: float | None = None
    blend: float | None = None
    pitch_min: float | None = None
    pitch_max: float | None = None


class GazeSpec(_Frozen):
    """A gaze or gazeShift, already mapped onto keys and controller settings.

    `permanent` is True for gazeShift and for a SmartBody-dialect gaze whose relax and end the
    block names nowhere (no attribute, no constraint): the controller then keeps holding after
    its `end` sync point (the new rest gaze) instead of releasing the keys.
    """

    target: TargetSpec | None = None
    low: KeyName = "BACK"
    high: KeyName = "EYES"
    priority: KeyName | None = None
    head_speed: float | None = None
    eye_speed: float | None = None
    time_hint: float | None = None
    smoothing: dict[KeyName, float] = Field(default_factory=dict)
    keys: dict[KeyName, KeySettings] = Field(default_factory=dict)
    offset_direction: float = 0.0
    offset_angle: float = 0.0
    offset_roll: float = 0.0
    offset_given: bool = False  # the element set an offset, NONE or 0 included
    fade_in: float | None = None
    fade_out: float | None = None
    handle: str | None = None
    permanent: bool = False
    # The human profile: how much further than its amplitude laws the head and the torso turn
    # toward the target, 0..1 (sbm:head-align, sbm:torso-align; Andrist et al. 2012).
    head_align: float | None = None
    torso_align: float | None = None


class HeadSpec(_Frozen):
    """A head movement: `repetition` cycles of the lexeme; `amount` in 0..1 scales its size."""

    lexeme: Literal["NOD", "SHAKE", "TILT"]
    repetition: int = 1
    amount: float = 0.5


class SpeechSpec(_Frozen):
    """Speech text (whitespace normalised) and its marks, mark id -> block-local seconds."""

    text: str
    marks: dict[str, float] = Field(default_factory=dict)


class SaccadeSpec(_Frozen):
    """SmartBody `<saccade>`: `mode` is "TALK", "LISTEN" or "THINK" (None: the realizer's
    default)."""

    mode: str | None = None


class FaceSpec(_Frozen):
    """A face action (`faceLexeme`, `face`, `faceFacs`, `blink`): `amount` 0..1 at its
    attackPeak, on `side` (LEFT and RIGHT are the character's own)."""

    action: FaceAction
    amount: float = Field(1.0, ge=0.0, le=1.0)
    side: Literal["BOTH", "LEFT", "RIGHT"] = "BOTH"


class Behaviour(_Frozen):
    """One scheduled behaviour. `sync` maps each sync point to block-local seconds, in the
    behaviour's default order (speech: start, its marks in text order, end)."""

    id: str
    kind: BehaviourKind
    sync: dict[str, float]
    gaze: GazeSpec | None = None
    head: HeadSpec | None = None
    speech: SpeechSpec | None = None
    saccade: SaccadeSpec | None = None
    face: FaceSpec | None = None

    @model_validator(mode="after")
    def _spec_fits_kind(self) -> Behaviour:
        # A hand-built plan is checked here, before a realizer acts on it.
        own = _SPEC_OF.get(self.kind)
        if own in _NEEDS_SPEC and getattr(self, own) is None:
            raise ValueError(f"behaviour {self.id!r} of kind {self.kind} needs its {own} spec")
        stray = [f for f in _SPEC_OF.values() if f != own and getattr(self, f) is not None]
        if stray:
            raise ValueError(
                f"behaviour {self.id!r} of kind {self.kind} cannot carry a {stray[0]} spec"
            )
        return self


_SPEC_OF: dict[str, str] = {
    "gaze": "gaze",
    "gazeShift": "gaze",
    "head": "head",
    "speech": "speech",
    "saccade": "saccade",
    "face": "face",
}
_NEEDS_SPEC = ("gaze", "head", "face")  # speech and saccade have defaults for everything


class PlanWarning(_Frozen):
    """A problem that did not stop the block: a warningFeedback `type`, the `id` ("block" or
    "block:behaviour") and a readable `text`."""

    type: str
    id: str
    text: str


class Block(_Frozen):
    """A parsed, validated and scheduled BML block. `end` is the block-local time at which every
    behaviour has ended (0 for an empty block)."""

    id: str
    character: str | None = None
    composition: Literal["MERGE", "APPEND", "REPLACE"] = "MERGE"
    behaviours: list[Behaviour] = Field(default_factory=list)
    end: float = 0.0
    warnings: list[PlanWarning] = Field(default_factory=list)
