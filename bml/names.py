"""Names BML documents use: namespaces, gaze key names and aliases, influences, directions."""

from __future__ import annotations

from bml.plan import KEY_ORDER, KeyName
from bml.quote import quote
from bml.syncref import parse_number

BML_NS = "http://www.bml-initiative.org/bml/bml-1.0"
MINDMAKERS_NS = "http://www.mindmakers.org/projects/BML"
CORE_NAMESPACES = frozenset({"", BML_NS, MINDMAKERS_NS})
# BML 1.0's core extensions (ext:faceFacs), in the same standard.
CORE_EXTENSIONS_NS = "http://www.bml-initiative.org/bml/coreextensions-1.0"
SBM_NS_PREFIX = "http://ict.usc.edu"
# This realizer's own extensions (attributes read as 'gr:local'), for what no dialect can say.
GR_NS = "urn:gaze-realizer:bml"

# Key names and their aliases (SmartBody me_ct_gaze.cpp key_index; case-insensitive).
KEY_ALIASES: dict[str, KeyName] = {
    "BACK": "BACK",
    "LUMBAR": "BACK",
    "CHEST": "CHEST",
    "THORAX": "CHEST",
    "NECK": "NECK",
    "CERVICAL": "NECK",
    "HEAD": "HEAD",
    "CRANIAL": "HEAD",
    "EYES": "EYES",
    "OPTICAL": "EYES",
}

# BML influence -> (low, high) key range; see the influence table in docs/bml.md.
INFLUENCE: dict[str, tuple[KeyName, KeyName]] = {
    "EYES": ("EYES", "EYES"),
    "OPTICAL": ("EYES", "EYES"),
    "HEAD": ("NECK", "EYES"),
    "CRANIAL": ("NECK", "EYES"),
    "NECK": ("NECK", "EYES"),
    "CERVICAL": ("NECK", "EYES"),
    "SHOULDER": ("CHEST", "EYES"),
    "TORSO": ("CHEST", "EYES"),
    "CHEST": ("CHEST", "EYES"),
    "THORAX": ("CHEST", "EYES"),
    "WAIST": ("BACK", "EYES"),
    "BACK": ("BACK", "EYES"),
    "LUMBAR": ("BACK", "EYES"),
    "WHOLE": ("BACK", "EYES"),
    "LEGS": ("BACK", "EYES"),
    "AUTO": ("BACK", "EYES"),
}
DEFAULT_RANGE: tuple[KeyName, KeyName] = ("BACK", "EYES")

# Polar directions in the character's view: 0 = UP, 90 = the character's right.
DIRECTIONS: dict[str, float] = {
    "UP": 0.0,
    "UPRIGHT": 45.0,
    "RIGHT": 90.0,
    "DOWNRIGHT": 135.0,
    "DOWN": 180.0,
    "DOWNLEFT": 225.0,
    "LEFT": 270.0,
    "UPLEFT": 315.0,
}


# Ids end up in every message and feedback id; longer ones are refused.
MAX_ID_LENGTH = 200


def usable_id(text: str) -> bool:
    """A block, behaviour or mark id: non-empty, short, no ':' (the sync-reference separator),
    no whitespace."""
    return 0 < len(text) <= MAX_ID_LENGTH and ":" not in text and not any(c.isspace() for c in text)


def key_index(key: KeyName) -> int:
    """Position of a key from the bottom (BACK = 0) to the top (EYES = 4)."""
    return KEY_ORDER.index(key)


def parse_key(token: str) -> KeyName:
    """A key name or alias, case-insensitive; ValueError listing the valid names."""
    key = KEY_ALIASES.get(token.strip().upper())
    if key is None:
        valid = ", ".join(KEY_ALIASES)
        raise ValueError(f"unknown gaze key {quote(token)}; expected one of {valid}")
    return key


def parse_direction(text: str) -> float:
    """A named direction (UP, DOWNLEFT, ...; case-insensitive, '_' or '-' allowed) or
    'POLAR <degrees>', as polar degrees in [0, 360); ValueError saying what was expected."""
    cleaned = text.strip().upper()
    if cleaned.startswith("POLAR"):
        try:
            value = parse_number(cleaned[5:], "POLAR")
        except ValueError:
            raise ValueError(f"expected 'POLAR <degrees>', got {quote(text)}") from None
        return value % 360.0
    name = cleaned.replace("_", "").replace("-", "").replace(" ", "")
    if name not in DIRECTIONS:
        valid = ", ".join(DIRECTIONS)
        raise ValueError(
            f"unknown direction {quote(text)}; expected one of {valid} or 'POLAR <degrees>'"
        )
    return DIRECTIONS[name]


def attribute_name(qname: str) -> str:
    """'{ns}local' -> 'local' (core), 'sbm:local' (SmartBody), 'gr:local' (GR_NS) or unchanged
    (other namespaces)."""
    if not qname.startswith("{"):
        return qname
    ns, local = qname[1:].split("}", 1)
    if ns in CORE_NAMESPACES:
        return local
    if ns.startswith(SBM_NS_PREFIX):
        return f"sbm:{local}"
    if ns == GR_NS:
        return f"gr:{local}"
    return qname


def element_namespace(tag: str) -> str:
    """The namespace of an element tag ('' when none)."""
    return tag[1:].split("}", 1)[0] if tag.startswith("{") else ""


def local_name(tag: str) -> str:
    """An element's name without its namespace."""
    return tag.split("}", 1)[1] if tag.startswith("{") else tag


def fresh_id(prefix: str, taken: set[str], counters: dict[str, int]) -> str:
    """`<prefix><n>` for the next n (after `counters[prefix]`) whose id is not taken; it is
    taken from then on."""
    n = counters.get(prefix, 0) + 1
    while f"{prefix}{n}" in taken:
        n += 1
    counters[prefix] = n
    taken.add(f"{prefix}{n}")
    return f"{prefix}{n}"
