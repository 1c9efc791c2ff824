"""`gaze-realizer bench --frames` prints its table (no timing is asserted)."""

from __future__ import annotations

import re

import pytest

from server.cli import main


def test_bench_frames_prints_one_row_per_size(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["bench", "--frames", "--sizes", "2", "5", "--warmup", "1", "--seconds", "0"])
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 0
    assert out[0].startswith("frame encoding (glTF coords, every character)")
    rows = [line.split() for line in out if re.match(r"^\s+\d+\s+\d+\.\d{3}\s+\d+\.\d{3}\s", line)]
    assert [int(r[0]) for r in rows] == [2, 5]
    # The byte counts grow with the crowd; a binary frame is 24 + (32 + 16 J) bytes per character.
    assert int(rows[1][3]) > int(rows[0][3])
    assert int(rows[0][4]) == 24 + 2 * (32 + 16 * 10)


def test_bench_frames_refuses_the_server_bench_too(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--frames", "--server"]) == 2
    assert "choose one" in capsys.readouterr().out
