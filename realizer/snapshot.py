"""The state of the world after a tick, as handed to streams and the offline renderer."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from itertools import chain

import numpy as np

from .errors import WorldError
from .face import CHANNELS


@dataclass(frozen=True)
class Snapshot:
    """Everything a frame holds, after tick `tick` at simulation time `time` (s).

    `characters` are names in a stable (creation) order; row i of `positions` (N, 3) and
    `rotations` (N, 4) is character i's root transform. Every character's local joint
    rotations [x, y, z, w], in skeleton order, are rows `starts[i]:starts[i + 1]` of one
    stacked array `stacked` (ΣJ_i, 4), so that a tick gathers and encoders convert them in
    one operation whatever the number of characters; `joint_names[i]` names them. Row i of
    `channels` (N, K) is character i's face channel weights, named by `channel_names` (the
    same for every character; all 0 when not given).
    """

    tick: int
    time: float
    characters: tuple[str, ...]
    positions: np.ndarray
    rotations: np.ndarray
    stacked: np.ndarray
    starts: np.ndarray  # (N + 1,) int: character i's joints are stacked[starts[i]:starts[i+1]]
    joint_names: tuple[tuple[str, ...], ...]
    channels: np.ndarray = field(default=None)  # type: ignore[assignment]
    channel_names: tuple[str, ...] = CHANNELS

    def __post_init__(self) -> None:
        if self.channels is None:
            object.__setattr__(
                self, "channels", np.zeros((len(self.characters), len(self.channel_names)))
            )

    @classmethod
    def from_joints(
        cls,
        tick: int,
        time: float,
        characters: tuple[str, ...],
        positions: np.ndarray,
        rotations: np.ndarray,
        joints: Sequence[np.ndarray],
        joint_names: tuple[tuple[str, ...], ...],
        channels: np.ndarray | None = None,
    ) -> Snapshot:
        """A snapshot from one (J_i, 4) array per character and, optionally, their face
        channels (N, K) (tests, tools; not the tick)."""
        counts = [len(j) for j in joints]
        stacked = np.concatenate(joints, axis=0) if joints else np.zeros((0, 4))
        starts = np.concatenate(([0], np.cumsum(counts, dtype=np.intp))).astype(np.intp)
        return cls(
            tick, time, characters, positions, rotations, stacked, starts, joint_names, channels
        )

    @cached_property
    def joints(self) -> tuple[np.ndarray, ...]:
        """Character i's local joint rotations `(J_i, 4)`: views into `stacked`."""
        return tuple(np.split(self.stacked, self.starts[1:-1]))


def merge(parts: Sequence[Snapshot], tick: int, time: float) -> Snapshot:
    """One snapshot of the characters of several (one per realizer node), stamped `tick` and
    `time`: the first part's characters first, in their order, then the next part's. A name
    in more than one part keeps its first rows (an adopted character may show in two nodes'
    ticks for a moment). Arrays are joined by np.concatenate (and, with duplicates, one
    gather), not character by character. WorldError bad_value when the parts' channel names
    differ."""
    if not parts:
        return Snapshot.from_joints(tick, time, (), np.zeros((0, 3)), np.zeros((0, 4)), [], ())
    channel_names = parts[0].channel_names
    if any(p.channel_names != channel_names for p in parts):
        raise WorldError(
            "bad_value",
            "snapshots merge only with the same face channels, got "
            + " and ".join(sorted({repr(p.channel_names) for p in parts})),
        )
    names = tuple(chain.from_iterable(p.characters for p in parts))
    joint_names = tuple(chain.from_iterable(p.joint_names for p in parts))
    positions = np.concatenate([p.positions for p in parts])
    rotations = np.concatenate([p.rotations for p in parts])
    stacked = np.concatenate([p.stacked for p in parts])
    channels = np.concatenate([p.channels for p in parts])
    bases = np.cumsum([0] + [p.stacked.shape[0] for p in parts[:-1]])
    starts = np.concatenate(
        [[0]] + [p.starts[1:] + base for p, base in zip(parts, bases, strict=True)]
    ).astype(np.intp)
    if len(set(names)) < len(names):
        _, firsts = np.unique(np.array(names), return_index=True)
        keep = np.sort(firsts)
        counts = np.diff(starts)[keep]
        kept_starts = np.concatenate(([0], np.cumsum(counts))).astype(np.intp)
        # Joint rows of the kept characters: each one's run, shifted from its old start.
        joint_rows = np.arange(kept_starts[-1]) + np.repeat(starts[keep] - kept_starts[:-1], counts)
        picked = keep.tolist()
        names = tuple(map(names.__getitem__, picked))
        joint_names = tuple(map(joint_names.__getitem__, picked))
        positions, rotations = positions[keep], rotations[keep]
        stacked, channels, starts = stacked[joint_rows], channels[keep], kept_starts
    return Snapshot(
        tick,
        time,
        names,
        positions,
        rotations,
        stacked,
        starts,
        joint_names,
        channels,
        channel_names,
    )
