"""realizer.shards: a big crowd ticks over two processes exactly as in one rig, and survives its
worker's death, bad input and every call a rig takes."""

from __future__ import annotations

import logging
import math
import os
import re
import signal
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from gaze import quat
from gaze.engine import GazeRig
from gaze.keys import Key
from gaze.params import Bias, ControllerParams
from gaze.skeleton import preset
from realizer import shards
from realizer.shards import ShardedRig

SK = preset("smartbody")
J = len(SK.names)
OUTPUTS = ("world_pos", "world_rot", "weight", "error_deg", "acquired", "settled")


@pytest.fixture(autouse=True)
def small_rounds(monkeypatch: pytest.MonkeyPatch) -> None:
    # Rounds of 8 rows: a crowd of a few dozen spans many rounds, as 10,000 do with 512.
    monkeypatch.setattr(shards, "ROUND", 8)


class Crowd:
    """One rig and its inputs, which follow the rig's capacity (rows added later get theirs)."""

    def __init__(self, rig: Any) -> None:
        self.rig = rig
        self.targets = np.zeros((0, 2, 3))
        self.is_dir = np.zeros((0, 2), dtype=bool)
        self.root_pos = np.zeros((0, 3))
        self.nod: dict[int, float] = {}
        self.tick = 0

    def add(self, n: int, params: ControllerParams | None = None) -> list[int]:
        rows = []
        for _ in range(n):
            row = self.rig.add_character()
            self._fit()
            self.rig.start(row, 0, params or ControllerParams(), order=0)
            rows.append(row)
        return rows

    def _fit(self) -> None:
        c = self.rig.capacity
        for name in ("targets", "is_dir", "root_pos"):
            old = getattr(self, name)
            new = np.zeros((c, *old.shape[1:]), dtype=old.dtype)
            new[: len(old)] = old
            setattr(self, name, new)

    def step(self, measure: bool = True) -> np.ndarray:
        c = self.rig.capacity
        phase = np.arange(c) * 0.37 + self.tick * 0.05
        self.targets[:, 0] = np.stack(
            [2.0 * np.sin(phase), 1.6 + 0.3 * np.sin(2 * phase), 1.0 + np.cos(phase)], axis=-1
        )
        self.targets[:, 1] = self.targets[:, 0, ::-1]
        rows = np.array(sorted(self.nod), dtype=np.int64)
        additive = None
        if len(rows):
            additive = quat.identity((len(rows), J))
            head = SK.key_joints[Key.HEAD][0]
            angles = [10.0 * math.sin(self.tick / 7.0 + self.nod[r]) for r in rows]
            additive[:, head] = [quat.from_euler(a, 0.0, 0.0) for a in angles]
        self.tick += 1
        return self.rig.step(
            1.0 / 60.0,
            self.root_pos,
            quat.identity(c),
            np.asfortranarray(quat.identity((c, J))),
            self.targets,
            self.is_dir,
            additive,
            additive_rows=rows if len(rows) else None,
            measure=measure,
        )


def _pair(n: int = 40, **kwargs: Any) -> tuple[Crowd, Crowd]:
    """The same crowd in one plain rig and in a rig that shards from 10 active slots."""
    crowds = (
        Crowd(GazeRig(SK, layers=2, capacity=4)),
        Crowd(ShardedRig(SK, layers=2, capacity=4, shards=2, shard_slots=10, **kwargs)),
    )
    for crowd in crowds:
        crowd.add(n)
    return crowds


def _both(pair: tuple[Crowd, Crowd], change: Callable[[Crowd], Any]) -> None:
    for crowd in pair:
        change(crowd)


# A new Python with numpy takes a few hundred milliseconds to come up; a loaded machine more.
WORKER_START_S = 30.0


def _until_sharded(pair: tuple[Crowd, Crowd]) -> None:
    """Tick both until the sharded rig's worker is up and it shards (in step, as it comes)."""
    since = time.monotonic()
    while time.monotonic() - since < WORKER_START_S:
        _assert_same(pair, *(c.step() for c in pair))
        if pair[1].rig.sharded:
            return
        time.sleep(0.01)
    raise AssertionError("the rig never sharded")


def _assert_same(pair: tuple[Crowd, Crowd], one: np.ndarray, sharded: np.ndarray) -> None:
    np.testing.assert_array_equal(sharded, one)
    for name in OUTPUTS:
        np.testing.assert_array_equal(getattr(pair[1].rig, name), getattr(pair[0].rig, name))


def test_a_sharded_rig_ticks_bit_for_bit_as_one_rig() -> None:
    pair = _pair()
    sharded = pair[1].rig
    assert not sharded.sharded
    _both(pair, lambda c: c.rig.remove_character(17))  # a gap in the rows
    _until_sharded(pair)
    assert sharded._workers and sharded._local is not None  # a worker process ticks rows
    worker_row = next(r for r in range(40) if shards._Deal(2).owner(r)[0] == 1 and r != 17)

    def busy(c: Crowd) -> None:
        c.nod.update({3: 0.0, worker_row: 1.0})
        c.is_dir[5, 0] = True
        c.rig.start(worker_row, 1, ControllerParams(low=Key.NECK), order=1, fade_in=0.3)
        c.rig.update(2, 0, ControllerParams(bias={Key.HEAD: Bias(pitch=10.0)}, time_hint=0.5))
        # Smoothing on one row of shard 0 only: the other rows of its batch must not change.
        c.rig.update(1, 0, ControllerParams(smoothing={Key.EYES: 0.2}))
        c.rig.fade(4, 0, to=0.2, seconds=0.5)
        c.rig.stop(6, 0)

    _both(pair, busy)
    for tick in range(90):
        if tick == 30:  # grows the rig past its capacity while sharded
            _both(pair, lambda c: c.add(40, ControllerParams(low=Key.HEAD)))
        if tick == 50:
            _both(pair, lambda c: c.rig.remove_character(worker_row))
            _both(pair, lambda c: c.nod.pop(worker_row))
        _assert_same(pair, *(c.step(measure=tick % 3 == 0) for c in pair))
    assert sharded.sharded and sharded.capacity > 64
    # The rows really moved: the crowd is not standing in its rest pose.
    assert not np.allclose(pair[0].rig.world_rot[:40], pair[0].rig.world_rot[0])
    sharded.close()


def test_reads_of_a_sharded_rig_answer_for_every_row() -> None:
    pair = _pair()
    _until_sharded(pair)
    row = next(r for r in range(40) if shards._Deal(2).owner(r)[0] == 1)
    params = ControllerParams(low=Key.NECK, smoothing={Key.EYES: 0.2})
    _both(pair, lambda c: c.rig.start(row, 1, params, order=1))
    assert pair[1].rig.params(row, 1) == params
    assert pair[1].rig.key_values(row, 1) == pair[0].rig.key_values(row, 1)
    assert pair[1].rig.active[row].tolist() == [True, True]
    pair[1].rig.close()


def test_calls_and_input_are_checked_before_a_shard_sees_them() -> None:
    pair = _pair()
    _until_sharded(pair)
    row = next(r for r in range(40) if shards._Deal(2).owner(r)[0] == 1)
    with pytest.raises(ValueError, match="fade_in"):
        pair[1].rig.start(row, 1, ControllerParams(), order=1, fade_in=-1.0)
    with pytest.raises(ValueError, match="not running"):
        pair[1].rig.update(row, 1, ControllerParams())
    good = pair[1].targets[row, 0].copy()
    pair[1].targets[row, 0] = np.nan
    with pytest.raises(ValueError, match="targets"):
        pair[1].rig.step(
            1.0 / 60.0,
            pair[1].root_pos,
            quat.identity(pair[1].rig.capacity),
            quat.identity((pair[1].rig.capacity, J)),
            pair[1].targets,
            pair[1].is_dir,
        )
    pair[1].targets[row, 0] = good
    for _ in range(20):  # nothing of the refused calls or tick stayed behind
        _assert_same(pair, *(c.step() for c in pair))
    pair[1].rig.close()


def test_the_crowd_shrinking_brings_its_rows_back_into_one_process() -> None:
    pair = _pair()
    _until_sharded(pair)
    for _ in range(10):
        _assert_same(pair, *(c.step() for c in pair))
    for row in range(40):
        if row != 9:  # one active slot stays: fewer than a quarter of 10
            _both(pair, lambda c, r=row: c.rig.remove_character(r))
    _assert_same(pair, *(c.step() for c in pair))
    assert not pair[1].rig.sharded and not pair[1].rig._workers
    for _ in range(20):
        _assert_same(pair, *(c.step() for c in pair))


@pytest.mark.parametrize("when", ["between ticks", "during a tick"])
def test_a_killed_worker_loses_no_character(caplog: pytest.LogCaptureFixture, when: str) -> None:
    pair = _pair()
    _until_sharded(pair)
    for _ in range(30):
        _assert_same(pair, *(c.step() for c in pair))
    rig, reference = pair[1].rig, pair[0].rig
    lost = next(r for r in range(40) if shards._Deal(2).owner(r)[0] == 1)
    before = rig.world_rot[lost].copy()
    worker = rig._workers[0]
    if when == "between ticks":
        worker._process.kill()
        worker._process.wait()
    else:
        send = worker.tick

        def send_then_die(*args: Any) -> None:
            # Stopped before the tick is sent, the worker cannot answer it before it dies:
            # without the stop, it often answers before the SIGKILL lands.
            worker._process.send_signal(signal.SIGSTOP)
            os.waitpid(worker._process.pid, os.WUNTRACED)  # returns once it has stopped
            send(*args)
            worker._process.kill()
            worker._process.wait()

        worker.tick = send_then_die
    with caplog.at_level(logging.ERROR, logger="realizer.shards"):
        pose = pair[1].step()
    pair[0].step()
    assert "gaze worker 1 failed" in caplog.text
    assert np.isfinite(pose).all() and not rig.sharded
    # The lost rows stood where they were last seen, and go on from there in this process.
    np.testing.assert_allclose(rig.world_rot[lost], before, atol=1e-6)
    for _ in range(180):
        pose = pair[1].step()
        pair[0].step()
    assert np.isfinite(pose).all()
    # Every character follows its target again as closely as in the crowd that lost nothing.
    assert np.abs(rig.error_deg[:40] - reference.error_deg[:40]).max() < 0.5
    assert not rig.sharded  # and the rig does not try again


def test_a_worker_that_cannot_start_leaves_the_rig_in_one_process(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setattr(sys, "executable", "/bin/false")
    pair = _pair()
    with caplog.at_level(logging.ERROR, logger="realizer.shards"):
        # The first tick starts the worker. Once /bin/false has exited, the next tick hears
        # it is gone. It may exit before the rig's first message: then that tick's start
        # fails instead, as "cannot start gaze workers"; either way it ticks in one process.
        _assert_same(pair, *(c.step() for c in pair))
        for worker in pair[1].rig._workers:
            assert worker._process.wait(timeout=WORKER_START_S) == 1
        _assert_same(pair, *(c.step() for c in pair))
    assert re.search(
        r"(failed to start|cannot start gaze workers).*ticking in one process", caplog.text
    )
    assert not pair[1].rig.sharded and not pair[1].rig._workers
    for _ in range(5):
        _assert_same(pair, *(c.step() for c in pair))


def test_rows_are_dealt_in_runs_and_numbered_in_their_shard() -> None:
    deal = shards._Deal(2)
    owners = [deal.owner(r) for r in range(32)]
    assert [k for k, _ in owners] == ([0] * 4 + [1] * 4) * 4
    assert [local for k, local in owners if k == 1] == list(range(16))
    rows = np.arange(32)
    assert deal.view(rows, 1).ravel().tolist() == [r for r in rows if owners[r][0] == 1]
    three = shards._Deal(3)
    assert three.bounds == [0, 2, 5, 8] and sum(three.count(k, 32) for k in range(3)) == 32
    assert deal.rounded(4) == 4 and deal.rounded(9) == 16 and deal.rounded(16) == 16


def _worker_rows(n: int = 40) -> list[int]:
    return [r for r in range(n) if shards._Deal(2).owner(r)[0] == 1]


def test_calls_right_after_a_tick_are_not_undone_by_its_outputs() -> None:
    """The outputs of a sharded tick are gathered when read; a call on a worker's row between
    the tick and the read must stand (stop clears the row's error, remove its pose)."""
    pair = _pair()
    _until_sharded(pair)
    stopped, removed, started = _worker_rows()[:3]
    for _ in range(5):
        for crowd in pair:
            crowd.step()
    _both(pair, lambda c: c.rig.stop(stopped, 0))
    _both(pair, lambda c: c.rig.remove_character(removed))
    _both(pair, lambda c: c.rig.start(started, 1, ControllerParams(), order=1))
    for name in OUTPUTS:
        np.testing.assert_array_equal(getattr(pair[1].rig, name), getattr(pair[0].rig, name))
    for crowd in pair:
        crowd.step(measure=False)
    np.testing.assert_array_equal(pair[1].rig.error_deg, pair[0].rig.error_deg)
    assert pair[1].rig.error_deg[started, 1] == 180.0  # not measured yet
    pair[1].rig.close()


def test_key_values_of_a_worker_row_carry_its_time_hint() -> None:
    pair = _pair()
    _until_sharded(pair)
    row = _worker_rows()[0]
    _both(pair, lambda c: c.rig.update(row, 0, ControllerParams(time_hint=0.5)))
    for crowd in pair:
        crowd.step()
    hinted = pair[1].rig.key_values(row, 0)
    assert hinted == pair[0].rig.key_values(row, 0)
    assert hinted != pair[1].rig.mirror.key_values(row, 0)  # the mirror never ticks it
    pair[1].rig.close()


def test_moving_rows_of_a_sharded_rig_brings_them_home_first() -> None:
    pair = _pair()
    _until_sharded(pair)
    for _ in range(5):
        _assert_same(pair, *(c.step() for c in pair))
    rows = _worker_rows()[:2]
    state, expected = pair[1].rig.export_rows(rows), pair[0].rig.export_rows(rows)
    assert not pair[1].rig.sharded
    for name, values in expected.arrays.items():
        np.testing.assert_array_equal(state.arrays[name], values, err_msg=name)
    _both(pair, lambda c: c.rig.reserve(2 * c.rig.capacity))
    _both(pair, lambda c: c._fit())
    for _ in range(20):  # it shards again and ticks on alike
        _assert_same(pair, *(c.step() for c in pair))
        time.sleep(0.01)
    pair[1].rig.close()


def test_a_worker_dying_beside_a_removed_row_with_a_non_finite_root() -> None:
    """A removed row's inputs are not checked (they are anything); resuming the lost rows
    must not trip over them."""
    pair = _pair()
    _until_sharded(pair)
    gone = _worker_rows()[0]
    pair[1].rig.remove_character(gone)
    pair[1].root_pos[gone] = np.nan
    pair[1].step()
    pair[1].rig._workers[0]._process.kill()
    pair[1].rig._workers[0]._process.wait()
    pose = pair[1].step()
    assert np.isfinite(np.delete(pose, gone, axis=0)).all() and not pair[1].rig.sharded
    pair[1].step()


def _busy_world(sharded: bool) -> Any:
    """A world of 30 characters gazing at a pawn, at each other and at joints, nodding and
    shifting their rest gaze; sharded (from 10 active slots, in rounds of 8) or not."""
    from realizer.world import World

    world = World(rate=60)
    world.set_pawn("box", (0.5, 1.4, 2.0))
    for k in range(30):
        world.add_character(f"c{k}", "smartbody", position=(0.7 * k, 0.0, 0.0))
    for k in range(30):
        target = ("box", f"c{(k + 7) % 30}", f"c{(k + 3) % 30}:skullbase")[k % 3]
        bml = (
            f'<bml id="b{k}"><gaze id="g" target="{target}" influence="NECK" start="0" '
            f'end="{1.0 + 0.1 * k}"/>'
            + ('<head id="h" lexeme="NOD" start="0.2" end="1.2"/>' if k % 4 == 0 else "")
            + (
                '<gazeShift id="s" target="box" influence="HEAD" start="0.5" end="1"/>'
                if k % 5 == 0
                else ""
            )
            + "</bml>"
        )
        world.submit_bml(bml, f"c{k}")
    if sharded:
        world._groups[0].rig.shard_slots = 10
    return world


def test_a_world_moves_the_same_with_its_crowd_sharded(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(shards, "default_shards", lambda: 2)
    one, two = _busy_world(False), _busy_world(True)
    one._groups[0].rig.shards = 1  # this world keeps one process
    sharded_ticks = 0
    for tick in range(150):
        if tick == 1:  # the first tick started the worker: wait for it, not the simulation
            since = time.monotonic()
            while not all(w.ready() for w in two._groups[0].rig._workers):
                assert time.monotonic() - since < WORKER_START_S, "the worker never came up"
                time.sleep(0.01)
        if tick == 60:
            for world in (one, two):
                world.move_character("c4", (1.0, 0.0, 1.0), None)
                world.remove_character("c9")
        feedback = [[f.xml for f in world.tick()] for world in (one, two)]
        assert feedback[1] == feedback[0]
        a, b = one.snapshot(), two.snapshot()
        np.testing.assert_array_equal(b.stacked, a.stacked)
        np.testing.assert_array_equal(b.rotations, a.rotations)
        sharded_ticks += two._groups[0].rig.sharded
        assert two.gaze_processes() == (2 if two._groups[0].rig.sharded else 1)
        assert one.gaze_processes() == 1
    assert sharded_ticks > 100
    two.close()
    assert not two._groups[0].rig.sharded


def test_outputs_read_after_unread_ticks_are_the_latest() -> None:
    """Nothing reads the outputs for ticks on end, some without the measure, one growing the
    rig: what is read then is what one rig holds."""
    pair = _pair()
    _until_sharded(pair)
    for measure in (True, False, False, True, False):
        for crowd in pair:
            crowd.step(measure=measure)
    _both(pair, lambda c: c.add(30))  # re-maps the worker's shared memory
    for measure in (False, False):
        for crowd in pair:
            crowd.step(measure=measure)
    for name in OUTPUTS:
        np.testing.assert_array_equal(getattr(pair[1].rig, name), getattr(pair[0].rig, name))
    assert pair[1].rig.sharded
    pair[1].rig.close()


def test_a_worker_lost_after_an_unread_measured_tick_keeps_what_it_measured() -> None:
    """A tick's measure goes unread, the next tick (without the measure) loses the worker:
    its rows still report what that measure found, as one rig does."""
    pair = _pair()
    _until_sharded(pair)
    rows = _worker_rows()[:3]
    for row in rows:
        _both(pair, lambda c, r=row: c.rig.start(r, 1, ControllerParams(), order=1))
    for crowd in pair:
        crowd.step(measure=True)
    worker = pair[1].rig._workers[0]
    worker._process.kill()
    worker._process.wait()
    for crowd in pair:
        crowd.step(measure=False)
    assert not pair[1].rig.sharded
    for name in ("error_deg", "acquired", "settled"):
        np.testing.assert_array_equal(getattr(pair[1].rig, name), getattr(pair[0].rig, name))
    assert np.all(pair[1].rig.error_deg[rows, 1] < 180.0)  # measured, not the start's 180
