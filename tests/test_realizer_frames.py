"""The JSON frame of a snapshot."""

from __future__ import annotations

import json

import numpy as np

from realizer.frames import frame_dict
from realizer.snapshot import Snapshot


def _snapshot() -> Snapshot:
    return Snapshot.from_joints(
        tick=3,
        time=0.05,
        characters=("Brad", "Rachel"),
        positions=np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 2.0]]),
        rotations=np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 1.0, 0.0, 0.0]]),
        joints=(
            np.array([[0.0, 0.0, 0.0, 1.0], [0.1, 0.0, 0.0, 0.99498743710662]]),
            np.array([[0.0, 0.0, 0.0, 1.0]]),
        ),
        joint_names=(("base", "spine1"), ("Hips",)),
    )


def test_frame_holds_every_joint_by_name():
    frame = frame_dict(_snapshot())
    assert frame["type"] == "frame" and frame["tick"] == 3 and frame["time"] == 0.05
    brad = frame["characters"]["Brad"]
    assert brad["position"] == [0.0, 0.0, 0.0]
    assert list(brad["joints"]) == ["base", "spine1"]
    assert brad["joints"]["spine1"] == [0.1, 0.0, 0.0, 0.994987]
    assert frame["characters"]["Rachel"]["rotation"] == [0.0, 1.0, 0.0, 0.0]
    json.dumps(frame)  # plain JSON types only


def test_frame_can_hold_a_subset():
    frame = frame_dict(_snapshot(), characters={"Rachel"})
    assert list(frame["characters"]) == ["Rachel"]
