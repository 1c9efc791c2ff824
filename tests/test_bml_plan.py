"""The plan models: frozen, strict, and round-trip through JSON (for logs and tools)."""

from __future__ import annotations

import pydantic
import pytest

from bml.parser import parse_block
from bml.plan import Behaviour, Block, GazeSpec, HeadSpec, KeySettings, TargetSpec

DOC = (
    '<bml id="b1" characterId="Brad" xmlns:sbm="http://ict.usc.edu">'
    '<gaze id="g" target="Rachel:eyeball_left" sbm:joint-range="NECK EYES" start="1" end="4">'
    '<sbm:neck pitch="5"/></gaze><speech id="s"><text>hi <sync id="m"/>there</text></speech>'
    '<head id="n" lexeme="NOD" start="s:m"/></bml>'
)


def test_block_round_trips_through_json() -> None:
    block = parse_block(DOC)
    again = Block.model_validate_json(block.model_dump_json())
    assert again == block
    assert again.behaviours[0].gaze.keys["NECK"].pitch == 5


def test_models_are_frozen() -> None:
    block = parse_block(DOC)
    with pytest.raises(pydantic.ValidationError):
        block.id = "other"  # type: ignore[misc]
    with pytest.raises(pydantic.ValidationError):
        block.behaviours[0].gaze.low = "BACK"  # type: ignore[misc]


@pytest.mark.parametrize(
    "make",
    [
        lambda: GazeSpec(low="SPINE"),  # type: ignore[arg-type]
        lambda: GazeSpec(offset_angle=float("nan")),
        lambda: KeySettings(pitch=float("inf")),
        lambda: TargetSpec(name="x", colour="red"),  # type: ignore[call-arg]
    ],
)
def test_models_refuse_bad_values(make) -> None:
    with pytest.raises(pydantic.ValidationError):
        make()


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"kind": "gaze"}, "kind gaze needs its gaze spec"),
        ({"kind": "gazeShift"}, "needs its gaze spec"),
        ({"kind": "head"}, "kind head needs its head spec"),
        ({"kind": "wait", "head": HeadSpec(lexeme="NOD")}, "cannot carry a head spec"),
        ({"kind": "head", "head": HeadSpec(lexeme="NOD"), "gaze": GazeSpec()}, "a gaze spec"),
    ],
)
def test_a_behaviour_carries_the_spec_of_its_kind(fields: dict, message: str) -> None:
    """A hand-built plan the realizer could not perform is refused when it is built."""
    with pytest.raises(pydantic.ValidationError, match=message):
        Behaviour(id="b", sync={"start": 0.0}, **fields)
    Behaviour(id="w", kind="wait", sync={"start": 0.0})  # a wait needs none
