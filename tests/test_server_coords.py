"""Engine conversions proved against known poses, read in each engine's own convention."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from server import coords

# Each engine's axes for a character in its rest pose: (forward, left, up) unit vectors.
ENGINE_AXES = {
    "gltf": ((0, 0, 1), (1, 0, 0), (0, 1, 0)),
    "godot": ((0, 0, 1), (1, 0, 0), (0, 1, 0)),  # a Godot model faces +Z, its left is +X
    "unity": ((0, 0, 1), (-1, 0, 0), (0, 1, 0)),  # left-handed: +X is the right
    "unreal": ((1, 0, 0), (0, -1, 0), (0, 0, 1)),  # +X forward, +Y right, +Z up
}


def _yaw_toward_right_deg(engine: str, v: np.ndarray) -> float:
    """Yaw as the engine's own editor shows it for a direction v."""
    if engine == "unity":  # eulerAngles.y: positive turns +Z toward +X (the right)
        return math.degrees(math.atan2(v[0], v[2]))
    if engine == "unreal":  # FRotator.Yaw: positive turns +X toward +Y (the right)
        return math.degrees(math.atan2(v[1], v[0]))
    # glTF and Godot rotation.y: positive turns +Z toward +X (counter-clockwise from above)
    return math.degrees(math.atan2(v[0], v[2]))


def _rotate(q: np.ndarray, v) -> np.ndarray:
    return Rotation.from_quat(q).apply(np.asarray(v, dtype=float))


@pytest.mark.parametrize("engine", list(ENGINE_AXES))
def test_head_turned_left_comes_out_turned_left(engine: str) -> None:
    ours = Rotation.from_euler("y", 30, degrees=True).as_quat()  # +heading: toward the left
    q = coords.quat_to(engine, ours)
    forward, left, _ = ENGINE_AXES[engine]
    looked = _rotate(q, forward)
    assert np.dot(looked, left) == pytest.approx(math.sin(math.radians(30)), abs=1e-9)
    assert np.dot(looked, forward) == pytest.approx(math.cos(math.radians(30)), abs=1e-9)
    expected_yaw = 30.0 if engine in ("gltf", "godot") else -30.0
    assert _yaw_toward_right_deg(engine, looked) == pytest.approx(expected_yaw, abs=1e-9)


@pytest.mark.parametrize("engine", list(ENGINE_AXES))
def test_positive_pitch_looks_down_in_every_engine(engine: str) -> None:
    ours = Rotation.from_euler("x", 20, degrees=True).as_quat()
    forward, _, up = ENGINE_AXES[engine]
    looked = _rotate(coords.quat_to(engine, ours), forward)
    assert np.dot(looked, up) == pytest.approx(-math.sin(math.radians(20)), abs=1e-9)


@pytest.mark.parametrize("engine", list(ENGINE_AXES))
def test_positions_keep_left_up_forward_and_units(engine: str) -> None:
    forward, left, up = (np.array(a, dtype=float) for a in ENGINE_AXES[engine])
    scale = 100.0 if engine == "unreal" else 1.0
    p = coords.position_to(engine, np.array([[0.5, 1.7, 2.0]]))[0]  # 0.5 m left, 1.7 up, 2 ahead
    assert np.allclose(p, scale * (0.5 * left + 1.7 * up + 2.0 * forward))
    back = coords.position_from(engine, p[None])[0]
    assert np.allclose(back, [0.5, 1.7, 2.0])


@pytest.mark.parametrize("engine", list(ENGINE_AXES))
def test_rotation_converts_as_a_change_of_basis(engine: str) -> None:
    rng = np.random.default_rng(7)
    q = Rotation.random(200, random_state=rng).as_quat()
    v = rng.normal(size=(200, 3))
    converted_then_rotated = Rotation.from_quat(coords.quat_to(engine, q)).apply(
        coords.position_to(engine, v)
    )
    rotated_then_converted = coords.position_to(engine, Rotation.from_quat(q).apply(v))
    assert np.allclose(converted_then_rotated, rotated_then_converted)
    assert np.allclose(coords.quat_from(engine, coords.quat_to(engine, q)), q)
    assert np.allclose(np.linalg.norm(coords.quat_to(engine, q), axis=-1), 1.0)


def test_composition_is_preserved_for_local_rotations() -> None:
    """Parent * local in our frame equals parent' * local' in the engine frame."""
    rng = np.random.default_rng(3)
    a = Rotation.random(50, random_state=rng)
    b = Rotation.random(50, random_state=rng)
    for engine in ("unity", "unreal"):
        composed = coords.quat_to(engine, (a * b).as_quat())
        separately = (
            Rotation.from_quat(coords.quat_to(engine, a.as_quat()))
            * Rotation.from_quat(coords.quat_to(engine, b.as_quat()))
        ).as_quat()
        dots = np.abs(np.sum(composed * separately, axis=-1))
        assert np.allclose(dots, 1.0)


def test_unknown_coords_is_a_clear_error() -> None:
    with pytest.raises(ValueError, match=r"unknown coords 'blender'.*gltf, unity, unreal, godot"):
        coords.quat_to("blender", np.zeros(4))


@pytest.mark.parametrize("engine", ["gltf", "godot"])
def test_the_identity_conventions_pass_arrays_through_without_arithmetic(engine: str) -> None:
    p = np.array([[0.25, -1.5, 3.0], [0.0, 2.0, -4.0]])
    q = Rotation.random(2, random_state=3).as_quat()
    # The very same arrays back: no conversion was computed.
    assert coords.position_to(engine, p) is p and coords.position_from(engine, p) is p
    assert coords.quat_to(engine, q) is q and coords.quat_from(engine, q) is q
