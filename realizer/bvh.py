"""A small BVH reader and writer (the Biovision hierarchy format Blender imports).

Written files hold the skeleton's joints in a HIERARCHY (OFFSET in meters, our +Y up, +Z
forward frame) and a MOTION section.  The root has six channels
``Xposition Yposition Zposition Yrotation Xrotation Zrotation``, every other joint the
three rotations ``Yrotation Xrotation Zrotation``: BVH composes the listed rotations
outermost first, so the order Y X Z is exactly our ``q = Ry(heading) Rx(pitch) Rz(roll)``
(docs/conventions.md) and the values are heading, pitch and roll in degrees.  A joint with
no children gets an ``End Site``.  The reader accepts any rotation order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gaze import quat

ROTATION_ORDER: tuple[str, ...] = ("Yrotation", "Xrotation", "Zrotation")
POSITION_CHANNELS: tuple[str, ...] = ("Xposition", "Yposition", "Zposition")
_AXES = {"X": 0, "Y": 1, "Z": 2}


class BVHError(ValueError):
    """A BVH text or a motion that cannot be read or written; the message says what and where."""


@dataclass(frozen=True)
class Motion:
    """A skeleton and its motion: ``names`` (J,), ``parents`` (J,) (-1 root), ``offsets`` (J, 3),
    ``root_positions`` (F, 3), ``rotations`` (F, J, 4) local quaternions [x, y, z, w],
    ``frame_time`` seconds per frame."""

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    root_positions: np.ndarray
    rotations: np.ndarray
    frame_time: float


def _fmt(x: float) -> str:
    text = f"{x:.6f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "") else text


def dumps(motion: Motion) -> str:
    """The BVH text of a motion (rotation channels Y X Z, degrees)."""
    names, parents = motion.names, np.asarray(motion.parents)
    j = len(names)
    rot = np.asarray(motion.rotations, dtype=float)
    pos = np.asarray(motion.root_positions, dtype=float)
    if rot.ndim != 3 or rot.shape[1:] != (j, 4) or pos.shape != (rot.shape[0], 3):
        raise BVHError(
            f"rotations must be (F, {j}, 4) and root_positions (F, 3); got {rot.shape}, {pos.shape}"
        )
    if not (np.all(np.isfinite(rot)) and np.all(np.isfinite(pos))):
        raise BVHError("the motion holds non-finite numbers")
    if not (math.isfinite(motion.frame_time) and motion.frame_time > 0):
        raise BVHError(f"frame_time must be a positive number, got {motion.frame_time!r}")
    roots = [i for i in range(j) if parents[i] < 0]
    if len(roots) != 1:
        raise BVHError(f"BVH needs exactly one root joint, got {len(roots)}")
    children: dict[int, list[int]] = {i: [] for i in range(j)}
    for i in range(j):
        if parents[i] >= 0:
            children[int(parents[i])].append(i)
    lines = ["HIERARCHY"]
    order: list[int] = []

    def emit(i: int, depth: int) -> None:
        pad = "  " * depth
        lines.append(f"{pad}{'ROOT' if parents[i] < 0 else 'JOINT'} {names[i]}")
        lines.append(f"{pad}{{")
        off = " ".join(_fmt(v) for v in motion.offsets[i])
        lines.append(f"{pad}  OFFSET {off}")
        channels = (POSITION_CHANNELS if parents[i] < 0 else ()) + ROTATION_ORDER
        lines.append(f"{pad}  CHANNELS {len(channels)} {' '.join(channels)}")
        order.append(i)
        for c in children[i]:
            emit(c, depth + 1)
        if not children[i]:
            lines.extend([f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET 0 0 0", f"{pad}  }}"])
        lines.append(f"{pad}}}")

    emit(roots[0], 0)
    pitch, heading, roll = quat.to_euler(rot[:, order])  # each (F, J)
    per_joint = np.stack([heading, pitch, roll], axis=-1).reshape(rot.shape[0], -1)
    values = np.concatenate([pos, per_joint], axis=1)
    lines += ["MOTION", f"Frames: {rot.shape[0]}", f"Frame Time: {motion.frame_time:.8f}"]
    lines += [" ".join(_fmt(v) for v in row) for row in values]
    return "\n".join(lines) + "\n"


def write(path: str | Path, motion: Motion) -> None:
    """Write a motion as a BVH file."""
    Path(path).write_text(dumps(motion), encoding="ascii")


def loads(text: str) -> Motion:
    """Parse BVH text; BVHError naming the line for malformed input."""
    tokens = _Tokens(text)
    tokens.expect("HIERARCHY")
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[tuple[int, str]] = []  # (joint, channel name) in column order

    def joint(parent: int) -> None:
        index = len(names)
        names.append(tokens.next("a joint name"))
        parents.append(parent)
        tokens.expect("{")
        tokens.expect("OFFSET")
        offsets.append([tokens.number() for _ in range(3)])
        if tokens.peek() == "CHANNELS":
            tokens.next("CHANNELS")
            count = int(tokens.number())
            for _ in range(count):
                name = tokens.next("a channel name")
                if name[:1] not in _AXES or name[1:] not in ("position", "rotation"):
                    raise BVHError(f"line {tokens.line}: unknown channel {name!r}")
                channels.append((index, name))
        while tokens.peek() != "}":
            word = tokens.next("JOINT, End Site or }")
            if word == "JOINT":
                joint(index)
            elif word == "End":
                tokens.expect("Site")
                tokens.expect("{")
                tokens.expect("OFFSET")
                for _ in range(3):
                    tokens.number()
                tokens.expect("}")
            else:
                raise BVHError(f"line {tokens.line}: expected JOINT, End Site or }}, got {word!r}")
        tokens.expect("}")

    tokens.expect("ROOT")
    joint(-1)
    tokens.expect("MOTION")
    tokens.expect("Frames:")
    frames = int(tokens.number())
    tokens.expect("Frame")
    tokens.expect("Time:")
    frame_time = tokens.number()
    data = np.array([tokens.number() for _ in range(frames * len(channels))]).reshape(
        frames, len(channels)
    )
    return _motion(names, parents, offsets, channels, data, frame_time)


def read(path: str | Path) -> Motion:
    """Read a BVH file; BVHError naming the file if it cannot be read."""
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError as exc:
        raise BVHError(f"cannot read {path}: {exc.strerror}") from None
    try:
        return loads(text)
    except BVHError as exc:
        raise BVHError(f"{path}: {exc}") from None


def _motion(
    names: list[str],
    parents: list[int],
    offsets: list[list[float]],
    channels: list[tuple[int, str]],
    data: np.ndarray,
    frame_time: float,
) -> Motion:
    f, j = data.shape[0], len(names)
    rotations = np.tile(quat.identity(), (f, j, 1))
    root_pos = np.zeros((f, 3))
    for joint in range(j):
        cols = [(c, name) for c, (jj, name) in enumerate(channels) if jj == joint]
        for c, name in cols:
            if name.endswith("position") and parents[joint] < 0:
                root_pos[:, _AXES[name[0]]] = data[:, c]
        for c, name in cols:  # listed order: outermost rotation first
            if name.endswith("rotation"):
                axis = np.zeros(3)
                axis[_AXES[name[0]]] = 1.0
                rotations[:, joint] = quat.mul(
                    rotations[:, joint], quat.from_axis_angle(axis, np.radians(data[:, c]))
                )
    return Motion(
        names=tuple(names),
        parents=np.array(parents),
        offsets=np.array(offsets, dtype=float),
        root_positions=root_pos,
        rotations=rotations,
        frame_time=frame_time,
    )


class _Tokens:
    def __init__(self, text: str) -> None:
        self._items = [(n + 1, w) for n, line in enumerate(text.splitlines()) for w in line.split()]
        self._pos = 0

    @property
    def line(self) -> int:
        return self._items[min(self._pos, len(self._items) - 1)][0] if self._items else 0

    def peek(self) -> str | None:
        return self._items[self._pos][1] if self._pos < len(self._items) else None

    def next(self, what: str) -> str:
        if self._pos >= len(self._items):
            raise BVHError(f"unexpected end of file; expected {what}")
        word = self._items[self._pos][1]
        self._pos += 1
        return word

    def expect(self, word: str) -> None:
        got = self.next(repr(word))
        if got != word:
            raise BVHError(f"line {self._items[self._pos - 1][0]}: expected {word!r}, got {got!r}")

    def number(self) -> float:
        word = self.next("a number")
        try:
            value = float(word)
        except ValueError:
            raise BVHError(
                f"line {self._items[self._pos - 1][0]}: expected a number, got {word!r}"
            ) from None
        if not math.isfinite(value):
            raise BVHError(f"line {self._items[self._pos - 1][0]}: {word!r} is not finite")
        return value
