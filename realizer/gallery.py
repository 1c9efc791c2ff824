"""`gaze-realizer gallery --out DIR`: every gaze class x GWT style realized, to BVH files.

Each style (paper section 5: 5 classes x 3 head x 2 torso x 3 velocity = 90) is one gaze
shift from one fixed start target to one fixed target: the character first looks at the
start for ``settle`` seconds (a full-body SmartBody gaze, which persists), then the NVBG
rules expand the style into BML (with the start as ``prev_target``), and ``seconds`` of
the shift are recorded.
All styles run in one World, one character each, so they are realized as one batch.

DIR gets one ``<style>.bvh`` per style (realizer/bvh.py, joints of the smartbody skeleton)
and ``index.json`` and ``index.html``: style, the BML used, final head, chest and back
pitch (world, degrees, positive down), the eyes' final error to the target and the times
to 90 % of the shift of the head and of the eyes.
"""

from __future__ import annotations

import argparse
import html
import itertools
import json
import math
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bml.nvbg import NVBG, NVBGError
from gaze import profiles, quat
from gaze.keys import Key
from gaze.skeleton import Skeleton, forward_kinematics

from . import bvh
from .errors import WorldError
from .world import World

CLASSES: tuple[str, ...] = ("EyeOnly", "EyeHead", "EyeHeadTorso", "HeadOnly", "HeadTorso")
HEAD: tuple[str, ...] = ("raised", "neutral", "bowed")
TORSO: tuple[str, ...] = ("neutral", "bowed")
VELOCITY: tuple[str, ...] = ("fast", "neutral", "slow")
EYE_HEIGHT = 1.61  # m: both skeleton presets put the eyes here
# The fixed shift: from straight ahead to 30 degrees to the left, both at eye height, 5 m
# away (far enough that the forward ray's parallax costs the head bias under 1.5 degrees).
START = (0.0, EYE_HEIGHT, 5.0)
TARGET = (5.0 * math.sin(math.radians(30.0)), EYE_HEIGHT, 5.0 * math.cos(math.radians(30.0)))
SPACING = 20.0  # m between characters, so nobody's targets sit near another's line of sight


def all_styles() -> list[str]:
    """The 90 style names, class-major."""
    return [
        f"GWT_{c}_head_{h}_torso_{t}_velocity_{v}"
        for c, h, t, v in itertools.product(CLASSES, HEAD, TORSO, VELOCITY)
    ]


@dataclass(frozen=True)
class Shot:
    """One realized shift: ``local`` ``(F, J, 4)`` joint rotations, ``world_pos`` ``(F, J, 3)``
    and ``world_rot`` ``(F, J, 4)`` relative to the character's root (placed at the origin),
    ``target`` ``(3,)`` in that frame; frame 0 is the last frame before the shift."""

    style: str
    bml: str
    skeleton: Skeleton
    local: np.ndarray
    world_pos: np.ndarray
    world_rot: np.ndarray
    target: np.ndarray
    rate: float


def realize(
    styles: Sequence[str],
    *,
    start: Sequence[float] = START,
    target: Sequence[float] = TARGET,
    targets: Sequence[Sequence[float]] | None = None,
    rate: float = 60.0,
    settle: float = 1.0,
    seconds: float = 3.0,
    nvbg: NVBG | None = None,
    profile: str = profiles.DEFAULT_PROFILE,
) -> list[Shot]:
    """Realize each style as a shift from ``start`` to ``target`` (or ``targets[i]``), meters
    relative to the character's root; all in one World, in motion `profile`. NVBGError /
    WorldError on bad input."""
    rules = nvbg or NVBG()
    world = World(rate=rate, max_characters=max(1, len(styles)), profile=profile)
    aims = [np.asarray(t, dtype=float) for t in (targets or [target] * len(styles))]
    if len(aims) != len(styles):
        raise ValueError(f"targets must give one target per style ({len(styles)}), got {len(aims)}")
    texts = []
    for i, style in enumerate(styles):
        origin = np.array([SPACING * i, 0.0, 0.0])
        name = f"c{i}"
        world.add_character(name, "smartbody", origin)
        world.set_pawn(f"start{i}", origin + np.asarray(start, dtype=float))
        world.set_pawn(f"target{i}", origin + aims[i])
        # a SmartBody-dialect gaze (sbm: attribute) persists, like the styled gazes after it
        settle_bml = (
            f'<bml id="settle" xmlns:sbm="http://ict.usc.edu"><gaze id="look" target="start{i}" '
            'sbm:joint-range="BACK EYES"/></bml>'
        )
        world.submit_bml(settle_bml, name)
        request = f'<gaze id="shift" target="target{i}" prev_target="start{i}" style="{style}"/>'
        texts.append(rules.expand(request, name))
    for _ in range(round(settle * rate)):
        world.tick()
    for i, text in enumerate(texts):
        for item in world.submit_bml(text, f"c{i}"):
            if item.kind == "warning":
                raise WorldError("bad_bml", f"{styles[i]}: the realizer warned: {item.xml}")
    frames = [world.snapshot()]
    for _ in range(round(seconds * rate)):
        world.tick()
        frames.append(world.snapshot())
    skeleton = world.skeleton("c0")
    shots = []
    for i, (style, text) in enumerate(zip(styles, texts, strict=True)):
        local = np.stack([f.joints[i] for f in frames])
        n = local.shape[0]
        pos, rot = forward_kinematics(skeleton, np.zeros((n, 3)), quat.identity(n), local)
        shots.append(Shot(style, text, skeleton, local, pos, rot, aims[i], rate))
    return shots


def _top(shot: Shot, key: Key) -> int:
    return shot.skeleton.key_joints[key][-1]


def pitch(shot: Shot, key: Key, frame: int = -1) -> float:
    """World pitch (degrees, positive down) of the top joint of ``key`` at ``frame``."""
    return float(quat.to_euler(shot.world_rot[frame, _top(shot, key)])[0])


def eye_error(shot: Shot, frame: int = -1) -> float:
    """Degrees between the left eye's forward ray and the target at ``frame``."""
    eye = shot.skeleton.eyes[0]
    forward = quat.rotate(shot.world_rot[frame, eye], np.array([0.0, 0.0, 1.0]))
    to_target = shot.target - shot.world_pos[frame, eye]
    cos = float(forward @ to_target / np.linalg.norm(to_target))
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))


def time_to_90(shot: Shot, joint: int) -> float | None:
    """Seconds until ``joint``'s world rotation has covered 90 % of its whole shift (linear
    between frames); None when it turns less than 1 degree."""
    rot = shot.world_rot[:, joint]
    total = float(quat.angle_between(rot[0], rot[-1]))
    if math.degrees(total) < 1.0:
        return None
    remaining = quat.angle_between(rot, rot[-1]) / total  # 1 at the start, 0 at the end
    after = int(np.argmax(remaining <= 0.1))
    if after == 0:
        return 0.0
    r0, r1 = float(remaining[after - 1]), float(remaining[after])
    return (after - 1 + (r0 - 0.1) / (r0 - r1)) / shot.rate


def summary(shot: Shot) -> dict:
    """The index row of a shot."""
    head_t = time_to_90(shot, _top(shot, Key.HEAD))
    eyes_t = time_to_90(shot, shot.skeleton.eyes[0])
    return {
        "style": shot.style,
        "bvh": f"{shot.style}.bvh",
        "bml": shot.bml,
        "head_pitch": round(pitch(shot, Key.HEAD), 2),
        "chest_pitch": round(pitch(shot, Key.CHEST), 2),
        "back_pitch": round(pitch(shot, Key.BACK), 2),
        "eye_error": round(eye_error(shot), 2),
        "head_t90": None if head_t is None else round(head_t, 3),
        "eyes_t90": None if eyes_t is None else round(eyes_t, 3),
    }


def to_motion(shot: Shot) -> bvh.Motion:
    """The shot as a BVH motion, the root at its rest offset (every file lines up)."""
    root = int(np.flatnonzero(shot.skeleton.parents < 0)[0])
    n = shot.local.shape[0]
    return bvh.Motion(
        names=shot.skeleton.names,
        parents=shot.skeleton.parents,
        offsets=shot.skeleton.offsets,
        root_positions=np.tile(shot.skeleton.offsets[root], (n, 1)),
        rotations=shot.local,
        frame_time=1.0 / shot.rate,
    )


def write_gallery(out: Path, shots: Iterable[Shot]) -> list[dict]:
    """Write the BVH files and the index; returns the index rows."""
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for shot in shots:
        bvh.write(out / f"{shot.style}.bvh", to_motion(shot))
        rows.append(summary(shot))
    (out / "index.json").write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    (out / "index.html").write_text(_html(rows), encoding="utf-8")
    return rows


def _html(rows: list[dict]) -> str:
    cols = ["style", "head_pitch", "chest_pitch", "back_pitch", "eye_error", "head_t90", "eyes_t90"]
    head = "".join(f"<th>{c}</th>" for c in [*cols, "bml"])
    body = "\n".join(
        "<tr>"
        + f'<td><a href="{html.escape(r["bvh"])}">{html.escape(r["style"])}</a></td>'
        + "".join(f"<td>{'' if r[c] is None else r[c]}</td>" for c in cols[1:])
        + f"<td><code>{html.escape(r['bml'])}</code></td></tr>"
        for r in rows
    )
    return (
        "<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>gaze-realizer GWT gallery"
        "</title></head><body><h1>GWT gallery</h1><p>Angles in degrees (world pitch, positive"
        " down), times in seconds to 90 % of the shift.</p>\n"
        f"<table border='1'><tr>{head}</tr>\n{body}\n</table></body></html>\n"
    )


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The gallery subcommand's options."""
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument(
        "--style", action="append", default=None, help="render only this style (repeatable)"
    )
    parser.add_argument("--rate", type=float, default=60.0, help="ticks per second (60)")
    parser.add_argument("--seconds", type=float, default=3.0, help="recorded seconds (3)")
    parser.add_argument("--nvbg-rules", type=Path, default=None, help="extra NVBG rules directory")


def run(args: argparse.Namespace) -> int:
    """Render the gallery; 0 on success, 2 with a message on bad input."""
    try:
        styles = args.style or all_styles()
        shots = realize(styles, rate=args.rate, seconds=args.seconds, nvbg=NVBG(args.nvbg_rules))
        rows = write_gallery(args.out, shots)
    except (NVBGError, WorldError, ValueError, OSError) as err:
        print(f"gaze-realizer gallery: {err}", file=sys.stderr)
        return 2
    print(f"{len(rows)} styles -> {args.out}/index.html", file=sys.stderr)
    return 0
