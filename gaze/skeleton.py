"""Skeletons: joints, the gaze keys they belong to, presets, JSON loading, forward kinematics."""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from gaze import quat
from gaze.keys import Key, parse_key

BODY_KEYS: tuple[Key, ...] = (Key.BACK, Key.CHEST, Key.NECK, Key.HEAD)


class SkeletonError(ValueError):
    """A skeleton description that cannot be used; the message names the problem."""


@dataclass(frozen=True, eq=False)
class Skeleton:
    """Joints (parents listed before children) and the joints of each gaze key.

    `offsets` `(J, 3)` are meters in the parent frame, `rest` `(J, 4)` local rest rotations,
    `parents` `(J,)` with -1 for the root. `key_joints[key]` lists joint indices bottom to top;
    EYES holds exactly (left, right). Build with `from_json` or `preset` for validation.
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    rest: np.ndarray
    key_joints: Mapping[Key, tuple[int, ...]]
    levels: tuple[np.ndarray, ...] = field(init=False, repr=False)
    level_steps: tuple[tuple[Any, Any], ...] = field(init=False, repr=False)
    # Joint index by name (`index`).
    indices: Mapping[str, int] = field(init=False, repr=False)
    # Parents shifted by one (0 = the root's frame), as the cheapest index (forward_kinematics).
    parent_step: Any = field(init=False, repr=False)
    # level_steps shifted likewise: (joints, parents) as columns of forward_kinematics' frames.
    frame_steps: tuple[tuple[Any, Any], ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        _validate(self.names, self.parents, self.offsets, self.rest, self.key_joints)
        object.__setattr__(self, "parents", np.asarray(self.parents, dtype=np.int64))
        object.__setattr__(self, "offsets", np.asarray(self.offsets, dtype=np.float64))
        # Components up to 1e308 are valid numbers, their squares are not: scale by the
        # largest first, so the direction survives normalizing.
        rest = np.asarray(self.rest, dtype=np.float64)
        big = np.max(np.abs(rest), axis=-1, keepdims=True)
        object.__setattr__(self, "rest", quat.normalize(rest / np.maximum(big, 1.0)))
        for arr in (self.parents, self.offsets, self.rest):
            arr.setflags(write=False)
        keys = {k: tuple(int(j) for j in self.key_joints.get(k, ())) for k in Key}
        object.__setattr__(self, "key_joints", MappingProxyType(keys))
        depth = np.zeros(len(self.names), dtype=np.int64)
        for j, p in enumerate(self.parents):
            depth[j] = 0 if p < 0 else depth[p] + 1
        # Joints grouped by depth in one sort (a scan per depth was quadratic in a long chain);
        # the stable sort keeps each level's joints in index order.
        order = np.argsort(depth, kind="stable")
        levels = tuple(np.split(order, np.cumsum(np.bincount(depth))[:-1]))
        object.__setattr__(self, "levels", levels)
        object.__setattr__(self, "indices", {name: j for j, name in enumerate(self.names)})
        object.__setattr__(
            self, "level_steps", tuple(self._step(d, lvl) for d, lvl in enumerate(levels))
        )
        object.__setattr__(self, "parent_step", cheap_index(self.parents + 1))
        frame_steps = tuple(
            (_shifted(idx), slice(0, 1) if par is None else _shifted(par))
            for idx, par in self.level_steps
        )
        object.__setattr__(self, "frame_steps", frame_steps)

    def __getstate__(self) -> dict[str, Any]:
        # Pickled field for field, not rebuilt: a copy keeps the very rest rotations of the
        # original (normalizing them again could move their last bits); the read-only
        # mapping does not pickle itself.
        return {**self.__dict__, "key_joints": dict(self.key_joints)}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state, key_joints=MappingProxyType(state["key_joints"]))
        for arr in (self.parents, self.offsets, self.rest):
            arr.setflags(write=False)

    def _step(self, depth: int, idx: np.ndarray) -> tuple[Any, Any]:
        """A depth level's (joints, parents) as the cheapest index: a slice where possible."""
        par = None if depth == 0 else self.parents[idx]
        return cheap_index(idx), None if par is None else cheap_index(par)

    @property
    def eyes(self) -> tuple[int, int]:
        """(left, right) eye joint indices."""
        left, right = self.key_joints[Key.EYES]
        return left, right

    @property
    def body_joints(self) -> tuple[int, ...]:
        """The driven joints below the eyes, bottom to top."""
        return tuple(j for k in BODY_KEYS for j in self.key_joints[k])

    def index(self, name: str) -> int:
        """The index of joint `name`; SkeletonError if the skeleton has no such joint."""
        try:
            return self.indices[name]
        except (KeyError, TypeError):
            raise SkeletonError(
                f"unknown joint {name!r}; this skeleton has {', '.join(self.names)}"
            ) from None

    @classmethod
    def from_json(cls, obj: Any) -> Skeleton:
        """A skeleton from `{"joints": [{"name", "parent", "offset", "rotation"}...],
        "keys": {"EYES": [left, right], ...}}`; SkeletonError naming the problem."""
        if not isinstance(obj, Mapping):
            raise SkeletonError(f"a skeleton must be a JSON object, got {type(obj).__name__}")
        joints = obj.get("joints")
        if not isinstance(joints, list) or not joints:
            raise SkeletonError("skeleton needs a non-empty list 'joints'")
        names: list[str] = []
        # Index by name: looking names up in the list made a long skeleton quadratic to read.
        index: dict[str, int] = {}
        parents: list[int] = []
        offsets: list[list[float]] = []
        rest: list[list[float]] = []
        for i, joint in enumerate(joints):
            if not isinstance(joint, Mapping):
                raise SkeletonError(f"joints[{i}] must be an object with name, parent, offset")
            name = joint.get("name")
            if not isinstance(name, str) or not name:
                raise SkeletonError(f"joints[{i}] needs a non-empty string 'name'")
            if name in index:
                raise SkeletonError(f"joint name {name!r} is used twice")
            parent = joint.get("parent")
            if parent is None:
                parents.append(-1)
            elif isinstance(parent, str) and parent in index:
                parents.append(index[parent])
            else:
                raise SkeletonError(
                    f"joint {name!r} has parent {parent!r}, which is not a joint listed before it"
                )
            index[name] = len(names)
            names.append(name)
            offsets.append(_vector(joint.get("offset", [0.0, 0.0, 0.0]), 3, f"{name}.offset"))
            rest.append(_vector(joint.get("rotation", [0.0, 0.0, 0.0, 1.0]), 4, f"{name}.rotation"))
            if math.hypot(*rest[-1]) < 1e-6:  # no overflow, unlike the squared sum
                raise SkeletonError(f"{name}.rotation must be a unit quaternion [x, y, z, w]")
        keys_obj = obj.get("keys")
        if not isinstance(keys_obj, Mapping):
            raise SkeletonError("skeleton needs an object 'keys' naming each gaze key's joints")
        key_joints: dict[Key, tuple[int, ...]] = {}
        for key_name, members in keys_obj.items():
            try:
                key = parse_key(key_name)
            except ValueError as exc:
                raise SkeletonError(str(exc)) from None
            if key in key_joints:
                raise SkeletonError(f"gaze key {key.name} is given twice")
            if isinstance(members, str):
                members = [members]
            if not isinstance(members, list) or not all(isinstance(m, str) for m in members):
                raise SkeletonError(f"keys.{key_name} must be a list of joint names")
            unknown = [m for m in members if m not in index]
            if unknown:
                raise SkeletonError(f"keys.{key_name} names unknown joint(s) {', '.join(unknown)}")
            key_joints[key] = tuple(index[m] for m in members)
        return cls(tuple(names), np.array(parents), np.array(offsets), np.array(rest), key_joints)

    def to_json(self) -> dict[str, Any]:
        """The JSON description `from_json` reads back."""
        return {
            "joints": [
                {
                    "name": name,
                    "parent": None if p < 0 else self.names[p],
                    "offset": [float(v) for v in self.offsets[j]],
                    "rotation": [float(v) for v in self.rest[j]],
                }
                for j, (name, p) in enumerate(zip(self.names, self.parents, strict=True))
            ],
            "keys": {
                k.name: [self.names[j] for j in self.key_joints[k]]
                for k in Key
                if self.key_joints[k]
            },
        }


def cheap_index(idx: np.ndarray) -> Any:
    """`idx` as a slice when it is one joint repeated (which broadcasts) or a contiguous run."""
    if np.all(idx == idx[0]):
        return slice(int(idx[0]), int(idx[0]) + 1)
    if np.all(np.diff(idx) == 1):
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return np.asarray(idx)


def _shifted(idx: Any) -> Any:
    """A `cheap_index` of joints as the same index of the columns one further on."""
    return slice(idx.start + 1, idx.stop + 1) if isinstance(idx, slice) else idx + 1


_NUMBER_TYPES = frozenset({int, float, np.float64, np.float32, np.int64, np.int32})


def _vector(value: Any, n: int, what: str) -> list[float]:
    # Exact types, not isinstance: bool is an int, and this runs once per joint coordinate.
    if (
        not isinstance(value, list | tuple)
        or len(value) != n
        or not _NUMBER_TYPES.issuperset(map(type, value))
    ):
        raise SkeletonError(f"{what} must be a list of {n} numbers, got {value!r}")
    out = [float(v) for v in value]
    if not all(map(math.isfinite, out)):
        raise SkeletonError(f"{what} must be finite, got {value!r}")
    return out


def _is_ancestor(parents: np.ndarray, a: int, j: int) -> bool:
    # Walks up from j only as far as a: along a chain of gaze joints the walks add up to the
    # chain's length, where collecting each joint's ancestors made a long chain quadratic.
    p = int(parents[j])
    while p >= 0:
        if p == a:
            return True
        p = int(parents[p])
    return False


def _validate(
    names: tuple[str, ...],
    parents: np.ndarray,
    offsets: np.ndarray,
    rest: np.ndarray,
    key_joints: Mapping[Key, tuple[int, ...]],
) -> None:
    n = len(names)
    if n == 0:
        raise SkeletonError("skeleton has no joints")
    if np.shape(parents) != (n,) or np.shape(offsets) != (n, 3) or np.shape(rest) != (n, 4):
        raise SkeletonError(
            f"expected parents ({n},), offsets ({n}, 3), rest ({n}, 4); got "
            f"{np.shape(parents)}, {np.shape(offsets)}, {np.shape(rest)}"
        )
    for j, p in enumerate(parents):
        if not -1 <= p < j:
            raise SkeletonError(f"joint {names[j]!r}: its parent must be listed before it")
    if not (np.all(np.isfinite(offsets)) and np.all(np.isfinite(rest))):
        raise SkeletonError("offsets and rotations must be finite")
    eyes = tuple(key_joints.get(Key.EYES, ()))
    if len(eyes) != 2:
        raise SkeletonError(
            f"gaze key EYES must name exactly two joints (left, right), got {len(eyes)}"
        )
    used: dict[int, Key] = {}
    for key in Key:
        for j in key_joints.get(key, ()):
            if j in used:
                where = (
                    f"is listed twice in {key.name}"
                    if used[j] is key
                    else f"belongs to both {used[j].name} and {key.name}"
                )
                raise SkeletonError(f"joint {names[j]!r} {where}")
            used[j] = key
    body = [j for k in BODY_KEYS for j in key_joints.get(k, ())]
    if not body:
        raise SkeletonError("at least one of BACK, CHEST, NECK, HEAD must name a joint")
    for lower, upper in itertools.pairwise(body):
        if not _is_ancestor(parents, lower, upper):
            raise SkeletonError(
                f"gaze joints must form one chain from BACK up to HEAD: {names[lower]!r} "
                f"is not an ancestor of {names[upper]!r}"
            )
    for eye in eyes:
        if not _is_ancestor(parents, body[-1], eye):
            raise SkeletonError(
                f"eye {names[eye]!r} must be a descendant of the top gaze joint {names[body[-1]]!r}"
            )
    if _is_ancestor(parents, eyes[0], eyes[1]) or _is_ancestor(parents, eyes[1], eyes[0]):
        raise SkeletonError("the two eyes must not be parent and child")


def _build(
    joints: list[tuple[str, str | None, tuple[float, float, float]]],
    keys: dict[Key, tuple[str, ...]],
    scale: float = 1.0,
) -> Skeleton:
    names = tuple(j[0] for j in joints)
    parents = np.array([-1 if p is None else names.index(p) for _, p, _ in joints])
    offsets = np.array([o for _, _, o in joints], dtype=np.float64) * scale
    rest = quat.identity(len(joints))
    key_joints = {k: tuple(names.index(m) for m in v) for k, v in keys.items()}
    return Skeleton(names, parents, offsets, rest, key_joints)


def _smartbody() -> Skeleton:
    # common.sk gaze chain (reference §5), centimeters. The base's offset is the pelvis height
    # above the character's ground position (SmartBody drives it through base's position
    # channel), chosen so the eyes sit at 1.61 m like the humanoid preset's.
    joints = [
        ("base", None, (0.0, 90.0, 0.0)),
        ("spine1", "base", (0.0, 7.78268, 0.0)),
        ("spine2", "spine1", (0.0, 9.92536, 0.0)),
        ("spine3", "spine2", (0.0, 11.1719, 0.0)),
        ("spine4", "spine3", (0.0, 27.12006, 0.0)),
        ("spine5", "spine4", (0.0, 3.7112, 0.0)),
        ("skullbase", "spine5", (0.0, 5.0, 0.0)),
        ("face_top_parent", "skullbase", (-0.03897, 3.90985, -1.94202)),
        ("eyeball_left", "face_top_parent", (2.94513, 2.03514, 10.22271)),
        ("eyeball_right", "face_top_parent", (-2.84217, 2.03609, 10.22148)),
    ]
    keys = {
        Key.BACK: ("spine1", "spine2"),
        Key.CHEST: ("spine3",),
        Key.NECK: ("spine4", "spine5"),
        Key.HEAD: ("skullbase",),
        Key.EYES: ("eyeball_left", "eyeball_right"),
    }
    return _build(joints, keys, scale=0.01)


def _humanoid() -> Skeleton:
    # Unity Mecanim / VRM humanoid bone names, adult proportions in meters, facing +Z.
    joints = [
        ("Hips", None, (0.0, 1.0, 0.0)),
        ("Spine", "Hips", (0.0, 0.1, 0.0)),
        ("Chest", "Spine", (0.0, 0.12, 0.0)),
        ("UpperChest", "Chest", (0.0, 0.13, 0.0)),
        ("Neck", "UpperChest", (0.0, 0.12, -0.01)),
        ("Head", "Neck", (0.0, 0.09, 0.01)),
        ("LeftEye", "Head", (0.0315, 0.07, 0.08)),
        ("RightEye", "Head", (-0.0315, 0.07, 0.08)),
    ]
    keys = {
        Key.BACK: ("Spine",),
        Key.CHEST: ("Chest", "UpperChest"),
        Key.NECK: ("Neck",),
        Key.HEAD: ("Head",),
        Key.EYES: ("LeftEye", "RightEye"),
    }
    return _build(joints, keys)


# SmartBody's common.sk names for the arms and legs, in centimeters from the parent, at rest:
# arms hanging at the sides, legs straight, for a person of the smartbody preset's height
# (eyes at 1.61 m: shoulders at 1.43 m, wrists at 0.87 m, ankles at 0.08 m). Facing +Z, the
# character's left is +X, as its left eye is.
_LIMBS = (
    ("sternoclavicular", "spine4", (2.0, -3.0, 2.0)),
    ("acromioclavicular", "sternoclavicular", (14.0, 1.0, -3.0)),
    ("shoulder", "acromioclavicular", (3.0, -1.0, 0.0)),
    ("elbow", "shoulder", (0.0, -29.0, 0.0)),
    ("forearm", "elbow", (0.0, -12.0, 0.0)),
    ("wrist", "forearm", (0.0, -14.0, 0.0)),
    ("hip", "base", (9.0, -5.0, 0.0)),
    ("knee", "hip", (0.0, -40.0, 0.0)),
    ("ankle", "knee", (0.0, -37.0, 0.0)),
    ("forefoot", "ankle", (0.0, -6.0, 12.0)),
    ("toe", "forefoot", (0.0, 0.0, 5.0)),
)


def _smartbody_full() -> Skeleton:
    # The smartbody preset's gaze chain, its keys unchanged (so gaze runs exactly as there),
    # and arms and legs that documents name as targets (target="Brad:l_wrist").
    base = _smartbody()
    joints = [
        (name, None if p < 0 else base.names[p], tuple(float(v) * 100.0 for v in off))
        for name, p, off in zip(base.names, base.parents, base.offsets, strict=True)
    ]
    for side, sign in (("l", 1.0), ("r", -1.0)):
        for name, parent, (x, y, z) in _LIMBS:
            up = parent if parent in ("spine4", "base") else f"{side}_{parent}"
            joints.append((f"{side}_{name}", up, (sign * x, y, z)))
    keys = {k: tuple(base.names[j] for j in base.key_joints[k]) for k in Key}
    return _build(joints, keys, scale=0.01)


PRESETS = {"smartbody": _smartbody, "smartbody-full": _smartbody_full, "humanoid": _humanoid}


def preset(name: str) -> Skeleton:
    """A built-in skeleton: "smartbody", "smartbody-full" (the same gaze chain with SmartBody's
    arm and leg joints) or "humanoid"; SkeletonError listing the names."""
    make = PRESETS.get(name)
    if make is None:
        known = ", ".join(PRESETS)
        raise SkeletonError(f"unknown skeleton preset {name!r}; expected one of {known}")
    return make()


def forward_kinematics(
    skeleton: Skeleton, root_pos: np.ndarray, root_rot: np.ndarray, local: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World joint positions `(N, J, 3)` and rotations `(N, J, 4)` for N characters.

    `root_pos` `(N, 3)` and `root_rot` `(N, 4)` place each character; `local` `(N, J, 4)`
    holds local joint rotations. One batched step per depth level of the skeleton. The
    result is float32 when `local` is (the engine's precision), float64 otherwise.
    """
    local = np.asarray(local)
    dtype = np.float32 if local.dtype == np.float32 else np.float64
    local = local.astype(dtype, copy=False)
    n, j = local.shape[0], len(skeleton.names)
    if local.shape != (n, j, 4):
        raise ValueError(f"local must have shape (N, {j}, 4), got {local.shape}")
    root_pos = np.asarray(root_pos, dtype=dtype)
    root_rot = np.asarray(root_rot, dtype=dtype)
    world_pos = quat.empty((n, j), 3, dtype)
    # World rotations level by level as complex pairs (quat.to_pairs: six calls a level where
    # the real product is 29), the root's frame in front: column p + 1 is the frame of joint
    # p's children. The conjugates are the local rotations' own, taken before the levels
    # overwrite them with world rotations. No product is written into one of its operands:
    # numpy then takes another loop, which rounds a lone element differently.
    a = np.empty((n, j + 1), quat.COMPLEX[np.dtype(dtype)], order="F")
    b = np.empty_like(a)
    quat.to_pairs(root_rot, out=(a[:, 0], b[:, 0]))
    quat.to_pairs(local, out=(a[:, 1:], b[:, 1:]))
    conj_a, conj_b = np.conj(a), np.conj(b)
    for idx, par in skeleton.frame_steps:
        pa, pb = a[:, par], b[:, par]
        t, u = pb * conj_b[:, idx], pb * conj_a[:, idx]
        a[:, idx] = pa * a[:, idx] - t
        b[:, idx] = pa * b[:, idx] + u
    frames = quat.from_pairs(a, b)
    world_rot = frames[:, 1:]
    # Each joint's offset turned by its parent's world rotation, all joints in one call (the
    # rotations are known now), then summed down the levels: fewer calls than per level.
    if isinstance(skeleton.parent_step, slice):
        parent_rot = frames[:, skeleton.parent_step]
    else:  # a gather along the transposed storage keeps its order (each component one block)
        parent_rot = np.take(frames.T, skeleton.parent_step, axis=1).T
    step = quat.rotate(parent_rot, skeleton.offsets.astype(dtype))
    for idx, par in skeleton.level_steps:
        parent_pos = root_pos[:, None, :] if par is None else world_pos[:, par]
        world_pos[:, idx] = parent_pos + step[:, idx]
    return world_pos, world_rot
