"""realizer.snapshot.merge: several nodes' snapshots as one, first name wins."""

from __future__ import annotations

import numpy as np
import pytest

from realizer.errors import WorldError
from realizer.face import CHANNELS
from realizer.snapshot import Snapshot, merge
from realizer.world import World

K = len(CHANNELS)


def random_part(rng: np.random.Generator, names: list[str]) -> tuple[Snapshot, list]:
    """A snapshot of `names` with 1..6 joints each, and its per-character inputs."""
    joints = [rng.normal(size=(int(rng.integers(1, 7)), 4)) for _ in names]
    rows = (
        tuple(names),
        rng.normal(size=(len(names), 3)),
        rng.normal(size=(len(names), 4)),
        joints,
        tuple(
            tuple(f"{n}_j{k}" for k in range(len(j))) for n, j in zip(names, joints, strict=True)
        ),
        rng.random(size=(len(names), K)),
    )
    names_, pos, rot, js, jn, ch = rows
    return Snapshot.from_joints(0, 0.0, names_, pos, rot, js, jn, ch), list(rows)


def assert_same(a: Snapshot, b: Snapshot) -> None:
    assert (a.tick, a.time, a.characters, a.joint_names) == (
        b.tick,
        b.time,
        b.characters,
        b.joint_names,
    )
    assert a.channel_names == b.channel_names
    for field in ("positions", "rotations", "stacked", "starts", "channels"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    for ja, jb in zip(a.joints, b.joints, strict=True):
        np.testing.assert_array_equal(ja, jb)


def test_merge_is_the_snapshot_of_the_parts_characters_in_order():
    rng = np.random.default_rng(3)
    parts = [random_part(rng, [f"p{p}c{c}" for c in range(n)]) for p, n in enumerate((3, 0, 5, 1))]
    merged = merge([s for s, _ in parts], 42, 0.7)
    names = [n for _, r in parts for n in r[0]]
    expected = Snapshot.from_joints(
        42,
        0.7,
        tuple(names),
        np.concatenate([r[1] for _, r in parts]),
        np.concatenate([r[2] for _, r in parts]),
        [j for _, r in parts for j in r[3]],
        tuple(jn for _, r in parts for jn in r[4]),
        np.concatenate([r[5] for _, r in parts]),
    )
    assert_same(merged, expected)


def test_a_name_in_two_parts_keeps_the_first_parts_rows():
    rng = np.random.default_rng(5)
    first, a = random_part(rng, ["ann", "bob"])
    second, b = random_part(rng, ["bob", "cat", "ann", "dan"])
    merged = merge([first, second], 7, 1.0)
    assert merged.characters == ("ann", "bob", "cat", "dan")
    take = [(a, 0), (a, 1), (b, 1), (b, 3)]
    expected = Snapshot.from_joints(
        7,
        1.0,
        ("ann", "bob", "cat", "dan"),
        np.array([r[1][i] for r, i in take]),
        np.array([r[2][i] for r, i in take]),
        [r[3][i] for r, i in take],
        tuple(r[4][i] for r, i in take),
        np.array([r[5][i] for r, i in take]),
    )
    assert_same(merged, expected)


def test_merging_real_worlds_snapshots_and_nothing():
    one, two = World(), World()
    one.add_character("Brad")
    two.add_character("Rachel", skeleton="smartbody")
    two.add_character("Brad", position=(3.0, 0.0, 0.0))  # also in the first: dropped
    for w in (one, two):
        w.tick()
    merged = merge([one.snapshot(), two.snapshot()], 1, 1 / 60)
    assert merged.characters == ("Brad", "Rachel")
    np.testing.assert_array_equal(merged.positions[0], one.snapshot().positions[0])
    np.testing.assert_array_equal(merged.joints[1], two.snapshot().joints[0])
    empty = merge([], 3, 0.05)
    assert (empty.characters, empty.stacked.shape, empty.channels.shape) == ((), (0, 4), (0, K))
    assert empty.starts.tolist() == [0]


def test_parts_with_other_face_channels_are_refused():
    rng = np.random.default_rng(1)
    part, _ = random_part(rng, ["ann"])
    other = Snapshot(
        0,
        0.0,
        ("bob",),
        np.zeros((1, 3)),
        np.zeros((1, 4)),
        np.zeros((1, 4)),
        np.array([0, 1]),
        (("j",),),
        np.zeros((1, 1)),
        ("blink",),
    )
    with pytest.raises(WorldError) as err:
        merge([part, other], 0, 0.0)
    assert err.value.code == "bad_value" and "face channels" in err.value.message
