"""Head movements as pure functions of time."""

from __future__ import annotations

import numpy as np
import pytest

from gaze import quat
from realizer import layers
from realizer.heads import HeadMovements


def _angles(lexeme, t, begin=0.0, cycle=0.5, reps=1, amount=1.0, weight=1.0):
    """Angles at time t of a movement at a steady pace of `cycle` s from `begin`."""
    code = np.array([layers.lexeme_code(lexeme)])
    peak = layers.amplitude_deg(code, np.array([amount]))
    n = np.array([reps])
    u = layers.phase(t, *(np.array([begin + f * cycle]) for f in (0.0, 0.5, reps)), n)
    return layers.head_angles(u, code, n, peak, np.array([weight]))[0]


def test_a_nod_dips_down_and_comes_back_each_cycle():
    peak = layers.FULL_AMOUNT_SHARE * layers.NECK_RANGE_DEG[0]
    assert _angles("NOD", 0.25)[0] == pytest.approx(peak)  # mid-cycle: lowest point
    assert _angles("NOD", 0.5, reps=2)[0] == pytest.approx(0.0, abs=1e-9)  # between cycles
    assert _angles("NOD", 0.75, reps=2)[0] == pytest.approx(peak)
    assert np.all(_angles("NOD", 1.2, reps=2) == 0.0)  # after the movement
    assert np.all(_angles("NOD", -0.1) == 0.0)  # before it
    assert _angles("NOD", 0.25)[1:] == pytest.approx([0.0, 0.0])


def test_amount_scales_and_is_clamped():
    assert _angles("NOD", 0.25, amount=0.5)[0] == pytest.approx(_angles("NOD", 0.25)[0] / 2)
    assert _angles("NOD", 0.25, amount=3.0)[0] == pytest.approx(_angles("NOD", 0.25)[0])


def test_a_shake_swings_both_ways_and_a_tilt_leans_right():
    left = _angles("SHAKE", 0.1, cycle=0.5, reps=2)[1]
    right = _angles("SHAKE", 0.4, cycle=0.5, reps=2)[1]
    assert left > 1.0 and right < -1.0
    tilt = _angles("TILT", 0.5, cycle=0.5, reps=2)
    assert tilt[2] == pytest.approx(layers.FULL_AMOUNT_SHARE * layers.NECK_RANGE_DEG[2])
    assert tilt[:2] == pytest.approx([0.0, 0.0])


def test_profiles_start_and_end_at_rest_smoothly():
    for lexeme in layers.LEXEMES:
        for t in (1e-4, 1.0 - 1e-4):
            assert np.abs(_angles(lexeme, t, cycle=0.5, reps=2)).max() < 0.01


def test_the_phase_follows_the_stroke_sync_points():
    # strokeStart 1, stroke 1.5, strokeEnd 4 for 3 cycles: half a cycle in 0.5 s, then
    # 2.5 cycles in 2.5 s; at rest before and after.
    at = [layers.phase(t, *np.array([[1.0], [1.5], [4.0]]), np.array([3])) for t in range(6)]
    assert np.concatenate(at) == pytest.approx([0.0, 0.0, 1.0, 2.0, 3.0, 3.0])
    mid = layers.phase(1.25, *np.array([[1.0], [1.5], [4.0]]), np.array([3]))
    assert mid == pytest.approx([0.25])
    # A movement given no time at all does not move (nor divides by zero).
    flat = layers.phase(2.0, *np.full((3, 1), 2.0), np.array([1]))
    assert flat == pytest.approx([1.0])


def test_a_nod_peaks_at_its_stroke_and_rests_outside_stroke_start_to_end():
    code = np.array([layers.lexeme_code("NOD")])
    peak = layers.amplitude_deg(code, np.array([1.0]))

    def pitch(t):
        u = layers.phase(t, np.array([2.0]), np.array([2.4]), np.array([3.0]), np.array([1]))
        return layers.head_angles(u, code, np.array([1]), peak, np.ones(1))[0, 0]

    assert pitch(2.4) == pytest.approx(peak[0])
    assert pitch(1.99) == pitch(3.01) == 0.0
    assert pitch(2.01) > 0.0 and pitch(2.99) > 0.0


def test_interrupted_movements_fade_out():
    stop = np.array([1.0, np.inf])
    assert layers.fade_weight(1.0, stop) == pytest.approx([1.0, 1.0])
    assert layers.fade_weight(1.0 + layers.INTERRUPT_FADE_S / 2, stop) == pytest.approx([0.5, 1.0])
    assert layers.fade_weight(2.0, stop) == pytest.approx([0.0, 1.0])


def test_the_additive_layer_spreads_angles_over_the_chain():
    angles = np.array([[20.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    chain = np.array([4, 5, 6])
    out = layers.head_additive(angles, chain, joints=10)
    assert out.shape == (2, 10, 4)
    assert np.allclose(out[:, [0, 1, 2, 3, 7, 8, 9]], [0, 0, 0, 1])
    assert np.allclose(out[1], [0, 0, 0, 1])
    total = quat.mul(quat.mul(out[0, 4], out[0, 5]), out[0, 6])
    pitch, heading, _ = quat.to_euler(total)
    assert float(pitch) == pytest.approx(20.0)
    assert float(heading) == pytest.approx(0.0, abs=1e-9)


def test_the_additive_layer_holds_only_the_rows_that_move():
    head = (np.array([3]), np.array([[10.0, 0.0, 0.0]]))
    eyes = (np.array([1]), np.array([[0.0, 5.0]]))
    chain, eye_joints = np.array([4, 5]), np.array([8, 9])
    rows, out = layers.additive_layer(head, eyes, chain, eye_joints, joints=10)
    assert rows.tolist() == [1, 3]
    assert out.shape == (2, 10, 4)
    assert np.allclose(out[0, chain], [0, 0, 0, 1])  # row 1: eyes only
    assert float(quat.to_euler(out[0, 8])[1]) == pytest.approx(5.0)
    assert float(quat.to_euler(quat.mul(out[1, 4], out[1, 5]))[0]) == pytest.approx(10.0)
    assert np.allclose(out[1, eye_joints], [0, 0, 0, 1])
    nothing = (np.zeros(0, dtype=np.int64), np.zeros((0, 3)))
    assert layers.additive_layer(nothing, None, chain, eye_joints, joints=10) is None
    assert layers.additive_layer(None, None, chain, eye_joints, joints=10) is None


def test_row_sums_add_up_each_rows_items_and_leave_out_rows_at_rest():
    rows = np.array([2, 7, 9])
    owner = np.array([0, 1, 1, 2])  # row 7 has two items, which cancel out
    values = np.array([[1.0, 0.0], [3.0, 1.0], [-3.0, -1.0], [0.0, 2.0]])
    moving, sums = layers.row_sums(rows, owner, values)
    assert moving.tolist() == [2, 9]
    assert sums.tolist() == [[1.0, 0.0], [0.0, 2.0]]


def test_head_movements_give_the_rows_they_turn_and_their_summed_angles():
    heads = HeadMovements()
    assert heads.angles(0.0) is None
    heads.start(5, "NOD", 0.0, 0.5, 1.0, 1, 1.0)
    heads.start(5, "SHAKE", 0.0, 0.5, 1.0, 1, 1.0)
    heads.start(2, "TILT", 3.0, 3.5, 4.0, 1, 1.0)  # later: row 2 is at rest at t = 0.4
    rows, angles = heads.angles(0.4)
    assert rows.tolist() == [5]
    code = np.array([layers.lexeme_code("NOD"), layers.lexeme_code("SHAKE")])
    each = layers.head_angles(
        np.full(2, 0.4),
        code,
        np.ones(2),
        layers.amplitude_deg(code, np.ones(2)),
        np.ones(2),
    )
    assert angles.tolist() == [(each[0] + each[1]).tolist()]
    assert heads.angles(3.5)[0].tolist() == [2]


def test_unknown_lexeme_is_named():
    with pytest.raises(ValueError, match=r"WAVE.*NOD"):
        layers.lexeme_code("WAVE")
