"""Who owns which character of the cluster, as this node knows it: the catalogue of character
records (from the characters bucket), the creations it forwarded whose records have not come
yet, and the other nodes' characters it declared in its World as gaze targets.
"""

from __future__ import annotations

import time
from typing import Any

from realizer.world import World
from server import protocol
from server.cluster import placement, state
from server.cluster.membership import Membership

# How long a gateway routes messages about a character it forwarded the creation of to that
# node, before the character's record arrives (it takes a few milliseconds).
PLACED_S = 5.0


class Directory:
    """The characters of the cluster and their owners."""

    def __init__(self, world: World, membership: Membership) -> None:
        self.me = membership.me
        self.world = world
        self.membership = membership
        # name -> (record, revision in the bucket)
        self.catalogue: dict[str, tuple[state.CharacterRecord, int]] = {}
        # Creations forwarded by this gateway: name -> (node, until, monotonic).
        self.placed: dict[str, tuple[str, float]] = {}
        # Characters of other nodes declared as gaze targets in our World (realizer.remote).
        self.remote: set[str] = set()

    def place(self, name: str, owner: str) -> None:
        """Routes what follows about `name` to `owner` until its record arrives."""
        self.placed[name] = (owner, time.monotonic() + PLACED_S)

    def owner_of(self, name: str) -> str | None:
        """The node that owns character `name` (None: no character of that name)."""
        if name in self.world.characters:
            return self.me
        entry = self.catalogue.get(name)
        if entry is not None:
            return entry[0].owner
        placed = self.placed.get(name)
        if placed is None:
            return None
        if placed[1] < time.monotonic():  # its creation failed there, or never arrived
            del self.placed[name]
            return None
        return placed[0]

    def remote_owner(self, name: str | None) -> str | None:
        """The other node that owns character `name`, or None (ours, or nobody's)."""
        if name is None:
            return None
        owner = self.owner_of(name)
        return None if owner in (None, self.me) else owner

    def new_owner(self, name: str, pin: str | None) -> str:
        """Where a new character `name` goes (pinned to `pin` when that node is up)."""
        if pin is not None and pin not in self.membership.live:
            raise protocol.ProtocolError(
                "bad_value",
                f"no node {pin!r} in the cluster; nodes: {', '.join(sorted(self.membership.live))}",
            )
        return placement.owner(name, self.membership.live, pin) or self.me

    def known(self) -> set[str]:
        """Every character of the cluster (and those whose creation is on its way)."""
        placed = {n for n in list(self.placed) if self.owner_of(n) is not None}
        return set(self.world.characters) | set(self.catalogue) | placed

    def only_character(self) -> str | None:
        """The cluster's one character, if it has exactly one."""
        names = self.known()
        return next(iter(names)) if len(names) == 1 else None

    def remote_scene(self) -> list[dict[str, Any]]:
        """The scene entries of the characters other nodes own (our convention)."""
        out = []
        for record, _ in self.catalogue.values():
            if record.owner == self.me or record.name in self.world.characters:
                continue
            skeleton = record.skeleton if isinstance(record.skeleton, str) else "custom"
            out.append(
                {
                    "name": record.name,
                    "skeleton": skeleton,
                    "profile": record.profile,
                    "position": list(record.position),
                    "rotation": list(record.rotation),
                    "node": record.owner,
                }
            )
        return out
