"""The shipped Table 3 shifts, the generated parameter table, and the `gwt` command."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest
from lxml import etree

from gaze import gwt, quat
from gaze.skeleton import preset
from realizer import bvh
from server import gwt_cli


def run_cli(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    gwt_cli.add_arguments(parser)
    return gwt_cli.run(parser.parse_args(list(argv)))


def test_shipped_table_is_what_the_command_generates() -> None:
    assert gwt_cli.PARAMS_XSL.read_text(encoding="utf-8") == gwt_cli.generate_table()
    assert run_cli("table", "--check") == 0


def test_table_check_notices_a_stale_table(tmp_path: Path) -> None:
    stale = tmp_path / "params.xsl"
    stale.write_text("<old/>")
    assert run_cli("table", "--check", "--out", str(stale)) == 1
    assert run_cli("table", "--out", str(stale)) == 0
    assert run_cli("table", "--check", "--out", str(stale)) == 0


def test_table3_magnitudes_match_the_paper() -> None:
    rows = {
        (r.get("component"), r.get("behaviour")): r
        for r in etree.parse(str(gwt_cli.PARAMS_XSL)).iter("{urn:gaze-realizer:gwt}row")
    }
    assert set(rows) == {(c, b) for c, bs in gwt_cli.TABLE3.items() for b in bs}
    assert float(rows[("head", "bowed")].get("HEAD")) == pytest.approx(45.0, abs=3.0)
    assert float(rows[("head", "raised")].get("HEAD")) < -10.0  # positive pitch is down
    assert float(rows[("torso", "bowed")].get("CHEST")) > 0
    assert float(rows[("torso", "bowed")].get("BACK")) > 0
    assert float(rows[("velocity", "fast")].get("speed")) > 1.2
    assert float(rows[("velocity", "slow")].get("speed")) < 0.8
    for component in gwt_cli.TABLE3:
        neutral = rows[(component, "neutral")]
        assert [float(neutral.get(k)) for k in ("HEAD", "CHEST", "BACK", "speed")] == [0, 0, 0, 1]


def test_raised_head_as_written_loses_the_bias() -> None:
    raised = gwt_cli.table3_gwts()[("head", "raised")]
    signed = gwt.distill(raised, "signed").bias["HEAD"]["pitch"]
    as_written = gwt.distill(raised, "as_written").bias["HEAD"]["pitch"]
    assert signed < -15.0
    assert abs(as_written) < 1.0  # "max b_i" of negative offsets: almost no bias
    bowed = gwt_cli.table3_gwts()[("head", "bowed")]
    assert gwt.distill(bowed, "as_written").bias == gwt.distill(bowed, "signed").bias


def test_derive_and_distill_commands(tmp_path: Path) -> None:
    out = tmp_path / "bowed.gwt.json"
    shifts = gwt_cli.SHIFTS_DIR
    code = run_cli(
        "derive", str(shifts / "neutral.json"), str(shifts / "head_bowed.json"), "--out", str(out)
    )
    assert code == 0
    assert json.loads(out.read_text())["format"] == "gaze-realizer/gwt"
    params = tmp_path / "bowed.params.json"
    assert run_cli("distill", str(out), "--out", str(params)) == 0
    signed = json.loads(params.read_text())
    assert signed["bias"]["HEAD"]["pitch"] == pytest.approx(45.0)
    assert signed["speed_factor"] == pytest.approx(1.0)
    raised = tmp_path / "raised.gwt.json"
    run_cli(
        "derive",
        str(shifts / "neutral.json"),
        str(shifts / "head_raised.json"),
        "--out",
        str(raised),
    )
    assert run_cli("distill", str(raised), "--mode", "as_written", "--out", str(params)) == 0
    assert json.loads(params.read_text())["bias"]["HEAD"]["pitch"] == pytest.approx(0.4)


def test_commands_report_bad_input(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert run_cli("distill", str(bad)) == 1
    assert "not valid JSON" in capsys.readouterr().err
    assert run_cli("derive", str(tmp_path / "a.txt"), str(tmp_path / "b.txt")) == 1
    assert "expected .json, .bvh or .jsonl" in capsys.readouterr().err


def test_an_output_that_cannot_be_written_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "no_such_folder" / "out"
    neutral = str(gwt_cli.SHIFTS_DIR / "neutral.json")
    bowed = str(gwt_cli.SHIFTS_DIR / "head_bowed.json")
    assert run_cli("derive", neutral, bowed, "--out", str(missing)) == 1
    assert f"cannot write {missing}: No such file or directory" in capsys.readouterr().err
    assert run_cli("table", "--out", str(missing)) == 1
    assert f"cannot write {missing}" in capsys.readouterr().err
    assert run_cli("table", "--check", "--out", str(tmp_path)) == 1
    assert f"cannot read {tmp_path}: Is a directory" in capsys.readouterr().err


def recorded_motion(pitch_end: float, frames: int) -> bvh.Motion:
    """A head turning 30 degrees left (and pitching to pitch_end) over `frames` frames."""
    sk = preset("smartbody")
    t = np.clip(np.arange(40) / frames, 0, 1)
    rot = np.tile(quat.identity(), (40, len(sk.names), 1))
    rot[:, sk.index("skullbase")] = quat.from_euler(pitch_end * t, 30 * t, np.zeros(40))
    return bvh.Motion(sk.names, sk.parents, sk.offsets, np.zeros((40, 3)), rot, 1 / 30)


def test_derive_from_bvh_recordings(tmp_path: Path) -> None:
    bvh.write(tmp_path / "neutral.bvh", recorded_motion(0.0, 10))
    bvh.write(tmp_path / "bowed.bvh", recorded_motion(30.0, 20))
    out = tmp_path / "g.json"
    assert (
        run_cli(
            "derive", str(tmp_path / "neutral.bvh"), str(tmp_path / "bowed.bvh"), "--out", str(out)
        )
        == 0
    )
    d = gwt.distill(gwt.gwt_from_json(json.loads(out.read_text())))
    assert d.bias["HEAD"]["pitch"] == pytest.approx(30.0, abs=0.5)
    assert d.speed_factor == pytest.approx(0.5, rel=0.1)


def test_derive_from_frames_jsonl(tmp_path: Path) -> None:
    sk = preset("smartbody")
    for name, motion in (("n", recorded_motion(0.0, 10)), ("e", recorded_motion(-20.0, 10))):
        with (tmp_path / f"{name}.jsonl").open("w") as f:
            for i, frame in enumerate(motion.rotations):
                joints = {sk.names[j]: frame[j].tolist() for j in range(len(sk.names))}
                chars = {
                    "Brad": {"position": [0, 0, 0], "rotation": [0, 0, 0, 1], "joints": joints}
                }
                f.write(
                    json.dumps(
                        {"type": "frame", "tick": i + 1, "time": (i + 1) / 30, "characters": chars}
                    )
                    + "\n"
                )
    shift = gwt_cli.load_recording(tmp_path / "e.jsonl", "Brad")
    neutral = gwt_cli.load_recording(tmp_path / "n.jsonl")
    assert shift.fps == pytest.approx(30.0)
    d = gwt.distill(gwt.derive(neutral, shift))
    assert d.bias["HEAD"]["pitch"] == pytest.approx(-20.0, abs=0.5)
    with pytest.raises(gwt.GWTError, match="'Rachel'"):
        gwt_cli.load_recording(tmp_path / "e.jsonl", "Rachel")
