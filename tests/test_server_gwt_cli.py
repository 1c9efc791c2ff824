"""`gaze-realizer gwt derive` on frames files it cannot use: exit 1 and a message naming the
line and what was expected, never an escaped exception."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from server import gwt_cli

IDENTITY = [0.0, 0.0, 0.0, 1.0]


def _frame(time: object, joints: object, character: str = "Brad") -> str:
    return json.dumps(
        {"type": "frame", "time": time, "characters": {character: {"joints": joints}}}
    )


def _derive(path: Path) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    gwt_cli.add_arguments(parser)
    return parser.parse_args(["derive", str(path), str(path)])


@pytest.mark.parametrize(
    ("lines", "expected"),
    [
        (
            [_frame(0, {"a": IDENTITY, "b": IDENTITY}), _frame(0.1, {"a": IDENTITY})],
            "line 2: 'Brad' lacks the joints b; every frame needs the joints of the first one",
        ),
        (
            [_frame(0, {"a": IDENTITY}), _frame(0.1, {"a": IDENTITY}, character="Rachel")],
            "line 2: expected a frame with characters including 'Brad'",
        ),
        (
            [_frame(None, {"a": IDENTITY}), _frame(0.1, {"a": IDENTITY})],
            "line 1: 'time' must be a number of seconds, got None",
        ),
        (
            [_frame(0, ["a"]), _frame(0.1, ["a"])],
            "line 1: 'Brad' needs joints, an object joint name -> [x, y, z, w]",
        ),
        (
            [_frame(0, {"a": [0, 0, 1]}), _frame(0.1, {"a": IDENTITY})],
            "every joint rotation must be 4 numbers [x, y, z, w]",
        ),
    ],
)
def test_a_frames_file_it_cannot_read_is_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], lines: list[str], expected: str
) -> None:
    path = tmp_path / "shift.jsonl"
    path.write_text("\n".join(lines) + "\n", "utf-8")
    assert gwt_cli.run(_derive(path)) == 1
    err = capsys.readouterr().err
    assert err.startswith("gaze-realizer gwt: ") and expected in err
