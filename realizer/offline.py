"""`gaze-realizer render`: the frames the server would stream, with no clock.

    gaze-realizer render scene.json --bml file.xml [--bml more.xml] --seconds 5
        --out frames.jsonl|take.glb [--rate 60] [--character Brad] [--feedback feedback.xml]

Every --bml file is submitted before the first tick, in order, to --character, or else to
its characterId, or else to the scene's only character. Then the world ticks `seconds * rate`
times and each tick's frame is one JSON line, in the server's JSON frame format
(realizer.frames); with --out ending in .glb or .gltf, one glTF animation of every character
(realizer.gltf_export). The same inputs give the same bytes.

scene.json (realizer/scene.py and docs/realizer.md have the details):

    {"rate": 60,
     "characters": [{"name": "Brad", "skeleton": "smartbody", "position": [0, 0, 0],
                     "rotation": [0, 0, 0, 1]}],
     "pawns": [{"name": "bluebox", "position": [0.6, 1.4, 1.0], "rotation": [0, 0, 0, 1]}]}

`skeleton` is a preset name or skeleton JSON (default "smartbody"); positions in meters,
rotations [x, y, z, w], both optional; `rate` optional (--rate wins).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

from gaze import profiles

from .errors import WorldError
from .feedback import Feedback
from .frames import frame_dict
from .gltf_export import Take
from .scene import populate
from .world import World, is_finite_number

GLTF_SUFFIXES = (".glb", ".gltf")
# A day of simulation: far beyond any take, near enough to catch a typo in --seconds.
MAX_SECONDS = 86_400.0


def render(
    scene: dict,
    bml: Sequence[tuple[str | None, str]],
    seconds: float,
    rate: float | None = None,
    feedback: list[Feedback] | None = None,
    profile: str = profiles.DEFAULT_PROFILE,
) -> list[dict]:
    """Frames of `seconds` s of simulation at `rate` Hz (None: the scene's rate, else 60):
    scene (scene.json object), bml (character or None, BML text) pairs submitted before the
    first tick, each to its character, else its characterId, else the scene's only character.
    Feedback is appended to `feedback` when given. Characters the scene gives no profile move
    by `profile`. WorldError for a bad scene, character or duration."""
    return list(frames(scene, bml, seconds, rate, feedback, profile))


def frames(
    scene: dict,
    bml: Sequence[tuple[str | None, str]],
    seconds: float,
    rate: float | None = None,
    feedback: list[Feedback] | None = None,
    profile: str = profiles.DEFAULT_PROFILE,
) -> Iterator[dict]:
    """`render`, one frame at a time. The scene is built and the BML submitted at the call, so
    bad input raises WorldError before the first frame."""
    world, count, sink = prepared(scene, bml, seconds, rate, feedback, profile)
    return _ticks(world, count, sink)


def prepared(
    scene: dict,
    bml: Sequence[tuple[str | None, str]],
    seconds: float,
    rate: float | None = None,
    feedback: list[Feedback] | None = None,
    profile: str = profiles.DEFAULT_PROFILE,
) -> tuple[World, int, list[Feedback]]:
    """The world of `render` with its BML submitted, the ticks to run and the feedback list."""
    if not is_finite_number(seconds):
        raise WorldError("bad_value", f"seconds must be a finite duration >= 0, got {seconds!r}")
    if not 0 <= seconds <= MAX_SECONDS:
        raise WorldError(
            "bad_value", f"seconds must be a duration in [0, {MAX_SECONDS:g}], got {seconds!r}"
        )
    world = World(rate=_scene_rate(scene) if rate is None else rate, profile=profile)
    populate(world, scene)
    sink: list[Feedback] = feedback if feedback is not None else []
    only = _only_character(scene)
    for character, text in bml:
        sink.extend(world.submit_bml(text, character, fallback=only))
    return world, round(seconds * world.rate), sink


def skeleton_json(world: World, name: str) -> dict:
    """What frames of character `name` carry, as skeleton JSON: the avatar's bones for an
    avatar, else its skeleton's joints."""
    avatar = world.avatar(name)
    return world.skeleton(name).to_json() if avatar is None else avatar.to_json()


def _glb(args: argparse.Namespace, scene: dict, texts: list, feedback: list[Feedback]) -> int:
    """Render to a glTF animation (realizer.gltf_export); the frame count."""
    world, count, sink = prepared(scene, texts, args.seconds, args.rate, feedback, args.profile)
    if not count:
        raise WorldError("bad_value", "a glTF animation needs at least one frame: --seconds > 0")
    take = Take({name: skeleton_json(world, name) for name in world.characters})
    for _ in range(count):
        sink.extend(world.tick())
        take.add_snapshot(world.snapshot())
    sink.extend(world.shutdown())
    take.write(args.out)
    return count


def _jsonl(args: argparse.Namespace, scene: dict, texts: list, feedback: list[Feedback]) -> int:
    stream = frames(scene, texts, args.seconds, args.rate, feedback, args.profile)
    count = 0
    with args.out.open("w", encoding="utf-8") as out:
        for frame in stream:
            out.write(json.dumps(frame, separators=(",", ":")) + "\n")
            count += 1
    return count


def _ticks(world: World, count: int, sink: list[Feedback]) -> Iterator[dict]:
    for _ in range(count):
        sink.extend(world.tick())
        yield frame_dict(world.snapshot())
    sink.extend(world.shutdown())


def _only_character(scene: object) -> str | None:
    chars = scene.get("characters") if isinstance(scene, dict) else None
    if isinstance(chars, list) and len(chars) == 1 and isinstance(chars[0], dict):
        return chars[0].get("name")
    return None


def _scene_rate(scene: object) -> float:
    rate = scene.get("rate", 60.0) if isinstance(scene, dict) else 60.0
    if not is_finite_number(rate):
        raise WorldError("bad_value", f"scene rate must be a finite number of Hz, got {rate!r}")
    return float(rate)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The render subcommand's options."""
    parser.add_argument("scene", type=Path, help="scene JSON (characters and pawns)")
    parser.add_argument(
        "--bml", type=Path, action="append", default=[], help="BML file (repeatable, in order)"
    )
    parser.add_argument("--seconds", type=float, default=5.0, help="simulated seconds (5)")
    parser.add_argument("--rate", type=float, default=None, help="ticks per second (60)")
    parser.add_argument(
        "--character", default=None, help="character of every block (default: its characterId)"
    )
    parser.add_argument(
        "--profile",
        choices=tuple(profiles.PROFILES),
        default=profiles.DEFAULT_PROFILE,
        help=f"motion profile of characters the scene names none for ({profiles.DEFAULT_PROFILE})",
    )
    parser.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output: JSON lines, or a glTF animation when it ends in .glb or .gltf",
    )
    parser.add_argument("--feedback", type=Path, default=None, help="also write feedback XML lines")


def run(args: argparse.Namespace) -> int:
    """Render to --out; 0 on success, 2 with a message on bad input."""
    try:
        scene = json.loads(args.scene.read_text(encoding="utf-8"))
        texts = [(args.character, path.read_text(encoding="utf-8")) for path in args.bml]
        feedback: list[Feedback] = []
        if args.out.suffix.lower() in GLTF_SUFFIXES:
            count = _glb(args, scene, texts, feedback)
        else:
            count = _jsonl(args, scene, texts, feedback)
    except (OSError, json.JSONDecodeError, WorldError) as err:
        print(f"gaze-realizer render: {err}", file=sys.stderr)
        return 2
    if args.feedback is not None:
        with args.feedback.open("w", encoding="utf-8") as out:
            for item in feedback:
                out.write(item.xml + "\n")
    print(f"{count} frames -> {args.out}", file=sys.stderr)
    return 0
