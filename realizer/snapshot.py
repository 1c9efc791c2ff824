"""The state of the world after a tick, as handed to streams and the offline renderer."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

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
