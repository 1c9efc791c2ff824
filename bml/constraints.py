"""<constraint> elements: <synchronize>, <before ref> and <after ref> over sync references."""

from __future__ import annotations

from lxml import etree

from bml.names import fresh_id, local_name
from bml.quote import quote
from bml.schedule import Constraint
from bml.syncref import SyncRef, SyncRefError, parse_syncref

_KINDS = ("synchronize", "before", "after")


class ConstraintError(ValueError):
    """A malformed <constraint>; the message names it and says what was expected."""


def read_constraint(
    element: etree._Element, *, required: bool, cid: str, taken: set[str]
) -> list[Constraint]:
    """One Constraint per <synchronize>/<before>/<after> child. The first is called `cid`, the
    next ones cid.2, cid.3, ..., skipping the ids in `taken` (which they then join): failures
    are told apart by id. ConstraintError for the first malformed child (the whole element is
    then dropped, or the block rejected when it is required)."""
    out: list[Constraint] = []
    counters = {f"{cid}.": 1}  # the first child is cid itself, the next cid.2
    for child in (c for c in element if isinstance(c.tag, str)):
        kind = local_name(child.tag)
        try:
            members, ref = _read(child, kind)
        except SyncRefError as exc:
            raise ConstraintError(f"constraint {quote(cid)}: {exc}") from None
        if out:
            sub = fresh_id(f"{cid}.", taken, counters)
        else:
            sub = cid
            taken.add(sub)
        out.append(Constraint(sub, kind, members, ref, required))
    return out


def _read(child: etree._Element, kind: str) -> tuple[list[SyncRef], SyncRef | None]:
    if kind not in _KINDS:
        raise SyncRefError(f"<{kind}> is not a constraint; expected synchronize, before, after")
    members = [
        parse_syncref(s.get("ref", ""))
        for s in child
        if isinstance(s.tag, str) and local_name(s.tag) == "sync"
    ]
    raw_ref = child.get("ref")
    ref = parse_syncref(raw_ref) if raw_ref is not None else None
    if kind == "synchronize":
        # A ref on <synchronize> is one more member.
        members = ([ref] if ref is not None else []) + members
        if len(members) < 2:
            raise SyncRefError("<synchronize> needs at least two <sync ref=…/>")
        return members, None
    if ref is None:
        raise SyncRefError(f"<{kind}> needs a ref attribute")
    if not members:
        raise SyncRefError(f"<{kind}> needs at least one <sync ref=…/>")
    return members, ref
