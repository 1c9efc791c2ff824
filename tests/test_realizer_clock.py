"""The fixed-rate schedule, driven with fake times."""

from __future__ import annotations

import math

import numpy as np
import pytest

from realizer.clock import TickSchedule


def test_on_time_ticks_run_one_each_and_never_drift():
    rate, t0 = 60.0, 1234.5
    schedule = TickSchedule(rate=rate, t0=t0)
    jitter = np.random.default_rng(7).uniform(0.0, 0.9 / rate, size=1_000_000)
    taken = 0
    for k in range(1_000_000):
        taken += schedule.take(t0 + k / rate + jitter[k])
    assert taken == 1_000_000
    assert schedule.overruns == 0 and schedule.skipped == 0
    # The millionth tick is due exactly where k / rate puts it, not where summed periods would.
    assert schedule.due_time(1_000_000) == t0 + 1_000_000 / rate
    assert math.isclose(schedule.wait(t0 + (1_000_000 - 0.5) / rate), 0.5 / rate, rel_tol=1e-6)


def test_nothing_due_before_the_first_tick_time():
    schedule = TickSchedule(rate=50.0, t0=10.0)
    assert schedule.take(9.999) == 0
    assert schedule.wait(9.99) == pytest.approx(0.01)
    assert schedule.take(10.0) == 1
    assert schedule.take(10.0) == 0
    assert schedule.take(10.019) == 0
    assert schedule.take(10.02) == 1


def test_an_overrun_is_counted_once_and_the_schedule_keeps_its_grid():
    schedule = TickSchedule(rate=10.0, t0=0.0, max_burst=4)
    assert schedule.take(0.0) == 1
    # Back 0.35 s late: ticks 1, 2, 3 are due; all run, one overrun.
    assert schedule.take(0.35) == 3
    assert schedule.overruns == 1 and schedule.skipped == 0
    assert schedule.due_time(schedule.next_index) == pytest.approx(0.4)
    assert schedule.take(0.4) == 1
    assert schedule.overruns == 1


def test_a_long_stall_is_skipped_not_replayed():
    schedule = TickSchedule(rate=100.0, t0=0.0, max_burst=4)
    schedule.take(0.0)
    assert schedule.take(2.0) == 4  # 200 ticks were due
    assert schedule.skipped == 196
    assert schedule.overruns == 1
    assert schedule.next_index == 201
    assert schedule.take(2.005) == 0
    assert schedule.take(2.01) == 1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"rate": 0.0, "t0": 0.0}, "rate"),
        ({"rate": float("nan"), "t0": 0.0}, "rate"),
        ({"rate": 60.0, "t0": float("inf")}, "t0"),
        ({"rate": 60.0, "t0": 0.0, "max_burst": 0}, "max_burst"),
    ],
)
def test_bad_schedule_settings_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TickSchedule(**kwargs)
