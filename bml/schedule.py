"""Solving sync points to block-local seconds.

Every sync point of every behaviour is a node. A reference `a="b:s+c"` or a <synchronize>
makes two nodes rigidly related (time(a) = time(b) + c); speech marks are rigid to their
speech. Rigid relations are merged into groups with a union-find that keeps each node's offset
from its group's root, so a contradiction (two different offsets) is found the moment it is
added. Behaviours are then completed from their default timings (bml.timing), most anchored
first; groups still floating after that are placed so that they start at the block start (or
later, where an <after>/<before> asks). What cannot be solved is reported per behaviour (it is
dropped) or per constraint; the caller retries without it.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from bml.syncref import SyncRef
from bml.timing import MAX_TIME_S, Segment, complete

BLOCK = ("", "start")  # the block start node; absolute times are offsets from it
_EPS = 1e-9


@dataclass
class Draft:
    """One behaviour, read but not yet scheduled.

    `syncs` are its sync points in default order; `refs` the references given for some of them;
    `segments` (len(syncs) - 1) the default gaps; `rigid` fixed offsets from its first sync point
    (speech words and marks); `output` the sync points the plan reports. `spec` is the plan spec
    (GazeSpec, HeadSpec, ...); `supported` is False for behaviours that are only scheduled so that
    references to them resolve.
    """

    id: str
    kind: str
    syncs: tuple[str, ...]
    segments: list[Segment]
    refs: dict[str, SyncRef] = field(default_factory=dict)
    rigid: dict[str, float] = field(default_factory=dict)
    output: tuple[str, ...] = ()
    spec: object | None = None
    supported: bool = True
    required: bool = False


@dataclass
class Constraint:
    """A <synchronize>, <before> or <after> of a <constraint>: `members` relative to `ref`."""

    id: str
    kind: str
    members: list[SyncRef]
    ref: SyncRef | None = None
    required: bool = False


class Unsolvable(Exception):
    """The schedule cannot hold `owner` (a behaviour id or a constraint id): drop it and retry."""

    def __init__(self, owner: str, reason: str, *, constraint: bool = False) -> None:
        super().__init__(reason)
        self.owner = owner
        self.reason = reason
        self.constraint = constraint


class _Groups:
    """Union-find over nodes; time(node) = time(root) + offset(node)."""

    def __init__(self) -> None:
        self.parent: dict[tuple[str, str], tuple[str, str]] = {}
        self.offset: dict[tuple[str, str], float] = {}

    def add(self, node: tuple[str, str]) -> None:
        if node not in self.parent:
            self.parent[node] = node
            self.offset[node] = 0.0

    def rel(self, node: tuple[str, str]) -> tuple[tuple[str, str], float]:
        """(root, time(node) - time(root))."""
        path = []
        while self.parent[node] != node:
            path.append(node)
            node = self.parent[node]
        root = node
        # Path compression: each node on the path then points at the root with its total offset.
        total = 0.0
        for n in reversed(path):
            total += self.offset[n]
            self.offset[n] = total
            self.parent[n] = root
        return root, (self.offset[path[0]] if path else 0.0)

    def union(self, a: tuple[str, str], b: tuple[str, str], delta: float) -> float | None:
        """Require time(a) = time(b) + delta. None if merged or consistent, else the offset the
        groups already imply (a contradiction)."""
        ra, oa = self.rel(a)
        rb, ob = self.rel(b)
        if ra == rb:
            implied = oa - ob
            return None if abs(implied - delta) <= 1e-6 else implied
        # time(ra) = time(rb) + ob + delta - oa; keep the block start a root.
        if ra == BLOCK:
            self.parent[rb] = ra
            self.offset[rb] = oa - ob - delta
        else:
            self.parent[ra] = rb
            self.offset[ra] = ob + delta - oa
        return None

    def by_root(self) -> dict[tuple[str, str], list[tuple[str, str]]]:
        out: dict[tuple[str, str], list[tuple[str, str]]] = {}
        for n in list(self.parent):
            out.setdefault(self.rel(n)[0], []).append(n)
        return out


def resolve_sync(draft: Draft, name: str, stroke: int | None) -> str | None:
    """The sync point of `draft` a reference names (exact, then case-insensitive, with the
    strokeStart/stroke_start spellings), or None."""
    if stroke is not None and stroke > 1:
        name = f"{name}:{stroke}"
    if name in draft.syncs:
        return name
    folded = name.lower().replace("_", "").replace("-", "")
    for sync in draft.syncs:
        if sync.lower().replace("_", "").replace("-", "") == folded:
            return sync
    return None


def solve(
    drafts: list[Draft],
    constraints: list[Constraint],
    block_id: str,
    *,
    dropped: Mapping[str, str] | None = None,
) -> dict[str, dict[str, float]]:
    """Times of every sync point of every draft, {behaviour: {sync: seconds}} in default order.

    Raises Unsolvable naming the behaviour or constraint that cannot be held. `dropped` names
    behaviours already dropped, with the reason, for the messages of those that refer to them.
    """
    dropped = dropped or {}
    by_id = {d.id: d for d in drafts}
    groups = _Groups()
    groups.add(BLOCK)
    for d in drafts:
        for s in d.syncs:
            groups.add((d.id, s))

    def node_of(ref: SyncRef, owner: str, what: str, is_constraint: bool) -> tuple[str, str]:
        if ref.block is not None and ref.block != block_id:
            raise Unsolvable(
                owner,
                f"{what} refers to block {ref.block!r}; only references inside block "
                f"{block_id!r} are supported",
                constraint=is_constraint,
            )
        if ref.behaviour is None or (ref.behaviour == block_id and ref.sync == "start"):
            return BLOCK
        target = by_id.get(ref.behaviour)
        if target is None and ref.behaviour in dropped:
            raise Unsolvable(
                owner,
                f"{what} refers to {ref.behaviour!r}, which was dropped ({dropped[ref.behaviour]})",
                constraint=is_constraint,
            )
        if target is None:
            known = ", ".join(sorted(by_id)) or "none"
            raise Unsolvable(
                owner,
                f"{what} refers to unknown behaviour {ref.behaviour!r} (behaviours: {known})",
                constraint=is_constraint,
            )
        sync = resolve_sync(target, ref.sync or "", ref.stroke)
        if sync is None:
            raise Unsolvable(
                owner,
                f"{what} refers to unknown sync point {ref.behaviour}:{ref.sync} "
                f"(it has: {', '.join(target.syncs)})",
                constraint=is_constraint,
            )
        return (target.id, sync)

    def link(a, b, delta, owner, what, is_constraint=False) -> None:
        implied = groups.union(a, b, delta)
        if implied is not None:
            raise Unsolvable(
                owner,
                f"{what} contradicts the rest of the block: it asks for an offset of "
                f"{delta:g} s where the other references give {implied:g} s",
                constraint=is_constraint,
            )

    for d in drafts:
        first = (d.id, d.syncs[0])
        for sync, offset in d.rigid.items():
            link((d.id, sync), first, offset, d.id, f"{d.id}:{sync}")
        for sync, ref in d.refs.items():
            what = f"{d.id}:{sync}"
            link((d.id, sync), node_of(ref, d.id, what, False), ref.offset, d.id, what)
    ordered: list[tuple[Constraint, tuple[str, str], float, tuple[str, str], float]] = []
    for c in constraints:
        if c.kind == "synchronize":
            nodes = [(node_of(m, c.id, f"constraint {c.id}", True), m.offset) for m in c.members]
            for (n, off), (n0, off0) in itertools.pairwise(nodes):
                link(n, n0, off0 - off, c.id, f"constraint {c.id}", True)
        else:
            assert c.ref is not None
            r = node_of(c.ref, c.id, f"constraint {c.id}", True)
            for m in c.members:
                n = node_of(m, c.id, f"constraint {c.id}", True)
                ordered.append((c, n, m.offset, r, c.ref.offset))

    pending = list(drafts)
    progress = True
    while progress:
        progress = False
        rest = []
        for d in pending:
            if _anchored(groups, d):
                _complete(groups, d)
                progress = True
            else:
                rest.append(d)
        pending = rest
    # What is left floats free of the block start; completing it cannot anchor anything.
    for d in pending:
        _complete(groups, d)

    _place_floating(groups, ordered)
    times = {d.id: {s: _time(groups, (d.id, s)) for s in d.syncs} for d in drafts}
    _check(drafts, times, ordered, groups)
    return times


def _time(groups: _Groups, node: tuple[str, str]) -> float:
    root, off = groups.rel(node)
    assert root == BLOCK
    return off


def _anchored(groups: _Groups, d: Draft) -> bool:
    return any(groups.rel((d.id, s))[0] == BLOCK for s in d.syncs)


def _complete(groups: _Groups, d: Draft) -> None:
    nodes = [(d.id, s) for s in d.syncs]
    while True:
        roots = [groups.rel(n) for n in nodes]
        main = BLOCK if any(r == BLOCK for r, _ in roots) else roots[0][0]
        if all(r == main for r, _ in roots):
            return
        known = [off if r == main else None for r, off in roots]
        filled = complete(known, d.segments, 0.0 if main == BLOCK else None)
        missing = next(i for i, (r, _) in enumerate(roots) if r != main)
        anchor = next(i for i, k in enumerate(known) if k is not None)
        groups.union(nodes[missing], nodes[anchor], filled[missing] - filled[anchor])


def _place_floating(groups: _Groups, ordered) -> None:
    """Start each floating group at the block start, or later where an <after> or <before>
    against an already placed time asks for it."""
    for root, members in sorted(groups.by_root().items()):
        if root == BLOCK:
            continue
        shift = -min(groups.rel(n)[1] for n in members)
        for c, n, n_off, r, r_off in ordered:
            rn, on = groups.rel(n)
            rr, orr = groups.rel(r)
            if rn == root and rr == BLOCK and c.kind == "after":
                shift = max(shift, orr + r_off - on - n_off)
            elif rr == root and rn == BLOCK and c.kind == "before":
                shift = max(shift, on + n_off - orr - r_off)
        groups.union(root, BLOCK, shift)


def _check(drafts: list[Draft], times, ordered, groups: _Groups) -> None:
    for d in drafts:
        values = times[d.id]
        for s, t in values.items():
            if t < -_EPS:
                raise Unsolvable(d.id, f"{d.id}:{s} would be at {t:g} s, before the block start")
            if not math.isfinite(t) or t > MAX_TIME_S:
                raise Unsolvable(d.id, f"{d.id}:{s} would be at {t:g} s, beyond {MAX_TIME_S:g} s")
        seq = [(s, values[s]) for s in d.syncs]
        for (s1, t1), (s2, t2) in itertools.pairwise(seq):
            if t2 < t1 - 1e-6:
                raise Unsolvable(
                    d.id,
                    f"sync points out of order: {d.id}:{s1} at {t1:g} s comes after "
                    f"{d.id}:{s2} at {t2:g} s; the order is {', '.join(d.syncs)}",
                )
    for c, n, n_off, r, r_off in ordered:
        tn = _time(groups, n) + n_off
        tr = _time(groups, r) + r_off
        if (c.kind == "before" and tn > tr + 1e-6) or (c.kind == "after" and tn < tr - 1e-6):
            raise Unsolvable(
                c.id,
                f"constraint {c.id}: {n[0]}:{n[1]} at {tn:g} s must be {c.kind} "
                f"{r[0] or 'block'}:{r[1]} at {tr:g} s",
                constraint=True,
            )
