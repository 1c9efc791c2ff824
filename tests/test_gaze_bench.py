"""`gaze-realizer bench` prints its table and the final line (no timing is asserted)."""

from __future__ import annotations

import re

import pytest

from server.cli import main


def test_bench_prints_the_table_and_the_1000_line(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["bench", "--sizes", "1", "1000", "--warmup", "1", "--seconds", "0"])
    out = capsys.readouterr().out.strip().splitlines()
    assert code == 0
    rows = [line for line in out if re.match(r"^\s+\d+\s+\d+\.\d+\s+\d+\.\d+", line)]
    assert [int(r.split()[0]) for r in rows] == [1, 1000]
    assert all(r.strip().endswith("%") for r in rows)
    assert re.fullmatch(r"1000 characters: \d+\.\d{3} ms/tick", out[-1])
    assert sum(line.startswith("1000 characters:") for line in out) == 1


def test_bench_rejects_bad_options(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "--skeleton", "robot"]) == 2
    assert "robot" in capsys.readouterr().out
    assert main(["bench", "--sizes", "0"]) == 2
