"""`gaze-realizer gwt`: derive, distill and tabulate Gaze Warping Transformations.

- ``gwt derive NEUTRAL EXPRESSIVE [--out F]``: the GWT between two recordings of a gaze
  shift to the same target.  A recording is a keyframed shift (``.json``, docs/gwt.md), a
  BVH file (``.bvh``) or the realizer's own frames (``.jsonl``, from ``gaze-realizer render``).
- ``gwt distill GWT [--out F] [--mode signed|as_written]``: the controller parameters.
- ``gwt table [--check]``: regenerate ``nvbg_xslt/gwt_params.xsl`` (the table the rule
  stylesheets read) from the Table 3 shift pairs shipped in ``nvbg_xslt/shifts/``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from bml.nvbg import RULES_DIR
from gaze import gwt, quat
from gaze.gwt import GWTError
from gaze.keys import Key
from gaze.skeleton import PRESETS, Skeleton, forward_kinematics
from realizer import bvh

SHIFTS_DIR = RULES_DIR / "shifts"
PARAMS_XSL = RULES_DIR / "gwt_params.xsl"
# Paper Table 3: physical component -> possible behaviours.
TABLE3: Mapping[str, tuple[str, ...]] = {
    "head": ("raised", "neutral", "bowed"),
    "torso": ("neutral", "bowed"),
    "velocity": ("fast", "neutral", "slow"),
}
TABLE_KEYS: tuple[str, ...] = ("HEAD", "CHEST", "BACK")
# A recorded segment's curves are the orientation of its key's top joint (paper §4.2.3).
SEGMENT_JOINTS: Mapping[str, Key] = {seg: Key[key] for seg, key in gwt.SEGMENT_KEYS.items()}


def load_json(path: Path) -> object:
    """A JSON file's content; GWTError naming the file if it cannot be read or parsed."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise GWTError(f"cannot read {path}: {exc.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise GWTError(f"{path} is not valid JSON: {exc}") from None


def load_recording(path: Path, character: str | None = None) -> gwt.Shift:
    """A keyframed shift from a ``.json`` shift, a ``.bvh`` file or a ``.jsonl`` frames file.

    ``character`` picks one character of a frames file (default: its only or first one).
    """
    suffix = path.suffix.lower()
    if suffix == ".json":
        return gwt.shift_from_json(load_json(path))
    if suffix == ".bvh":
        try:
            motion = bvh.read(path)
        except bvh.BVHError as exc:
            raise GWTError(str(exc)) from None
        names = list(motion.names)
        return shift_from_rotations(names, motion.rotations, 1.0 / motion.frame_time, path.stem)
    if suffix == ".jsonl":
        return shift_from_frames(path, character)
    raise GWTError(f"{path}: unknown recording type {suffix!r}; expected .json, .bvh or .jsonl")


def skeleton_for(names: list[str]) -> Skeleton:
    """The built-in skeleton whose joints all appear in ``names``; GWTError listing them if none."""
    for make in PRESETS.values():
        skeleton = make()
        if set(skeleton.names) <= set(names):
            return skeleton
    wanted = "; ".join(f"{k}: {', '.join(make().names)}" for k, make in PRESETS.items())
    raise GWTError(f"the recording's joints match no built-in skeleton; expected ({wanted})")


def segment_samples(skeleton: Skeleton, local: np.ndarray) -> dict[str, np.ndarray]:
    """Per-frame curves ``<segment>.<pitch|heading|roll>`` ``(F,)`` from rotations ``(F, J, 4)``.

    A segment's angles are the root-relative orientation of its key's top joint (head:
    HEAD, shoulders: CHEST, torso: BACK), as Euler angles in degrees, heading unwrapped.
    """
    frames = local.shape[0]
    _, world = forward_kinematics(skeleton, np.zeros((frames, 3)), quat.identity(frames), local)
    out = {}
    for segment, key in SEGMENT_JOINTS.items():
        joints = skeleton.key_joints[key]
        if not joints:
            continue
        pitch, heading, roll = quat.to_euler(world[:, joints[-1]])
        out[f"{segment}.pitch"] = pitch
        out[f"{segment}.heading"] = np.degrees(np.unwrap(np.radians(heading)))
        out[f"{segment}.roll"] = roll
    return out


def shift_from_rotations(
    names: list[str], rotations: np.ndarray, fps: float, name: str = ""
) -> gwt.Shift:
    """A keyframed shift from recorded local rotations ``(F, J, 4)`` of joints ``names``."""
    skeleton = skeleton_for(names)
    order = [names.index(n) for n in skeleton.names]
    samples = segment_samples(skeleton, np.asarray(rotations, dtype=float)[:, order])
    return gwt.shift_from_samples(samples, fps=fps, name=name)


def shift_from_frames(path: Path, character: str | None = None) -> gwt.Shift:
    """A keyframed shift from a frames.jsonl file (``gaze-realizer render`` output)."""
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as exc:
        raise GWTError(f"cannot read {path}: {exc.strerror}") from None
    rows: list[list[object]] = []
    times: list[float] = []
    names: list[str] = []
    who = character
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        where = f"{path} line {number}"
        try:
            frame = json.loads(line)
            chars = frame["characters"]
            # The first frame's first character, unless named: the same one in every frame.
            who = who or next(iter(chars))
            joints = chars[who]["joints"]
        except (json.JSONDecodeError, KeyError, TypeError, StopIteration):
            raise GWTError(
                f"{where}: expected a frame with characters"
                + (f" including {who!r}" if who else "")
            ) from None
        if not isinstance(joints, dict) or not joints:
            raise GWTError(f"{where}: {who!r} needs joints, an object joint name -> [x, y, z, w]")
        names = names or list(joints)
        missing = [n for n in names if n not in joints]
        if missing:
            raise GWTError(
                f"{where}: {who!r} lacks the joints {', '.join(missing)}; every frame needs the "
                "joints of the first one"
            )
        time = frame.get("time", len(times))
        if isinstance(time, bool) or not isinstance(time, int | float):
            raise GWTError(f"{where}: 'time' must be a number of seconds, got {time!r}")
        rows.append([joints[n] for n in names])
        times.append(float(time))
    if len(rows) < 2:
        raise GWTError(f"{path}: a recording needs at least 2 frames, got {len(rows)}")
    step = float(np.median(np.diff(times)))
    if not step > 0:
        raise GWTError(f"{path}: frame times must increase")
    try:
        rotations = np.array(rows, dtype=float)
    except (TypeError, ValueError):
        rotations = None
    if rotations is None or rotations.shape != (len(rows), len(names), 4):
        raise GWTError(f"{path}: every joint rotation must be 4 numbers [x, y, z, w]")
    return shift_from_rotations(names, rotations, 1.0 / step, path.stem)


def table3_gwts(shifts_dir: Path = SHIFTS_DIR) -> dict[tuple[str, str], gwt.GWT]:
    """The Table 3 GWTs, ``(component, behaviour) -> GWT``: ``<c>_<b>.json`` vs ``neutral.json``."""
    neutral = gwt.shift_from_json(load_json(shifts_dir / "neutral.json"))
    out = {}
    for component, behaviours in TABLE3.items():
        for behaviour in behaviours:
            name = f"{component}_{behaviour}"
            expressive = gwt.shift_from_json(load_json(shifts_dir / f"{name}.json"))
            out[(component, behaviour)] = gwt.derive(neutral, expressive, name=name)
    return out


def params_xsl(distilled: Mapping[tuple[str, str], gwt.Distilled]) -> str:
    """The XSL text of the parameter table (one ``gwt`` row per Table 3 behaviour).

    Each row holds the vertical bias (pitch, degrees) of the HEAD, CHEST and BACK keys and
    the speed factor; the rules combine one row per component (sum of biases, product of
    speed factors), which is the distillation of the composed GWT because the rows change
    disjoint things.
    """
    rows = []
    for (component, behaviour), d in distilled.items():
        # adding 0.0 turns -0.0 into 0.0, so the text never shows "-0.00"
        pitches = " ".join(f'{k}="{round(d.bias[k]["pitch"], 2) + 0.0:.2f}"' for k in TABLE_KEYS)
        rows.append(
            f'    <gwt:row component="{component}" behaviour="{behaviour}" {pitches} '
            f'speed="{d.speed_factor:.4f}"/>'
        )
    body = "\n".join(rows)
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        "<!-- Generated by `gaze-realizer gwt table` from nvbg_xslt/shifts/*.json "
        "(each <component>_<behaviour>.json against neutral.json, signed equation 3, "
        "equation 4). Do not edit: edit the shifts and run the command again. -->\n"
        '<xsl:stylesheet version="1.0" xmlns:xsl="http://www.w3.org/1999/XSL/Transform"\n'
        '    xmlns:exsl="http://exslt.org/common" xmlns:gwt="urn:gaze-realizer:gwt"\n'
        '    exclude-result-prefixes="exsl gwt">\n'
        '  <xsl:variable name="gwt-params-rtf">\n'
        f"{body}\n"
        "  </xsl:variable>\n"
        '  <xsl:variable name="gwt-params" select="exsl:node-set($gwt-params-rtf)/gwt:row"/>\n'
        "</xsl:stylesheet>\n"
    )


def generate_table(shifts_dir: Path = SHIFTS_DIR) -> str:
    """The parameter table's XSL text, from the shift pairs in ``shifts_dir``."""
    return params_xsl({k: gwt.distill(t) for k, t in table3_gwts(shifts_dir).items()})


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The `gwt` subcommands."""
    sub = parser.add_subparsers(dest="gwt_command", metavar="ACTION", required=True)
    derive = sub.add_parser("derive", help="the GWT between a neutral and an expressive shift")
    derive.add_argument("neutral", type=Path, help="neutral recording (.json, .bvh, .jsonl)")
    derive.add_argument("expressive", type=Path, help="expressive recording to the same target")
    derive.add_argument("--out", type=Path, help="write the GWT JSON here (default: stdout)")
    derive.add_argument("--name", default="", help="a name stored in the GWT")
    derive.add_argument("--character", help="the character to read from a frames file")
    distill = sub.add_parser("distill", help="controller parameters from a GWT JSON file")
    distill.add_argument("gwt", type=Path, help="a GWT JSON file (from `gwt derive`)")
    distill.add_argument("--out", type=Path, help="write the parameters here (default: stdout)")
    distill.add_argument(
        "--mode",
        choices=gwt.DISTILL_MODES,
        default="signed",
        help="equation 3: offset of largest magnitude with its sign (default) or max as written",
    )
    table = sub.add_parser("table", help="regenerate nvbg_xslt/gwt_params.xsl from the shifts")
    table.add_argument("--shifts", type=Path, default=SHIFTS_DIR, help="the Table 3 shift pairs")
    table.add_argument("--out", type=Path, default=PARAMS_XSL, help="the XSL file to write")
    table.add_argument(
        "--check", action="store_true", help="only check that --out is up to date (exit 1 if not)"
    )


def _emit(obj: dict, out: Path | None) -> None:
    text = json.dumps(obj, indent=2) + "\n"
    if out is None:
        sys.stdout.write(text)
    else:
        _write(out, text)


def _write(path: Path, text: str) -> None:
    """Write ``text``; GWTError naming the file (a missing folder, a directory, no rights)."""
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise GWTError(f"cannot write {path}: {exc.strerror}") from None


def run(args: argparse.Namespace) -> int:
    """Run one `gwt` action; errors are printed with what was expected, exit code 1."""
    try:
        if args.gwt_command == "derive":
            neutral = load_recording(args.neutral, args.character)
            expressive = load_recording(args.expressive, args.character)
            _emit(gwt.gwt_to_json(gwt.derive(neutral, expressive, name=args.name)), args.out)
        elif args.gwt_command == "distill":
            transform = gwt.gwt_from_json(load_json(args.gwt))
            d = gwt.distill(transform, args.mode)
            _emit(gwt.distilled_to_json(d, args.mode, transform.name), args.out)
        else:
            text = generate_table(args.shifts)
            if args.check:
                try:
                    # undecodable bytes just make the file differ: it is out of date
                    current = (
                        args.out.read_text(encoding="utf-8", errors="replace")
                        if args.out.exists()
                        else ""
                    )
                except OSError as exc:
                    raise GWTError(f"cannot read {args.out}: {exc.strerror}") from None
                if current != text:
                    print(f"{args.out} is out of date; run `gaze-realizer gwt table`")
                    return 1
                print(f"{args.out} is up to date")
            else:
                _write(args.out, text)
                print(f"wrote {args.out}")
    except (GWTError, ValueError) as exc:
        print(f"gaze-realizer gwt: {exc}", file=sys.stderr)
        return 1
    return 0
