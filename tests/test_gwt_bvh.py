"""BVH writing and reading (realizer/bvh.py): round trip, conventions, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gaze import quat
from gaze.skeleton import preset
from realizer import bvh


def motion(frames: int = 5) -> bvh.Motion:
    sk = preset("smartbody")
    rng = np.random.default_rng(3)
    pitch = rng.uniform(-40, 40, (frames, len(sk.names)))
    heading = rng.uniform(-80, 80, (frames, len(sk.names)))
    roll = rng.uniform(-30, 30, (frames, len(sk.names)))
    return bvh.Motion(
        names=sk.names,
        parents=sk.parents,
        offsets=sk.offsets,
        root_positions=rng.uniform(-1, 1, (frames, 3)),
        rotations=quat.from_euler(pitch, heading, roll),
        frame_time=1 / 60,
    )


def test_round_trip_gives_the_same_rotations(tmp_path: Path) -> None:
    m = motion()
    path = tmp_path / "m.bvh"
    bvh.write(path, m)
    back = bvh.read(path)
    assert back.names == m.names
    np.testing.assert_array_equal(back.parents, m.parents)
    np.testing.assert_allclose(back.offsets, m.offsets, atol=1e-6)
    np.testing.assert_allclose(back.root_positions, m.root_positions, atol=1e-6)
    assert back.frame_time == pytest.approx(1 / 60)
    # same rotation (q and -q are the same): angle between is ~0
    err = np.degrees(quat.angle_between(back.rotations, m.rotations))
    assert float(err.max()) < 1e-3


def test_channels_are_heading_pitch_roll_in_degrees() -> None:
    sk = preset("smartbody")
    rot = np.tile(quat.identity(), (1, len(sk.names), 1))
    head = sk.index("skullbase")
    rot[0, head] = quat.from_euler(20.0, 30.0, 5.0)
    text = bvh.dumps(bvh.Motion(sk.names, sk.parents, sk.offsets, np.zeros((1, 3)), rot, 1 / 30))
    assert "CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation" in text
    assert "JOINT skullbase" in text and "End Site" in text
    values = [float(v) for v in text.strip().splitlines()[-1].split()]
    # root: 3 positions + 3 rotations; then 3 per joint in hierarchy order (preset is DFS)
    start = 3 + 3 * head
    assert values[start : start + 3] == pytest.approx([30.0, 20.0, 5.0])


def test_reader_accepts_another_rotation_order() -> None:
    text = """HIERARCHY
ROOT hips
{
  OFFSET 0 1 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  End Site
  {
    OFFSET 0 0.1 0
  }
}
MOTION
Frames: 1
Frame Time: 0.033333
0 1 0 10 20 30
"""
    m = bvh.loads(text)
    rz = quat.from_axis_angle(np.array([0, 0, 1.0]), np.radians(10))
    rx = quat.from_axis_angle(np.array([1.0, 0, 0]), np.radians(20))
    ry = quat.from_axis_angle(np.array([0, 1.0, 0]), np.radians(30))
    expected = quat.mul(rz, quat.mul(rx, ry))
    assert float(np.degrees(quat.angle_between(m.rotations[0, 0], expected))) < 1e-6


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "end of file"),
        ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 x\n}", "line 4: expected a number"),
        ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 1 Wrotation\n}", "unknown channel"),
        (
            "HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 1 Xrotation\n}\n"
            "MOTION\nFrames: 2\nFrame Time: 0.1\n5\n",
            "end of file; expected a number",
        ),
    ],
)
def test_malformed_bvh_is_a_clear_error(text: str, message: str) -> None:
    with pytest.raises(bvh.BVHError, match=message):
        bvh.loads(text)


def test_writer_refuses_bad_shapes_and_nan() -> None:
    m = motion(2)
    with pytest.raises(bvh.BVHError, match="rotations must be"):
        bvh.dumps(
            bvh.Motion(m.names, m.parents, m.offsets, m.root_positions, m.rotations[:, :3], 1)
        )
    bad = m.rotations.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(bvh.BVHError, match="non-finite"):
        bvh.dumps(bvh.Motion(m.names, m.parents, m.offsets, m.root_positions, bad, 1))
