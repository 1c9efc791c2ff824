"""Which node owns which character (server.cluster.placement) and which nodes are up
(server.cluster.membership): pure rules every node must compute alike."""

from __future__ import annotations

from server.cluster import placement, state
from server.cluster.membership import GRACE_S, MISSING_S, POLL_S, Membership

NAMES = [f"c{i}" for i in range(3000)]


def owners(nodes: list[str]) -> dict[str, str | None]:
    return {name: placement.owner(name, nodes) for name in NAMES}


def test_owner_does_not_depend_on_the_order_nodes_are_listed_in() -> None:
    assert owners(["a", "b", "c"]) == owners(["c", "a", "b"])


def test_characters_spread_evenly_over_the_nodes() -> None:
    counts: dict[str | None, int] = {}
    for node in owners(["a", "b", "c"]).values():
        counts[node] = counts.get(node, 0) + 1
    assert set(counts) == {"a", "b", "c"}
    for count in counts.values():
        assert abs(count - 1000) < 120, counts


def test_a_node_leaving_moves_only_its_own_characters() -> None:
    before, after = owners(["a", "b", "c"]), owners(["a", "b"])
    moved = {n for n in NAMES if before[n] != after[n]}
    assert moved == {n for n in NAMES if before[n] == "c"}


def test_a_node_joining_takes_about_a_share_and_nothing_else_moves() -> None:
    before, after = owners(["a", "b"]), owners(["a", "b", "c"])
    moved = [n for n in NAMES if before[n] != after[n]]
    assert all(after[n] == "c" for n in moved)
    assert abs(len(moved) - 1000) < 120


def test_a_pin_wins_while_its_node_is_up() -> None:
    free = placement.owner("Alice", ["a", "b", "c"])
    pin = next(n for n in "abc" if n != free)
    assert placement.owner("Alice", ["a", "b", "c"], pin) == pin
    assert placement.owner("Alice", ["a", "b", "c"], "gone") == free
    assert placement.owner("Alice", []) is None


def test_keys_are_valid_kv_keys_and_round_trip() -> None:
    for name in ("Alice", "Bob Smith", "ünï/cødé:x", "a.b", "-"):
        key = state.key(name)
        assert all(ch.isalnum() or ch in "-_" for ch in key), key
        assert state.name_of(key) == name
    assert state.block_key("Bob", "bml1").startswith(state.blocks_of("Bob"))
    assert not state.block_key("Bobby", "bml1").startswith(state.blocks_of("Bob"))


def test_membership_keeps_a_missing_node_until_settled_after_a_reconnect() -> None:
    m = Membership("a", now=0.0)
    assert m.update(["a", "b", "c"], now=GRACE_S + 1) == ({"b", "c"}, set())
    m.reconnected(now=100.0)
    # Right after NATS came back, b has not written its heartbeat yet: not taken as gone.
    assert m.update(["a", "c"], now=100.5) == (set(), set())
    assert m.live == {"a", "b", "c"}
    assert m.update(["a", "c"], now=100.0 + GRACE_S) == (set(), {"b"})
    assert m.live == {"a", "c"}


def test_membership_takes_a_node_as_gone_only_once_it_is_missing_for_a_while() -> None:
    m = Membership("a", now=0.0)
    t = GRACE_S + 1
    assert m.update(["a", "b", "c"], now=t) == ({"b", "c"}, set())
    # A read while heartbeats replace their keys can come back short, or empty.
    assert m.update([], now=t + POLL_S) == (set(), set())
    assert m.update(["a", "c"], now=t + 2 * POLL_S) == (set(), set())
    assert m.update(["a", "b", "c"], now=t + 3 * POLL_S) == (set(), set())
    assert m.live == {"a", "b", "c"}
    # Missing from every read for MISSING_S (b is back: its clock starts again).
    assert m.update(["a", "b"], now=t + 4 * POLL_S) == (set(), set())
    assert m.update(["a", "b"], now=t + 4 * POLL_S + MISSING_S - 0.01) == (set(), set())
    assert m.update(["a", "b"], now=t + 4 * POLL_S + MISSING_S) == (set(), {"c"})
    assert m.live == {"a", "b"}


def test_membership_always_counts_this_node() -> None:
    m = Membership("a", now=0.0)
    m.update([], now=GRACE_S)
    assert m.live == {"a"}
