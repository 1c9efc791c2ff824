"""gaze.laws against the literature's worked values (../shared/reference/gaze-physiology.md)."""

from __future__ import annotations

import numpy as np
import pytest

from gaze import laws


@pytest.mark.parametrize(("amplitude", "ms"), [(5, 32), (10, 43), (20, 65), (30, 87), (40, 109)])
def test_saccade_duration_is_the_main_sequence(amplitude: float, ms: float) -> None:
    assert 1000 * laws.saccade_duration(amplitude) == pytest.approx(ms, abs=0.01)


def test_vertical_saccades_last_longer() -> None:
    assert laws.saccade_duration(20, vertical=1.0) > 1.1 * laws.saccade_duration(20)


@pytest.mark.parametrize(
    ("amplitude", "peak"), [(5, 224), (10, 342), (20, 437), (30, 463), (40, 470)]
)
def test_itti_peak_velocity(amplitude: float, peak: float) -> None:
    assert laws.itti_peak_velocity(amplitude) == pytest.approx(peak, abs=1.0)


def test_peak_ratio_stays_in_its_band() -> None:
    ratios = laws.saccade_peak_ratio(np.linspace(0.1, 120, 500))
    assert ratios.min() >= laws.PEAK_RATIO_MIN and ratios.max() <= laws.PEAK_RATIO_MAX


@pytest.mark.parametrize("k", range(laws.K_MIN, laws.K_MAX + 1))
@pytest.mark.parametrize("peak", [0.3, 0.45, 0.5])
def test_the_profile_is_one_smooth_peak(k: int, peak: float) -> None:
    t = np.linspace(0.0, 1.0, 20001)
    p = laws.profile(t, peak, k)
    v = np.gradient(p, t)
    assert p[0] == 0.0 and p[-1] == pytest.approx(1.0, abs=1e-9)
    assert np.all(np.diff(p) >= -1e-12)  # never back
    assert t[np.argmax(v)] == pytest.approx(peak, abs=0.03)  # flat tops for large k
    assert v.max() == pytest.approx(laws.profile_ratio(k), rel=0.01)
    assert v[0] < 0.01 * v.max() and v[-1] < 0.01 * v.max()  # no step at either end
    # a single peak: rising before it, falling after
    i = int(np.argmax(v))
    assert np.all(np.diff(v[:i]) >= -1e-6) and np.all(np.diff(v[i:]) <= 1e-6)


def test_the_profile_table_is_its_polynomial() -> None:
    u = np.linspace(0.0, 1.0, 7919)
    for k in range(laws.K_MIN, laws.K_MAX + 1):
        exact = np.where(u < 0.4, 0.4 * laws.side_area(u / 0.4, k), 0.0)
        rising = u < 0.4
        assert np.abs(laws.profile(u, 0.4, k)[rising] - exact[rising]).max() < 1e-6


def test_side_area_integrates_its_velocity() -> None:
    u = np.linspace(0.0, 1.0, 100001)
    for k in (1, 4, 9):
        speed = 1.0 - (1.0 - u * u) ** k
        integral = np.concatenate(([0.0], np.cumsum((speed[1:] + speed[:-1]) / 2 * np.diff(u))))
        assert np.abs(laws.side_area(u, k) * integral[-1] - integral).max() < 1e-8


def test_ratio_exponent_inverts_profile_ratio() -> None:
    for k in range(laws.K_MIN, laws.K_MAX + 1):
        assert laws.ratio_exponent(laws.profile_ratio(k)) == k


def test_head_amplitude_follows_the_eye_only_range_and_saturation() -> None:
    assert laws.head_amplitude(10.0) == 0.0 and laws.head_amplitude(15.0) == 0.0
    assert laws.head_amplitude(60.0) == pytest.approx(36.0)  # eyes 24 deg eccentric
    assert laws.head_amplitude(150.0) == pytest.approx(150.0 - laws.EYE_SATURATION_DEG)
    assert laws.head_amplitude(30.0, vertical=1.0) == pytest.approx(0.5 * laws.head_amplitude(30.0))
    assert laws.head_amplitude(30.0, align=1.0) == pytest.approx(30.0)
    amplitudes = np.linspace(0, 180, 361)
    assert np.all(np.diff(laws.head_amplitude(amplitudes)) >= 0)


def test_head_latency_falls_with_amplitude() -> None:
    assert 1000 * laws.head_latency(10.0) == pytest.approx(139.0)
    assert 1000 * laws.head_latency(40.0) == pytest.approx(50.0)
    assert laws.head_latency(2.0) <= 0.150 and laws.head_latency(90.0) == pytest.approx(0.050)


def test_head_peak_velocity_stays_in_the_band_of_large_shifts() -> None:
    heads = laws.head_amplitude(np.array([30.0, 60.0, 90.0]))
    velocity = laws.head_peak_velocity(heads)
    assert np.all((velocity >= 50) & (velocity <= 300)) and np.all(np.diff(velocity) > 0)
    # the duration is the profile's: peak velocity x duration / ratio = amplitude
    assert laws.head_duration(30.0) * laws.head_peak_velocity(30.0) / laws.HEAD_PEAK_RATIO == (
        pytest.approx(30.0)
    )


@pytest.mark.parametrize(("amplitude", "torso"), [(20, 0.0), (40, 0.0), (60, 2.6), (90, 6.0)])
def test_torso_amplitude_is_pejsas_law_past_40_degrees(amplitude: float, torso: float) -> None:
    assert laws.torso_amplitude(amplitude) == pytest.approx(torso, abs=0.1)
    assert laws.torso_amplitude(amplitude, align=1.0) == pytest.approx(amplitude)


def test_torso_latency_comes_after_the_head() -> None:
    amplitudes = np.array([20.0, 40.0, 60.0, 90.0])
    assert np.all(laws.torso_latency(amplitudes) > laws.head_latency(amplitudes))
