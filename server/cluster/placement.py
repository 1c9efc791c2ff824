"""Which node owns a character: rendezvous (highest random weight) hashing over the live nodes.

Every node computes the same answer from the same membership, with no coordinator: the owner
of a character is the live node whose hash of (node, character) is highest. When a node leaves,
only its own characters move (each to the node that ranked second for it); when one joins, it
takes about 1 / N of the characters from the others, and nothing else moves. A character may be
pinned to a node: it lives there while that node is up, and is placed by the hash otherwise.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable


def weight(node: str, character: str) -> int:
    """The rendezvous weight of `node` for `character` (64 bits of BLAKE2b of both names)."""
    digest = hashlib.blake2b(
        node.encode("utf-8") + b"\x00" + character.encode("utf-8"), digest_size=8
    ).digest()
    return int.from_bytes(digest, "big")


def owner(character: str, nodes: Iterable[str], pin: str | None = None) -> str | None:
    """The node that owns `character` among the live `nodes` (None when there are none): its
    `pin` when that node is live, else the node of highest weight (ties by name)."""
    live = set(nodes)
    if pin is not None and pin in live:
        return pin
    if not live:
        return None
    return max(live, key=lambda node: (weight(node, character), node))
