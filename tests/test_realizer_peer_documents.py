"""Peer systems' documents realized: Greta's gaze without a target, joints of SmartBody's full
body named as targets, a SmartBody gaze over vrSpeak. Documents written in each system's
style."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_realizer_support import eye_errors, mid_eye, parse, run, world_joints
from test_server_outbox import register_client

from gaze import quat
from realizer.world import World
from server.app import RealizerServer, ServerConfig

GRETA = """<bml id="{id}" character="Camille">
  <gaze id="aversion" influence="HEAD" offsetDirection="{direction}" offsetAngle="20"
        start="0.1" ready="0.8" relax="2.5" end="3.2"/>
</bml>"""


def eye_direction(w: World, name: str) -> np.ndarray:
    """The mean of the two eyes' +Z rays, world frame, unit length."""
    _, rot = world_joints(w, name)
    eyes = list(w.skeleton(name).eyes)
    forward = quat.rotate(rot[eyes], np.array([0.0, 0.0, 1.0])).mean(axis=0)
    return forward / np.linalg.norm(forward)


def angle(a: np.ndarray, b: np.ndarray) -> float:
    cos = np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


PROFILES = pytest.mark.parametrize("profile", ["human", "smartbody-2009"])


@PROFILES
@pytest.mark.parametrize("turn_deg", [0.0, 90.0])
def test_a_greta_gaze_without_a_target_turns_away_from_straight_ahead_and_back(
    turn_deg: float, profile: str
) -> None:
    w = World(profile=profile)
    turn = quat.from_axis_angle([0.0, 1.0, 0.0], np.radians(turn_deg))
    w.add_character("Camille", rotation=turn)
    ahead = quat.rotate(turn, np.array([0.0, 0.0, 1.0]))
    right = quat.rotate(turn, np.array([-1.0, 0.0, 0.0]))  # facing +Z, her right is -X
    assert angle(eye_direction(w, "Camille"), ahead) < 1.0
    feedback = w.submit_bml(GRETA.format(id="b1", direction="DOWNRIGHT"))
    assert not [f for f in feedback if f.kind == "warning"]
    seen = run(w, 2.0)
    assert not [p for p in seen if p.tag == "warningFeedback"]
    away = eye_direction(w, "Camille")
    # 20 degrees from straight ahead, to her right and down, in her own frame.
    assert angle(away, ahead) == pytest.approx(20.0, abs=2.0)
    assert np.dot(away, right) > 0.15 and away[1] < -0.15
    run(w, 2.0)  # past end: back to straight ahead
    assert angle(eye_direction(w, "Camille"), ahead) < 1.5


@PROFILES
def test_a_targetless_gaze_shift_keeps_its_offset_as_the_rest_gaze(profile: str) -> None:
    w = World(profile=profile)
    w.add_character("Camille")
    w.submit_bml(
        '<bml id="b1" character="Camille"><gazeShift id="g" influence="HEAD" '
        'offsetDirection="LEFT" offsetAngle="15" start="0"/></bml>'
    )
    run(w, 4.0)
    looks = eye_direction(w, "Camille")
    assert angle(looks, np.array([0.0, 0.0, 1.0])) == pytest.approx(15.0, abs=2.0)
    assert looks[0] > 0.2  # her left is +X


@PROFILES
def test_joints_of_the_full_body_preset_are_gaze_targets(profile: str) -> None:
    w = World(profile=profile)
    w.add_character("Brad", skeleton="smartbody-full")
    w.add_character(
        "Rachel", position=(0.0, 0.0, 2.0), rotation=(0.0, 1.0, 0.0, 0.0), skeleton="smartbody"
    )
    skel = w.skeleton("Brad")
    for joint in ("l_wrist", "r_ankle", "l_shoulder", "r_toe"):
        assert joint in skel.names
    # The gaze chain is the smartbody preset's: the same keys, the eyes at the same height.
    assert skel.key_joints == w.skeleton("Rachel").key_joints
    assert mid_eye(w, "Brad")[1] == pytest.approx(mid_eye(w, "Rachel")[1], abs=1e-6)
    w.submit_bml(
        '<act><participant id="Rachel" role="actor"/><bml>'
        '<gaze target="Brad:l_wrist" sbm:joint-range="NECK EYES"/></bml></act>'
    )
    run(w, 3.0)
    pos, _ = world_joints(w, "Brad")
    wrist = pos[skel.index("l_wrist")]
    assert 0.8 < wrist[1] < 0.95  # hanging at his side
    assert np.all(eye_errors(w, "Rachel", wrist) < 1.0)


# No sbm: attribute: only the <act> says it is SmartBody's.
SMARTBODY_GAZE = (
    '<?xml version="1.0" encoding="UTF-8"?><act><participant id="Brad" role="actor"/><bml>'
    '<gaze target="bluebox" influence="NECK"/></bml></act>'
)


async def test_a_smartbody_gaze_over_vrspeak_persists_as_over_json() -> None:
    heads = {}
    for style in ("json", "vh"):
        server = RealizerServer(ServerConfig(port=0, profile="smartbody-2009"))
        if "Brad" not in server.world.characters:
            server.world.add_character("Brad")
        server.world.set_pawn("bluebox", (1.5, 1.6, 1.5))
        client = register_client(server, 1)
        if style == "json":
            message = {"type": "bml", "id": 1, "character": "Brad", "bml": SMARTBODY_GAZE}
            server.handle_text(client, json.dumps(message))
        else:
            server.handle_text(client, "vrSpeak Brad User utt1 " + SMARTBODY_GAZE)
        seen = []
        for _ in range(round(8.0 * server.world.rate)):
            seen.extend(parse(server.world.tick(), server.world.tick_index))
        assert not [p for p in seen if p.tag == "warningFeedback"], style
        heads[style] = eye_errors(server.world, "Brad", (1.5, 1.6, 1.5))
    # 8 s on, both still look at the pawn: the vrSpeak gaze did not return after its default.
    assert np.all(heads["vh"] < 1.0) and np.all(heads["json"] < 1.0)
