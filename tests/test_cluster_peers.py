"""server.cluster.peers: the other nodes' latest ticks, and which of them a merged frame waits
for."""

from __future__ import annotations

import numpy as np

from realizer.world import World
from server.cluster import wire
from server.cluster.peers import PeerTicks


def _tick(node: str, slot: int, characters: int) -> bytes:
    world = World()
    for k in range(characters):
        world.add_character(f"{node}c{k}")
    snapshot = world.snapshot()
    layout_id, _ = wire.encode_layout(snapshot)
    (chunk,) = wire.encode_tick(node, slot, snapshot, layout_id, None, 1 << 20)
    return chunk


def _points(node: str, slot: int) -> bytes:
    (chunk,) = wire.encode_tick(node, slot, None, 0, {"x:head": np.zeros(3)}, 1 << 20)
    return chunk


def test_a_merged_frame_waits_for_the_nodes_whose_latest_frame_has_characters():
    peers = PeerTicks()
    assert peers.owners() == set()
    peers.take_chunk("n1", _tick("n1", 10, 2))
    peers.take_chunk("n2", _tick("n2", 10, 0))  # a frame, but no characters in it
    peers.take_chunk("n3", _points("n3", 10))  # target points only: no frame at all
    assert peers.owners() == {"n1"}
    assert peers.slot("n1") == 10
    peers.take_chunk("n2", _tick("n2", 11, 1))  # its first character
    peers.take_chunk("n1", _tick("n1", 11, 0))  # its characters went elsewhere
    assert peers.owners() == {"n2"}
    peers.forget("n2")
    assert peers.owners() == set()
