"""Default timing: filling missing sync points from the given ones (bml.timing.complete)."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bml.timing import (
    EYE_SHIFT_S,
    HEAD_SHIFT_S,
    Segment,
    complete,
    head_segments,
    head_syncs,
    predicted_shift_s,
    seconds_per_word,
)

GAZE = [Segment(0.5, elastic=False), Segment(2.0), Segment(0.5, elastic=False)]


def test_only_start_known_keeps_default_gaps() -> None:
    assert complete([1.0, None, None, None], GAZE, 0.0) == [1.0, 1.5, 3.5, 4.0]


def test_elastic_hold_absorbs_the_span() -> None:
    assert complete([1.0, None, None, 10.0], GAZE, 0.0) == [1.0, 1.5, 9.5, 10.0]


def test_short_span_squeezes_rigid_gaps_and_drops_the_hold() -> None:
    out = complete([1.0, None, None, 1.5], GAZE, 0.0)
    assert out == pytest.approx([1.0, 1.25, 1.25, 1.5])


def test_backwards_from_a_late_time_stops_at_the_floor() -> None:
    assert complete([None, None, None, 1.0], GAZE, 0.0) == pytest.approx([0.0, 1 / 6, 5 / 6, 1.0])
    assert complete([None, None, None, 1.0], GAZE, None) == pytest.approx([-2.0, -1.5, 0.5, 1.0])


def test_all_elastic_segments_scale_proportionally() -> None:
    segments = [Segment(1.0), Segment(3.0)]
    assert complete([0.0, None, 8.0], segments, 0.0) == [0.0, 2.0, 8.0]


def test_zero_length_segments_split_evenly() -> None:
    assert complete([0.0, None, None, 3.0], [Segment(0.0)] * 3, 0.0) == [0.0, 1.0, 2.0, 3.0]


def test_needs_a_known_time() -> None:
    with pytest.raises(ValueError, match="at least one"):
        complete([None, None], [Segment(1.0)], 0.0)


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_completion_is_ordered_and_keeps_what_was_given(data) -> None:
    n = data.draw(st.integers(2, 8))
    segments = [
        Segment(data.draw(st.floats(0, 5)), elastic=data.draw(st.booleans())) for _ in range(n - 1)
    ]
    raw = sorted(data.draw(st.lists(st.floats(0, 100), min_size=n, max_size=n)))
    mask = data.draw(st.lists(st.booleans(), min_size=n, max_size=n).filter(any))
    known = [t if keep else None for t, keep in zip(raw, mask, strict=True)]
    out = complete(known, segments, 0.0)
    assert all(a <= b + 1e-9 for a, b in itertools.pairwise(out))
    assert all(o == pytest.approx(k) for o, k in zip(out, known, strict=True) if k is not None)
    assert min(out) >= -1e-9


def test_predicted_shift() -> None:
    kw = {"head_speed": None, "eye_speed": None, "time_hint": None}
    assert predicted_shift_s(eyes_only=False, **kw) == HEAD_SHIFT_S
    assert predicted_shift_s(eyes_only=True, **kw) == EYE_SHIFT_S
    assert (
        predicted_shift_s(eyes_only=False, head_speed=60.0, eye_speed=None, time_hint=None) == 0.5
    )
    assert predicted_shift_s(eyes_only=True, head_speed=60.0, eye_speed=3000.0, time_hint=None) == (
        EYE_SHIFT_S
    )
    assert predicted_shift_s(eyes_only=False, head_speed=60.0, eye_speed=None, time_hint=2.0) == 2.0


def test_head_segments_spread_the_strokes() -> None:
    syncs = head_syncs(3)
    assert syncs == (
        "start", "ready", "strokeStart", "stroke", "stroke:2", "stroke:3", "strokeEnd", "relax",
        "end",
    )  # fmt: skip
    segments = head_segments("NOD", 3)
    assert len(segments) == len(syncs) - 1
    assert sum(s.length for s in segments) == pytest.approx(3 * 0.6)
    times = complete([0.0] + [None] * (len(syncs) - 1), segments, 0.0)
    strokes = times[3:6]
    assert strokes[1] - strokes[0] == pytest.approx(strokes[2] - strokes[1])


def test_seconds_per_word() -> None:
    assert seconds_per_word(150.0) == pytest.approx(0.4)
    assert seconds_per_word(60.0) == 1.0


def _head_times(lexeme: str, repetition: int, given: dict[str, float]) -> dict[str, float]:
    syncs = head_syncs(repetition)
    out = complete([given.get(s) for s in syncs], head_segments(lexeme, repetition), 0.0)
    return dict(zip(syncs, out, strict=True))


def test_a_long_head_span_puts_the_movement_in_its_middle_at_its_pace() -> None:
    # Issue 22: a 5 s nod moves for one 0.6 s cycle, so its stroke sync points say when.
    t = _head_times("NOD", 1, {"start": 0.0, "end": 5.0})
    assert [t[s] for s in ("ready", "strokeStart", "stroke", "strokeEnd", "relax")] == (
        pytest.approx([2.2, 2.2, 2.5, 2.8, 2.8])
    )


def test_given_stroke_times_set_the_movement_and_short_spans_squeeze_it() -> None:
    slow = _head_times("SHAKE", 2, {"strokeStart": 1.0, "strokeEnd": 4.0})
    # 2 cycles over 3 s: the first extreme half a cycle in, the second one cycle later.
    assert (slow["stroke"], slow["stroke:2"]) == (pytest.approx(1.75), pytest.approx(3.25))
    assert (slow["start"], slow["end"]) == (pytest.approx(1.0), pytest.approx(4.0))
    quick = _head_times("NOD", 1, {"start": 0.0, "end": 0.3})
    assert (quick["strokeStart"], quick["stroke"], quick["strokeEnd"]) == pytest.approx(
        (0.0, 0.15, 0.3)
    )
