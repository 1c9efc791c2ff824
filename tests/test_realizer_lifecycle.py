"""Block lifecycle: MERGE, APPEND, REPLACE, feedback order and times, nothing twice."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from lxml import etree
from test_realizer_support import (
    active_controllers,
    block,
    eye_errors,
    gaze,
    nod,
    run,
    syncs,
    world,
    world_joints,
)

from bml.plan import Behaviour, Block, GazeSpec, TargetSpec
from gaze import quat

TICK = 1.0 / 60.0


def _ids(feedback, tag="blockProgress"):
    return [p.id for p in feedback if p.tag == tag]


def test_merge_blocks_start_together_and_report_every_sync_point_on_time():
    w = world()
    w.submit_block(block("b1", gaze("g1", 0.5, 3.0, ready=1.0, relax=2.5)), "Brad")
    w.submit_block(block("b2", nod("n1", 0.2, 1.2)), "Brad")
    feedback = run(w, 4.0)
    assert _ids(feedback) == ["b1:start", "b2:start", "b2:end", "b1:end"]
    starts = [p for p in feedback if p.id in ("b1:start", "b2:start")]
    assert starts[0].global_time == starts[1].global_time == pytest.approx(TICK, abs=1e-3)
    nod_syncs = syncs(feedback, "b2:n1")
    assert [s for s, _ in nod_syncs] == [
        "start",
        "ready",
        "strokeStart",
        "stroke",
        "strokeEnd",
        "relax",
        "end",
    ]
    planned = nod("n1", 0.2, 1.2).sync
    for name, local in nod_syncs:
        assert abs(local - planned[name]) <= TICK + 1e-3
    gaze_syncs = syncs(feedback, "b1:g1")
    assert [s for s, _ in gaze_syncs] == ["start", "ready", "relax", "end"]
    times = dict(gaze_syncs)
    assert times["start"] == pytest.approx(0.5, abs=TICK)
    assert 0.5 <= times["ready"] < 1.0  # acquired before the planned ready, reported then
    assert times["relax"] == pytest.approx(2.5, abs=TICK)
    assert times["end"] == pytest.approx(3.0, abs=TICK)


def test_sync_feedback_carries_block_local_and_global_time():
    w = world()
    run(w, 1.0)
    w.submit_block(block("b1", nod("n1", 0.5, 1.0)), "Brad")
    feedback = run(w, 2.0)
    start = next(p for p in feedback if p.id == "b1:start")
    for p in feedback:
        if p.tag == "syncPointProgress":
            assert p.global_time == pytest.approx(start.global_time + p.time, abs=1e-3)
            assert p.global_time == pytest.approx(p.tick / 60.0, abs=1e-3)


def test_append_starts_on_the_tick_everything_planned_has_ended():
    w = world()
    w.submit_block(block("b1", nod("n1", 0.0, 1.0)), "Brad")
    w.submit_block(block("b2", nod("n2", 0.0, 2.0)), "Brad")
    w.submit_block(block("b3", nod("n3", 0.0, 0.5), composition="APPEND"), "Brad")
    w.submit_block(block("b4", nod("n4", 0.0, 0.5), composition="APPEND"), "Brad")
    feedback = run(w, 4.0)
    order = _ids(feedback)
    assert order == [
        "b1:start",
        "b2:start",
        "b1:end",
        "b2:end",
        "b3:start",
        "b3:end",
        "b4:start",
        "b4:end",
    ]
    at = {p.id: p.global_time for p in feedback if p.tag == "blockProgress"}
    assert at["b3:start"] == at["b2:end"]
    assert at["b4:start"] == at["b3:end"]
    assert at["b3:start"] == pytest.approx(TICK + 2.0, abs=1e-3)


def test_append_with_nothing_planned_starts_now():
    w = world()
    w.submit_block(block("b1", nod("n1", 0.0, 0.5), composition="APPEND"), "Rachel")
    feedback = run(w, 0.1)
    assert _ids(feedback) == ["b1:start"]


def test_replace_interrupts_running_and_pending_blocks_then_starts():
    w = world()
    w.submit_block(block("b1", gaze("g1", 0.0, 10.0), nod("n1", 0.0, 10.0)), "Brad")
    w.submit_block(block("b2", nod("n2", 0.0, 1.0), composition="APPEND"), "Brad")
    w.submit_block(block("other", nod("n9", 0.0, 3.0)), "Rachel")
    feedback = run(w, 1.0)
    w.submit_block(block("b3", nod("n3", 0.0, 0.5), composition="REPLACE"), "Brad")
    after = run(w, 1.0)
    ends = [(p.id, p.status) for p in after if p.tag == "blockProgress"]
    assert ends[:3] == [("b1:end", "interrupted"), ("b2:end", "interrupted"), ("b3:start", None)]
    assert ("b3:end", "complete") in ends
    assert "other:end" not in [i for i, _ in ends]  # another character's block carries on
    # Nothing more from the interrupted blocks, and b2 never started.
    assert not [
        p for p in after if p.id.startswith(("b1:", "b2:")) and p.id not in ("b1:end", "b2:end")
    ]
    assert "b2:start" not in _ids(feedback + after)


def test_an_empty_replace_ends_what_was_running():
    w = world()
    w.submit_block(block("b1", nod("n1", 0.0, 10.0)), "Brad")
    run(w, 0.5)
    w.submit_block(block("b2", composition="REPLACE"), "Brad")
    feedback = run(w, 0.1)
    assert [(p.id, p.status) for p in feedback if p.tag == "blockProgress"] == [
        ("b1:end", "interrupted"),
        ("b2:start", None),
        ("b2:end", "complete"),
    ]


def test_an_interrupted_gaze_fades_back_instead_of_snapping():
    w = world()
    w.submit_block(block("b1", gaze("g1", 0.0, 10.0)), "Brad")
    run(w, 1.5)
    rig, row = w._chars["Brad"].group.rig, w._chars["Brad"].row
    w.submit_block(block("b2", composition="REPLACE"), "Brad")
    run(w, 0.1)
    assert 0.0 < float(rig.weight[row].max()) < 1.0
    run(w, 0.5)
    assert not rig.active[row].any()


def test_nothing_is_reported_twice_and_every_started_block_ends():
    w = world()
    w.submit_block(block("b1", gaze("g1", 0.0, 2.0), nod("n1", 0.5, 1.5)), "Brad")
    w.submit_block(block("b2", gaze("g2", 0.0, 1.0, target="Brad"), composition="APPEND"), "Rachel")
    w.submit_block(block("b3", nod("n3", 0.0, 1.0), composition="APPEND"), "Brad")
    feedback = run(w, 5.0)
    counted = Counter((p.tag, p.id) for p in feedback)
    assert max(counted.values()) == 1
    started = {
        p.id[: -len(":start")]
        for p in feedback
        if p.id.endswith(":start") and p.tag == "blockProgress"
    }
    ended = {
        p.id[: -len(":end")] for p in feedback if p.id.endswith(":end") and p.tag == "blockProgress"
    }
    assert started == ended == {"b1", "b2", "b3"}
    assert all(p.time >= 0 for p in feedback if p.time is not None)


def test_a_block_id_already_running_is_refused():
    w = world()
    w.submit_block(block("b1", nod("n1", 0.0, 2.0)), "Brad")
    run(w, 0.5)
    again = w.submit_block(block("b1", nod("n1", 0.0, 2.0)), "Brad")
    assert [(f.kind, f.status) for f in again] == [("warning", "rejected")]
    feedback = run(w, 2.0)
    assert _ids(feedback) == ["b1:end"]
    # Once it has ended, the id is free again (BMLRealizerTester re-sends its cases).
    w.submit_block(block("b1", nod("n1", 0.0, 0.5)), "Brad")
    assert _ids(run(w, 1.0)) == ["b1:start", "b1:end"]


def test_a_gaze_its_limits_stop_short_reports_ready_when_it_stops():
    w = world()
    # Straight behind Brad, beyond every joint limit: never within 1 degree.
    w.set_pawn("behind", (0.0, 1.6, -3.0))
    w.submit_block(block("b1", gaze("g1", 0.0, 4.0, target="behind", relax=3.5)), "Brad")
    feedback: list = []
    poses = []
    for _ in range(round(3.0 * w.rate)):
        run(w, TICK, feedback)
        poses.append(world_joints(w, "Brad")[1])
    names = syncs(feedback, "b1:g1")
    assert [s for s, _ in names] == ["start", "ready"]
    ready = dict(names)["ready"]
    assert 0.2 < ready < 1.5  # the shift itself, not the planned relax at 3.5 s
    at = round(ready * w.rate) - 1
    # By then the body had stopped: over the next half second no joint turns 1 degree more,
    # while in the 0.4 s before, it was still turning (the human profile's movements ease
    # out, so their last fifth of a second turns less than a degree).
    later = np.degrees(quat.angle_between(poses[at], poses[at + 30]))
    before = np.degrees(quat.angle_between(poses[at - 24], poses[at]))
    assert later.max() < 1.0 < before.max()
    assert eye_errors(w, "Brad", (0.0, 1.6, -3.0)).min() > 10.0  # and never got there


def test_a_prediction_follows_each_block_start():
    w = world()
    w.submit_block(block("b1", nod("n1", 0.0, 1.0)), "Brad")
    feedback = run(w, 0.1)
    assert [p.tag for p in feedback][:2] == ["blockProgress", "predictionFeedback"]
    assert feedback[1].id == "b1"


def test_a_block_end_stops_a_hand_built_gaze_that_names_no_end():
    # A hand-built plan may name only some sync points; a gaze without relax and end has
    # nothing to stop it but its block's end, which finishes every behaviour still running.
    looking = Behaviour(
        id="g1",
        kind="gaze",
        sync={"start": 0.0, "ready": 0.0},
        gaze=GazeSpec(target=TargetSpec(name="bluebox")),
    )
    w = world()
    w.submit_block(Block(id="b1", behaviours=[looking], end=1.0), "Brad")
    run(w, 0.5)
    assert active_controllers(w, "Brad") == 1
    feedback = run(w, 1.0)
    assert [(p.id, p.status) for p in feedback if p.tag == "blockProgress"] == [
        ("b1:end", "complete")
    ]
    assert active_controllers(w, "Brad") == 0


@pytest.mark.parametrize(
    "sync",
    [
        {"start": 0.0, "ready": 0.0, "relax": 0.1, "end": 0.2},
        # A hand-built plan without relax: reported at end then.
        {"start": 0.0, "ready": 0.0, "end": 0.1},
    ],
    ids=["relax", "no-relax"],
)
def test_a_gaze_not_yet_on_its_target_reports_ready_at_relax_or_end(sync: dict[str, float]):
    # Straight behind Brad: neither acquired nor stopped short within the 0.2 s it runs.
    w = world()
    w.set_pawn("behind", (0.0, 1.6, -3.0))
    looking = Behaviour(
        id="g1", kind="gaze", sync=sync, gaze=GazeSpec(target=TargetSpec(name="behind"))
    )
    w.submit_block(Block(id="b1", behaviours=[looking], end=0.2), "Brad")
    names = syncs(run(w, 0.5), "b1:g1")
    assert [s for s, _ in names] == list(sync)
    at = sync.get("relax", sync["end"])
    assert dict(names)["ready"] == pytest.approx(at, abs=TICK)


def test_every_feedback_of_a_block_names_its_character():
    # The server routes feedback by the record's character, clients read the XML's.
    w = world()
    w.submit_block(block("b1", gaze("g1", 0.0, 0.5, target="Brad"), nod("n1", 0.0, 0.5)), "Rachel")
    items = [f for _ in range(round(1.0 * w.rate)) for f in w.tick()]
    assert {f.kind for f in items} == {"block_start", "prediction", "sync", "block_end"}
    for item in items:
        assert item.character == "Rachel"
        assert etree.fromstring(item.xml.encode()).get("characterId") == "Rachel"


def test_a_gaze_that_ends_before_its_block_stops_at_its_own_end():
    w = world()
    w.submit_block(block("b1", gaze("g1", 0.0, 0.5), nod("n1", 0.0, 2.0)), "Brad")
    run(w, 0.25)
    assert active_controllers(w, "Brad") == 1
    feedback = run(w, 0.5)
    assert [s for s, _ in syncs(feedback, "b1:g1")][-1] == "end"
    assert "b1:end" not in _ids(feedback)
    assert active_controllers(w, "Brad") == 0
