"""Big crowds over several processes: a GazeRig whose rows tick in parallel.

numpy holds the GIL between its calls, so two threads ticking halves of a rig mostly wait for
each other (docs/gaze.md, "Cost"); two processes do not. `ShardedRig` is a `GazeRig` to its
callers. Below `SHARD_SLOTS` active slots it is one rig. From there on its rows are dealt out
round by round (`_Deal`): shard 0 ticks its share in this process, the others each in a worker
process, all at once. A tick is row-local, so every row moves exactly as it would in one rig.

The rig `mirror` holds every row's parameters and is what callers read: it checks each call
and each tick's input before a shard sees them, so errors stay synchronous, and after each tick
it holds the shards' poses, errors and weights. A worker that dies or fails loses its rows'
motion state only: they go on in this process from their last pose, and the rig stays whole.
"""

from __future__ import annotations

import contextlib
import logging
import os
import pickle
import socket
import subprocess
import sys
import weakref
from multiprocessing import resource_tracker
from multiprocessing.connection import Connection
from multiprocessing.shared_memory import SharedMemory
from typing import Any

import numpy as np

from gaze import quat
from gaze.engine import DTYPE, GazeRig, RowState, StepInputs
from gaze.keys import Key
from gaze.params import ControllerParams
from gaze.skeleton import Skeleton

log = logging.getLogger(__name__)

# Sharding starts at this many active slots and ends below a quarter of it. Below, the second
# process costs more than it saves: every shard pays the tick's fixed cost of about a thousand
# numpy calls (docs/gaze.md, "Cost").
SHARD_SLOTS = 2000

# Rows are dealt to the shards in rounds of this many, each shard taking one run of every
# round, so that copying a shard's rows moves runs of values, not single ones. A rig of at least
# ROUND rows keeps its capacity a multiple of ROUND.
ROUND = 512

# A worker that has not answered a tick in this long is taken for dead.
WORKER_TIMEOUT_S = 10.0

# The outputs of a sharded tick gathered into the mirror only when read: those of every tick,
# then those of a measured one.
_EVERY_TICK = ("world_pos", "world_rot", "shift_onset", "shift_amplitude")
_LAZY = (*_EVERY_TICK, "error_deg", "acquired", "settled")

# The GazeRig reads a worker answers.
_READS = frozenset({"key_values"})

# The GazeRig calls a worker replays, in order, on its rows.
_CALLS = frozenset(
    {"reserve", "import_rows", "remove_character", "start", "update", "fade", "stop"}
)


def default_shards() -> int:
    """One shard per core, at most two (the machines we run on have two)."""
    return max(1, min(2, os.cpu_count() or 1))


class ShardedRig:
    """A GazeRig (same calls, same arrays) that ticks big crowds in `shards` processes."""

    def __init__(
        self,
        skeleton: Skeleton,
        *,
        layers: int = 8,
        capacity: int = 16,
        shards: int | None = None,
        shard_slots: int | None = None,
    ) -> None:
        shards = default_shards() if shards is None else shards
        shard_slots = SHARD_SLOTS if shard_slots is None else shard_slots
        if isinstance(shards, bool) or not isinstance(shards, int) or shards < 1:
            raise ValueError(f"shards must be an integer >= 1, got {shards!r}")
        if isinstance(shard_slots, bool) or not isinstance(shard_slots, int) or shard_slots < 1:
            raise ValueError(f"shard_slots must be an integer >= 1, got {shard_slots!r}")
        self.shards = shards
        self._deal = _Deal(shards)
        self.mirror = GazeRig(skeleton, layers=layers, capacity=self._deal.rounded(capacity))
        self.shard_slots = shard_slots
        self._local: GazeRig | None = None  # shard 0 while sharded
        self._workers: list[_Worker] = []  # shards 1.. (started before they are needed)
        self._sharded = False
        self._one_process = False  # a worker failed, or the rig closed: no sharding again
        self._last: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        # While sharded: each shard's latest outputs (its rig, or a worker's views), and the
        # outputs not yet gathered into the mirror since they changed.
        self._sources: list[tuple[int, Any]] = []
        self._stale: set[str] = set()

    # -- what callers read ------------------------------------------------------------

    @property
    def sharded(self) -> bool:
        """Whether the rows tick in several processes now."""
        return self._sharded

    def __getattr__(self, name: str) -> Any:
        # Everything not sharding-specific (capacity, alive, world_pos, acquired, params(),
        # key_values(), ...) is the mirror's; outputs of a sharded tick are gathered into it
        # when first read (world_rot, say, is read only for some targets).
        if name.startswith("__") or name in ("mirror", "_stale"):
            raise AttributeError(name)
        if name in self._stale:
            self._gather_output(name)
        return getattr(self.mirror, name)

    def _settle(self) -> None:
        """Gather every output not gathered yet: a call about to change a row's outputs in the
        mirror must not have them overwritten by an older tick's later."""
        for name in list(self._stale):
            self._gather_output(name)

    def _gather_output(self, name: str) -> None:
        deal, m = self._deal, self.mirror
        for k, source in self._sources:
            deal.view(getattr(m, name), k)[...] = deal.compact(getattr(source, name), k)
        self._stale.discard(name)

    # -- calls: checked by the mirror, replayed on the row's shard ----------------------

    def add_character(self) -> int:
        """A free row for a new character in its rest pose; grows capacity when full."""
        self._settle()  # also while the shards' outputs still fit the mirror
        old = self.mirror.capacity
        row = self.mirror.add_character()
        if self.mirror.capacity != old:
            self.mirror.reserve(self._deal.rounded(self.mirror.capacity))
            if self._sharded:
                self._reserve()
        if self._sharded:
            self._replay(row, "import_rows", self.mirror.export_rows([row]))
        return row

    def remove_character(self, row: int) -> None:
        """Free `row`; its controllers stop."""
        self._call("remove_character", row)

    def start(
        self, row: int, layer: int, params: ControllerParams, *, order: int, fade_in: float = 0.0
    ) -> None:
        """GazeRig.start."""
        self._call("start", row, layer, params, order=order, fade_in=fade_in)

    def update(self, row: int, layer: int, params: ControllerParams) -> None:
        """GazeRig.update."""
        self._call("update", row, layer, params)

    def fade(self, row: int, layer: int, *, to: float, seconds: float) -> None:
        """GazeRig.fade."""
        self._call("fade", row, layer, to=to, seconds=seconds)

    def stop(self, row: int, layer: int) -> None:
        """GazeRig.stop."""
        self._call("stop", row, layer)

    def _call(self, name: str, row: int, *args: Any, **kwargs: Any) -> None:
        """A call on a row: checked and made by the mirror, then replayed on the row's shard."""
        self._settle()
        getattr(self.mirror, name)(row, *args, **kwargs)
        self._replay(row, name, *args, **kwargs)

    def key_values(self, row: int, layer: int) -> dict[Key, dict[str, Any]]:
        """GazeRig.key_values, from the shard that ticks the row (a time hint changes its
        speeds there)."""
        values = self.mirror.key_values(row, layer)  # checks the slot
        if not self._sharded:
            return values
        shard, local = self._deal.owner(row)
        if shard == 0:
            assert self._local is not None
            return self._local.key_values(local, layer)
        try:
            return self._workers[shard - 1].ask("key_values", local, layer)
        except _WorkerFailed as failure:
            self._lose(shard, failure)
            return self.mirror.key_values(row, layer)

    def export_rows(self, rows: Any) -> RowState:
        """GazeRig.export_rows (the rig ticks in one process again first)."""
        self._gather_all()
        return self.mirror.export_rows(rows)

    def import_rows(self, rows: Any, state: RowState) -> None:
        """GazeRig.import_rows (the rig ticks in one process again first)."""
        self._gather_all()
        self.mirror.import_rows(rows, state)
        self.mirror.reserve(self._deal.rounded(self.mirror.capacity))

    def reserve(self, capacity: int) -> None:
        """GazeRig.reserve (the rig ticks in one process again first)."""
        self._gather_all()
        self.mirror.reserve(self._deal.rounded(capacity))

    def resume_rows(self, rows: Any, pose: Any, root_pos: Any, root_rot: Any) -> None:
        """GazeRig.resume_rows (the rig ticks in one process again first)."""
        self._gather_all()
        self.mirror.resume_rows(rows, pose, root_pos, root_rot)

    def _gather_all(self) -> None:
        """Every row's whole state back in the mirror, for calls that read or move it."""
        if self._sharded:
            self._unshard()

    def _replay(self, row: int, name: str, *args: Any, **kwargs: Any) -> None:
        if not self._sharded:
            return
        shard, local = self._deal.owner(row)
        args = ([local], *args) if name == "import_rows" else (local, *args)
        if shard == 0:
            assert self._local is not None
            getattr(self._local, name)(*args, **kwargs)
        else:
            self._workers[shard - 1].calls.append((name, args, kwargs))

    def _rows(self, k: int) -> np.ndarray:
        """The mirror's rows that shard k holds, in the order of the shard's own rows."""
        return self._deal.view(np.arange(self.mirror.capacity), k).ravel()

    def _count(self, k: int) -> int:
        return self._deal.count(k, self.mirror.capacity)

    def _reserve(self) -> None:
        assert self._local is not None
        self._local.reserve(self._count(0))
        for k, worker in enumerate(self._workers, start=1):
            worker.calls.append(("reserve", (self._count(k),), {}))

    # -- the tick -----------------------------------------------------------------------

    # GazeRig.step itself: the mirror checks the input (`checked`, through __getattr__), and
    # `advance` below ticks it, over the shards when sharded.
    step = GazeRig.step

    def advance(self, inputs: StepInputs, *, measure: bool = True) -> np.ndarray:
        """GazeRig.advance: the final local pose `(C, J, 4)`, float32."""
        if not isinstance(measure, bool | np.bool_):
            raise ValueError(f"measure must be True or False, got {measure!r}")
        if len(inputs.root_pos) != self.mirror.capacity:
            return self.mirror.advance(inputs, measure=measure)  # which refuses them
        self._plan()
        if not self._sharded:
            pose = self.mirror.advance(inputs, measure=measure)
        else:
            pose = self._advance(inputs, bool(measure))
        self._last = (pose, inputs.root_pos, inputs.root_rot)
        return pose

    def _plan(self) -> None:
        """Shard, or stop sharding, as the number of active slots asks."""
        if self.shards == 1 or self._one_process:
            return
        slots = int(np.count_nonzero(self.mirror.active))
        if self._sharded:
            if slots < self.shard_slots // 4:
                self._unshard()
            return
        if slots < self.shard_slots // 2:
            if self._workers and slots < self.shard_slots // 4:
                for worker in self._workers:  # started for a crowd that did not come
                    worker.close()
                self._workers = []
            return
        if not self._workers:  # start them early: a new Python takes a while to come up
            try:
                self._workers = [_Worker(self.mirror) for _ in range(self.shards - 1)]
            except OSError as exc:
                log.error("cannot start gaze workers (%s); ticking in one process", exc)
                self._one_process = True
                return
        if slots < self.shard_slots or self.mirror.capacity % ROUND:
            return
        try:
            ready = all(worker.ready() for worker in self._workers)
        except _WorkerFailed as failure:
            log.error("a gaze worker failed to start (%s); ticking in one process", failure)
            self.close()
            return
        if ready:
            self._shard()

    def _shard(self) -> None:
        m = self.mirror
        states = [m.export_rows(self._rows(k)) for k in range(self.shards)]
        self._local = GazeRig(m.skeleton, layers=m.layers, capacity=self._count(0))
        self._local.import_rows(np.arange(self._count(0)), states[0])
        for k, (worker, state) in enumerate(zip(self._workers, states[1:], strict=True), 1):
            n = self._count(k)
            worker.calls.append(("reserve", (n,), {}))
            worker.calls.append(("import_rows", (np.arange(n), state), {}))
        # The shards' outputs are copied into these block by block: they must be contiguous,
        # and in the engine's order, which the mirror keeps ticking in when sharding ends.
        for name in (*_LAZY, "weight"):
            setattr(m, name, np.asfortranarray(getattr(m, name)))
        self._sharded = True

    def _unshard(self, lost: frozenset[int] = frozenset()) -> None:
        """Bring every shard's rows back into the mirror and stop the workers. The live rows
        of the workers numbered in `lost`, and of any that fails to hand its rows back, resume
        from what was last seen of them; after such a failure the rig stays in one process."""
        lost = set(lost)
        self._settle()  # the lost workers' views are still mapped: what they last said counts
        try:
            assert self._local is not None
            self._take_back(0, self._local.export_rows(np.arange(self._count(0))))
            for k, worker in enumerate(self._workers, start=1):
                if k not in lost:
                    try:
                        self._take_back(k, worker.export(self._count(k)))
                        continue
                    except _WorkerFailed as failure:
                        _report(k, failure)
                        lost.add(k)
                        self._one_process = True
                rows = self._rows(k)
                rows = rows[self.mirror.alive[rows]]
                resume = self._resume_from()
                self.mirror.resume_rows(rows, *(a[rows] for a in resume))
        finally:
            for k, worker in enumerate(self._workers, start=1):
                worker.close(kill=k in lost)
            self._workers, self._local, self._sharded = [], None, False
            self._sources, self._stale = [], set()

    def _lose(self, k: int, failure: _WorkerFailed) -> None:
        _report(k, failure)
        self._unshard(frozenset({k}))
        self._one_process = True

    def _take_back(self, k: int, state: RowState) -> None:
        self.mirror.import_rows(self._rows(k), state)

    def _resume_from(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What lost rows go on from, over all rows: the last tick's pose and roots, the rest
        pose at the origin for rows added since (a new row stands so)."""
        m = self.mirror
        pose = np.array(np.broadcast_to(m.skeleton.rest, (m.capacity, *m.skeleton.rest.shape)))
        root_pos, root_rot = np.zeros((m.capacity, 3)), quat.identity(m.capacity)
        if self._last is not None:
            n = min(len(self._last[0]), m.capacity)
            for mine, last in zip((pose, root_pos, root_rot), self._last, strict=True):
                mine[:n] = last[:n]
        return pose, root_pos, root_rot

    def _advance(self, inputs: StepInputs, measure: bool) -> np.ndarray:
        deal, m = self._deal, self.mirror
        # World poses left unread from the last tick need no gathering: this tick supersedes
        # them. The measure's outputs (small) are gathered now: a tick without the measure
        # leaves them, and a worker lost in it could not hand them over any more.
        for name in ("error_deg", "acquired", "settled"):
            if name in self._stale:
                self._gather_output(name)
        self._sources = []  # the workers' views change now
        lost: set[int] = set()
        for k, worker in enumerate(self._workers, start=1):
            try:
                worker.tick(inputs, deal, k, measure)
            except _WorkerFailed as failure:
                _report(k, failure)
                lost.add(k)
        assert self._local is not None
        pose = np.empty((m.capacity, *m.skeleton.rest.shape), DTYPE, order="F")
        own = self._local.advance(_part(inputs, deal), measure=measure)
        deal.view(pose, 0)[...] = deal.compact(own, 0)
        parts: list[tuple[int, Any]] = [(0, self._local)]
        for k, worker in enumerate(self._workers, start=1):
            if k in lost:
                continue
            try:
                parts.append((k, worker.result()))
            except _WorkerFailed as failure:
                _report(k, failure)
                lost.add(k)
        self._sources = parts
        for k, part in parts:
            if k:
                deal.view(pose, k)[...] = deal.compact(part.pose, k)
        # The weights now: lost rows resume with them. The rest when first read.
        self._gather_output("weight")
        self._stale |= set(_LAZY if measure else _EVERY_TICK)
        if lost:
            # The lost rows stand still this tick, where they were last seen, and go on from
            # there in this process; the others have ticked.
            resume = self._resume_from()
            for k in lost:
                rows = self._rows(k)
                pose[rows] = resume[0][rows]
            self._unshard(frozenset(lost))
            self._one_process = True
        return pose

    def close(self) -> None:
        """Stop the worker processes (this rig ticks in one process afterwards)."""
        if self._sharded:
            self._unshard()
        for worker in self._workers:
            worker.close()
        self._workers = []
        self._one_process = True


class _Deal:
    """How the rows are dealt: in every round of ROUND rows, shard k holds the run
    `bounds[k]..bounds[k + 1] - 1`. A shard's own rows number its runs one after the other."""

    def __init__(self, shards: int) -> None:
        # Even shares: this process checks the whole tick's input and gathers the outputs,
        # a worker copies its rows in and out of shared memory, and at 10,000 characters the
        # two come out alike (an uneven split measured slower either way).
        self.bounds = [ROUND * k // shards for k in range(shards + 1)]
        self.widths = np.diff(self.bounds)

    def rounded(self, capacity: int) -> int:
        """`capacity` rounded up to whole rounds, from one round on (below, it is kept)."""
        return capacity if capacity < ROUND else -(-capacity // ROUND) * ROUND

    def owner(self, row: int) -> tuple[int, int]:
        """The shard of mirror row `row` and its row there."""
        q, offset = divmod(row, ROUND)
        k = int(np.searchsorted(self.bounds, offset, side="right")) - 1
        return k, q * int(self.widths[k]) + offset - self.bounds[k]

    def count(self, k: int, capacity: int) -> int:
        """Rows shard k holds of a rig of `capacity` rows (a multiple of ROUND)."""
        return capacity // ROUND * int(self.widths[k])

    def view(self, a: np.ndarray, k: int) -> np.ndarray:
        """Shard k's rows of the mirror's `a` `(C, ...)`: a view `(C / ROUND, width, ...)`."""
        return _rounds(a, ROUND)[:, self.bounds[k] : self.bounds[k + 1]]

    def compact(self, a: np.ndarray, k: int) -> np.ndarray:
        """Shard k's own `a` `(n, ...)` shaped as `view` shapes the mirror's rows (a view
        when it is contiguous, as every array written through it is)."""
        return _rounds(_contiguous(a), int(self.widths[k]))

    def gather(self, a: np.ndarray, k: int) -> np.ndarray:
        """A compact copy of shard k's rows of the mirror's `a`, in `a`'s memory order."""
        a = _contiguous(a)
        order = "C" if a.flags.c_contiguous else "F"
        out = np.empty((self.count(k, len(a)), *a.shape[1:]), a.dtype, order=order)
        self.compact(out, k)[...] = self.view(a, k)
        return out

    def additive(self, inputs: StepInputs, k: int) -> tuple[np.ndarray | None, Any]:
        """Shard k's additive rotations and the shard rows they go to (None: every row)."""
        additive, at = inputs.additive, inputs.additive_rows
        if additive is None:
            return None, None
        if at is None:
            return self.gather(additive, k), None
        q, offset = np.divmod(at, ROUND)
        mine = (offset >= self.bounds[k]) & (offset < self.bounds[k + 1])
        local = q[mine] * int(self.widths[k]) + offset[mine] - self.bounds[k]
        return np.asfortranarray(additive[mine]), local


def _contiguous(a: np.ndarray) -> np.ndarray:
    """`a`, or a C-contiguous copy when it is neither C- nor Fortran-contiguous (a caller's
    view): `_rounds` reshapes contiguous arrays only."""
    return a if a.flags.c_contiguous or a.flags.f_contiguous else np.ascontiguousarray(a)


def _rounds(a: np.ndarray, width: int) -> np.ndarray:
    """`a` `(R width, ...)`, C- or Fortran-contiguous, as a view `(R, width, ...)`."""
    rest = a.shape[1:]
    q = a.shape[0] // width
    if a.flags.c_contiguous:
        return a.reshape((q, width, *rest))
    if a.flags.f_contiguous:
        return a.reshape((width, q, *rest), order="F").swapaxes(0, 1)
    raise ValueError("a shard copies contiguous arrays only")


def _part(inputs: StepInputs, deal: _Deal) -> StepInputs:
    """Shard 0's inputs, numbered as its own rows."""
    additive, at = deal.additive(inputs, 0)
    return StepInputs(
        inputs.dt,
        deal.gather(inputs.root_pos, 0),
        deal.gather(inputs.root_rot, 0),
        deal.gather(inputs.local, 0),
        deal.gather(inputs.targets, 0),
        deal.gather(inputs.is_dir, 0),
        additive,
        at,
    )


def _report(k: int, failure: _WorkerFailed) -> None:
    log.error("gaze worker %d failed (%s); its rows go on here", k, failure)


class _WorkerFailed(Exception):
    def __init__(self, worker: _Worker, reason: str) -> None:
        super().__init__(reason)
        self.worker = worker


class _Views:
    """A worker's tick inputs and outputs for its n rows, over one shared memory block.

    Inputs: root_pos (n, 3), root_rot (n, 4), local (n, J, 4), additive (n, J, 4) and
    additive_rows (n,), targets (n, L, 3), is_dir (n, L). Outputs: pose (n, J, 4), world_pos
    (n, J, 3), world_rot (n, J, 4), weight, error_deg, acquired, settled, shift_onset,
    shift_amplitude (n, L). Each array has
    the order the engine keeps it in, so no copy reorders it.
    """

    def __init__(self, buf: Any, n: int, j: int, nl: int) -> None:
        offset = 0
        for name, shape, dtype, order in _fields(n, j, nl):
            setattr(self, name, np.ndarray(shape, dtype, buffer=buf, offset=offset, order=order))
            offset += _nbytes(shape, dtype)

    @staticmethod
    def size(n: int, j: int, nl: int) -> int:
        return sum(_nbytes(shape, dtype) for _, shape, dtype, _ in _fields(n, j, nl))


def _fields(n: int, j: int, nl: int) -> list[tuple[str, tuple[int, ...], Any, str]]:
    f32, f64 = DTYPE, np.float64
    return [
        ("root_pos", (n, 3), f32, "C"),
        ("root_rot", (n, 4), f32, "C"),
        ("local", (n, j, 4), f32, "F"),
        ("additive", (n, j, 4), f32, "F"),
        ("additive_rows", (n,), np.int64, "C"),
        ("targets", (n, nl, 3), f64, "C"),
        ("is_dir", (n, nl), np.bool_, "C"),
        ("pose", (n, j, 4), f32, "F"),
        ("world_pos", (n, j, 3), f32, "F"),
        ("world_rot", (n, j, 4), f32, "F"),
        ("weight", (n, nl), f64, "F"),
        ("error_deg", (n, nl), f64, "F"),
        ("acquired", (n, nl), np.bool_, "F"),
        ("settled", (n, nl), np.bool_, "F"),
        ("shift_onset", (n, nl), np.bool_, "F"),
        ("shift_amplitude", (n, nl), f64, "F"),
    ]


def _nbytes(shape: tuple[int, ...], dtype: Any) -> int:
    """An array's bytes, rounded up to a cache line so that the next one starts aligned."""
    return (int(np.prod(shape)) * np.dtype(dtype).itemsize + 63) // 64 * 64


class _Worker:
    """The parent's end of one worker process: its shared memory, its pipe, the calls it has
    still to replay (sent with the next tick, in order)."""

    def __init__(self, mirror: GazeRig) -> None:
        # A fresh interpreter, not multiprocessing's spawn, which would import the parent's
        # main module again, nor fork, which would copy a server's threads and sockets.
        ours, theirs = socket.socketpair()
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
        code = f"from realizer.shards import _serve; _serve({theirs.fileno()})"
        self._process = subprocess.Popen(
            [sys.executable, "-c", code], pass_fds=(theirs.fileno(),), env=env, close_fds=True
        )
        theirs.close()
        self._conn = Connection(ours.detach())
        self._conn.send((mirror.skeleton, mirror.layers))
        self._j, self._nl = len(mirror.skeleton.names), mirror.layers
        self._ready = False
        self._shm: SharedMemory | None = None
        self._views: _Views | None = None
        self._rows = 0
        self.calls: list[tuple[str, tuple[Any, ...], dict[str, Any]]] = []
        # The process and the shared memory go when this does, at the latest at exit.
        self._blocks: list[SharedMemory] = []
        self._closer = weakref.finalize(self, _stop, self._process, self._conn, self._blocks)

    def ready(self) -> bool:
        """Whether the process is up (it says so once it has imported the engine)."""
        if not self._ready and self._conn.poll(0):
            self._ready = self._receive() == ("ready",)
        return self._ready

    def tick(self, inputs: StepInputs, deal: _Deal, k: int, measure: bool) -> None:
        """Send shard k's rows of `inputs` and the pending calls; `result` waits."""
        n = deal.count(k, len(inputs.root_pos))
        if self._views is None or self._rows != n:
            self._attach(n)
        v = self._views
        assert v is not None
        for name in ("root_pos", "root_rot", "local", "targets", "is_dir"):
            source = _contiguous(getattr(inputs, name))
            deal.compact(getattr(v, name), k)[...] = deal.view(source, k)
        additive, at = deal.additive(inputs, k)
        add = None if additive is None else -1 if at is None else len(at)
        if additive is not None:
            v.additive[: len(additive)] = additive
        if at is not None:
            v.additive_rows[: len(at)] = at
        self._send(("tick", self.calls, inputs.dt, add, measure))
        self.calls = []

    def result(self) -> _Views:
        """The outputs of the tick sent last (views valid until the next tick)."""
        reply = self._receive()
        if reply != ("ticked",):
            raise _WorkerFailed(self, f"tick answered {reply!r}")
        assert self._views is not None
        return self._views

    def export(self, n: int) -> RowState:
        """Rows 0..n-1 of the worker's rig, after replaying the pending calls."""
        return self._request(("export", self.calls, n), "state")

    def ask(self, name: str, *args: Any) -> Any:
        """The answer of the worker's rig to a read (`name` in `_READS`), after it replays the
        pending calls."""
        return self._request(("ask", self.calls, name, args), "answer")

    def _request(self, message: tuple[Any, ...], answer: str) -> Any:
        """Send `message` (it carries the pending calls) and wait for its `answer`."""
        self._send(message)
        self.calls = []
        reply = self._receive()
        if not (isinstance(reply, tuple) and reply[:1] == (answer,)):
            raise _WorkerFailed(self, f"{message[0]} answered {reply!r}")
        return reply[1]

    def close(self, *, kill: bool = False) -> None:
        """Stop the process (at once with `kill`: it is lost already) and free its memory."""
        self._views = None
        if kill:
            with contextlib.suppress(OSError):
                self._process.kill()
        self._closer()

    def _attach(self, n: int) -> None:
        self._release()
        try:
            self._shm = SharedMemory(create=True, size=_Views.size(n, self._j, self._nl))
        except OSError as exc:
            raise _WorkerFailed(self, f"no shared memory for its rows: {exc}") from None
        self._blocks.append(self._shm)
        self._views = _Views(self._shm.buf, n, self._j, self._nl)
        self._rows = n
        self._send(("attach", self._shm.name, n))

    def _release(self) -> None:
        if self._shm is not None:
            self._views = None
            _free(self._shm)
            self._blocks.remove(self._shm)
            self._shm = None

    def _send(self, message: tuple[Any, ...]) -> None:
        try:
            self._conn.send(message)
        except (OSError, ValueError, TypeError, pickle.PicklingError) as exc:
            raise _WorkerFailed(self, f"cannot reach it: {exc}") from None

    def _receive(self) -> Any:
        try:
            if not self._conn.poll(WORKER_TIMEOUT_S):
                raise _WorkerFailed(self, f"no answer in {WORKER_TIMEOUT_S:g} s")
            return self._conn.recv()
        except (EOFError, OSError) as exc:
            raise _WorkerFailed(self, f"it is gone ({type(exc).__name__})") from None


def _stop(process: subprocess.Popen[bytes], conn: Connection, blocks: list[SharedMemory]) -> None:
    with contextlib.suppress(OSError, ValueError):
        conn.send(("close",))
    try:
        process.wait(timeout=2.0)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait(timeout=2.0)
    conn.close()
    for shm in blocks:
        _free(shm)
    blocks.clear()


def _free(shm: SharedMemory) -> None:
    # numpy's views of the block do not keep it mapped: none may be read after this (the rig
    # copies what it keeps of a worker's outputs, and drops the views first).
    shm.close()
    shm.unlink()


def _serve(fd: int) -> None:
    """A worker process: one GazeRig, ticked on the parent's word until it closes the socket
    `fd`."""
    conn = Connection(fd)
    try:
        skeleton, layers = conn.recv()
    except (EOFError, OSError):
        return
    rig = GazeRig(skeleton, layers=layers, capacity=1)
    shm: SharedMemory | None = None
    views: _Views | None = None
    conn.send(("ready",))
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        kind = message[0]
        try:
            if kind == "close":
                return
            if kind == "attach":
                _, name, rows = message
                if shm is not None:
                    views = None
                    shm.close()
                shm = SharedMemory(name=name)
                # The parent owns the block: without this, this process's resource tracker
                # would unlink it (with a warning) when this process ends.
                resource_tracker.unregister(shm._name, "shared_memory")  # type: ignore[attr-defined]
                views = _Views(shm.buf, rows, len(skeleton.names), layers)
                continue
            _replay(rig, message[1])
            if kind == "ask":
                _, _, name, args = message
                if name not in _READS:
                    raise ValueError(f"a worker does not answer {name!r}")
                conn.send(("answer", getattr(rig, name)(*args)))
                continue
            if kind == "export":
                conn.send(("state", rig.export_rows(np.arange(message[2]))))
                continue
            _, _, dt, add, measure = message
            assert views is not None
            pose = rig.advance(_inputs(views, dt, add), measure=measure)
            _write_outputs(views, rig, pose, measure)
            conn.send(("ticked",))
        except Exception as exc:  # the parent must hear of any failure, whatever it is
            conn.send(("failed", f"{type(exc).__name__}: {exc}"))


def _replay(rig: GazeRig, calls: list[tuple[str, tuple[Any, ...], dict[str, Any]]]) -> None:
    for name, args, kwargs in calls:
        if name not in _CALLS:
            raise ValueError(f"a worker does not replay {name!r}")
        getattr(rig, name)(*args, **kwargs)


def _inputs(v: _Views, dt: float, add: int | None) -> StepInputs:
    """The tick's inputs over the shared views. The pose is copied, since the rig keeps it as
    its own after the tick and the parent overwrites the views before the next, and the
    additive into the engine's order; the tick only reads the rest where it lies."""
    additive = rows = None
    if add == -1:
        additive = np.array(v.additive, order="F")
    elif add is not None:
        additive, rows = np.array(v.additive[:add], order="F"), v.additive_rows[:add].copy()
    return StepInputs(
        dt,
        v.root_pos,
        v.root_rot,
        np.array(v.local, order="F"),
        v.targets,
        v.is_dir,
        additive,
        rows,
    )


def _write_outputs(v: _Views, rig: GazeRig, pose: np.ndarray, measure: bool) -> None:
    v.pose[...] = pose
    v.world_pos[...] = rig.world_pos
    v.world_rot[...] = rig.world_rot
    v.weight[...] = rig.weight
    v.shift_onset[...] = rig.shift_onset
    v.shift_amplitude[...] = rig.shift_amplitude
    if measure:
        v.error_deg[...] = rig.error_deg
        v.acquired[...] = rig.acquired
        v.settled[...] = rig.settled
