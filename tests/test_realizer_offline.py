"""Offline render: deterministic, the same frames as stepping a World, and the CLI."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from realizer import offline
from realizer.errors import WorldError
from realizer.frames import frame_dict
from realizer.scene import DEMO_SCENE, populate
from realizer.world import World

REPO = Path(__file__).resolve().parents[1]

GAZE = (
    '<bml xmlns="http://www.bml-initiative.org/bml/bml-1.0" id="b1">'
    '<gaze id="g1" start="0.2" end="1.5" target="bluebox"/></bml>'
)
NOD = '<bml id="b2" characterId="Rachel"><head id="h1" lexeme="NOD" start="0" end="1"/></bml>'


def test_two_renders_are_equal_and_show_motion():
    first = offline.render(DEMO_SCENE, [("Brad", GAZE), (None, NOD)], 2.0, 30.0)
    second = offline.render(DEMO_SCENE, [("Brad", GAZE), (None, NOD)], 2.0, 30.0)
    assert len(first) == 60
    assert json.dumps(first) == json.dumps(second)
    assert first[0]["tick"] == 1 and first[-1]["time"] == pytest.approx(2.0)
    skull = [f["characters"]["Brad"]["joints"]["skullbase"] for f in first]
    assert skull[0] == [0.0, 0.0, 0.0, 1.0] and skull[20] != skull[0]  # Brad turned


def test_render_matches_stepping_a_world():
    frames = offline.render(DEMO_SCENE, [("Brad", GAZE)], 1.0, 60.0)
    w = World(rate=60.0)
    populate(w, DEMO_SCENE)
    w.submit_bml(GAZE, "Brad")
    stepped = []
    for _ in range(60):
        w.tick()
        stepped.append(frame_dict(w.snapshot()))
    assert frames == stepped


def test_render_collects_feedback():
    feedback = []
    offline.render(DEMO_SCENE, [("Brad", GAZE)], 2.0, 60.0, feedback)
    kinds = [f.kind for f in feedback]
    assert kinds[0] == "block_start" and kinds[-1] == "block_end"
    assert feedback[-1].status == "complete"


def test_the_render_command_writes_json_lines(tmp_path):
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({**DEMO_SCENE, "rate": 20}))
    bml = tmp_path / "gaze.xml"
    bml.write_text(GAZE)
    out = tmp_path / "frames.jsonl"
    parser = argparse.ArgumentParser()
    offline.add_arguments(parser)
    args = parser.parse_args(
        [str(scene), "--bml", str(bml), "--character", "Brad", "--seconds", "1", "--out", str(out)]
    )
    assert offline.run(args) == 0
    lines = out.read_text().splitlines()
    assert len(lines) == 20  # the scene's rate
    assert json.loads(lines[-1]) == offline.render(DEMO_SCENE, [("Brad", GAZE)], 1.0, 20.0)[-1]


def test_the_render_command_reports_bad_input(tmp_path, capsys):
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({"characters": [{"name": "Brad", "skeleton": "robot"}]}))
    parser = argparse.ArgumentParser()
    offline.add_arguments(parser)
    args = parser.parse_args([str(scene), "--seconds", "1", "--out", str(tmp_path / "f")])
    assert offline.run(args) == 2
    assert "robot" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("scene", "words"),
    [
        ([], "JSON object"),
        ({"characters": [{"name": "Brad"}], "extra": 1}, "extra"),
        ({"characters": {"name": "Brad"}}, "list"),
        ({"characters": [{"skeleton": "smartbody"}]}, "'name'"),
        ({"pawns": [{"name": "box", "colour": "red"}]}, "colour"),
    ],
)
def test_bad_scenes_are_named(scene, words):
    with pytest.raises(WorldError, match=words):
        offline.render(scene, [], 1.0)


@pytest.mark.parametrize("seconds", [float("nan"), -1.0, 1e12, "5", True])
def test_bad_durations_are_named(seconds):
    with pytest.raises(WorldError, match="seconds"):
        offline.render(DEMO_SCENE, [], seconds)


def test_numpy_numbers_are_durations_and_rates_as_the_world_takes_them():
    # One number check for the render and the world: a numpy number is a number to both.
    frames = offline.render({**DEMO_SCENE, "rate": np.int64(10)}, [], np.float32(0.5))
    assert [f["tick"] for f in frames] == [1, 2, 3, 4, 5]


def test_frames_stream_one_at_a_time():
    stream = offline.frames(DEMO_SCENE, [("Brad", GAZE)], 1.0, 30.0)
    first = next(stream)
    assert first["tick"] == 1
    assert sum(1 for _ in stream) == 29


def test_the_render_command_defaults_to_the_only_character(tmp_path):
    scene = tmp_path / "scene.json"
    scene.write_text(
        json.dumps(
            {
                "characters": [{"name": "Solo"}],
                "pawns": [{"name": "bluebox", "position": [0.6, 1.4, 1.0]}],
            }
        )
    )
    bml = tmp_path / "gaze.xml"
    bml.write_text(GAZE)
    parser = argparse.ArgumentParser()
    offline.add_arguments(parser)
    out = tmp_path / "frames.jsonl"
    feedback = tmp_path / "feedback.xml"
    args = parser.parse_args(
        [
            str(scene),
            "--bml",
            str(bml),
            "--seconds",
            "0.5",
            "--rate",
            "30",
            "--out",
            str(out),
            "--feedback",
            str(feedback),
        ]
    )
    assert offline.run(args) == 0
    assert len(out.read_text().splitlines()) == 15
    lines = feedback.read_text().splitlines()
    assert 'id="b1:start"' in lines[0] and 'characterId="Solo"' in lines[0]
    assert 'id="b1:end"' in lines[-1]


def test_the_example_scene_is_the_demo_scene_and_renders():
    path = REPO / "examples" / "demo-scene.json"
    scene = json.loads(path.read_text())
    assert scene == json.loads(json.dumps(DEMO_SCENE))
    bml = (REPO / "examples" / "look-at-bluebox.xml").read_text()
    frames = offline.render(scene, [("Brad", bml)], 0.5, 60.0)
    assert len(frames) == 30
    eye = frames[-1]["characters"]["Brad"]["joints"]["eyeball_left"]
    assert abs(eye[3]) < 0.9999  # the eyes have turned toward the box


def test_a_characterid_comes_before_the_scenes_only_character():
    scene = {"characters": [{"name": "Brad"}], "pawns": [{"name": "bluebox"}]}
    elsewhere = '<bml id="b" characterId="Rachel"><gaze id="g" target="bluebox"/></bml>'
    with pytest.raises(WorldError, match="Rachel"):
        offline.render(scene, [(None, elsewhere)], 0.5)
    feedback: list = []
    offline.render(scene, [(None, GAZE)], 0.5, feedback=feedback)  # no characterId: Brad's
    assert {f.character for f in feedback} == {"Brad"}


def test_the_scenes_rate_is_the_default():
    scene = {"rate": 30, "characters": [{"name": "Brad"}]}
    assert len(offline.render(scene, [], 1.0)) == 30
    assert len(offline.render(scene, [], 1.0, 20.0)) == 20


def test_the_render_command_does_not_send_a_characterid_block_to_the_only_character(
    tmp_path, capsys
):
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps({"characters": [{"name": "Brad"}], "pawns": [{"name": "bluebox"}]}))
    bml = tmp_path / "gaze.xml"
    bml.write_text('<bml id="b" characterId="Rachel"><gaze id="g" target="bluebox"/></bml>')
    parser = argparse.ArgumentParser()
    offline.add_arguments(parser)
    args = parser.parse_args([str(scene), "--bml", str(bml), "--out", str(tmp_path / "f.jsonl")])
    assert offline.run(args) == 2
    assert "Rachel" in capsys.readouterr().err


def test_an_integer_too_big_for_a_float_is_a_bad_value_not_an_overflow():
    # math.isfinite(10**400) raises OverflowError: it must be a clear error like any bad number.
    with pytest.raises(WorldError, match="seconds"):
        offline.render(DEMO_SCENE, [], 10**400)
    with pytest.raises(WorldError, match="rate"):
        World(rate=10**400)
    with pytest.raises(WorldError, match="rate"):
        offline.render({**DEMO_SCENE, "rate": 10**400}, [], 1.0)
