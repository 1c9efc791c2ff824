"""The state of the world after a tick, as handed to streams and the offline renderer."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Snapshot:
    """Everything a frame holds, after tick `tick` at simulation time `time` (s).

    `characters` are names in a stable (creation) order; row i of `positions` (N, 3) and
    `rotations` (N, 4) is character i's root transform; `joints[i]` (J_i, 4) holds its local
    joint rotations [x, y, z, w] in skeleton order, named by `joint_names[i]`.
    """

    tick: int
    time: float
    characters: tuple[str, ...]
    positions: np.ndarray
    rotations: np.ndarray
    joints: tuple[np.ndarray, ...]
    joint_names: tuple[tuple[str, ...], ...]
