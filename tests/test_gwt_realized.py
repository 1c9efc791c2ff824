"""GWT styles realized through the World: each style shows in the motion (paper section 5).

All shots are realized in one World (one character per style), once per module.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pytest

from gaze import gwt, profiles, quat
from gaze.keys import Key
from gaze.skeleton import forward_kinematics, preset
from realizer import bvh, gallery
from server import gwt_cli

NEAR = (5.0 * math.sin(math.radians(10.0)), gallery.EYE_HEIGHT, 5.0 * math.cos(math.radians(10.0)))
# another target: 20 degrees to the right and 10 degrees up
OTHER = (
    -5.0 * math.sin(math.radians(20.0)),
    gallery.EYE_HEIGHT + 5.0 * math.sin(math.radians(10.0)),
    5.0 * math.cos(math.radians(20.0)),
)
HEAD_MOVERS = ("EyeHead", "EyeHeadTorso", "HeadOnly", "HeadTorso")


def style(
    cls: str, head: str = "neutral", torso: str = "neutral", velocity: str = "neutral"
) -> str:
    return f"GWT_{cls}_head_{head}_torso_{torso}_velocity_{velocity}"


REQUESTS: list[tuple[str, tuple[float, float, float]]] = (
    [(s, gallery.TARGET) for s in gallery.all_styles()]
    + [(style("EyeOnly", h), NEAR) for h in gallery.HEAD]
    + [(style(c, h), OTHER) for c in ("EyeHead", "HeadTorso") for h in ("neutral", "bowed")]
)


@pytest.fixture(scope="module", params=tuple(profiles.PROFILES))
def profile(request: pytest.FixtureRequest) -> str:
    return request.param


@pytest.fixture(scope="module")
def shots(profile: str) -> dict[tuple[str, tuple[float, float, float]], gallery.Shot]:
    styles = [s for s, _ in REQUESTS]
    targets = [t for _, t in REQUESTS]
    realized = gallery.realize(styles, targets=targets, seconds=3.0, profile=profile)
    return {req: shot for req, shot in zip(REQUESTS, realized, strict=True)}


@pytest.fixture(scope="module")
def distilled() -> dict[tuple[str, str], gwt.Distilled]:
    return {k: gwt.distill(t) for k, t in gwt_cli.table3_gwts().items()}


def head_pitch(shot: gallery.Shot) -> float:
    return gallery.pitch(shot, Key.HEAD)


@pytest.mark.parametrize("cls", HEAD_MOVERS)
@pytest.mark.parametrize("head", ["raised", "bowed"])
def test_head_posture_pitches_the_head_by_the_bias_with_the_eyes_on_target(
    shots: dict, distilled: dict, cls: str, head: str
) -> None:
    styled = shots[(style(cls, head), gallery.TARGET)]
    neutral = shots[(style(cls), gallery.TARGET)]
    bias = distilled[("head", head)].bias["HEAD"]["pitch"]
    assert head_pitch(styled) - head_pitch(neutral) == pytest.approx(bias, abs=2.0)
    assert gallery.eye_error(styled) < 1.0
    assert gallery.eye_error(neutral) < 1.0


@pytest.mark.parametrize("head", ["raised", "bowed"])
def test_eye_only_expresses_the_head_with_a_second_controller(
    shots: dict, distilled: dict, head: str
) -> None:
    styled = shots[(style("EyeOnly", head), NEAR)]
    neutral = shots[(style("EyeOnly"), NEAR)]
    bias = distilled[("head", head)].bias["HEAD"]["pitch"]
    assert head_pitch(styled) - head_pitch(neutral) == pytest.approx(bias, abs=2.0)
    assert gallery.eye_error(styled) < 1.0
    # eye-only: the head does not turn toward the target, only the eyes do
    head_joint = styled.skeleton.key_joints[Key.HEAD][-1]
    heading = float(quat.to_euler(styled.world_rot[-1, head_joint])[1])
    assert abs(heading) < 1.0


@pytest.mark.parametrize("cls", gallery.CLASSES)
def test_torso_bowed_pitches_chest_and_back(shots: dict, distilled: dict, cls: str) -> None:
    styled = shots[(style(cls, torso="bowed"), gallery.TARGET)]
    neutral = shots[(style(cls), gallery.TARGET)]
    bias = distilled[("torso", "bowed")].bias
    chest = gallery.pitch(styled, Key.CHEST) - gallery.pitch(neutral, Key.CHEST)
    back = gallery.pitch(styled, Key.BACK) - gallery.pitch(neutral, Key.BACK)
    assert chest > 0.5 * bias["CHEST"]["pitch"]
    assert back > 0.5 * bias["BACK"]["pitch"]
    assert gallery.eye_error(styled) < 1.0


@pytest.mark.parametrize("cls", HEAD_MOVERS)
def test_velocity_scales_the_time_to_90_percent(shots: dict, distilled: dict, cls: str) -> None:
    def t90(velocity: str) -> float:
        shot = shots[(style(cls, velocity=velocity), gallery.TARGET)]
        value = gallery.time_to_90(shot, shot.skeleton.key_joints[Key.HEAD][-1])
        assert value is not None
        return value

    fast = distilled[("velocity", "fast")].speed_factor
    slow = distilled[("velocity", "slow")].speed_factor
    assert t90("neutral") / t90("fast") == pytest.approx(fast, rel=0.15)
    assert t90("neutral") / t90("slow") == pytest.approx(slow, rel=0.15)


@pytest.mark.parametrize("cls", ["EyeHead", "HeadTorso"])
def test_layering_the_same_gwt_on_another_target_gives_the_same_bias(
    shots: dict, profile: str, cls: str
) -> None:
    here = head_pitch(shots[(style(cls, "bowed"), gallery.TARGET)]) - head_pitch(
        shots[(style(cls), gallery.TARGET)]
    )
    there_shot = shots[(style(cls, "bowed"), OTHER)]
    there = head_pitch(there_shot) - head_pitch(shots[(style(cls), OTHER)])
    assert gallery.eye_error(there_shot) < 1.0
    if profile == "human" and cls == "EyeHead":
        # 45 degrees bowed, the eyes would have to look 55 up at a target 10 up, beyond
        # their range: the head lifts toward it just enough (docs/gaze.md, "Profiles"), so
        # the posture shows a little less there, and all of it where the eyes can follow
        assert here - 8.0 < there < here - 2.0
    else:
        assert there == pytest.approx(here, abs=2.0)


@pytest.mark.parametrize("cls", gallery.CLASSES)
def test_head_and_torso_gwts_compose(shots: dict, cls: str) -> None:
    both = shots[(style(cls, "bowed", "bowed"), gallery.TARGET)]
    torso = shots[(style(cls, torso="bowed"), gallery.TARGET)]
    head = shots[(style(cls, "bowed"), gallery.TARGET)]
    neutral = shots[(style(cls), gallery.TARGET)]
    head_effect = head_pitch(head) - head_pitch(neutral)
    assert head_pitch(both) - head_pitch(torso) == pytest.approx(head_effect, abs=2.0)
    for key in (Key.CHEST, Key.BACK):
        assert gallery.pitch(both, key) == pytest.approx(gallery.pitch(torso, key), abs=1.0)


def test_every_shot_is_finite_and_the_neutral_styles_reach_the_target(shots: dict) -> None:
    for (name, _), shot in shots.items():
        assert np.all(np.isfinite(shot.local)), name
        # eyes alone cannot look 30 degrees aside and 45 up from a bowed head (their
        # elliptical limit); the eye-only bowed head is checked on a nearer target above
        if not ("EyeOnly" in name and "head_bowed" in name):
            assert gallery.eye_error(shot) < 1.0, name


def test_gallery_command_writes_bvh_files_and_an_index(tmp_path: Path) -> None:
    parser = argparse.ArgumentParser()
    gallery.add_arguments(parser)
    picked = [style("EyeHead", "bowed"), style("HeadTorso", "raised", "bowed", "fast")]
    argv = ["--out", str(tmp_path), "--seconds", "1.5"]
    for s in picked:
        argv += ["--style", s]
    assert gallery.run(parser.parse_args(argv)) == 0
    rows = json.loads((tmp_path / "index.json").read_text())
    assert [r["style"] for r in rows] == picked
    assert rows[0]["head_pitch"] > 40.0 and rows[1]["head_pitch"] < -15.0
    assert rows[1]["chest_pitch"] > 5.0
    assert "sbm:joint-range" in rows[0]["bml"]
    assert rows[0]["head_t90"] > 0
    html = (tmp_path / "index.html").read_text()
    assert picked[0] in html and "&lt;gaze" in html
    motion = bvh.read(tmp_path / f"{picked[0]}.bvh")
    assert motion.rotations.shape == (91, 10, 4)
    head = motion.names.index("skullbase")
    sk = preset("smartbody")
    _, world = forward_kinematics(sk, np.zeros((1, 3)), quat.identity(1), motion.rotations[-1:])
    assert float(quat.to_euler(world[0, head])[0]) == pytest.approx(rows[0]["head_pitch"], abs=0.05)


def test_gallery_command_reports_bad_styles(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    parser = argparse.ArgumentParser()
    gallery.add_arguments(parser)
    args = parser.parse_args(["--out", str(tmp_path), "--style", "GWT_Nose"])
    assert gallery.run(args) == 2
    assert "unknown gaze class" in capsys.readouterr().err


def test_derive_recovers_the_style_from_realized_bvh(shots: dict, tmp_path: Path) -> None:
    # the realized neutral and bowed shifts, recorded as BVH, give back the head bias
    for name, s in (("neutral", style("EyeHead")), ("bowed", style("EyeHead", "bowed"))):
        bvh.write(tmp_path / f"{name}.bvh", gallery.to_motion(shots[(s, gallery.TARGET)]))
    neutral = gwt_cli.load_recording(tmp_path / "neutral.bvh")
    bowed = gwt_cli.load_recording(tmp_path / "bowed.bvh")
    d = gwt.distill(gwt.derive(neutral, bowed))
    assert d.bias["HEAD"]["pitch"] == pytest.approx(45.0, abs=2.0)
    assert abs(d.bias["BACK"]["pitch"]) < 1.0


def test_derive_recovers_the_velocity_from_realized_bvh(shots: dict, tmp_path: Path) -> None:
    for name, v in (("neutral", "neutral"), ("fast", "fast")):
        shot = shots[(style("HeadOnly", velocity=v), gallery.TARGET)]
        bvh.write(tmp_path / f"{name}.bvh", gallery.to_motion(shot))
    d = gwt.distill(
        gwt.derive(
            gwt_cli.load_recording(tmp_path / "neutral.bvh"),
            gwt_cli.load_recording(tmp_path / "fast.bvh"),
        )
    )
    fast = gwt.distill(gwt_cli.table3_gwts()[("velocity", "fast")]).speed_factor
    assert d.speed_factor == pytest.approx(fast, rel=0.15)
