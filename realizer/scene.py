"""Scene descriptions (scene.json): the characters and pawns a world starts with.

```json
{
  "rate": 60,
  "characters": [
    {"name": "Brad", "skeleton": "smartbody", "position": [0, 0, 0], "rotation": [0, 0, 0, 1]},
    {"name": "Rachel", "skeleton": {"joints": [...], "keys": {...}}, "position": [0, 0, 2],
     "rotation": [0, 1, 0, 0]}
  ],
  "pawns": [{"name": "bluebox", "position": [0.5, 1.5, 1.0], "rotation": [0, 0, 0, 1]}]
}
```

`skeleton` is a preset name ("smartbody", "smartbody-full", "humanoid") or skeleton JSON
(gaze.skeleton's format); it defaults to "smartbody". Positions are meters, rotations
quaternions [x, y, z, w], both optional (origin, identity). `profile` (optional) names the
motion profile, "human" or "smartbody-2009" (gaze.profiles; the world's default otherwise).
`rate` is optional (the render command's --rate wins).
"""

from __future__ import annotations

from .errors import WorldError
from .world import World

# The demo scene `gaze-realizer serve` starts with: Brad and Rachel face each other 1.5 m apart
# along Z; the box sits to Brad's left, at about eye level.
DEMO_SCENE: dict = {
    "characters": [
        {"name": "Brad", "skeleton": "smartbody", "position": [0.0, 0.0, 0.0]},
        {
            "name": "Rachel",
            "skeleton": "smartbody",
            "position": [0.0, 0.0, 1.5],
            "rotation": [0.0, 1.0, 0.0, 0.0],
        },
    ],
    "pawns": [{"name": "bluebox", "position": [0.8, 1.2, 0.75]}],
}


def populate(world: World, scene: dict) -> None:
    """Add a scene's characters and pawns to `world`; WorldError naming the bad entry."""
    if not isinstance(scene, dict):
        raise WorldError("bad_value", f"a scene is a JSON object, got {type(scene).__name__}")
    unknown = set(scene) - {"rate", "characters", "pawns"}
    if unknown:
        raise WorldError(
            "bad_value", f"unknown scene fields {sorted(unknown)}; expected rate, characters, pawns"
        )
    for i, entry in enumerate(_entries(scene, "characters")):
        _fields(entry, f"characters[{i}]", {"name", "skeleton", "position", "rotation", "profile"})
        world.add_character(
            entry["name"],
            entry.get("skeleton", "smartbody"),
            entry.get("position", (0.0, 0.0, 0.0)),
            entry.get("rotation", (0.0, 0.0, 0.0, 1.0)),
            entry.get("profile"),
        )
    for i, entry in enumerate(_entries(scene, "pawns")):
        _fields(entry, f"pawns[{i}]", {"name", "position", "rotation"})
        world.set_pawn(
            entry["name"],
            entry.get("position", (0.0, 0.0, 0.0)),
            entry.get("rotation", (0.0, 0.0, 0.0, 1.0)),
        )


def _entries(scene: dict, key: str) -> list:
    entries = scene.get(key, [])
    if not isinstance(entries, list):
        raise WorldError("bad_value", f"scene {key!r} must be a list, got {type(entries).__name__}")
    return entries


def _fields(entry: object, where: str, allowed: set[str]) -> None:
    if not isinstance(entry, dict) or "name" not in entry:
        raise WorldError("bad_value", f"scene {where} must be an object with a 'name'")
    extra = set(entry) - allowed
    if extra:
        raise WorldError(
            "bad_value",
            f"scene {where} has unknown fields {sorted(extra)}; allowed {sorted(allowed)}",
        )
