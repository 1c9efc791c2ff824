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
    names, starts = snapshot.characters, snapshot.starts
    if characters is None:
        rows: list[int] = list(range(len(names)))
        joints, local_starts = snapshot.stacked, starts
    else:  # only the characters asked for are rounded and converted
        rows = [i for i, name in enumerate(names) if name in characters]
        spans = [np.arange(starts[i], starts[i + 1]) for i in rows]
        joints = snapshot.stacked[np.concatenate(spans) if spans else np.zeros(0, np.intp)]
        local_starts = np.concatenate(([0], np.cumsum(np.diff(starts)[rows], dtype=np.intp)))
    # One rounding and one conversion for all their joints: far cheaper than one per character.
    positions = np.round(snapshot.positions[rows], DECIMALS).tolist()
    rotations = np.round(snapshot.rotations[rows], DECIMALS).tolist()
    joint_list = np.round(joints, DECIMALS).tolist()
    bounds = np.asarray(local_starts).tolist()
    for k, i in enumerate(rows):
        out[names[i]] = {
            "position": positions[k],
            "rotation": rotations[k],
            "joints": dict(
                zip(snapshot.joint_names[i], joint_list[bounds[k] : bounds[k + 1]], strict=True)
            ),
        }
    return {
        "type": "frame",
        "tick": snapshot.tick,
        "time": round(snapshot.time, DECIMALS),
        "characters": out,
    }
