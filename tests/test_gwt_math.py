"""Equations 1-4 of the GWT, derive / apply / compose / distill, and the JSON formats."""

from __future__ import annotations

import numpy as np
import pytest

from gaze import gwt
from gaze.gwt import Curve, GWTError, Shift


def shift(curves: dict[str, list[tuple[float, float]]], fps: float = 30.0) -> Shift:
    return Shift(
        curves={
            k: Curve(frames=np.array([p[0] for p in v]), values=np.array([p[1] for p in v]))
            for k, v in curves.items()
        },
        fps=fps,
    )


def test_eq1_ten_neutral_frames_against_thirty_expressive_gives_three() -> None:
    c = gwt.time_scales(np.array([0.0, 30.0]), np.array([0.0, 10.0]))
    assert c.shape == (1,)
    assert c[0] == pytest.approx(3.0)


def test_eq1_per_interval_and_batched() -> None:
    ut = np.array([[0, 4, 10, 12], [5, 6, 7, 9]], dtype=float)
    vt = np.array([[0, 2, 4, 8], [0, 1, 2, 3]], dtype=float)
    # hand-computed: (4/2, 6/2, 2/4) and (1/1, 1/1, 2/1)
    np.testing.assert_allclose(gwt.time_scales(ut, vt), [[2.0, 3.0, 0.5], [1.0, 1.0, 2.0]])


def test_eq1_refuses_times_that_do_not_increase() -> None:
    with pytest.raises(GWTError, match="strictly increase"):
        gwt.time_scales(np.array([0.0, 3.0, 3.0]), np.array([0.0, 1.0, 2.0]))


def test_eq2_offsets() -> None:
    np.testing.assert_allclose(
        gwt.spatial_offsets(np.array([1.0, 20.0, 45.0]), np.array([1.0, 5.0, 2.5])),
        [0.0, 15.0, 42.5],
    )


def test_eq3_as_written_and_signed_differ_on_a_raised_head() -> None:
    raised = np.array([0.0, -6.0, -15.0, -22.0, -20.0, 1.0])
    assert gwt.bias_as_written(raised) == pytest.approx(1.0)
    assert gwt.bias_signed(raised) == pytest.approx(-22.0)
    bowed = np.array([0.0, 12.0, 30.0, 45.0, 44.0])
    assert gwt.bias_as_written(bowed) == pytest.approx(45.0)
    assert gwt.bias_signed(bowed) == pytest.approx(45.0)


def test_eq3_batched_over_curves() -> None:
    b = np.array([[0.0, -3.0, 2.0], [1.0, 4.0, -5.0]])
    np.testing.assert_allclose(gwt.bias_signed(b), [-3.0, -5.0])
    np.testing.assert_allclose(gwt.bias_as_written(b), [2.0, 4.0])


def test_eq4_inverse_of_the_mean_scale() -> None:
    # mean of (0.5, 1.0, 1.5) is 1.0; mean of (0.5, 0.5, 0.8) is 0.6 -> 1/0.6
    assert gwt.velocity_factor(np.array([0.5, 1.0, 1.5])) == pytest.approx(1.0)
    assert gwt.velocity_factor(np.array([0.5, 0.5, 0.8])) == pytest.approx(1 / 0.6)
    assert gwt.velocity_factor(np.array([])) == 1.0


NEUTRAL = shift(
    {
        "head.pitch": [(0, 0.0), (10, 2.0), (20, 4.0), (30, 5.0)],
        "head.heading": [(0, 0.0), (10, 10.0), (20, 25.0), (30, 30.0)],
        "torso.pitch": [(0, 0.0), (10, 1.0), (20, 1.0), (30, 1.0)],
    }
)
BOWED = shift(
    {
        "head.pitch": [(0, 0.0), (30, 20.0), (50, 40.0), (60, 49.0)],
        "head.heading": [(0, 0.0), (30, 10.0), (50, 25.0), (60, 30.0)],
        "torso.pitch": [(0, 0.0), (30, 1.0), (50, 1.0), (60, 1.0)],
    }
)


def test_derive_hand_computed() -> None:
    t = gwt.derive(NEUTRAL, BOWED)
    np.testing.assert_allclose(t.curves["head.pitch"].c, [3.0, 2.0, 1.0])
    np.testing.assert_allclose(t.curves["head.pitch"].b, [0.0, 18.0, 36.0, 44.0])
    np.testing.assert_allclose(t.curves["torso.pitch"].b, [0.0, 0.0, 0.0, 0.0])
    d = gwt.distill(t)
    assert d.bias["HEAD"]["pitch"] == pytest.approx(44.0)
    assert d.bias["BACK"]["pitch"] == 0.0
    assert d.bias["CHEST"]["pitch"] == 0.0  # no shoulders curve: no chest bias
    assert d.speed_factor == pytest.approx(0.5)  # mean c = 2


def test_derive_converts_frame_rates() -> None:
    fast_camera = shift({"head.pitch": [(0, 0.0), (20, 1.0)]}, fps=60.0)
    slow_camera = shift({"head.pitch": [(0, 0.0), (10, 1.0)]}, fps=30.0)
    assert gwt.derive(slow_camera, fast_camera).curves["head.pitch"].c[0] == pytest.approx(1.0)


def test_apply_reproduces_the_expressive_shift_and_layers_on_a_new_one() -> None:
    t = gwt.derive(NEUTRAL, BOWED)
    again = gwt.apply(t, NEUTRAL)
    for key, curve in BOWED.curves.items():
        np.testing.assert_allclose(again.curves[key].frames, curve.frames)
        np.testing.assert_allclose(again.curves[key].values, curve.values)
    # a neutral shift to another target, starting at frame 5: retimed from its own first key
    other = shift({"head.pitch": [(5, 1.0), (9, 1.0), (13, 1.0), (17, 2.0)]})
    styled = gwt.apply(t, other)
    np.testing.assert_allclose(styled.curves["head.pitch"].frames, [5, 17, 25, 29])
    np.testing.assert_allclose(styled.curves["head.pitch"].values, [1.0, 19.0, 37.0, 46.0])


def test_apply_refuses_a_keyframe_count_mismatch() -> None:
    t = gwt.derive(NEUTRAL, BOWED)
    short = shift({"head.pitch": [(0, 0.0), (10, 1.0)]})
    with pytest.raises(GWTError, match=r"head\.pitch.*4 keyframes"):
        gwt.apply(t, short)


def test_derive_refuses_different_curves() -> None:
    with pytest.raises(GWTError, match=r"torso\.pitch"):
        gwt.derive(NEUTRAL, shift({"head.pitch": [(0, 0.0)], "head.heading": [(0, 0.0)]}))


def test_compose_timing_and_posture_from_different_gwts() -> None:
    posture = gwt.GWT(
        curves={"head.pitch": gwt.CurveWarp(c=np.ones(2), b=np.array([0.0, 10.0, 20.0]))},
        name="head_bowed",
    )
    torso = gwt.GWT(
        curves={"torso.pitch": gwt.CurveWarp(c=np.ones(2), b=np.array([0.0, 5.0, 8.0]))},
        name="torso_bowed",
    )
    velocity = gwt.GWT(
        curves={
            "head.pitch": gwt.CurveWarp(c=np.array([0.5, 0.5]), b=np.zeros(3)),
            "torso.pitch": gwt.CurveWarp(c=np.array([0.5, 0.5]), b=np.zeros(3)),
        },
        name="velocity_fast",
    )
    both = gwt.compose([posture, torso, velocity])
    np.testing.assert_allclose(both.curves["head.pitch"].b, [0.0, 10.0, 20.0])
    np.testing.assert_allclose(both.curves["head.pitch"].c, [0.5, 0.5])
    np.testing.assert_allclose(both.curves["torso.pitch"].b, [0.0, 5.0, 8.0])
    d = gwt.distill(both)
    assert d.bias["HEAD"]["pitch"] == pytest.approx(20.0)
    assert d.bias["BACK"]["pitch"] == pytest.approx(8.0)
    assert d.speed_factor == pytest.approx(2.0)
    with pytest.raises(GWTError, match=r"'head_bowed' and 'again'.*head\.pitch"):
        gwt.compose([posture, gwt.GWT(curves=posture.curves, name="again")])


def test_distill_modes_and_bad_mode() -> None:
    raised = gwt.GWT(
        curves={"head.pitch": gwt.CurveWarp(c=np.ones(3), b=np.array([0.0, -10.0, -20.0, -18.0]))}
    )
    assert gwt.distill(raised).bias["HEAD"]["pitch"] == pytest.approx(-20.0)
    assert gwt.distill(raised, "as_written").bias["HEAD"]["pitch"] == pytest.approx(0.0)
    with pytest.raises(GWTError, match="signed"):
        gwt.distill(raised, "largest")  # type: ignore[arg-type]


def test_keyframes_from_samples_mark_the_same_progress() -> None:
    frames = np.arange(61)
    neutral = np.clip(frames / 20.0, 0, 1) * 30.0  # reaches the end at frame 20
    slow = np.clip(frames / 60.0, 0, 1) * 30.0  # at frame 60
    kn = gwt.keyframe_indices(neutral[:, None])
    ks = gwt.keyframe_indices(slow[:, None])
    assert kn.size == ks.size == len(gwt.PROGRESS_FRACTIONS)
    np.testing.assert_allclose(ks[1:], 3 * kn[1:])
    n = gwt.shift_from_samples({"head.heading": neutral}, fps=30.0)
    s = gwt.shift_from_samples({"head.heading": slow}, fps=30.0)
    assert gwt.distill(gwt.derive(n, s)).speed_factor == pytest.approx(1 / 3)


def test_keyframes_refuse_a_still_recording() -> None:
    with pytest.raises(GWTError, match="does not move"):
        gwt.keyframe_indices(np.zeros((10, 2)))


def test_keyframes_of_a_jump_still_get_one_frame_each() -> None:
    jump = np.array([0.0, 0.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0, 10.0])[:, None]
    idx = gwt.keyframe_indices(jump)
    assert idx.tolist() == [0, 2, 3, 4, 5, 6, 7]
    with pytest.raises(GWTError, match="too short"):
        gwt.keyframe_indices(jump[:4])


def test_velocity_factor_refuses_scales_that_are_not_positive() -> None:
    with pytest.raises(GWTError, match="> 0"):
        gwt.velocity_factor(np.array([0.0, 0.0]))


def test_json_round_trip_and_c0_is_null() -> None:
    t = gwt.derive(NEUTRAL, BOWED, name="bowed")
    obj = gwt.gwt_to_json(t)
    assert obj["curves"]["head.pitch"]["c"][0] is None
    back = gwt.gwt_from_json(obj)
    np.testing.assert_allclose(back.curves["head.pitch"].c, t.curves["head.pitch"].c)
    np.testing.assert_allclose(back.curves["head.pitch"].b, t.curves["head.pitch"].b)
    s = gwt.shift_from_json(gwt.shift_to_json(BOWED))
    np.testing.assert_allclose(s.curves["head.pitch"].values, BOWED.curves["head.pitch"].values)


@pytest.mark.parametrize(
    ("obj", "message"),
    [
        ({"format": "other"}, "expected format 'gaze-realizer/shift'"),
        ({"format": "gaze-realizer/shift", "curves": {}}, "non-empty"),
        ({"format": "gaze-realizer/shift", "curves": {"head": [[0, 1]]}}, "<segment>.<dof>"),
        ({"format": "gaze-realizer/shift", "curves": {"head.pitch": [[0, "x"]]}}, "finite number"),
        (
            {"format": "gaze-realizer/shift", "curves": {"head.pitch": [[1, 0], [0, 1]]}},
            "curve 'head.pitch': .*strictly increase",
        ),
        ({"format": "gaze-realizer/shift", "curves": {"torso.roll": []}}, "curve 'torso.roll': "),
        ({"format": "gaze-realizer/shift", "fps": -1, "curves": {"head.pitch": [[0, 0]]}}, "fps"),
    ],
)
def test_bad_shift_json_is_a_clear_error(obj: dict, message: str) -> None:
    with pytest.raises(GWTError, match=message):
        gwt.shift_from_json(obj)


def test_bad_gwt_json_is_a_clear_error() -> None:
    with pytest.raises(GWTError, match="c\\[0\\] null"):
        gwt.gwt_from_json(
            {"format": "gaze-realizer/gwt", "curves": {"head.pitch": {"c": [1, 1], "b": [0, 0]}}}
        )
    with pytest.raises(GWTError, match=r"curve 'head\.pitch': time scales must be > 0"):
        gwt.gwt_from_json(
            {
                "format": "gaze-realizer/gwt",
                "curves": {"head.pitch": {"c": [None, 0.0], "b": [0, 0]}},
            }
        )
