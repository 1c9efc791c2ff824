"""gaze.lids: blink kinematics (band B2), the interval distribution, gaze-evoked probability and
the lid's follow of eye pitch, as pure functions sampled at 1 kHz."""

from __future__ import annotations

import numpy as np

from gaze import lids

KHZ = np.arange(0.0, 0.6, 0.001)


def _crossings(values: np.ndarray, level: float) -> np.ndarray:
    """Times (s, on the 1 kHz grid) at which `values` crosses `level`, either way."""
    above = values > level
    return KHZ[1:][above[1:] != above[:-1]]


def test_b2_a_blink_lasts_100_to_400_ms_and_closes_faster_than_it_opens() -> None:
    closure = lids.blink_closure(KHZ)
    start, end = _crossings(closure, 0.05)
    closed, opening = _crossings(closure, 0.95)
    assert 0.1 <= end - start <= 0.4
    closing_s, opening_s = closed - start, end - opening
    assert closing_s <= 0.1 and closing_s < opening_s
    assert closure.max() == 1.0 and closure[0] == 0.0 and closure[-1] == 0.0


def test_the_envelope_rises_holds_and_falls_within_its_sync_points() -> None:
    t = np.array([-0.1, 0.0, 0.15, 0.3, 0.8, 1.3, 1.45, 1.6, 2.0])
    level = lids.envelope(t, 0.0, 0.3, 1.3, 1.6)
    assert level.tolist()[:2] == [0.0, 0.0] and level[-1] == 0.0 and level[-2] == 0.0
    assert level[3] == level[4] == level[5] == 1.0
    assert abs(level[2] - 0.5) < 1e-12 and abs(level[6] - 0.5) < 1e-12
    # A zero-length attack steps straight to full.
    assert lids.envelope(np.array(0.0), 0.0, 0.0, 1.0, 2.0) == 1.0


def test_intervals_are_log_normal_with_the_mean_and_cv_asked_for() -> None:
    mu, sigma = lids.interval_params(20.0, 0.6)
    z = np.random.default_rng(3).standard_normal(200_000)
    intervals = np.exp(mu + sigma * z)
    assert abs(intervals.mean() - 3.0) < 0.03
    assert abs(intervals.std() / intervals.mean() - 0.6) < 0.01
    assert lids.interval_s(np.array([-50.0]), mu, sigma)[0] == lids.MIN_INTERVAL_S


def test_evoked_probability_is_high_over_33_deg_and_none_under_15() -> None:
    p = lids.evoked_probability(np.array([5.0, 14.9, 15.0, 24.0, 33.0, 60.0]))
    assert p[0] == p[1] == p[2] == 0.0
    assert 0.0 < p[3] < p[4]
    assert p[4] >= 0.8 and p[5] == p[4]


def test_b4_the_lid_follows_pitch_with_the_band_gains() -> None:
    pitch = np.array([-20.0, -10.0, 0.0, 10.0, 20.0])
    lid = lids.lid_pitch(pitch)
    down = (lid[4] - lid[2]) / 20.0
    up = (lid[0] - lid[2]) / -20.0
    assert 0.8 <= down <= 1.2 and 0.6 <= up <= 1.1
    narrowing = lids.downgaze_narrowing(np.array([-10.0, 0.0, 40.0]))
    assert narrowing[0] == narrowing[1] == 0.0
    assert abs(narrowing[2] - (9.7 - 6.4) / 9.7) < 1e-12


def test_look_weights_are_clipped_ratios_of_the_range() -> None:
    w = lids.look_weight(np.array([-5.0, 0.0, 20.0, 40.0, 90.0]), 40.0)
    assert w.tolist() == [0.0, 0.0, 0.5, 1.0, 1.0]
