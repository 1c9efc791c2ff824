"""Eye saccades: the "Eyes Alive" statistics, the main sequence, and saccades over a gaze."""

from __future__ import annotations

import numpy as np
import pytest
from test_realizer_support import BLUEBOX, block, eye_errors, gaze, run, world

from bml.plan import Behaviour, SaccadeSpec
from realizer import saccades


def test_the_main_sequence_and_the_move_profile():
    assert saccades.saccade_seconds(np.array([0.0, 10.0]))[1] == pytest.approx(0.049)
    assert saccades.saccade_seconds(np.array([0.0]))[0] == pytest.approx(0.025)
    s = np.array([-1.0, 0.0, 0.5, 1.0, 2.0])
    assert saccades.minimum_jerk(s) == pytest.approx([0.0, 0.0, 0.5, 1.0, 1.0])


def test_a_saccade_follows_the_minimum_jerk_profile_between_its_ends():
    # 10 s^3 - 15 s^4 + 6 s^5: slow out, fastest mid-way (1.875 x the mean speed), slow in.
    # The quarter points tell it from a linear or an ease-in-only profile.
    s = np.array([0.1, 0.25, 0.75, 0.9])
    expected = [0.00856, 0.103515625, 0.896484375, 0.99144]
    assert saccades.minimum_jerk(s) == pytest.approx(expected, abs=1e-12)
    h = 1e-6
    speed = saccades.minimum_jerk(np.array([0.5 + h])) - saccades.minimum_jerk(np.array([0.5 - h]))
    assert speed[0] / (2 * h) == pytest.approx(1.875, rel=1e-6)
    # A 10 deg move lasts its main-sequence 49 ms and is a tenth done at a quarter of it.
    origin, goal = np.array([[0.0, 0.0]]), np.array([[0.0, 10.0]])
    quarter = saccades._position(origin, goal, 0.25 * 0.049)
    assert quarter[0] == pytest.approx([0.0, 1.03515625], abs=1e-9)


def test_magnitudes_are_exponential_and_capped():
    u = np.array([1.0, np.exp(-1.0), 1e-9])
    assert saccades.magnitude_deg(u, np.array(10.0)) == pytest.approx([0.0, 6.9, 10.0])


def test_polar_offsets_follow_our_conventions():
    up = saccades.polar_to_pitch_heading(np.float64(0.0), np.float64(5.0))
    right = saccades.polar_to_pitch_heading(np.float64(90.0), np.float64(5.0))
    assert up == pytest.approx([-5.0, 0.0])  # negative pitch looks up
    assert right == pytest.approx([0.0, -5.0], abs=1e-12)  # negative heading turns right


def test_a_schedule_is_repeatable_and_starts_and_ends_on_the_target():
    times, goals = saccades.schedule("TALK", 2.0, 60.0, seed=5)
    again = saccades.schedule("TALK", 2.0, 60.0, seed=5)
    other = saccades.schedule("TALK", 2.0, 60.0, seed=6)
    assert np.array_equal(times, again[0]) and np.array_equal(goals, again[1])
    assert not np.array_equal(times, other[0])
    assert times[0] == 2.0 and np.all(np.diff(times) > 0) and times[-1] <= 60.0
    assert np.all(goals[0] == 0.0) and np.all(goals[-1] == 0.0)
    sizes = np.linalg.norm(goals, axis=1)
    assert sizes.max() <= saccades.MAGNITUDE_CAP_DEG["TALK"] + 1e-9
    assert np.all(sizes[::2] == 0.0)  # every other move goes back to mutual gaze


def test_a_look_away_under_way_at_the_end_is_back_on_mutual_gaze_by_then():
    # THINK is mostly away, so most of these behaviours end during a look away; the end
    # removes the offset, so a return landing after it would be a jump in one frame instead.
    for seed in range(200):
        end = 1.0 + 0.05 * seed
        times, goals = saccades.schedule("THINK", 0.0, end, seed)
        sizes = np.linalg.norm(goals, axis=1)
        assert np.all(sizes[::2] == 0.0) and sizes[-1] == 0.0
        # move k goes from goal k - 1 to goal k (the first from mutual gaze to it)
        lands = times + saccades.saccade_seconds(np.diff(sizes, prepend=0.0))
        assert np.all(lands[:-1] <= times[1:] + 1e-9), seed  # each lands before the next
        assert lands[-1] <= end + 1e-9, seed


def test_listening_holds_mutual_gaze_for_seconds_between_brief_looks_away():
    times, goals = saccades.schedule("LISTEN", 0.0, 3000.0, seed=1)
    spells = np.diff(times)
    mutual, away = spells[0::2], spells[1::2]
    assert np.mean(mutual) == pytest.approx(237.5 / 30, rel=0.1)
    assert np.mean(away) == pytest.approx(13.0 / 30, rel=0.15)
    assert np.linalg.norm(goals, axis=1).max() <= 10.0 + 1e-9


def test_unknown_modes_are_named():
    with pytest.raises(ValueError, match="LISTEN"):
        saccades.Saccades().start(0, "DANCE", 0.0, 1.0, 1)


def test_saccades_give_only_the_rows_whose_eyes_are_off_the_target():
    runs = saccades.Saccades()
    assert runs.offsets(0.0) is None
    runs.start(4, "THINK", 0.0, 60.0, seed=3)
    runs.start(1, "THINK", 100.0, 160.0, seed=3)  # not started yet: row 1 is on the target
    times, goals = saccades.schedule("THINK", 0.0, 60.0, seed=3)
    away = int(np.flatnonzero(np.linalg.norm(goals, axis=1) > 0)[0])
    t = times[away] + 0.1  # the first look away, its saccade (at most 54 ms) over
    assert t < times[away + 1]
    rows, offsets = runs.offsets(t)
    assert rows.tolist() == [4]
    assert offsets == pytest.approx(goals[away][None, :])
    rows, offsets = runs.offsets(0.0)  # on mutual gaze: no row at all
    assert rows.shape == (0,) and offsets.shape == (0, 2)


def _saccade(bid: str, start: float, end: float, mode: str = "TALK") -> Behaviour:
    return Behaviour(
        id=bid, kind="saccade", sync={"start": start, "end": end}, saccade=SaccadeSpec(mode=mode)
    )


def _errors_over(w, seconds):
    out = []
    for _ in range(round(seconds * w.rate)):
        w.tick()
        out.append(float(eye_errors(w, "Brad", BLUEBOX).max()))
    return np.array(out)


def test_saccades_ride_on_a_gaze_and_stop_with_their_behaviour():
    w = world(rate=30.0)
    # THINK looks away for long spells; this seed draws two looks away of 6 and 4.8 degrees.
    w.submit_block(block("b1", gaze("g1", 0.0, 30.0), _saccade("eyes", 1.0, 7.0, "THINK")), "Brad")
    run(w, 1.0)
    during = _errors_over(w, 6.0)
    assert during.max() == pytest.approx(6.0, abs=1.0)  # the eyes looked away, as drawn
    assert np.mean(during < 1.0) > 0.2  # and came back to the target between looks
    after = _errors_over(w, 0.5)
    assert after[5:].max() < 1.0  # back on the box once the behaviour ended


def test_saccades_are_deterministic_across_worlds():
    def trace():
        w = world(rate=30.0)
        w.submit_block(
            block("b1", gaze("g1", 0.0, 10.0), _saccade("s1", 0.0, 4.0, "THINK")), "Brad"
        )
        poses = []
        for _ in range(120):
            w.tick()
            poses.append(w.snapshot().joints[0].copy())
        return np.array(poses)

    first = trace()
    assert np.array_equal(first, trace())
    assert np.ptp(first[:, -1], axis=0).max() > 0.01  # the eyes did move


def test_an_interrupted_look_away_comes_back_in_one_saccade_not_one_frame():
    w = world(rate=120.0)
    w.submit_block(block("b1", gaze("g1", 0.0, 30.0), _saccade("eyes", 1.0, 7.0, "THINK")), "Brad")
    run(w, 1.0)
    errors = [0.0]
    while not (errors[-1] > 3.0 and abs(errors[-1] - errors[-2]) < 1e-3):  # looking away, still
        w.tick()
        errors.append(float(eye_errors(w, "Brad", BLUEBOX).max()))
        assert w.time < 7.0, "no look away drawn"
    away = errors[-1]
    w.submit_block(block("b2", gaze("g2", 0.0, 30.0), composition="REPLACE"), "Brad")
    back = _errors_over(w, 0.2)
    # A saccade of this size lasts 25 ms + 2.4 ms/deg: several ticks at 120 Hz, each one
    # closer to the target than the last, where the eyes used to jump back in one tick.
    lasts = float(saccades.saccade_seconds(np.array(away))) * w.rate
    moving = back[back > 1.0]
    assert len(moving) >= int(lasts) - 1 >= 3, (away, back[:10])
    assert np.all(np.diff(back[: len(moving) + 1]) < 0.0)
    assert back[-1] < 1.0
    assert w._chars["Brad"].saccades.offsets(w.time) is None  # released once it landed


def test_interrupting_a_return_under_way_lets_it_land_as_it_would():
    runs = saccades.Saccades()
    run_id = runs.start(0, "THINK", 0.0, 60.0, seed=3)
    times, goals = saccades.schedule("THINK", 0.0, 60.0, seed=3)
    k = int(np.flatnonzero(np.linalg.norm(goals, axis=1) > 0)[0]) + 1  # the first return
    assert not goals[k].any()
    lasts = float(saccades.saccade_seconds(np.linalg.norm(goals[k - 1])))
    t = times[k] + 0.9 * lasts
    before = runs.offsets(t)[1]
    back = runs.interrupt(run_id, t)
    # A new saccade from here would start at rest and take at least 25 ms: the eyes would
    # stall just short of the target.
    assert back == pytest.approx(0.1 * lasts)
    assert runs.offsets(t)[1] == pytest.approx(before)
    assert runs.offsets(t + back)[0].shape == (0,)  # landed
    assert runs.offsets(times[k + 1] + 0.1)[0].shape == (0,)  # and no later look away
