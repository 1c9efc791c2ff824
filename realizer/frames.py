"""The JSON frame of a snapshot, shared by the server's stream and the offline renderer."""

from __future__ import annotations

import numpy as np

from .snapshot import Snapshot

# Six decimals keep rotations to about 1e-4 degrees and frames a third of full precision's size.
DECIMALS = 6


def frame_dict(snapshot: Snapshot, characters: set[str] | None = None) -> dict:
    """`{"type":"frame","tick":n,"time":t,"characters":{name:{"position":[x,y,z],
    "rotation":[x,y,z,w],"joints":{joint:[x,y,z,w],...}}}}` in our own conventions (glTF: +Y up,
    +Z forward, meters), every joint's local rotation; only `characters` when given."""
    out: dict[str, dict] = {}
    positions = np.round(snapshot.positions, DECIMALS).tolist()
    rotations = np.round(snapshot.rotations, DECIMALS).tolist()
    # One rounding and one conversion for every joint of every character: far cheaper than one
    # per character.
    joints = np.round(snapshot.stacked, DECIMALS).tolist()
    starts = snapshot.starts.tolist()
    for i, name in enumerate(snapshot.characters):
        if characters is None or name in characters:
            out[name] = {
                "position": positions[i],
                "rotation": rotations[i],
                "joints": dict(
                    zip(snapshot.joint_names[i], joints[starts[i] : starts[i + 1]], strict=True)
                ),
            }
    return {
        "type": "frame",
        "tick": snapshot.tick,
        "time": round(snapshot.time, DECIMALS),
        "characters": out,
    }
