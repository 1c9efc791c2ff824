"""The human profile meets the literature's bands; smartbody-2009 stays the paper's controller.

Both profiles run realizer.kinematics' amplitude battery through the World at 1 kHz (eye-only,
head and whole-body shifts of 5-90 degrees, horizontal and vertical), once per module.
"""

from __future__ import annotations

import pytest

from realizer import kinematics


@pytest.fixture(scope="module")
def human() -> dict[kinematics.Shift, dict[str, float]]:
    return {r.shift: kinematics.measure(r) for r in kinematics.record("human")}


@pytest.fixture(scope="module")
def paper() -> dict[kinematics.Shift, dict[str, float]]:
    return {r.shift: kinematics.measure(r) for r in kinematics.record("smartbody-2009")}


@pytest.mark.parametrize("band", kinematics.BANDS, ids=lambda b: b.code)
def test_the_human_profile_meets_the_band(human: dict, band: kinematics.Band) -> None:
    value, ok = band.check(human)
    assert ok, f"{band.code} {band.what}: {value}, expected {band.band} ({band.source})"


def test_the_smartbody_2009_profile_keeps_the_papers_speed_limits(paper: dict) -> None:
    # Eyes at the constant 1000 deg/s of October 2008, rectangles: full speed from the first
    # sample; the head at 180 deg/s whatever the amplitude.
    for a in (10, 20, 30):
        eyes = paper[kinematics.Shift("EYES", a)]
        assert eyes["eye_peak_velocity"] == pytest.approx(1000.0, rel=0.02)
        assert eyes["velocity_step"] > 0.9
    for a in (30, 60, 90):
        assert paper[kinematics.Shift("NECK", a)]["head_peak_velocity"] == pytest.approx(
            180.0, rel=0.03
        )


def test_the_smartbody_2009_profile_takes_a_fixed_share_of_every_shift(paper: dict) -> None:
    shares = [paper[kinematics.Shift("NECK", a)]["head_share"] for a in (5, 10, 20, 30, 40)]
    assert max(shares) - min(shares) < 0.02 and 0.7 < shares[0] < 0.8
    # and fails the bands the human profile is for
    failing = {b.code for b in kinematics.BANDS if not b.check(paper)[1]}
    assert {"E1", "E2", "E3b", "H1", "H3", "T1"} <= failing
