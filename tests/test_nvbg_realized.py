"""vrExpress through the rules and the World: the aversion NVBG asks for shows in the eyes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bml.nvbg import NVBG
from gaze import quat
from gaze.skeleton import forward_kinematics
from realizer.world import World

VREXPRESS = (
    "vrExpress Rachel Brad m7 <act><participant id='Rachel' role='actor'/>"
    "<fml><gaze target='addressee'>{reason}</gaze></fml>"
    "<bml><speech id='sp1'>I remember <mark name='T1'/>that day.</speech></bml></act>"
)


def eye_ray_after(reason: str, seconds: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """Rachel's left-eye forward ray and the direction to Brad's left eye, after the message."""
    world = World(rate=60)
    world.add_character("Rachel", "smartbody", (0.0, 0.0, 0.0))
    # Brad faces Rachel from 2 m ahead
    world.add_character("Brad", "smartbody", (0.0, 0.0, 2.0), (0.0, 1.0, 0.0, 0.0))
    speaker, _, text = NVBG().vrexpress(VREXPRESS.format(reason=reason))
    warnings = [f for f in world.submit_bml(text, speaker) if f.kind == "warning"]
    assert not warnings, [w.xml for w in warnings]
    for _ in range(round(seconds * 60)):
        world.tick()
    snap = world.snapshot()
    out = []
    for i, name in enumerate(snap.characters):
        sk = world.skeleton(name)
        pos, rot = forward_kinematics(
            sk, snap.positions[i : i + 1], snap.rotations[i : i + 1], snap.joints[i][None]
        )
        out.append((sk, pos[0], rot[0]))
    (sk, pos, rot), (bsk, bpos, _) = out
    eye = sk.eyes[0]
    forward = quat.rotate(rot[eye], np.array([0.0, 0.0, 1.0]))
    to_brad = bpos[bsk.eyes[0]] - pos[eye]
    return forward, to_brad / np.linalg.norm(to_brad)


def test_focus_looks_at_the_addressee() -> None:
    forward, to_brad = eye_ray_after("planning_speech_look_at_hearer")
    assert math.degrees(math.acos(np.clip(forward @ to_brad, -1, 1))) < 1.0


def test_remembering_averts_up_and_to_the_side_by_twenty_degrees() -> None:
    forward, to_brad = eye_ray_after("planning_speech_remembering")
    assert math.degrees(math.acos(np.clip(forward @ to_brad, -1, 1))) == pytest.approx(20, abs=2)
    assert forward[1] > to_brad[1]  # POLAR 45: up (and to the right)
    assert forward[0] < to_brad[0]  # the character's right is -X
