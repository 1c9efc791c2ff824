"""Sync points that match the motion: head movements move between their reported strokeStart
and strokeEnd (issue 22)."""

from __future__ import annotations

import numpy as np
import pytest
from lxml import etree
from test_realizer_support import parse, syncs

from gaze import quat
from gaze.keys import Key
from realizer.world import World

RATE = 60.0
TICK = 1.0 / RATE


def _predicted(feedback, behaviour: str) -> dict[str, float]:
    """The sync times the predictionFeedback gives behaviour "block:beh"."""
    [xml] = [f.xml for f in feedback if f.kind == "prediction"]
    [el] = [e for e in etree.fromstring(xml.encode()) if e.get("id") == behaviour]
    return {k: float(v) for k, v in el.attrib.items() if k not in ("id", "lexeme", "target")}


def _head_motion(bml: str, seconds: float):
    """Run one head behaviour on a lone character: (feedback items, parsed feedback, and the
    neck chain's turn away from its rest pose in degrees on each tick, by block-local time)."""
    w = World(rate=RATE)
    w.add_character("Brad")
    skel = w.skeleton("Brad")
    chain = [j for k in (Key.NECK, Key.HEAD) for j in skel.key_joints[k]]
    rest = skel.rest[chain]
    items, parsed, turn = [], [], []
    w.submit_bml(bml, "Brad")
    for _ in range(round(seconds * RATE)):
        out = w.tick()
        items += out
        parsed += parse(out, w.tick_index)
        local = w.snapshot().joints[0][chain]
        turn.append(float(np.degrees(quat.angle_between(local, rest)).sum()))
    start = next(p.tick for p in parsed if p.id == "b:start")
    times = (np.arange(1, len(turn) + 1) - start) / RATE
    return items, parsed, times, np.array(turn)


@pytest.mark.parametrize(
    "head",
    [
        'lexeme="NOD" start="0" end="5"',  # issue 22: one natural nod in a long span
        'lexeme="SHAKE" repetition="2" start="0.5" end="3"',
        'lexeme="NOD" repetition="3" start="0" stroke="1"',
        'lexeme="TILT" strokeStart="1" strokeEnd="2.5"',  # given: the motion honours them
        'lexeme="NOD" start="0" end="0.3"',  # less time than a cycle: a quicker nod
    ],
)
def test_the_head_moves_exactly_between_its_reported_stroke_start_and_end(head):
    items, parsed, times, turn = _head_motion(f'<bml id="b"><head id="h" {head}/></bml>', 6.0)
    got = dict(syncs(parsed, "b:h"))
    moving = times[turn > 1e-4]
    # Still up to the tick strokeStart is reported on and from the one strokeEnd is: the
    # reported times bracket the motion, to the tick.
    assert got["strokeStart"] - TICK < moving[0] <= got["strokeStart"] + TICK + 1e-9
    assert got["strokeEnd"] - TICK - 1e-9 <= moving[-1] < got["strokeEnd"] + 1e-9
    # In between it moves, passing its rest only between two nods (a shake also mid-cycle).
    inside = turn[(times > got["strokeStart"]) & (times < got["strokeEnd"])]
    repetition = int(head.split('repetition="')[1][0]) if "repetition" in head else 1
    crossings = 2 * repetition - 1 if "SHAKE" in head else repetition - 1
    assert np.count_nonzero(inside <= 1e-4) <= crossings
    # Its largest excursion is at the stroke, within a tick (a nod's, a tilt's; a shake's
    # first swing is near its stroke but its largest is later, under its envelope).
    if "SHAKE" not in head:
        first = turn[times <= got.get("stroke", 0.0) + 0.5 * (got["strokeEnd"] - got["stroke"])]
        assert abs(times[int(np.argmax(first))] - got["stroke"]) <= TICK + 1e-9
    # And the prediction at the block start said the same, to the tick.
    predicted = _predicted(items, "b:h")
    for name in ("ready", "strokeStart", "stroke", "strokeEnd", "relax"):
        assert abs(predicted[name] - got[name]) < TICK + 1e-9, name


def test_a_five_second_nod_reports_when_it_nods():
    _, parsed, times, turn = _head_motion(
        '<bml id="b"><head id="h" lexeme="NOD" start="0" end="5"/></bml>', 6.0
    )
    got = dict(syncs(parsed, "b:h"))
    assert (got["start"], got["end"]) == (0.0, 5.0)
    assert got["strokeStart"] == pytest.approx(2.2, abs=TICK)
    assert got["strokeEnd"] == pytest.approx(2.8, abs=TICK)
    assert times[turn > 1e-4][[0, -1]] == pytest.approx([2.2, 2.8], abs=TICK)
