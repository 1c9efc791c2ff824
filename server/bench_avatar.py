"""`gaze-realizer bench --avatar`: what driving avatars costs per tick, against a preset.

Two worlds of N characters gaze at a moving target: one of a synthetic avatar (the humanoid
preset's gaze chain as bones with random rest rotations, under a hips bone, and extra bones up
to `bones`, as a rigged model has: arms, fingers), one of the preset skeleton (default
`humanoid`, the same gaze chain). A sample is one tick and one snapshot (what frames are
encoded from), so the avatar's sample holds the retarget (gaze.retarget) and its larger
snapshot. The worlds are measured in turn, alternating which goes first, and compared as the
median of their ratios round by round; the retarget alone is timed too.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np

from gaze import quat
from gaze.skeleton import preset

GAZE = '<bml id="b"><gaze id="g" target="target" influence="BACK" start="0" end="6000"/></bml>'


def synthetic_avatar(bones: int = 60, seed: int = 1) -> dict[str, Any]:
    """Avatar skeleton JSON (realizer.avatar) of `bones` bones over the humanoid preset's chain,
    every bone with a random rest rotation and its offset in its parent's turned axes."""
    sk = preset("humanoid")
    rng = np.random.default_rng(seed)
    pos, _ = _rest_positions(sk)
    names = list(sk.names)
    parents = [None if p < 0 else sk.names[p] for p in sk.parents]
    world_pos = {n: pos[i] for i, n in enumerate(names)}
    extra = bones - len(names)
    for k in range(extra):
        up = "UpperChest" if k % 8 == 0 else names[-1]
        side = 1.0 if (k // 8) % 2 == 0 else -1.0
        name = f"limb{k}"
        world_pos[name] = world_pos[up] + np.array([side * 0.05, -0.02, 0.0])
        names.append(name)
        parents.append(up)
    world_rot = {n: quat.normalize(rng.normal(size=4)) for n in names}
    joints = []
    for name, parent in zip(names, parents, strict=True):
        if parent is None:
            rot, offset = world_rot[name], world_pos[name]
        else:
            inv = quat.conj(world_rot[parent])
            rot = quat.mul(inv, world_rot[name])
            offset = quat.rotate(inv, world_pos[name] - world_pos[parent])
        joints.append(
            {"name": name, "parent": parent, "offset": offset.tolist(), "rotation": rot.tolist()}
        )
    keys = {k.name: [sk.names[j] for j in sk.key_joints[k]] for k in sk.key_joints}
    return {
        "joints": joints,
        "keys": {k: v for k, v in keys.items() if v},
        "avatar": {"source": "bench", "root": "Hips", "eyes": "bones"},
    }


def _rest_positions(sk: Any) -> tuple[np.ndarray, np.ndarray]:
    from gaze.skeleton import forward_kinematics

    pos, rot = forward_kinematics(sk, np.zeros((1, 3)), quat.identity(1), sk.rest[None])
    return pos[0], rot[0]


def _world(n: int, skeleton: Any) -> Any:
    from realizer.world import World

    world = World(max_characters=n)
    world.set_pawn("target", (0.0, 1.5, 3.0))
    for k in range(n):
        world.add_character(f"c{k}", skeleton, position=(2.0 * (k % 40), 0.0, -2.0 * (k // 40)))
        world.submit_bml(GAZE, f"c{k}")
    for _ in range(5):
        world.tick()
    return world


def _sample(world: Any, ticks: int) -> tuple[float, float]:
    """Median ms of `ticks` ticks and of their snapshots, the target moving."""
    tick_ms, snapshot_ms = [], []
    for _ in range(ticks):
        t = world.time
        world.set_pawn("target", (1.5 * np.sin(t), 1.5 + 0.3 * np.sin(2 * t), 2.0))
        t0 = time.perf_counter()
        world.tick()
        t1 = time.perf_counter()
        world.snapshot()
        snapshot_ms.append((time.perf_counter() - t1) * 1000.0)
        tick_ms.append((t1 - t0) * 1000.0)
    return statistics.median(tick_ms), statistics.median(snapshot_ms)


def measure(
    n: int, bones: int = 60, skeleton: str = "humanoid", rounds: int = 5, ticks: int = 40
) -> dict[str, float]:
    """Medians over `rounds` alternating rounds: ms per tick and per snapshot of the avatar
    world and of the preset world, the ratio of a tick and its snapshot (avatar / preset), and
    the retarget alone (ms per tick)."""
    avatar_world = _world(n, synthetic_avatar(bones))
    preset_world = _world(n, skeleton)
    runs: dict[str, list[tuple[float, float]]] = {"avatar": [], "preset": []}
    ratios = []
    for r in range(rounds):
        pair = {}
        for name in ("avatar", "preset") if r % 2 == 0 else ("preset", "avatar"):
            pair[name] = _sample(avatar_world if name == "avatar" else preset_world, ticks)
            runs[name].append(pair[name])
        ratios.append(sum(pair["avatar"]) / sum(pair["preset"]))
    retarget_of = avatar_world.avatar("c0").retarget
    rng = np.random.default_rng(2)
    pose = quat.normalize(rng.normal(size=(n, len(avatar_world.skeleton("c0").names), 4)))
    retarget = []
    for _ in range(ticks * rounds):
        t0 = time.perf_counter()
        retarget_of.apply(pose)
        retarget.append((time.perf_counter() - t0) * 1000.0)
    return {
        "avatar_tick": statistics.median(t for t, _ in runs["avatar"]),
        "preset_tick": statistics.median(t for t, _ in runs["preset"]),
        "avatar_snapshot": statistics.median(s for _, s in runs["avatar"]),
        "preset_snapshot": statistics.median(s for _, s in runs["preset"]),
        "ratio": statistics.median(ratios),
        "retarget_ms": statistics.median(retarget),
    }


def run(sizes: list[int], skeleton: str, bones: int, rounds: int) -> int:
    """Print the avatar table."""
    print(
        f"avatars ({bones} bones, the humanoid chain) against preset {skeleton}: median ms of "
        f"ticks and snapshots over {rounds} alternating rounds; ratio: (tick + snapshot) avatar "
        "/ preset, median of the rounds; retarget: gaze.retarget alone"
    )
    head = ("characters", "tick av", "tick pre", "snap av", "snap pre", "ratio", "retarget")
    print("  ".join(f"{h:>10}" for h in head))
    for n in sizes:
        m = measure(n, bones, skeleton, rounds)
        keys = ("avatar_tick", "preset_tick", "avatar_snapshot", "preset_snapshot", "ratio")
        cells = [m[k] for k in (*keys, "retarget_ms")]
        print(f"{n:>10}  " + "  ".join(f"{v:>10.3f}" for v in cells))
    return 0
