"""Characters another node owns as gaze targets (realizer.remote), and World.points, the
owner's side: declared remotes, their updates, what gazes want, forgetting, agreement with a
local target."""

from __future__ import annotations

import numpy as np
import pytest
from test_realizer_support import block, eye_errors, gaze, mid_eye, parse, run, world_joints

from gaze import quat
from realizer.limits import Limits
from realizer.world import World, WorldError

BOB_JOINTS = ("skullbase", "head")
HEAD = np.array([0.4, 1.6, 2.0])
EYES = np.array([-0.3, 1.5, 2.0])


def with_bob(**kw) -> World:
    """Brad at the origin facing +Z, Rachel beside him, remote Bob 2 m in front."""
    w = World(**kw)
    w.add_character("Brad")
    w.add_character("Rachel", position=(1.0, 0.0, 0.0))
    w.declare_remote("Bob", BOB_JOINTS, (0.0, 1.5, 2.0))
    return w


def look(w: World, who: str, bid: str, end: float, target: str, joint: str | None = None, **kw):
    w.submit_block(block(bid, gaze(f"{bid}g", 0.0, end, target=target, joint=joint, **kw)), who)


def test_a_gaze_at_a_remote_joint_turns_to_its_point_and_follows_it():
    w = with_bob()
    w.update_remote(["Bob:head", "Bob"], np.array([HEAD, EYES]))
    look(w, "Brad", "b1", 30.0, "Bob", "head")
    run(w, 1.5)
    assert np.all(eye_errors(w, "Brad", HEAD) < 1.0)
    worst = 0.0
    for k in range(120):
        angle = k / 60.0
        point = HEAD + np.array([0.5 * np.sin(angle), 0.2 * np.sin(angle), 0.3 * np.cos(angle)])
        w.update_remote(["Bob:head"], point[None])
        w.tick()
        worst = max(worst, float(eye_errors(w, "Brad", point).max()))
    assert worst < 1.0


def test_a_remote_by_its_name_alone_is_its_mid_eye_point():
    w = with_bob()
    w.update_remote(["Bob:head", "Bob"], np.array([HEAD, EYES]))
    look(w, "Brad", "b1", 30.0, "Bob")
    run(w, 1.5)
    assert np.all(eye_errors(w, "Brad", EYES) < 1.0)
    assert np.all(eye_errors(w, "Brad", HEAD) > 5.0)


def test_a_remote_points_start_at_the_declared_position():
    w = with_bob()
    look(w, "Brad", "b1", 30.0, "Bob", "skullbase")
    run(w, 1.5)
    assert np.all(eye_errors(w, "Brad", (0.0, 1.5, 2.0)) < 1.0)


def test_an_unknown_remote_joint_is_no_such_target_naming_it():
    w = with_bob()
    look(w, "Brad", "b1", 2.0, "Bob", "x")
    raw = [f for _ in range(3) for f in w.tick()]
    warnings = [p for p in parse(raw, 0) if p.tag == "warningFeedback"]
    assert [(p.type, p.id) for p in warnings] == [("NO_SUCH_TARGET", "b1:b1g")]
    assert any("character 'Bob' has no joint 'x'" in f.xml for f in raw)


def test_a_remote_target_offset_is_in_world_axes():
    w = with_bob()
    w.update_remote(["Bob:head"], HEAD[None])
    look(w, "Brad", "b1", 30.0, "Bob", "head", target_offset=(0.5, 0.0, 0.0))
    run(w, 1.5)
    assert np.all(eye_errors(w, "Brad", HEAD + np.array([0.5, 0.0, 0.0])) < 1.0)


def test_forgetting_a_remote_keeps_gazes_at_its_last_point():
    w = with_bob()
    w.update_remote(["Bob:head"], HEAD[None])
    look(w, "Brad", "b1", 30.0, "Bob", "head")
    run(w, 1.5)
    w.forget_remote("Bob")
    assert w.remote_wanted() == frozenset()
    w.update_remote(["Bob:head"], np.array([[5.0, 0.0, 0.0]]))  # ignored: no such remote now
    run(w, 1.0)
    assert np.all(eye_errors(w, "Brad", HEAD) < 1.0)
    with pytest.raises(WorldError) as err:
        w.forget_remote("Bob")
    assert err.value.code == "unknown_character" and "'Bob'" in err.value.message


def test_remote_wanted_lists_what_running_slots_aim_at_until_they_end():
    w = with_bob()
    w.set_pawn("box", (0.0, 1.0, 1.0))
    w.declare_remote("Eve", ("skullbase",), (2.0, 1.5, 2.0))
    assert w.remote_wanted() == frozenset()
    look(w, "Brad", "b1", 1.0, "Bob", "head")
    look(w, "Rachel", "b2", 3.0, "Bob")
    w.submit_block(block("b3", gaze("b3g", 0.0, 3.0, target="box")), "Brad")
    assert w.remote_wanted() == frozenset()  # nothing admitted before the tick
    w.tick()
    assert w.remote_wanted() == {"Bob:head", "Bob"}
    assert w.remote_wanted() is w.remote_wanted()  # the same set while nothing changes
    run(w, 1.5)  # b1 has ended
    assert w.remote_wanted() == {"Bob"}
    run(w, 2.0)
    assert w.remote_wanted() == frozenset()


def test_a_forgotten_remote_rows_serve_a_new_one_and_others_keep_theirs():
    w = with_bob()
    w.declare_remote("Eve", ("a", "b", "c"), (2.0, 1.5, 2.0))
    w.update_remote(["Eve:c"], np.array([[-1.0, 1.2, 1.5]]))
    look(w, "Brad", "b1", 30.0, "Eve", "c")
    w.forget_remote("Bob")
    w.declare_remote("Zed", ("z",), (0.0, 0.0, 9.0))  # in Bob's old rows
    w.update_remote(["Zed:z", "Zed"], np.array([[3.0, 0.0, 3.0], [3.0, 0.5, 3.0]]))
    run(w, 1.5)
    assert np.all(eye_errors(w, "Brad", (-1.0, 1.2, 1.5)) < 1.0)
    assert w.remote_wanted() == {"Eve:c"}
    look(w, "Rachel", "b2", 30.0, "Zed", "z")
    w.tick()
    assert w.remote_wanted() == {"Eve:c", "Zed:z"}
    many = [f"j{k}" for k in range(40)]  # grows the table past its first rows
    w.declare_remote("Big", many, (0.0, 0.0, 0.0))
    w.update_remote(["Big:j39"], np.array([[0.2, 1.0, 3.0]]))
    look(w, "Brad", "b3", 30.0, "Big", "j39")
    run(w, 1.5)
    assert np.all(eye_errors(w, "Brad", (0.2, 1.0, 3.0)) < 1.0)
    assert np.all(eye_errors(w, "Rachel", (3.0, 0.0, 3.0)) < 1.0)


def test_update_remote_skips_unknown_keys_and_rows_that_are_not_finite():
    w = with_bob()
    w.update_remote(["Bob:head"], HEAD[None])
    look(w, "Brad", "b1", 30.0, "Bob", "head")
    run(w, 1.0)
    bad = np.array([[np.nan, 0.0, 0.0], [1.0, 1.0, 1.0], [np.inf, 1.0, 1.0], [1e9, 0.0, 0.0]])
    for _ in range(30):
        w.update_remote(["Bob:head", "Nobody", "Bob:head", "Bob:head"], bad)
        w.update_remote(["Bob:nose", 7], np.ones((2, 3)))  # type: ignore[list-item]
        w.tick()
    assert np.all(np.isfinite(w.snapshot().stacked))
    assert np.all(eye_errors(w, "Brad", HEAD) < 1.0)


@pytest.mark.parametrize(
    "keys, positions",
    [
        (["Bob"], np.zeros((2, 3))),
        (["Bob"], np.zeros(3)),
        (["Bob"], [["a", "b", "c"]]),
        ("Bob", np.zeros((3, 3))),
        ([["Bob"]], np.zeros((1, 3))),
    ],
)
def test_update_remote_refuses_positions_that_do_not_fit_the_keys(keys, positions):
    w = with_bob()
    with pytest.raises(WorldError) as err:
        w.update_remote(keys, positions)
    assert err.value.code == "bad_value"


def test_remote_names_are_their_own_and_not_pawns_or_characters():
    w = with_bob(limits=Limits(pawns=1))
    w.set_pawn("box", (0.0, 1.0, 1.0))
    w.declare_remote("Eve", ("skullbase",), (2.0, 1.5, 2.0))  # not counted as a pawn
    for name in ("Brad", "box", "Bob"):
        with pytest.raises(WorldError) as err:
            w.declare_remote(name, (), (0.0, 0.0, 0.0))
        assert err.value.code == "duplicate_character" and repr(name) in err.value.message
    with pytest.raises(WorldError) as err:
        w.add_character("Bob")
    assert err.value.code == "duplicate_character" and "remote" in err.value.message
    with pytest.raises(WorldError) as err:
        w.set_pawn("Bob", (0.0, 0.0, 0.0))
    assert err.value.code == "duplicate_character" and "remote" in err.value.message
    assert w.characters == ("Brad", "Rachel") and w.pawns == ("box",)
    scene = w.scene()
    assert [c["name"] for c in scene["characters"]] == ["Brad", "Rachel"]
    assert [p["name"] for p in scene["pawns"]] == ["box"]
    assert w.snapshot().characters == ("Brad", "Rachel")


@pytest.mark.parametrize(
    "name, joints, position, code, words",
    [
        ("Bo b", ("a",), (0, 0, 0), "bad_value", "spaces"),
        ("Bo:b", ("a",), (0, 0, 0), "bad_value", "':'"),
        ("Eve", "head", (0, 0, 0), "bad_value", "list of names"),
        ("Eve", ("a", "a"), (0, 0, 0), "bad_value", "twice"),
        ("Eve", ("a", ""), (0, 0, 0), "bad_value", "non-empty"),
        ("Eve", ("a", 3), (0, 0, 0), "bad_value", "non-empty"),
        ("Eve", ("a",), (0, float("nan"), 0), "bad_value", "finite"),
        ("Eve", ("a",), (0, 0), "bad_value", "3 numbers"),
        ("Eve", tuple(f"j{k}" for k in range(13)), (0, 0, 0), "limit", "max_joints"),
    ],
)
def test_declare_remote_refuses_bad_input_naming_it(name, joints, position, code, words):
    w = with_bob(limits=Limits(joints=12))
    with pytest.raises(WorldError) as err:
        w.declare_remote(name, joints, position)
    assert err.value.code == code and words in err.value.message
    assert "Eve" not in w.remote_wanted()


def test_remote_characters_are_bounded_by_max_characters():
    w = with_bob(max_characters=2)
    w.declare_remote("Eve", (), (0.0, 0.0, 0.0))
    with pytest.raises(WorldError) as err:
        w.declare_remote("Zed", (), (0.0, 0.0, 0.0))
    assert err.value.code == "limit" and "max_characters" in err.value.message


def test_points_are_the_local_mid_eye_and_joint_positions_with_a_found_mask():
    w = with_bob()
    look(w, "Rachel", "b1", 30.0, "Brad")
    run(w, 1.0)
    keys = ["Rachel", "Brad:skullbase", "Nobody", "Rachel:nose", "Bob", "Rachel:skullbase"]
    points, found = w.points(keys)
    assert found.tolist() == [True, True, False, False, False, True]
    pos, _ = world_joints(w, "Brad")
    skull = w.skeleton("Brad").index("skullbase")
    np.testing.assert_allclose(points[0], mid_eye(w, "Rachel"), atol=1e-5)
    np.testing.assert_allclose(points[1], pos[skull], atol=1e-5)
    assert np.all(points[~found] == 0.0)
    w.remove_character("Rachel")
    w.add_character("Carol", position=(5.0, 0.0, 0.0))  # takes Rachel's row
    points, found = w.points(keys)
    assert found.tolist() == [False, True, False, False, False, False]
    assert w.points(["Carol"])[1].tolist() == [True]
    for bad in ("Brad", [["Brad"]]):
        with pytest.raises(WorldError) as err:
            w.points(bad)
        assert err.value.code == "bad_value"


def eye_forwards(w: World, name: str) -> np.ndarray:
    _, rot = world_joints(w, name)
    return quat.rotate(rot[list(w.skeleton(name).eyes)], np.array([0.0, 0.0, 1.0]))


def test_a_remote_gaze_fed_by_points_matches_the_local_gaze_at_the_same_joint():
    facing = (0.0, 1.0, 0.0, 0.0)
    owner = World()
    owner.add_character("Alice", position=(0.3, 0.0, 2.0), rotation=facing)
    owner.add_character("Carl")
    owner.set_pawn("fly", (0.0, 1.5, 0.5))
    look(owner, "Alice", "a1", 10.0, "fly")  # she turns and walks: the point moves
    look(owner, "Carl", "c1", 10.0, "Alice", "skullbase")
    other = World()
    other.add_character("Carl")
    other.declare_remote("Alice2", owner.skeleton("Alice").names, (0.0, 0.0, 0.0))
    look(other, "Carl", "c1", 10.0, "Alice2", "skullbase")
    worst, moved = 0.0, 0.0
    start = owner.points(["Alice:skullbase"])[0][0]
    for k in range(240):
        owner.set_pawn("fly", (0.8 * np.sin(k / 30.0), 1.5, 0.5))
        owner.move_character("Alice", position=(0.3 + 0.5 * np.sin(k / 40.0), 0.0, 2.0))
        points, found = owner.points(["Alice:skullbase"])
        assert found.all()
        other.update_remote(["Alice2:skullbase"], points)
        owner.tick()
        other.tick()
        moved = max(moved, float(np.linalg.norm(points[0] - start)))
        apart = eye_forwards(owner, "Carl") - eye_forwards(other, "Carl")
        worst = max(worst, float(np.abs(apart).max()))
    assert moved > 0.3  # the target did move
    assert worst < 1e-6
