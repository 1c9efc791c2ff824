"""One rig group per distinct skeleton: a gaze rig and the per-row arrays the world feeds it."""

from __future__ import annotations

import numpy as np

from gaze import quat
from gaze.engine import GazeRig
from gaze.keys import Key
from gaze.skeleton import Skeleton, forward_kinematics

from . import face, layers, targets
from .avatar import Avatar
from .heads import HeadMovements
from .saccades import Saccades


class RigGroup:
    """Characters sharing one skeleton, in the rows of one GazeRig.

    Arrays have the rig's capacity C in rows, J joints, L controller layers:
    root_pos (C, 3), root_rot (C, 4), base (C, J, 4) underlying local pose, pose (C, J, 4)
    last output, world_pos (C, J, 3) joint positions from it; per slot target kind (C, L),
    fixed point or direction (C, L, 3), reference source/row/joint_a/joint_b (C, L);
    awaiting (C, L) slots whose `ready` has not been reported; `face` the blinks, face actions
    and face channels (C, K) of every row (realizer.face).
    """

    def __init__(
        self, source: int, skeleton: Skeleton, layers: int, avatar: Avatar | None = None
    ) -> None:
        self.source = source
        self.skeleton = skeleton
        self.joints = len(skeleton.names)
        # What frames carry: the engine's joints, or an avatar's own bones (realizer.avatar).
        self.avatar = avatar
        self.frame_names = skeleton.names if avatar is None else avatar.names
        self.frame_joints = len(self.frame_names)
        self._frame_pose: np.ndarray | None = None
        self.layers = layers
        self.rig = GazeRig(skeleton, layers=layers, capacity=4)
        self.neck_chain = np.array(
            [j for key in (Key.NECK, Key.HEAD) for j in skeleton.key_joints.get(key, ())],
            dtype=np.int64,
        )
        self.eye_joints = np.array(skeleton.eyes, dtype=np.int64)
        self.ahead = _ahead(skeleton)
        self.heads = HeadMovements()
        self.saccades = Saccades()
        self.face = face.Faces(0)
        self.members = 0
        self._allocate(0)

    @property
    def frame_pose(self) -> np.ndarray:
        """The local rotations frames carry `(C, frame_joints, 4)`: `pose`, or for an avatar
        its bones' own local rotations, retargeted from `pose` once per tick."""
        if self.avatar is None:
            return self.pose
        if self._frame_pose is None:
            self._frame_pose = self.avatar.retarget.apply(self.pose)
        return self._frame_pose

    @property
    def capacity(self) -> int:
        return self.root_pos.shape[0]

    @property
    def target_refs(self) -> tuple[np.ndarray, ...]:
        """The slots' target references `(C, L)` each, and their object offsets `(C, L, 3)`,
        as `targets.resolve` and `JointTable.points` take them."""
        return (
            self.ref_source,
            self.ref_row,
            self.ref_a,
            self.ref_b,
            self.ref_frame,
            self.ref_local,
        )

    def _allocate(self, old: int) -> None:
        cap, joints, layers = self.rig.capacity, self.joints, self.layers
        rest = np.broadcast_to(self.skeleton.rest, (cap, joints, 4))
        fresh = {
            "root_pos": np.zeros((cap, 3)),
            "root_rot": quat.identity((cap,)),
            # In the engine's storage order, which makes its per-tick conversion a plain cast.
            "base": np.asfortranarray(rest),
            "pose": rest.copy(),
            "world_pos": np.zeros((cap, joints, 3)),
            "kind": np.zeros((cap, layers), dtype=np.int8),
            "point": np.zeros((cap, layers, 3)),
            "ref_source": np.zeros((cap, layers), dtype=np.int64),
            "ref_row": np.zeros((cap, layers), dtype=np.int64),
            "ref_a": np.zeros((cap, layers), dtype=np.int64),
            "ref_b": np.zeros((cap, layers), dtype=np.int64),
            "ref_frame": np.zeros((cap, layers), dtype=np.int64),
            "ref_local": np.zeros((cap, layers, 3)),
            "awaiting": np.zeros((cap, layers), dtype=bool),
        }
        for name, array in fresh.items():
            if old:
                array[:old] = getattr(self, name)[:old]
            setattr(self, name, array)
        self.face.resize(cap)
        self._frame_pose = None

    def add(self, position: np.ndarray, rotation: np.ndarray) -> int:
        """A new row at the given root transform, in the rest pose; its index."""
        old = self.capacity
        row = self.rig.add_character()
        if self.rig.capacity != old:
            self._allocate(old)
        self.root_pos[row] = position
        self.root_rot[row] = rotation
        self.base[row] = self.skeleton.rest
        self.pose[row] = self.skeleton.rest
        self.kind[row] = targets.NONE
        self.awaiting[row] = False
        self.refresh_row(row)
        self._frame_pose = None
        self.members += 1
        return row

    def remove(self, row: int) -> None:
        """Free a row (its slots, head movements and saccades go with it)."""
        self.rig.remove_character(row)
        self.heads.remove_row(row)
        self.saccades.remove_row(row)
        self.face.remove_row(row)
        self.kind[row] = targets.NONE
        self.awaiting[row] = False
        self.members -= 1

    def refresh_row(self, row: int) -> None:
        """Recompute one row's joint positions from its pose, after a move or when added."""
        pos, _ = forward_kinematics(
            self.skeleton,
            self.root_pos[row : row + 1],
            self.root_rot[row : row + 1],
            self.pose[row : row + 1],
        )
        self.world_pos[row] = pos[0]

    def step(
        self, dt: float, t: float, table_targets: np.ndarray, is_direction: np.ndarray
    ) -> None:
        """Advance every row by dt s to time t: targets (C, L, 3), is_direction (C, L), with
        the group's head movements and saccades as the additive layer. Updates pose,
        world_pos and the face channels (from this tick's eyes and gaze shifts)."""
        layer = layers.additive_layer(
            self.heads.angles(t),
            self.saccades.offsets(t),
            self.neck_chain,
            self.eye_joints,
            self.joints,
        )
        rows, additive = (None, None) if layer is None else layer
        self.pose = self.rig.step(
            dt,
            self.root_pos,
            self.root_rot,
            self.base,
            table_targets,
            is_direction,
            additive,
            additive_rows=rows,
            # Only a gaze awaiting its `ready` needs to know whether it is on target.
            measure=quat.some(self.awaiting),
        )
        self._frame_pose = None
        # Row-major float64: the joint table reshapes it to (C J, 3) every tick, as a view.
        self.world_pos = quat.row_major(self.rig.world_pos)
        shift_deg = np.zeros(self.capacity)
        onset = self.rig.shift_onset
        if quat.some(onset):
            shift_deg = np.where(onset, self.rig.shift_amplitude, 0.0).max(axis=1)
        eyes = face.eye_angles(self.pose, self.skeleton.rest, self.eye_joints)
        self.face.step(t, eyes, shift_deg)


# "Straight ahead" is a point this far in front of the eyes: far enough that the two eyes'
# rays are parallel to within 0.02 degrees.
AHEAD_M = 100.0


def _ahead(skeleton: Skeleton) -> tuple[int, np.ndarray]:
    """The root joint of the eyes' chain and, in its frame, the point AHEAD_M in front of the
    eyes at rest: a target that stays straight ahead as the character turns or moves."""
    root = int(skeleton.eyes[0])
    while skeleton.parents[root] >= 0:
        root = int(skeleton.parents[root])
    joints = len(skeleton.names)
    pos, rot = forward_kinematics(
        skeleton, np.zeros((1, 3)), quat.identity(1), np.broadcast_to(skeleton.rest, (1, joints, 4))
    )
    mid_eye = pos[0, list(skeleton.eyes)].mean(axis=0)
    front = mid_eye - pos[0, root] + np.array([0.0, 0.0, AHEAD_M])
    return root, quat.rotate_inv(rot[0, root], front)
