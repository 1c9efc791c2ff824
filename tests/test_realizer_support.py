"""Helpers shared by the realizer tests (no tests here): plans, feedback parsing, eye rays."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lxml import etree

from bml.plan import Behaviour, Block, GazeSpec, HeadSpec, TargetSpec
from gaze import quat
from gaze.skeleton import forward_kinematics
from realizer.world import Feedback, World

BLUEBOX = (0.6, 1.4, 1.0)


def world(**kw) -> World:
    """Brad at the origin facing +Z, Rachel 2 m in front facing him, pawn bluebox."""
    w = World(**kw)
    w.add_character("Brad")
    w.add_character("Rachel", position=(0.0, 0.0, 2.0), rotation=(0.0, 1.0, 0.0, 0.0))
    w.set_pawn("bluebox", BLUEBOX)
    return w


def gaze(
    bid: str,
    start: float,
    end: float,
    target: str | None = "bluebox",
    *,
    kind: str = "gaze",
    ready: float | None = None,
    relax: float | None = None,
    joint: str | None = None,
    position: tuple[float, float, float] | None = None,
    target_offset: tuple[float, float, float] | None = None,
    **spec,
) -> Behaviour:
    """A gaze (start, ready, relax, end) or gazeShift (start, end) behaviour."""
    if kind == "gazeShift":
        sync = {"start": start, "end": end}
        spec.setdefault("permanent", True)
    else:
        sync = {
            "start": start,
            "ready": start if ready is None else ready,
            "relax": end if relax is None else relax,
            "end": end,
        }
    tgt = None
    if target is not None or position is not None:
        tgt = TargetSpec(name=target, joint=joint, position=position, offset=target_offset)
    return Behaviour(id=bid, kind=kind, sync=sync, gaze=GazeSpec(target=tgt, **spec))


def nod(bid: str, start: float, end: float, lexeme: str = "NOD", amount: float = 1.0) -> Behaviour:
    d = end - start
    names = ("start", "ready", "strokeStart", "stroke", "strokeEnd", "relax", "end")
    fractions = (0.0, 0.2, 0.3, 0.5, 0.7, 0.8, 1.0)
    sync = {n: start + f * d for n, f in zip(names, fractions, strict=True)}
    return Behaviour(id=bid, kind="head", sync=sync, head=HeadSpec(lexeme=lexeme, amount=amount))


def block(bid: str, *behaviours: Behaviour, composition: str = "MERGE") -> Block:
    end = max((t for b in behaviours for t in b.sync.values()), default=0.0)
    return Block(id=bid, composition=composition, behaviours=list(behaviours), end=end)


@dataclass(frozen=True)
class Parsed:
    """One feedback element, parsed: tag, id, block-local time, global time, tick."""

    tag: str
    id: str
    time: float | None
    global_time: float | None
    tick: int
    kind: str
    status: str | None
    type: str | None


def parse(items: list[Feedback], tick: int) -> list[Parsed]:
    out = []
    for item in items:
        el = etree.fromstring(item.xml.encode())
        tag = etree.QName(el).localname
        ident = el.get("id")
        if tag == "predictionFeedback":
            ident = el[0].get("id")
        t = el.get("time")
        g = el.get("globalTime")
        out.append(
            Parsed(
                tag,
                ident,
                None if t is None else float(t),
                None if g is None else float(g),
                tick,
                item.kind,
                item.status,
                el.get("type"),
            )
        )
    return out


def run(w: World, seconds: float, sink: list[Parsed] | None = None) -> list[Parsed]:
    """Tick `seconds` of simulation, collecting parsed feedback."""
    out = [] if sink is None else sink
    for _ in range(round(seconds * w.rate)):
        out.extend(parse(w.tick(), w.tick_index))
    return out


def syncs(feedback: list[Parsed], behaviour: str) -> list[tuple[str, float]]:
    """(sync name, block-local time) of one behaviour ("block:beh"), in arrival order."""
    prefix = behaviour + ":"
    return [
        (p.id[len(prefix) :], p.time)
        for p in feedback
        if p.tag == "syncPointProgress" and p.id.startswith(prefix)
    ]


def eye_errors(w: World, name: str, point) -> np.ndarray:
    """Angles (degrees) between each eye's +Z ray, from the snapshot, and `point`: (2,)."""
    snap = w.snapshot()
    i = snap.characters.index(name)
    skel = w.skeleton(name)
    pos, rot = forward_kinematics(
        skel, snap.positions[i : i + 1], snap.rotations[i : i + 1], snap.joints[i][None]
    )
    eyes = list(skel.eyes)
    forward = quat.rotate(rot[0, eyes], np.array([0.0, 0.0, 1.0]))
    to_point = np.asarray(point, dtype=float) - pos[0, eyes]
    to_point /= np.linalg.norm(to_point, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(forward * to_point, axis=-1), -1.0, 1.0)))


def world_joints(w: World, name: str) -> tuple[np.ndarray, np.ndarray]:
    """World positions (J, 3) and rotations (J, 4) of a character, from the snapshot."""
    snap = w.snapshot()
    i = snap.characters.index(name)
    pos, rot = forward_kinematics(
        w.skeleton(name), snap.positions[i : i + 1], snap.rotations[i : i + 1], snap.joints[i][None]
    )
    return pos[0], rot[0]


def mid_eye(w: World, name: str) -> np.ndarray:
    pos, _ = world_joints(w, name)
    return pos[list(w.skeleton(name).eyes)].mean(axis=0)


def active_controllers(w: World, name: str) -> int:
    """How many controller slots of the character are running."""
    char = w._chars[name]
    return int(char.group.rig.active[char.row].sum())
