"""Sync points that match the motion: head movements move between their reported strokeStart
and strokeEnd, and the `ready` a gaze's predictionFeedback gives is the one measured (issue 22)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from lxml import etree
from test_realizer_support import mid_eye, parse, syncs

from gaze import laws, profiles, quat
from gaze.keys import Key
from realizer import predict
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


def _gaze(
    amplitude: float,
    gaze: str,
    *,
    rate: float = RATE,
    pitch: float = 0.0,
    profile: str = profiles.SMARTBODY_2009,
):
    """A gaze at a pawn `amplitude` degrees right (and `pitch` up) of where Brad looks, 2 m
    away, in motion `profile`: (predicted ready, measured ready), block-local seconds."""
    w = World(rate=rate, profile=profile)
    w.add_character("Brad")
    a, p = math.radians(amplitude), math.radians(pitch)
    way = np.array([math.sin(a) * math.cos(p), math.sin(p), math.cos(a) * math.cos(p)])
    w.set_pawn("t", tuple(mid_eye(w, "Brad") + 2.0 * way))
    w.submit_bml(f'<bml id="b"><gaze id="g" target="t" end="4" {gaze}/></bml>', "Brad")
    items, parsed = [], []
    for _ in range(round(2.0 * rate)):
        out = w.tick()
        items += out
        parsed += parse(out, w.tick_index)
    return _predicted(items, "b:g")["ready"], dict(syncs(parsed, "b:g"))["ready"]


def _close(predicted: float, measured: float, rate: float = RATE) -> bool:
    return abs(predicted - measured) <= max(2.0 / rate, 0.15 * measured) + 1e-9


@pytest.mark.parametrize("influence", ["NECK", "EYES"])
@pytest.mark.parametrize("amplitude", [5, 10, 20, 30, 40, 45, 60, 75, 90])
def test_the_predicted_ready_is_the_measured_one(amplitude, influence):
    # SmartBody 2009: the eyes land at once within their 40 deg; beyond, the head carries
    # them at 180 deg/s (NECK), or they stop at their limit and settle (EYES only).
    predicted, measured = _gaze(amplitude, f'influence="{influence}" start="0.5"')
    assert _close(predicted, measured), (predicted, measured)


@pytest.mark.parametrize(
    ("amplitude", "gaze"),
    [
        (60, 'influence="NECK" sbm:time-hint="1"'),
        (90, 'influence="WAIST" sbm:joint-speed="60"'),
        (30, 'influence="NECK" sbm:priority-joint="NECK"'),
        (20, 'influence="EYES" sbm:priority-joint="EYES"'),
    ],
)
def test_speeds_time_hints_and_priority_joints_are_predicted(amplitude, gaze):
    predicted, measured = _gaze(amplitude, gaze)
    assert _close(predicted, measured), (predicted, measured)
    assert measured > 0.1 or amplitude <= 20  # these shifts take time: a real test of the model


def test_vertical_shifts_and_other_rates_are_predicted():
    for pitch in (-60, 45):
        assert _close(*_gaze(0, 'influence="NECK"', pitch=pitch))
    assert _close(*_gaze(80, 'influence="NECK"', rate=30.0), rate=30.0)


def test_a_gaze_is_predicted_from_where_the_character_looks_when_its_block_starts():
    w = World(rate=RATE)
    w.add_character("Brad")
    eye = mid_eye(w, "Brad")
    for name, deg in (("left", -50.0), ("right", 50.0)):
        a = math.radians(deg)
        w.set_pawn(name, tuple(eye + 2.0 * np.array([math.sin(a), 0.0, math.cos(a)])))
    w.submit_bml('<bml id="b1"><gaze id="g" target="left" start="0" end="3"/></bml>', "Brad")
    for _ in range(60):
        w.tick()
    w.submit_bml('<bml id="b2"><gaze id="g" target="right" start="0" end="2"/></bml>', "Brad")
    items, parsed = [], []
    for _ in range(60):
        out = w.tick()
        items += out
        parsed += parse(out, w.tick_index)
    predicted, measured = _predicted(items, "b2:g")["ready"], dict(syncs(parsed, "b2:g"))["ready"]
    # A 100 deg shift from the left pawn, not 50 deg from straight ahead.
    assert measured > 0.2 and _close(predicted, measured), (predicted, measured)


@pytest.mark.parametrize("influence", ["NECK", "EYES", "WAIST"])
@pytest.mark.parametrize("amplitude", [5, 10, 20, 30, 40, 60, 90])
def test_the_predicted_ready_is_the_measured_one_in_the_human_profile(amplitude, influence):
    predicted, measured = _gaze(amplitude, f'influence="{influence}" start="0.5"', profile="human")
    assert _close(predicted, measured), (predicted, measured)


def test_a_human_profile_character_is_predicted_by_the_laws():
    predicted, _ = _gaze(30, 'influence="NECK" start="0"', profile=profiles.HUMAN)
    eyes = float(laws.saccade_duration(30.0))
    assert predicted == pytest.approx(predict.reported_after(eyes, RATE), abs=1e-4)
    body = predict.human_ready_s(30.0, eyes_priority=False)
    assert body == pytest.approx(laws.head_latency(30.0) + laws.head_duration(30.0))
    assert predict.human_ready_s(30.0, eyes_priority=True) == pytest.approx(eyes)


def test_a_gaze_the_model_does_not_cover_keeps_the_scheduled_ready():
    # An averted gaze aims beside its target: the schedule's estimate stays.
    text = '<bml id="b"><gaze id="g" target="t" end="4" offsetAngle="20" start="0.5"/></bml>'
    [gaze] = World().parse_bml(text).behaviours
    predicted, _ = _gaze(30, 'offsetAngle="20" start="0.5"')
    assert predicted == pytest.approx(gaze.sync["ready"], abs=1e-4)


def test_a_shift_is_reported_on_the_tick_it_completes_counting_the_start_tick():
    # The rig steps once on the start tick: a shift of one tick is reported at 0.
    assert predict.reported_after(0.0, 60.0) == 0.0
    assert predict.reported_after(1 / 60, 60.0) == 0.0
    assert predict.reported_after(1.5 / 60, 60.0) == pytest.approx(1 / 60)
    assert predict.reported_after(0.1, 60.0) == pytest.approx(5 / 60)
