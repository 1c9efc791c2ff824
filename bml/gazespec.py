"""A <gaze> or <gazeShift> element (BML 1.0 and SmartBody's extension) as a GazeSpec."""

from __future__ import annotations

from lxml import etree

from bml.attrs import Attrs, Warn
from bml.errors import CANNOT_CREATE_BEHAVIOR, CUSTOM_ATTRIBUTE_NOT_SUPPORTED, PARSING_FAILURE
from bml.names import (
    DEFAULT_RANGE,
    INFLUENCE,
    SBM_NS_PREFIX,
    element_namespace,
    key_index,
    local_name,
    parse_direction,
    parse_key,
)
from bml.plan import KEY_ORDER, GazeSpec, KeyName, KeySettings, TargetSpec
from bml.quote import quote

# SmartBody's default aversion size when `direction` is given without `angle` (bml_gaze.cpp).
SBM_DEFAULT_ANGLE = 30.0
# An object offset in the target's own frame (SmartBody's controller has one, its BML does not).
TARGET_OFFSET = "gr:target-offset"
# sbm:speed-smoothing's three values: lumbar, cervical, eyeball.
_SMOOTH_KEYS: tuple[tuple[KeyName, ...], ...] = (("BACK", "CHEST"), ("NECK", "HEAD"), ("EYES",))
_KEY_ATTRS = {
    "pitch": "pitch",
    "heading": "heading",
    "roll": "roll",
    "blend": "blend",
    "pitch-min": "pitch_min",
    "pitch-max": "pitch_max",
}


def read_gaze(
    element: etree._Element, attrs: Attrs, *, permanent: bool, warn: Warn
) -> GazeSpec | None:
    """The gaze's controller settings; None (after a warning) when it has nothing to look at.

    Without a target, a gaze that gives an offset (offsetDirection, offsetAngle, direction)
    looks that far away from straight ahead in the character's own frame, as Greta's gazes
    without a target do; `offsetDirection="NONE"` alone looks straight ahead."""
    target = _target(attrs)
    handle = attrs.text("sbm:handle")
    direction, angle, roll, offset_given = _offset(attrs)
    if target is None and not handle:
        if not offset_given:
            warn(
                CANNOT_CREATE_BEHAVIOR,
                f'{attrs.what}: no target; expected target="name" or "name:joint", '
                'sbm:target-pos="x y z", the sbm:handle of an earlier gaze, or an offset from '
                'straight ahead (offsetDirection="LEFT" offsetAngle="20"; '
                'offsetDirection="NONE" looks straight ahead)',
            )
            return None
        target = TargetSpec(ahead=True)
    low, high = _range(attrs)
    priority = _priority(attrs, low, high)
    head_speed, eye_speed = _speeds(attrs)
    time_hint = attrs.number("sbm:time-hint", positive=True)
    if time_hint is not None and (head_speed is not None or eye_speed is not None):
        warn(
            PARSING_FAILURE,
            f"{attrs.what}: sbm:joint-speed and sbm:time-hint both given; the time hint is used",
        )
        head_speed = eye_speed = None
    fade_in = attrs.number("sbm:fade-in", positive=True)
    fade_out = attrs.number("sbm:fade-out", positive=True)
    if fade_in is not None and fade_out is not None:
        warn(
            PARSING_FAILURE,
            f"{attrs.what}: sbm:fade-in and sbm:fade-out cannot both be given; neither is used",
        )
        fade_in = fade_out = None
    return GazeSpec(
        target=target,
        low=low,
        high=high,
        priority=priority,
        head_speed=head_speed,
        eye_speed=eye_speed,
        time_hint=time_hint,
        smoothing=_smoothing(attrs),
        keys=_key_elements(element, attrs.what, warn),
        offset_direction=direction,
        offset_angle=angle,
        offset_roll=roll,
        offset_given=offset_given,
        fade_in=fade_in,
        fade_out=fade_out,
        handle=handle or None,
        permanent=permanent,
        head_align=attrs.number("sbm:head-align", minimum=0.0, maximum=1.0),
        torso_align=attrs.number("sbm:torso-align", minimum=0.0, maximum=1.0),
    )


def _target(attrs: Attrs) -> TargetSpec | None:
    offset = _target_offset(attrs)
    position = attrs.numbers("sbm:target-pos")
    if position is not None:
        if len(position) == 3:
            attrs.ignore("target")
            if offset is not None:
                attrs.warn(
                    PARSING_FAILURE,
                    f"{attrs.what}: {TARGET_OFFSET} is in the frame of a named target "
                    '(target="name" or "name:joint"), and a world point '
                    "(sbm:target-pos) has none; the offset is ignored",
                )
            return TargetSpec(position=(position[0], position[1], position[2]))
        attrs.bad("sbm:target-pos", attrs.values["sbm:target-pos"], "three numbers 'x y z'")
    raw = attrs.text("target")
    if raw is None:
        return None
    name, _, joint = raw.strip().partition(":")
    if not name or (":" in raw and not joint) or len(raw.split()) > 1:
        attrs.bad("target", raw, "'name' or 'name:joint'", "no target")
        return None
    return TargetSpec(name=name, joint=joint or None, offset=offset)


def _target_offset(attrs: Attrs) -> tuple[float, float, float] | None:
    values = attrs.numbers(TARGET_OFFSET)
    if values is None:
        return None
    if len(values) != 3:
        attrs.bad(
            TARGET_OFFSET, attrs.values[TARGET_OFFSET], "three numbers 'x y z' (meters)", "none"
        )
        return None
    return (values[0], values[1], values[2])


def _range(attrs: Attrs) -> tuple[KeyName, KeyName]:
    low, high = DEFAULT_RANGE
    influence = attrs.text("influence")
    modality = attrs.text("modality")
    if modality is not None and influence is not None:
        attrs.warn(
            CUSTOM_ATTRIBUTE_NOT_SUPPORTED,
            f"{attrs.what}: modality (BML draft 1) and influence (BML 1.0) both given; "
            "influence is used",
        )
    elif modality is not None:
        # BML draft 1.0 (Greta's bml_draft1.0.xsd, the draft1 tester cases) named it modality.
        influence = modality
    if (attrs.values.get("type") or "").strip().upper() == "AT":
        attrs.ignore("type")  # draft 1.0's gaze type: AT, looking at the target, is all a gaze is
    if influence is not None:
        mapped = INFLUENCE.get(influence.strip().upper())
        if mapped is None:
            name = "influence" if attrs.has("influence") else "modality"
            attrs.bad(name, influence, "one of " + ", ".join(INFLUENCE), "BACK..EYES")
        else:
            low, high = mapped
    joint_range = attrs.text("sbm:joint-range")
    if joint_range is not None:
        keys: list[KeyName] = []
        for token in joint_range.replace(",", " ").split():
            try:
                keys.append(parse_key(token))
            except ValueError as exc:
                attrs.warn(PARSING_FAILURE, f"{attrs.what}: sbm:joint-range: {exc}; skipped")
        if keys:
            low = min(keys, key=key_index)
            high = max(keys, key=key_index)
        else:
            attrs.bad("sbm:joint-range", joint_range, "key names such as 'NECK EYES'")
    return low, high


def _priority(attrs: Attrs, low: KeyName, high: KeyName) -> KeyName | None:
    raw = attrs.text("sbm:priority-joint")
    if raw is None:
        return None
    try:
        key = parse_key(raw)
    except ValueError as exc:
        attrs.warn(PARSING_FAILURE, f"{attrs.what}: sbm:priority-joint: {exc}; using {high}")
        return None
    clamped = KEY_ORDER[min(max(key_index(key), key_index(low)), key_index(high))]
    if clamped != key:
        attrs.warn(
            PARSING_FAILURE,
            f"{attrs.what}: sbm:priority-joint={quote(raw)} is outside the joint range "
            f"{low}..{high}; using {clamped}",
        )
    return clamped


def _speeds(attrs: Attrs) -> tuple[float | None, float | None]:
    values = attrs.numbers("sbm:joint-speed")
    if values is None:
        return None, None
    raw = attrs.values["sbm:joint-speed"]
    if len(values) > 3 or any(v <= 0 for v in values):
        attrs.bad("sbm:joint-speed", raw, "1 to 3 speeds > 0 in deg/s ('head' or 'head eyes')")
        return None, None
    if len(values) == 1:
        return values[0], None
    if len(values) == 2:
        return values[0], values[1]
    # SmartBody's deprecated three-value form: back + neck for the head, then the eyes.
    return values[0] + values[1], values[2]


def _smoothing(attrs: Attrs) -> dict[KeyName, float]:
    out: dict[KeyName, float] = {}
    for name in ("sbm:speed-smoothing", "sbm:joint-smooth"):
        values = attrs.numbers(name)
        if values is None:
            continue
        if len(values) not in (1, 3) or any(not 0.0 <= v <= 1.0 for v in values):
            attrs.bad(
                name, attrs.values[name], "1 or 3 numbers in [0, 1] (lumbar cervical eyeball)"
            )
            continue
        groups = (KEY_ORDER,) if len(values) == 1 else _SMOOTH_KEYS
        for value, keys in zip(values, groups, strict=True):
            for key in keys:
                out[key] = value
    return out


def _offset(attrs: Attrs) -> tuple[float, float, float, bool]:
    """(direction, angle, roll, given): given when the element sets an offset at all, an
    explicit NONE or an angle of 0 included (they clear a handled gaze's offset)."""
    direction = angle = roll = 0.0
    given = False
    raw_dir = attrs.text("offsetDirection")
    if raw_dir is not None and raw_dir.strip().upper() == "NONE":
        attrs.ignore("offsetAngle")
        given = True
    elif raw_dir is not None:
        try:
            direction = parse_direction(raw_dir)
            angle = attrs.number("offsetAngle") or 0.0
            given = True
        except ValueError as exc:
            attrs.warn(PARSING_FAILURE, f"{attrs.what}: offsetDirection: {exc}; no offset used")
            attrs.ignore("offsetAngle")
    elif attrs.has("offsetAngle"):
        # BML 1.0's offsetDirection defaults to RIGHT (RAGE BMLGaze.cs).
        direction = 90.0
        angle = attrs.number("offsetAngle") or 0.0
        given = True
    raw_sbm = attrs.text("direction")
    if raw_sbm is not None:
        try:
            direction = parse_direction(raw_sbm)
            value = attrs.number("angle")
            angle = SBM_DEFAULT_ANGLE if value is None else value
            roll = attrs.number("sbm:roll") or 0.0
            given = True
        except ValueError as exc:
            attrs.warn(PARSING_FAILURE, f"{attrs.what}: direction: {exc}; no offset used")
            attrs.ignore("angle", "sbm:roll")
    else:
        for name in ("angle", "sbm:roll"):
            if attrs.has(name):
                attrs.ignore(name)
                attrs.warn(
                    CUSTOM_ATTRIBUTE_NOT_SUPPORTED,
                    f"{attrs.what}: {name} is only used together with direction; ignored",
                )
    return direction, angle, roll, given


def _key_elements(element: etree._Element, what: str, warn: Warn) -> dict[KeyName, KeySettings]:
    direct = []
    best_level: int | None = None
    described: list[etree._Element] = []
    for child in element:
        if not isinstance(child.tag, str):
            continue
        name = local_name(child.tag)
        ns = element_namespace(child.tag)
        if name == "description":
            if (child.get("type") or "").strip().upper() != "ICT.SBM":
                continue
            try:
                level = int((child.get("level") or "0").strip())
            except ValueError:
                warn(
                    PARSING_FAILURE,
                    f"{what}: description level={quote(child.get('level'))} is not an integer; "
                    "using 0",
                )
                level = 0
            if best_level is None or level > best_level:
                best_level, described = level, [c for c in child if isinstance(c.tag, str)]
        elif ns.startswith(SBM_NS_PREFIX):
            direct.append(child)
        else:
            warn(
                CUSTOM_ATTRIBUTE_NOT_SUPPORTED,
                f"{what}: child element <{name}> is not supported and was ignored",
            )
    out: dict[KeyName, KeySettings] = {}
    for child in direct + described:
        name = local_name(child.tag)
        try:
            key = parse_key(name)
        except ValueError as exc:
            warn(PARSING_FAILURE, f"{what}: per-key element <{name}>: {exc}; ignored")
            continue
        out[key] = _key_settings(child, f"{what} <{name}>", warn)
    return out


def _key_settings(child: etree._Element, what: str, warn: Warn) -> KeySettings:
    attrs = Attrs(child, what, warn)
    values: dict[str, float | None] = {}
    for attr, field in _KEY_ATTRS.items():
        if field == "blend":
            values[field] = attrs.number(attr, minimum=0.0, maximum=1.0)
        else:
            values[field] = attrs.number(attr)
    attrs.finish()
    return KeySettings(**values)
